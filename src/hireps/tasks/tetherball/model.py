"""The tetherball scene as MJCF, built from the Barrett WAM's published DH table (no meshes).

Arm: the 7-DOF WAM with the standard Denavit–Hartenberg parameters of libbarrett's ``wam7w.conf``
(`DH`), joint limits `JOINT_LIMITS` and link masses `LINK_MASSES` (NOTES §4). Standard DH means the frame
of link i is ``A_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(α_i)`` after the frame of link i − 1, so in MJCF link i is a
body with a hinge about its own z axis and link i + 1 sits at ``pos = (a_i, 0, d_i)`` with the rotation
``Rx(α_i)``. Links are capsules of the published masses; a table-tennis paddle (a disc on a short handle)
is fixed to the flange. Each joint is driven by a position servo and a velocity servo with libbarrett's PD
gains (the reference position and velocity are the 14 controls) and the arm is gravity-compensated, as
the real WAM's controller is. Joints have reflected motor inertia (``armature``) of a plausible size.

The same physics in fewer pieces (`Scene.fuse_static`, `Scene.actuators`; off by default, so the shipped
MJCF is unchanged): MuJoCo's compiler can merge the jointless DH frame bodies into their links, and one
affine PD actuator per joint can replace the servo pair (`actuator_controls` maps the 14 servo references to
its 7 controls). Either changes only the rounding of the same equations (``docs/tetherball.md``, "A cheaper
model"). With the PD actuator, `Scene.explicit_weights` also drops the links' gravity and its compensation,
which cancel, and applies the weights that remain (the paddle's and the ball's) as two constant forces.

Ball: a free sphere on an elastic string, a two-point spatial tendon from a pivot site on the ceiling to
the ball with ``springlength="0 L"`` (it pulls only when stretched beyond its rest length L: a string
does not push) plus stiffness and damping. The pivot lies between the robot and the pole, so the ball
hangs in front of the pole, within the paddle's reach.

Contacts: only ball–paddle, ball–pole, ball–floor and ball–ceiling (the string hangs from a ceiling at
the pivot's height, so the ball cannot loop over the pivot), as explicit pairs; every other geom has
``contype = conaffinity = 0``. The string itself is not a collision object, so it passes through the
pole while the ball circles it; what matters for the task, the ball going around the pole, is modelled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DH",
    "JOINT_LIMITS",
    "KD",
    "KP",
    "LINK_MASSES",
    "TORQUE_LIMITS",
    "Scene",
    "actuator_controls",
    "dh_forward",
    "scene_xml",
]

# (α, a, d) per joint, libbarrett wam7w.conf; joint 1 sits BASE_TO_SHOULDER above the base.
DH: NDArray[np.float64] = np.array(
    [
        [-np.pi / 2, 0.0, 0.0],
        [np.pi / 2, 0.0, 0.0],
        [-np.pi / 2, 0.045, 0.55],
        [np.pi / 2, -0.045, 0.0],
        [-np.pi / 2, 0.0, 0.3],
        [np.pi / 2, 0.0, 0.0],
        [-np.pi / 2, 0.0, 0.0609],
    ]
)
BASE_TO_SHOULDER = 0.346
JOINT_LIMITS: NDArray[np.float64] = np.array(
    [[-2.6, 2.6], [-1.985, 1.985], [-2.8, 2.8], [-0.9, np.pi], [-4.55, 1.25], [-1.5707, 1.5707], [-2.7, 2.7]]
)
LINK_MASSES: NDArray[np.float64] = np.array([10.77, 3.87, 1.80, 2.17, 0.357, 0.409, 0.0755])
KP: NDArray[np.float64] = np.array([900.0, 2500.0, 600.0, 500.0, 50.0, 50.0, 8.0])
KD: NDArray[np.float64] = np.array([10.0, 20.0, 5.0, 2.0, 0.5, 0.5, 0.05])
TORQUE_LIMITS: NDArray[np.float64] = np.array([25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0])
"""Most torque [N m] the real WAM's joint position controller commands per joint (libbarrett ``wam7w.conf``,
``joint_position_control.control_signal_limit``); the servos' summed torque on each joint is clipped to it
unless ``Scene(torque_limited=False)``."""
# Reflected motor inertia [kg m²]: not published; the size of a geared WAM's, and it keeps the light wrist
# stable under its servo gains at a 1–2 ms step.
OBSTACLE_LENGTH = 1.6
ARMATURE: NDArray[np.float64] = np.array([0.1, 0.1, 0.05, 0.05, 0.005, 0.005, 0.001])

# Scene.integrator -> MuJoCo's keyword in the MJCF (which spells two of them in capitals)
_MJCF_INTEGRATORS = {"implicitfast": "implicitfast", "implicit": "implicit", "euler": "Euler", "rk4": "RK4"}
ACTUATORS = ("servos", "pd")
"""`Scene.actuators`: a position and a velocity servo per joint (14 actuators), or one affine PD actuator."""
GRAVITY = 9.81
"""[m/s²], along −z."""
_HANDLE_MASS, _DISC_MASS = 0.05, 0.1  # the paddle's handle and disc [kg]


@dataclass(frozen=True)
class Scene:
    """Geometry and physics of the tetherball scene (SI units; x points from the robot to the pole).

    Attributes
    ----------
    base_height : float
        Height of the WAM's base (it stands on a pedestal), so the shoulder is 0.346 m higher.
    pivot : (x, y, z)
        Where the string is fixed to the ceiling.
    string_length : float
        Rest length L of the string (pivot to ball centre).
    string_stiffness, string_damping : float
        Of the string when stretched [N/m], [N s/m].
    ball_radius, ball_mass : float
    pole_xy : (x, y)
        Axis of the vertical pole.
    pole_radius, pole_height : float
    paddle_radius, paddle_offset : float
        Disc radius, and the distance from the flange to the disc centre along the flange's z axis.
    contact_timeconst : float
        Time constant of the ball's contacts (MuJoCo ``solref``) [s]; it must stay above twice the step.
        30 ms (was 10 ms): with the stiffer contact a fast paddle crossed centimetres into the ball within one
        step, and the outcome of a hit depended on the step — the main reason simulated verdicts did not
        converge (``docs/tetherball.md``, "Convergence").
    timestep : float
        Simulation step [s]. 0.5 ms: its wound/direction verdict agrees with the converged reference
        (`REFERENCE_TIMESTEP`) in 97.7–98.0% of episodes (two sets of 300 actions), against 95–96% at
        1 ms, whose errors learning exploited (fast, deep paddle hits;
        ``benchmarks/tetherball_convergence.py`` and ``docs/tetherball.md``, "Convergence").
    integrator : {"implicitfast", "implicit", "euler", "rk4"}
        MuJoCo's integrator.
    torque_limited : bool
        Clip the servos' summed torque on each joint to the WAM's `TORQUE_LIMITS` (MuJoCo's joint
        ``actuatorfrcrange``; on by default). Off, the servos are as strong as their gains ask (a 1 rad
        error on joint 1 asks 900 N m), and learning found hits that move the paddle at 10–17 m/s, which no
        WAM reaches and where the paddle contact is least converged (``docs/tetherball.md``, "Convergence").
    fuse_static : bool
        Let MuJoCo's compiler merge the jointless bodies (the base and the DH frames 1–6) into their parents
        (``<compiler fusestatic>``): 17 bodies become 10, the same kinematics and inertia in fewer
        transforms per step. The flange's frame, which carries the paddle, stays a body of its own: it is
        not gravity-compensated, its link is. Off by default.
    actuators : {"servos", "pd"}
        ``"servos"`` (default): a position servo (gain `KP`, control range the joint limits) and a velocity
        servo (gain `KD`) per joint, the 14 controls being the reference positions and velocities. ``"pd"``:
        one affine actuator per joint, force = u − KP q − KD q̇ with u = KP clip(q_ref) + KD q̇_ref
        (`actuator_controls`), the servo pair's summed torque; ``torque_limited`` clips it alike.
    explicit_weights : bool
        With ``actuators="pd"`` only: no gravity field, so that neither the links' weights nor their
        compensation, which cancel, are computed (7 Jacobians per evaluation); the weights that do act, the
        paddle's (its body is not compensated) and the ball's, are two constant-force actuators at their
        centres of mass (`actuator_controls` gives them control 0), and the torque limits are the PD
        actuators' ``forcerange`` (the same clip: one actuator per joint). The same forces to rounding,
        11% fewer instructions per step. The compensated links keep ``gravcomp``, which keeps the
        paddle's body apart under `fuse_static`: merged into link 7, its contact softness would change
        (MuJoCo scales it by the body's compiled inverse weight). Off by default.
    blocked : {0, 1, -1}
        A degenerate scene (issue 8's experiment): +1 puts a vertical plate (`OBSTACLE_LENGTH` long,
        floor to ceiling) on the pole's −y side, which a ball going anticlockwise (``left``, +1) meets
        a quarter turn round the pole, before it has wound; −1 puts it on the +y side, blocking
        ``right``. 0: no plate (the paper's scene).
    """

    def __post_init__(self) -> None:
        if self.blocked not in (-1, 0, 1):
            raise ValueError(f"blocked must be -1, 0 or 1, got {self.blocked!r}")
        if self.integrator not in _MJCF_INTEGRATORS:
            raise ValueError(f"integrator must be implicitfast, implicit, euler or rk4: {self.integrator!r}")
        if self.actuators not in ACTUATORS:
            raise ValueError(f"actuators must be 'servos' or 'pd', got {self.actuators!r}")
        if self.explicit_weights and self.actuators != "pd":
            raise ValueError("explicit_weights needs actuators='pd' (its torque limits are per actuator)")

    base_height: float = 0.6
    pivot: tuple[float, float, float] = (0.8, 0.0, 2.2)
    string_length: float = 1.3
    string_stiffness: float = 3000.0
    string_damping: float = 2.0
    ball_radius: float = 0.05
    ball_mass: float = 0.1
    pole_xy: tuple[float, float] = (1.1, 0.0)
    pole_radius: float = 0.03
    pole_height: float = 2.4
    paddle_radius: float = 0.08
    paddle_offset: float = 0.15
    contact_timeconst: float = 0.03
    timestep: float = 0.0005
    integrator: str = "implicitfast"
    blocked: int = 0
    torque_limited: bool = True
    fuse_static: bool = False
    actuators: str = "servos"
    explicit_weights: bool = False

    @property
    def ball_rest(self) -> NDArray[np.float64]:
        """Where the ball hangs at rest: L plus the string's static stretch m g / k below the pivot."""
        px, py, pz = self.pivot
        sag = self.string_length + self.ball_mass * GRAVITY / self.string_stiffness
        return np.array([px, py, pz - sag])


def _quat_rx(alpha: float) -> str:
    return f"{np.cos(alpha / 2):.17g} {np.sin(alpha / 2):.17g} 0 0"


def _link_xml(i: int, indent: str, inner: str, torque_limited: bool = False) -> str:
    """Body of link i + 1 (0-based i): hinge, capsule to the next frame, then ``inner``."""
    limit = f' actuatorfrcrange="{-TORQUE_LIMITS[i]:g} {TORQUE_LIMITS[i]:g}"' if torque_limited else ""
    alpha, a, d = DH[i]
    lo, hi = JOINT_LIMITS[i]
    mass = LINK_MASSES[i]
    if abs(a) + abs(d) > 0:
        geom = f'type="capsule" fromto="0 0 0 {a:g} 0 {d:g}" size="0.04"'
    else:
        geom = 'type="sphere" size="0.06"'
    return (
        f'{indent}<body name="link{i + 1}" gravcomp="1">\n'
        f'{indent}  <joint name="j{i + 1}" axis="0 0 1" range="{lo:.17g} {hi:.17g}" '
        f'armature="{ARMATURE[i]:g}" damping="0.05"{limit}/>\n'
        f'{indent}  <geom {geom} mass="{mass:g}" rgba="0.75 0.75 0.78 1"/>\n'
        f'{indent}  <body name="frame{i + 1}" pos="{a:g} 0 {d:g}" quat="{_quat_rx(alpha)}">\n'
        f"{inner}"
        f"{indent}  </body>\n"
        f"{indent}</body>\n"
    )


def scene_xml(scene: Scene | None = None) -> str:
    """The MJCF of the whole scene."""
    s = Scene() if scene is None else scene
    px, py, pz = s.pivot
    bx, by, bz = s.ball_rest
    qx, qy = s.pole_xy
    depth = " " * (6 + 4 * 7)
    # The flange (frame 7) carries the paddle: a handle along its z axis and a disc whose faces point
    # along the flange's x axis (a two-sided paddle).
    inner = (
        f'{depth}<site name="flange" size="0.01"/>\n'
        f'{depth}<geom type="capsule" fromto="0 0 0 0 0 {s.paddle_offset - s.paddle_radius:g}" size="0.015" '
        f'mass="{_HANDLE_MASS:g}" rgba="0.55 0.35 0.2 1"/>\n'
        f'{depth}<geom name="paddle" type="cylinder" pos="0 0 {s.paddle_offset:g}" '
        f'euler="0 {np.pi / 2:.17g} 0" '
        f'size="{s.paddle_radius:g} 0.008" mass="{_DISC_MASS:g}" rgba="0.8 0.1 0.1 1"/>\n'
        f'{depth}<site name="paddle_centre" pos="0 0 {s.paddle_offset:g}" size="0.01"/>\n'
    )
    if s.explicit_weights:
        handle = s.paddle_offset - s.paddle_radius  # the handle's centre is half way
        com = (_HANDLE_MASS * handle / 2 + _DISC_MASS * s.paddle_offset) / (_HANDLE_MASS + _DISC_MASS)
        inner += f'{depth}<site name="paddle_com" pos="0 0 {com:.17g}" size="0.005"/>\n'
    for i in reversed(range(7)):
        inner = _link_xml(i, " " * (6 + 4 * i), inner, s.torque_limited and not s.explicit_weights)
    gravity = "0 0 0" if s.explicit_weights else f"0 0 {-GRAVITY:g}"
    if s.actuators == "pd":
        # force = gain·u + bias₀ + bias₁·q + bias₂·q̇ = u − KP q − KD q̇; u unlimited (autolimits: no range)
        limits = [""] * 7
        if s.explicit_weights and s.torque_limited:
            limits = [f' forcerange="{-t:g} {t:g}"' for t in TORQUE_LIMITS]
        actuators = "".join(
            f'    <general name="pd{i + 1}" joint="j{i + 1}" gainprm="1" biastype="affine" '
            f'biasprm="0 {-KP[i]:g} {-KD[i]:g}"{limits[i]}/>\n'
            for i in range(7)
        )
        if s.explicit_weights:
            # constant forces, −m g along the world's z: at the paddle body's centre of mass (a site there,
            # the force in the frame of a world site), and on the ball's free joint (its translation is in
            # world coordinates, its body origin its centre)
            paddle = (_HANDLE_MASS + _DISC_MASS) * GRAVITY
            actuators += (
                '    <general name="paddle_weight" site="paddle_com" refsite="origin" gear="0 0 1 0 0 0" '
                f'gainprm="0" biastype="affine" biasprm="{-paddle:.17g} 0 0"/>\n'
                '    <general name="ball_weight" joint="ball" gear="0 0 1 0 0 0" gainprm="0" '
                f'biastype="affine" biasprm="{-s.ball_mass * GRAVITY:.17g} 0 0"/>\n'
            )
    else:
        position = '    <position name="p{}" joint="j{}" kp="{:g}" ctrlrange="{:.17g} {:.17g}"/>\n'
        actuators = "".join(
            position.format(i + 1, i + 1, KP[i], lo, hi) for i, (lo, hi) in enumerate(JOINT_LIMITS)
        ) + "".join(f'    <velocity name="v{i + 1}" joint="j{i + 1}" kv="{KD[i]:g}"/>\n' for i in range(7))
    fuse = ' fusestatic="true"' if s.fuse_static else ""
    origin = '    <site name="origin" size="0.005"/>\n' if s.explicit_weights else ""
    obstacle, obstacle_pair = "", ""
    if s.blocked:
        half = OBSTACLE_LENGTH / 2
        oy = qy - s.blocked * (s.pole_radius + half)
        obstacle = (
            f'    <geom name="obstacle" type="box" pos="{qx:g} {oy:g} {pz / 2:g}" '
            f'size="0.01 {half:g} {pz / 2:g}" '
            'rgba="0.6 0.2 0.2 0.6"/>\n'
        )
        obstacle_pair = f'    <pair geom1="ball" geom2="obstacle" solref="{s.contact_timeconst:g} 0.5"/>\n'
    return f"""<mujoco model="hireps-tetherball">
  <compiler angle="radian" autolimits="true"{fuse}/>
  <option timestep="{s.timestep:g}" integrator="{_MJCF_INTEGRATORS[s.integrator]}" gravity="{gravity}"/>
  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="0.4 0.005 0.0001"/>
  </default>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0.5 -1 3" dir="0 0.3 -1"/>
    <geom name="floor" type="plane" size="3 3 0.1" rgba="0.85 0.85 0.8 1"/>
    <geom name="pole" type="cylinder" pos="{qx:g} {qy:g} {s.pole_height / 2:g}" size="{s.pole_radius:g} \
{s.pole_height / 2:g}" rgba="0.2 0.3 0.7 1"/>
    <geom name="pedestal" type="cylinder" pos="0 0 {s.base_height / 2:g}" size="0.12 {s.base_height / 2:g}" \
rgba="0.3 0.3 0.3 1"/>
    <geom name="ceiling" type="plane" pos="{px:g} {py:g} {pz:g}" quat="0 1 0 0" size="3 3 0.1" \
rgba="0.9 0.9 0.9 0.3"/>
    <site name="pivot" pos="{px:g} {py:g} {pz:g}" size="0.02"/>
{origin}{obstacle}
    <body name="base" pos="0 0 {s.base_height + BASE_TO_SHOULDER:g}">
{inner}    </body>
    <body name="ball" pos="{bx:.17g} {by:.17g} {bz:.17g}">
      <freejoint name="ball"/>
      <geom name="ball" type="sphere" size="{s.ball_radius:g}" mass="{s.ball_mass:g}" rgba="0.95 0.75 0.1 1"/>
      <site name="ball" size="0.005"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="string" springlength="0 {s.string_length:g}" stiffness="{s.string_stiffness:g}" \
damping="{s.string_damping:g}" width="0.004" rgba="0.9 0.9 0.9 1">
      <site site="pivot"/>
      <site site="ball"/>
    </spatial>
  </tendon>
  <contact>
    <pair geom1="ball" geom2="paddle" solref="{s.contact_timeconst:g} 0.3"/>
    <pair geom1="ball" geom2="pole" solref="{s.contact_timeconst:g} 0.5"/>
    <pair geom1="ball" geom2="floor" solref="{s.contact_timeconst:g} 1"/>
    <pair geom1="ball" geom2="ceiling" solref="{s.contact_timeconst:g} 1"/>
{obstacle_pair}
  </contact>
  <actuator>
{actuators}  </actuator>
</mujoco>
"""


def actuator_controls(scene: Scene, controls: ArrayLike) -> NDArray[np.float64]:
    """The model's controls (…, nu) for servo references (…, 14): reference positions, then velocities.

    The servo pair's model (``actuators="servos"``) takes them as they are; the PD actuator takes
    u = KP clip(q_ref, JOINT_LIMITS) + KD q̇_ref per joint (…, 7), the clip being the position servo's
    control range; `Scene.explicit_weights` adds two zeros (…, 9), the weights' controls.
    """
    c = np.asarray(controls, dtype=float)
    if c.shape[-1] != 14:
        raise ValueError(f"controls must end in 14 servo references, got shape {c.shape}")
    if scene.actuators == "servos":
        return c
    u = KP * np.clip(c[..., :7], JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1]) + KD * c[..., 7:]
    if scene.explicit_weights:
        u = np.concatenate([u, np.zeros((*u.shape[:-1], 2))], axis=-1)
    return u


def dh_forward(q: NDArray[np.float64], base_height: float = 0.6) -> NDArray[np.float64]:
    """Homogeneous transform (4, 4) of the flange in the world for joint angles q (7,), by the DH product."""
    t = np.eye(4)
    t[2, 3] = base_height + BASE_TO_SHOULDER
    for (alpha, a, d), qi in zip(DH, q, strict=True):
        cq, sq, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        t = t @ np.array(
            [[cq, -sq * ca, sq * sa, a * cq], [sq, cq * ca, -cq * sa, a * sq], [0, sa, ca, d], [0, 0, 0, 1]]
        )
    return t
