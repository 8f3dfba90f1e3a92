"""A synthetic demonstration of the tetherball swing, for imitating the two hitting DMPs' shape weights.

The paper taught the robot by kinesthetic teach-in; we have no robot, so the demonstration is scripted in
joint space, from three postures found by inverse kinematics on the MuJoCo model:

1. **swing-in** (`SWING_DURATION`): from the start posture (paddle beside the ball, on the −y side, at
   rest) to the posture where the paddle touches the resting ball from −y with its face normal along +y,
   arriving with a paddle velocity of `SWING_SPEED` along +y — it pushes the ball sideways out of its
   rest pose;
2. **waiting** (`waiting_time`): half a pendulum period minus the hitting movement's duration, so that
3. **hitting** (`HIT_DURATION`) strikes the ball along +x (towards the pole) with a paddle speed of
   `HIT_SPEED` just as it swings back through its rest position.

Each movement is a quintic polynomial per joint between the postures, at rest where it starts (the
hitting movement's start is the swing-in's end posture) and with the posture's joint velocity
``J⁺ v`` (weighted pseudo-inverse of the paddle's position Jacobian, wrist joints weighted 3× so the
shoulder and elbow do the work) where it ends, zero acceleration at both ends.

The demonstration itself does *not* wind: the ball is struck at the bottom of its swing, where it has no
angular momentum about the pivot, so it swings in a vertical plane into the pole. Striking it earlier
(while it is out on the +y side) winds it one way, later (out on the −y side) the other way: the two
families of solutions lie on either side of the demonstration, and learning has to find them.
Both movements' shape weights are imitated by `hireps.dmp.HittingDMP.imitate`; the demonstration's
meta-parameters (final positions and velocities of both movements, the waiting time) are the mean of the
initial search distribution.

The default scene's demonstration is stored with the package (``demonstration.npz``); regenerate it with
``python -m hireps.tasks.tetherball.demonstration`` (a test checks that it matches `synthesise`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from .model import JOINT_LIMITS, Scene, scene_xml

__all__ = [
    "HIT_DURATION",
    "SWING_DURATION",
    "Demonstration",
    "load_demonstration",
    "synthesise",
]

Array = NDArray[np.float64]

SWING_DURATION = 0.6
HIT_DURATION = 0.5
SWING_SPEED = 0.5
HIT_SPEED = 1.5
_SAMPLES = 251  # points per demonstrated movement
_FILE = "demonstration.npz"


@dataclass(frozen=True)
class Demonstration:
    """Joint-space demonstration of both movements.

    Attributes
    ----------
    start : array, shape (7,)
        Start posture (at rest).
    swing_times, hit_times : array, shape (n,)
        From 0 to each movement's duration.
    swing, hit : array, shape (7, n)
        Joint positions of the swing-in and of the hitting movement.
    waiting_time : float
    params : array, shape (29,)
        [q1, q̇1, q2, q̇2, waiting_time]: the meta-parameters of the demonstration.
    """

    start: Array
    swing_times: Array
    swing: Array
    hit_times: Array
    hit: Array
    waiting_time: float
    params: Array


class _Kinematics:
    """Paddle position, face normal and Jacobian of the arm, from the MuJoCo model."""

    def __init__(self, scene: Scene):
        self.model = mujoco.MjModel.from_xml_string(scene_xml(scene))
        self.data = mujoco.MjData(self.model)
        self.paddle = self.model.site("paddle_centre").id
        self.flange = self.model.site("flange").id

    def pose(self, q: Array) -> tuple[Array, Array]:
        self.data.qpos[:7] = q
        mujoco.mj_kinematics(self.model, self.data)
        normal = self.data.site_xmat[self.flange].reshape(3, 3)[:, 0]  # the paddle faces along flange x
        return self.data.site_xpos[self.paddle].copy(), normal.copy()

    def ik(self, target: Array, normal: Array, q_nominal: Array) -> Array:
        """Posture putting the paddle centre at ``target`` with its face normal along ``normal``."""

        def residual(q: Array) -> Array:
            p, n = self.pose(q)
            return np.concatenate([p - target, 0.3 * (n - normal), 0.01 * (q - q_nominal)])

        margin = 0.05
        bounds = (JOINT_LIMITS[:, 0] + margin, JOINT_LIMITS[:, 1] - margin)
        sol = least_squares(residual, np.clip(q_nominal, *bounds), bounds=bounds, xtol=1e-12, ftol=1e-12)
        q = np.asarray(sol.x)
        p, _ = self.pose(q)
        if np.linalg.norm(p - target) > 5e-3:
            raise RuntimeError(f"inverse kinematics missed {target} by {np.linalg.norm(p - target):.3g} m")
        return q

    def joint_velocity(self, q: Array, paddle_velocity: Array) -> Array:
        """Least-norm (wrist weighted 3×) joint velocity giving the paddle centre ``paddle_velocity``."""
        self.data.qpos[:7] = q
        mujoco.mj_forward(self.model, self.data)
        jp = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jp, None, self.paddle)
        w_inv = np.diag(1.0 / np.array([1.0, 1.0, 1.0, 1.0, 3.0, 3.0, 3.0]))
        return np.asarray(w_inv @ np.linalg.pinv(jp[:, :7] @ w_inv) @ paddle_velocity)


def _quintic(y0: Array, y1: Array, v1: Array, duration: float) -> tuple[Array, Array]:
    """Per joint, y(0) = y0 at rest, y(T) = y1 with velocity v1, zero acceleration at both ends."""
    t_end = duration
    basis = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, t_end, t_end**2, t_end**3, t_end**4, t_end**5],
            [0, 1, 2 * t_end, 3 * t_end**2, 4 * t_end**3, 5 * t_end**4],
            [0, 0, 2, 6 * t_end, 12 * t_end**2, 20 * t_end**3],
        ]
    )
    zero = np.zeros_like(y0)
    coefficients = np.linalg.solve(basis, np.stack([y0, zero, zero, y1, v1, zero]))
    t = np.linspace(0.0, duration, _SAMPLES)
    return t, coefficients.T @ np.stack([t**k for k in range(6)])


def synthesise(scene: Scene | None = None) -> Demonstration:
    """Script the demonstration for ``scene`` (the module docstring says how)."""
    s = Scene() if scene is None else scene
    kin = _Kinematics(s)
    ball = s.ball_rest
    reach = s.ball_radius + 0.008  # ball radius + half the paddle's thickness
    ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    q_nominal = np.array([0.0, 0.6, 0.0, 1.8, 0.0, -0.4, 0.0])
    q_hit = kin.ik(ball - reach * ex, ex, q_nominal)
    q_swing = kin.ik(ball - reach * ey, ey, q_hit)
    start = kin.ik(ball + np.array([-0.1, -0.35, -0.1]), ey, q_swing)
    qd_swing = kin.joint_velocity(q_swing, SWING_SPEED * ey)
    qd_hit = kin.joint_velocity(q_hit, HIT_SPEED * ex)
    period = 2 * np.pi * np.sqrt(s.string_length / 9.81)
    waiting = period / 2 - HIT_DURATION
    swing_times, swing = _quintic(start, q_swing, qd_swing, SWING_DURATION)
    hit_times, hit = _quintic(q_swing, q_hit, qd_hit, HIT_DURATION)
    params = np.concatenate([q_swing, qd_swing, q_hit, qd_hit, [waiting]])
    return Demonstration(start, swing_times, swing, hit_times, hit, float(waiting), params)


def save_demonstration(demo: Demonstration, path: str | Path) -> None:
    """Write ``demo`` as npz (arrays) with a JSON header (no pickle)."""
    meta = {"format": "hireps-tetherball-demonstration", "version": 1, "waiting_time": demo.waiting_time}
    np.savez(
        path,
        meta=np.array(json.dumps(meta)),
        start=demo.start,
        swing_times=demo.swing_times,
        swing=demo.swing,
        hit_times=demo.hit_times,
        hit=demo.hit,
        params=demo.params,
    )


def load_demonstration(path: str | Path | None = None) -> Demonstration:
    """The demonstration stored with the package (or at ``path``)."""
    source = resources.files(__package__).joinpath(_FILE) if path is None else Path(path)
    with source.open("rb") as fh, np.load(fh, allow_pickle=False) as f:
        meta = json.loads(str(f["meta"]))
        if meta.get("format") != "hireps-tetherball-demonstration" or meta.get("version") != 1:
            raise ValueError(f"{source}: not a version-1 hireps tetherball demonstration")
        return Demonstration(
            f["start"].copy(),
            f["swing_times"].copy(),
            f["swing"].copy(),
            f["hit_times"].copy(),
            f["hit"].copy(),
            float(meta["waiting_time"]),
            f["params"].copy(),
        )


if __name__ == "__main__":  # regenerate the stored demonstration
    target = Path(__file__).with_name(_FILE)
    save_demonstration(synthesise(), target)
    print(f"wrote {target}")
