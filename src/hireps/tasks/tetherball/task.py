"""Robot tetherball (Section III-C of the paper) in MuJoCo: 29-D hitting-DMP meta-parameters → reward.

One episode: the WAM starts at rest in the demonstration's start posture with the ball hanging at rest;
its servos, within the WAM's torque limits (`Scene.torque_limited`), track the reference of
`hireps.dmp.ChainedHittingMovement` (swing-in hitting DMP, waiting, hitting DMP, braking), whose shape
weights are imitated from the demonstration (`demonstration`). The action is the 29 meta-parameters
[q1, q̇1, q2, q̇2, waiting time].

Winding test (per episode, on the simulated ball path): θ(t) = unwrap(atan2(y − y_pole, x − x_pole)),
the ball's angle about the pole axis. The ball *winds* at the first step where |θ(t) − θ(0)| ≥ π — it
has got round to the side of the pole opposite to where it hung. Its direction is the sign of θ − θ(0):
+1 = ``left`` (anticlockwise seen from above), −1 = ``right``.

Reward:

* wound: the ball's speed [m/s] at the winding step (the paper: "proportional to the speed of the ball
  when winding around the pole");
* not wound: the shaped ``max_t |θ(t) − θ(0)| − π`` ∈ [−π, 0), how close it came (a gradient for
  learning; every winding episode scores more than every failed one);
* minus `ACTION_PENALTY` × the total amount by which the action had to be clipped to its bounds (below);
* a diverged simulation scores `FAILURE_REWARD` (below every other outcome) and is flagged.

Action bounds: final joint positions are clipped to the joint limits less `LIMIT_MARGIN`, final joint
velocities to ±`VELOCITY_LIMIT`, the waiting time to [0, `MAX_WAITING_TIME`]; what was cut off (radians,
rad/s and seconds, summed) is penalised. Between its end points the reference can still leave the joint
range: the position servos' control range clamps it, and the joints' limits hold the arm.

Divergence: an episode is flagged when its state goes non-finite, when `mujoco.rollout` padded it (time
stops increasing: MuJoCo reset the simulation after a bad acceleration), when the ball flies faster than
`MAX_BALL_SPEED` or further than twice the string's length from the pivot — before it has wound (an
episode is decided at its winding step; what comes after does not count). Its reward is `FAILURE_REWARD`,
so no NaN ever reaches an optimiser.

Batches are simulated by ``mujoco.rollout`` on native threads (all cores by default), in chunks of
`CHUNK_DURATION`: after each chunk the episodes that have wound (or diverged) stop, since their verdict and
reward are decided. The results do not depend on the number of threads or on the batch, and equal a serial
loop of ``mj_step`` that clears the constraint solver's warm start at every chunk boundary (``mujoco.rollout``
starts each call from a cold solver; `rollout` simulates every episode to its end in the same chunks, so its
states are the ones `simulate` judges).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from numpy.typing import ArrayLike, NDArray

from ...dmp import ChainedHittingMovement, HittingDMP
from .demonstration import (
    HIT_DURATION,
    SWING_DURATION,
    Demonstration,
    load_demonstration,
    synthesise,
)
from .model import JOINT_LIMITS, Scene, actuator_controls, scene_xml

__all__ = [
    "ACTION_PENALTY",
    "FAILURE_REWARD",
    "Episodes",
    "Tetherball",
    "winding",
]

Array = NDArray[np.float64]

LIMIT_MARGIN = 0.02
VELOCITY_LIMIT = 6.0
MAX_WAITING_TIME = 2.0
ACTION_PENALTY = 1.0
FAILURE_REWARD = -2 * np.pi
MAX_BALL_SPEED = 30.0
CHUNK_DURATION = 0.05
"""Seconds simulated per ``mujoco.rollout`` call; wound and diverged episodes stop at the end of a chunk."""
REFERENCE_TIMESTEP = 0.0000625
"""Step [s] of the converged reference (`Tetherball.reference`, implicitfast): 0.125 and 0.0625 ms give the
same wound/direction verdict in 99.0% of 300 episodes (seed 3, half of them winding at 0.5 ms) and 98.7% of
300 others (seed 5, where 0.0625 and 0.03125 ms agree in 99.7%; ``benchmarks/tetherball_convergence.py``)."""
N_BASIS = 10
BRAKE_TIME = 0.1
INIT_STD = (0.3, 0.03, 0.3, 0.5)
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclass(frozen=True)
class Episodes:
    """Outcome of a batch of episodes (one entry per action).

    Attributes
    ----------
    reward : array, shape (n,)
    wound : bool array, shape (n,)
    direction : int array, shape (n,)
        +1 left (anticlockwise from above), −1 right, 0 not wound.
    speed : array, shape (n,)
        Ball speed [m/s] at the winding step; 0 if not wound.
    max_angle : array, shape (n,)
        max_t |θ(t) − θ(0)| [rad], how far the ball got round the pole.
    diverged : bool array, shape (n,)
    penalty : array, shape (n,)
        Total clipped amount of the action (already subtracted from ``reward`` × `ACTION_PENALTY`).
    ball_path : array, shape (n, episode_steps + 1, 3) or None
        Ball centre per simulation step (including the initial state), if asked for.
    """

    reward: Array
    wound: NDArray[np.bool_]
    direction: NDArray[np.int_]
    speed: Array
    max_angle: Array
    diverged: NDArray[np.bool_]
    penalty: Array
    ball_path: Array | None = None


def winding(
    paths: ArrayLike, velocities: ArrayLike, pole_xy: ArrayLike
) -> tuple[NDArray[np.bool_], NDArray[np.int_], Array, Array]:
    """The winding test on ball paths.

    Parameters
    ----------
    paths : array, shape (n, steps, 2 or 3)
        Ball centre per step (x, y[, z]).
    velocities : array, shape (n, steps, 3)
        Ball velocity per step.
    pole_xy : (x, y)

    Returns
    -------
    wound (bool), direction (+1/−1/0), speed at the winding step, and max |θ − θ0| up to the winding step
    (over the whole path if the ball does not wind) — each shape (n,).
    """
    p = np.asarray(paths, dtype=float)
    v = np.asarray(velocities, dtype=float)
    judge = _Judge(p[:, 0, :2], pole_xy)
    judge.update(np.arange(p.shape[0]), p, v, np.zeros(p.shape[:2], dtype=bool))
    return judge.wound, judge.direction, judge.speed, judge.max_angle


class _Judge:
    """The winding test and the divergence flags, fed chunk by chunk (the same verdicts for any chunking).

    An episode is decided at its first winding step or its first bad step (non-finite, too fast, too far,
    time not advancing), whichever comes first; nothing after that step counts.
    """

    def __init__(self, start_xy: Array, pole_xy: ArrayLike) -> None:
        n = start_xy.shape[0]
        self.pole = np.asarray(pole_xy, dtype=float)
        self.theta0 = np.arctan2(start_xy[:, 1] - self.pole[1], start_xy[:, 0] - self.pole[0])
        self.theta = self.theta0.copy()  # unwrapped angle at the last step seen
        self.max_angle = np.zeros(n)
        self.wound = np.zeros(n, dtype=bool)
        self.diverged = np.zeros(n, dtype=bool)
        self.direction = np.zeros(n, dtype=int)
        self.speed = np.zeros(n)

    @property
    def decided(self) -> NDArray[np.bool_]:
        return self.wound | self.diverged

    def update(self, rows: NDArray[np.int_], path: Array, vel: Array, bad: NDArray[np.bool_]) -> None:
        """Steps (len(rows), m, …) of the undecided episodes ``rows``: ball centre, velocity, bad steps."""
        with np.errstate(invalid="ignore"):
            raw = np.arctan2(path[..., 1] - self.pole[1], path[..., 0] - self.pole[0])
            theta = np.unwrap(np.concatenate([self.theta[rows, None], raw], axis=1), axis=1)[:, 1:]
            turned = np.abs(theta - self.theta0[rows, None])
            beyond = turned >= np.pi
        m = path.shape[1]
        first_wind = np.where(beyond.any(axis=1), np.argmax(beyond, axis=1), m)
        first_bad = np.where(bad.any(axis=1), np.argmax(bad, axis=1), m)
        wind = first_wind < first_bad
        diverge = first_bad <= first_wind
        diverge &= first_bad < m
        last = np.minimum(first_wind, first_bad)  # the deciding step, or m: every step counts
        counted = np.arange(m) <= np.minimum(last, m - 1)[:, None]
        seen = np.where(counted & np.isfinite(turned), turned, 0.0).max(axis=1)
        self.max_angle[rows] = np.maximum(self.max_angle[rows], seen)
        self.theta[rows] = theta[:, -1]
        k, r = first_wind[wind], rows[wind]
        self.wound[r] = True
        self.direction[r] = np.sign(theta[wind, k] - self.theta0[r]).astype(int)
        self.speed[r] = np.linalg.norm(vel[wind, k], axis=-1)
        self.diverged[rows[diverge]] = True


class Tetherball:
    """The simulated tetherball task.

    Parameters
    ----------
    scene : Scene, optional
        Geometry and physics (default: `Scene()`).
    episode_duration : float
        Seconds per episode (default 4.5: the second hit can come up to ~2.3 s in, and half a turn
        around the pole takes about a second more).
    threads : int, optional
        Native threads of ``mujoco.rollout`` (default: every core). Results do not depend on it.
    init_std : (float, float, float, float)
        Initial standard deviations around the demonstration (`init_cov`, diagonal): of the base joint's
        final positions [rad], of the other six joints' final positions [rad], of all final joint
        velocities [rad/s] and of the waiting time [s]. The base joint sweeps the paddle sideways, so
        its spread (with the waiting time's) decides where and when the paddle meets the swinging ball;
        the other joints place the paddle's height, reach and face, and a spread of 0.1 rad on those
        moves the paddle by a quarter metre, so most draws would miss the ball. Measured on 800 draws
        (seed 1): 4.0% of episodes wind with the default (8 left, 24 right; with unlimited servos 5.8%); on
        the 2 ms model before the convergence study, 5%, and 2.6% with 0.1 rad on every joint.
    demonstration : Demonstration, optional
        Default: the stored one for the default scene (whatever its `Scene.fuse_static`,
        `Scene.actuators` and `Scene.explicit_weights`, which leave the kinematics as they are), a freshly
        synthesised one for any other scene.

    Attributes
    ----------
    action_dim : int
        29.
    model : mujoco.MjModel
    episode_steps : int
        Simulation steps per episode.
    init_mean, init_cov : array
        The initial search distribution: the demonstration's meta-parameters, diagonal covariance.
    movement : ChainedHittingMovement
    warnings_ : list of str
        MuJoCo's warnings during the last batch.
    """

    action_dim = 29
    n_joints = 7

    def __init__(
        self,
        scene: Scene | None = None,
        episode_duration: float = 4.5,
        threads: int | None = None,
        init_std: tuple[float, float, float, float] = INIT_STD,
        demonstration: Demonstration | None = None,
    ) -> None:
        self.scene = Scene() if scene is None else scene
        if demonstration is None:
            form = dataclasses.replace(
                self.scene, fuse_static=False, actuators="servos", explicit_weights=False
            )
            demonstration = load_demonstration() if form == Scene() else synthesise(self.scene)
        self.demonstration = demonstration
        self.model = mujoco.MjModel.from_xml_string(scene_xml(self.scene))
        self.dt = float(self.model.opt.timestep)
        steps = episode_duration / self.dt
        if not (np.isfinite(steps) and steps >= 1 and abs(steps - round(steps)) < 1e-9):
            raise ValueError(f"episode_duration must be a positive multiple of the time step {self.dt}")
        self.episode_duration = float(episode_duration)
        self.episode_steps = round(steps)
        n_threads = (os.cpu_count() or 1) if threads is None else int(threads)
        if n_threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self.threads = n_threads
        self._datas = [mujoco.MjData(self.model) for _ in range(n_threads)]
        self._initial_state = self._rest_state(demonstration.start)

        d = demonstration
        swing_w = HittingDMP(7, N_BASIS, SWING_DURATION, self.dt).imitate(d.swing_times, d.swing)
        hit_w = HittingDMP(7, N_BASIS, HIT_DURATION, self.dt).imitate(d.hit_times, d.hit)
        self.movement = ChainedHittingMovement(
            d.start, swing_w, hit_w, SWING_DURATION, HIT_DURATION, BRAKE_TIME
        )
        stds = np.asarray(init_std, dtype=float)
        if stds.shape != (4,) or not np.all(np.isfinite(stds) & (stds > 0)):
            raise ValueError(f"init_std must be four positive numbers, got {init_std}")
        positions = np.concatenate([stds[:1], np.full(6, stds[1])])
        per_dim = np.concatenate([positions, np.full(7, stds[2])] * 2 + [stds[3:]])
        self.init_mean = d.params.copy()
        self.init_cov = np.diag(per_dim**2)
        lo, hi = JOINT_LIMITS[:, 0] + LIMIT_MARGIN, JOINT_LIMITS[:, 1] - LIMIT_MARGIN
        vel = np.full(7, VELOCITY_LIMIT)
        self.action_low = np.concatenate([lo, -vel, lo, -vel, [0.0]])
        self.action_high = np.concatenate([hi, vel, hi, vel, [MAX_WAITING_TIME]])
        self._ball_qpos = self.model.jnt_qposadr[self.model.joint("ball").id]
        self._ball_qvel = self.model.jnt_dofadr[self.model.joint("ball").id]
        self.warnings_: list[str] = []

    def _rest_state(self, q: Array) -> Array:
        data = mujoco.MjData(self.model)
        data.qpos[:7] = q
        mujoco.mj_forward(self.model, data)
        state = np.empty(mujoco.mj_stateSize(self.model, _STATE))
        mujoco.mj_getState(self.model, data, state, _STATE)
        return state

    @property
    def initial_state(self) -> Array:
        """Full physics state at the start of every episode (``mjSTATE_FULLPHYSICS``)."""
        return self._initial_state.copy()

    def clip(self, actions: ArrayLike) -> tuple[Array, Array]:
        """Actions clipped to their bounds, and the total amount cut off per action."""
        a = np.asarray(actions, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.action_dim:
            raise ValueError(f"actions must have shape (n, {self.action_dim}), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite")
        clipped = np.clip(a, self.action_low, self.action_high)
        return clipped, np.abs(a - clipped).sum(axis=1)

    def controls(self, actions: ArrayLike) -> Array:
        """The servo references (n, episode_steps, 14): reference position and velocity per step (whatever
        `Scene.actuators`: `rollout` maps them to the model's controls)."""
        clipped, _ = self.clip(actions)
        ref = self.movement.reference(clipped, self.dt, self.episode_duration)
        n = clipped.shape[0]
        ctrl = np.empty((n, self.episode_steps, 14))
        ctrl[..., :7] = ref.positions[..., :-1].transpose(0, 2, 1)
        ctrl[..., 7:] = ref.velocities[..., :-1].transpose(0, 2, 1)
        return ctrl

    def _chunk(self, state: Array, controls: Array) -> Array:
        """``mujoco.rollout`` of one chunk from full physics states (m, nstate) and the model's controls
        (m, steps, nu): states (m, steps, nstate)."""
        out, _ = mj_rollout.rollout(
            self.model,
            self._datas,
            np.ascontiguousarray(state),
            np.ascontiguousarray(controls),
            persistent_pool=self.threads > 1,
        )
        return np.asarray(out)

    def _run(self, controls: Array, stop: bool) -> tuple[_Judge, Array | None]:
        """Simulate servo references (n, steps, 14), judging every chunk; ``stop``: decided episodes stop,
        else all states are returned."""
        n, steps = controls.shape[:2]
        ctrl = actuator_controls(self.scene, controls)
        qpos0, qvel0 = 1 + self._ball_qpos, 1 + self.model.nq + self._ball_qvel
        start = np.broadcast_to(self._initial_state[qpos0 : qpos0 + 2], (n, 2))
        judge = _Judge(np.ascontiguousarray(start), self.scene.pole_xy)
        pivot, reach = np.asarray(self.scene.pivot), 2 * self.scene.string_length
        state = np.array(np.broadcast_to(self._initial_state, (n, self._initial_state.size)))
        states = None if stop else np.empty((n, steps, state.shape[1]))
        rows = np.arange(n)
        chunk = max(1, round(CHUNK_DURATION / self.dt))
        messages: list[str] = []
        # MuJoCo's warnings (e.g. "Nan, Inf or huge value in QACC") would go to MUJOCO_LOG.TXT in the
        # working directory; collect them instead. The divergence flags do not rely on them (a warned
        # episode is reset by MuJoCo, which shows as time not advancing).
        mujoco.set_mju_user_warning(messages.append)
        try:
            for k0 in range(0, steps, chunk):
                if rows.size == 0:
                    break
                out = self._chunk(state[rows], ctrl[rows, k0 : k0 + chunk])
                if states is not None:
                    states[:, k0 : k0 + chunk] = out
                path, vel = out[..., qpos0 : qpos0 + 3], out[..., qvel0 : qvel0 + 3]
                time = np.concatenate([state[rows, :1], out[..., 0]], axis=1)
                with np.errstate(invalid="ignore"):
                    bad = ~np.isfinite(out).all(axis=2) | ~(np.diff(time, axis=1) > 0)
                    bad |= ~(np.linalg.norm(vel, axis=-1) <= MAX_BALL_SPEED)
                    bad |= ~(np.linalg.norm(path - pivot, axis=-1) <= reach)
                undecided = ~judge.decided[rows]
                judge.update(rows[undecided], path[undecided], vel[undecided], bad[undecided])
                state[rows] = out[:, -1]
                if stop:
                    rows = rows[~judge.decided[rows]]
        finally:
            mujoco.set_mju_user_warning(None)
        self.warnings_ = messages
        return judge, states

    def rollout(self, controls: Array) -> Array:
        """Raw simulation of servo references (n, episode_steps, 14) (`controls`), every episode to its end,
        in the chunks that `simulate` uses: full physics states (n, episode_steps, nstate)."""
        states = self._run(np.asarray(controls, dtype=float), stop=False)[1]
        assert states is not None
        return states

    def simulate(self, actions: ArrayLike, keep_paths: bool = False) -> Episodes:
        """Run one episode per action; ``keep_paths`` also returns the ball paths (and simulates every
        episode to its end; otherwise an episode stops within `CHUNK_DURATION` of its verdict)."""
        clipped, penalty = self.clip(actions)
        n = clipped.shape[0]
        if n == 0:
            empty = np.empty(0)
            return Episodes(
                empty, empty.astype(bool), empty.astype(int), empty, empty, empty.astype(bool), empty
            )
        judge, states = self._run(self.controls(clipped), stop=not keep_paths)
        path = None
        if states is not None:
            qpos0 = 1 + self._ball_qpos
            start = np.broadcast_to(self._initial_state[qpos0 : qpos0 + 3], (n, 1, 3))
            path = np.concatenate([start, states[:, :, qpos0 : qpos0 + 3]], axis=1)
        # An episode is decided once: wound and diverged exclude each other, and direction and speed are
        # 0 unless wound.
        diverged, wound = judge.diverged, judge.wound
        reward = np.where(wound, judge.speed, judge.max_angle - np.pi) - ACTION_PENALTY * penalty
        return Episodes(
            np.where(diverged, FAILURE_REWARD, reward),
            wound,
            judge.direction,
            judge.speed,
            np.where(diverged, 0.0, judge.max_angle),
            diverged,
            penalty,
            path,
        )

    def evaluate(self, actions: ArrayLike) -> Array:
        """Rewards (n,) of one episode per action (deterministic)."""
        return self.simulate(actions).reward

    def reference(self) -> Tetherball:
        """The same scene simulated at the converged reference step (`REFERENCE_TIMESTEP`, implicitfast,
        whatever this task's integrator): to check that a learned solution winds in the physics, not only in
        this task's integration."""
        return Tetherball(
            dataclasses.replace(self.scene, timestep=REFERENCE_TIMESTEP, integrator="implicitfast"),
            self.episode_duration,
            self.threads,
            demonstration=self.demonstration,
        )

    def paddle_speed(self, actions: ArrayLike) -> Array:
        """Peak speed [m/s] of the paddle's centre in each action's episode (forward kinematics of the
        simulated arm at every step; for a handful of actions, e.g. learned solutions)."""
        clipped, _ = self.clip(actions)
        state = self.rollout(self.controls(clipped))
        data = mujoco.MjData(self.model)
        paddle = self.model.geom("paddle").id
        nq = self.model.nq
        peak = np.zeros(len(clipped))
        for i in range(len(clipped)):
            previous = None
            for k in range(state.shape[1]):
                data.qpos[:] = state[i, k, 1 : 1 + nq]
                mujoco.mj_kinematics(self.model, data)
                here = data.geom_xpos[paddle].copy()
                if previous is not None:
                    peak[i] = max(peak[i], float(np.linalg.norm(here - previous)) / self.dt)
                previous = here
        return peak

    def speed_bound(self, actions: ArrayLike) -> Array:
        """The fastest the ball can physically wind in each action's episode [m/s].

        The ball gains energy only from the paddle and from falling: an elastic hit by a paddle moving at v
        sends the ball off at most at 2v plus its incoming speed, the movement hits twice, and a fall from the
        ceiling to the floor (height H) adds at most √(2gH) each time, so the ball never exceeds
        4 v_peak + 2 √(2gH) (the string and the contacts only take energy away). A simulated speed above this
        is an integration artefact (treated as divergence by the experiments' checks).
        """
        height = float(self.scene.pivot[2])  # the ceiling is at the pivot; the floor at 0
        return 4 * self.paddle_speed(actions) + 2 * np.sqrt(2 * 9.81 * height)
