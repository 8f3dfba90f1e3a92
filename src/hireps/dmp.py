"""Dynamic movement primitives: the classic DMP and the hitting DMP, batched over samples.

Every dimension (joint) of every sample follows its own second-order linear system driven by
a learnable forcing term of the phase x. One call rolls out a whole batch.

Notation
--------
==========  ===================  ========================================================
symbol      code                 meaning
==========  ===================  ========================================================
τ           ``duration``         movement duration [s]
Δt          ``dt``               integration step [s]
x           ``phase``            canonical phase, τẋ = −α_x x, x(0) = 1
α_x         ``ALPHA_X``          −ln 0.01 ≈ 4.605, so that x(τ) = ``FINAL_PHASE`` = 0.01
α_z         ``ALPHA_Z``          25, spring-damper gain
β_z         ``BETA_Z``           α_z / 4 = 6.25, critical damping
cᵢ          ``centres``          basis centres in phase, exp(−α_x i / (B − 1)), equal in time
hᵢ          ``widths``           1 / (cᵢ₊₁ − cᵢ)², the last width repeats the previous one
ψᵢ(x)       ``features``         exp(−hᵢ (x − cᵢ)²)
wᵢ          ``weights``          shape weights, (n_samples, n_dims, n_basis)
f(x)        ``forcing``          x Σᵢ ψᵢ(x) wᵢ / Σᵢ ψᵢ(x); acceleration · τ², so position units
y₀, ẏ₀      ``start``, ...       start position and velocity
g, ġ        ``goal``, ...        goal position and (hitting DMP) goal velocity
g_m(t)      ``moving_goal``      g − ġ (τ − t)
==========  ===================  ========================================================

Equations
---------
Classic DMP (Ijspeert et al. 2013): τż = α_z(β_z(g − y) − z) + f(x), τẏ = z, which is
τ²ÿ = α_z(β_z(g − y) − τẏ) + f(x).

Hitting DMP (Kober et al. 2010): τ²ÿ = α_z(β_z(g_m − y) + τ(ġ − ẏ)) + A f(x) with the moving
goal g_m. With ġ = 0 it is the classic DMP. The error e = y − g_m obeys the unforced critically
damped system τ²ë + α_z τ ė + α_z β_z e = A f, so (y, ẏ) → (g_m, ġ), which is (g, ġ) at t = τ.

Amplitude: A = 1 in both DMPs (no amplitude scaling; f is an acceleration times τ²). Scaling
by (g − y₀) would erase the shape when the start equals the goal (the via-point task) and
would make the trajectory a bilinear, sign-flipping function of the meta-parameters that the
tetherball optimiser searches. With A = 1 every trajectory is affine in (w, y₀, ẏ₀, g, ġ).

End-state error of the hitting DMP, continuous time. The transient decays as
(1 + ωt)e^(−ωt), ω = α_z / (2τ): at t = τ the residual is e^(−12.5)(13.5 e(0) + τ ė(0)),
≈ 5e-5 of the initial offset e(0) = y₀ − g + ġτ. The forcing term has decayed to
x(τ) = 0.01 of its scale; an exponentially decaying force f ∝ e^(−α_x t/τ) leaves
|e(τ)| ≈ |f(τ)| / (α_z/2 − α_x)² ≈ |f(τ)| / 62, and ė(τ) ≈ −α_x e(τ) / τ.

Integration scheme
------------------
With the input u(t) = (α_z(β_z g_m + τġ) + f) / τ², the system ÿ = u − ω² y − 2ω ẏ,
ω = α_z / (2τ), is linear time-invariant. Each step applies the exact first-order-hold
propagator (u linear between grid points): the matrix exponential of the system augmented
with u and u̇, in closed form for the critically damped case (`_foh_propagator`). The scheme
is exact for inputs linear in time (zero weights, the moving goal); with a forcing term it is
second order, global error O(Δt²). The phase is exact, x(t) = exp(−α_x t / τ).

The scheme is linear in (w, y₀, ẏ₀, g, ġ), and all dimensions share one system. Each DMP
therefore integrates, once, the responses to each basis weight and to unit y₀, ẏ₀, g, ġ (the
only loop over time steps); a batched rollout is one matrix product of every sample's
parameters with these responses: no loop over samples or dimensions.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ALPHA_X",
    "ALPHA_Z",
    "BETA_Z",
    "DMP",
    "FINAL_PHASE",
    "ChainedHittingMovement",
    "ChainedParams",
    "DMPResult",
    "HittingDMP",
    "ReferenceTrajectory",
    "flatten_weights",
    "unflatten_weights",
]

FloatArray = NDArray[np.float64]

ALPHA_Z: float = 25.0
BETA_Z: float = ALPHA_Z / 4.0
FINAL_PHASE: float = 0.01
ALPHA_X: float = -math.log(FINAL_PHASE)
# A duration counts as a multiple of dt when it is within this relative tolerance of one.
_GRID_TOLERANCE = 1e-9


@dataclass(frozen=True)
class DMPResult:
    """A batch of rolled-out trajectories.

    Attributes
    ----------
    times : array, shape (n_steps,)
    positions, velocities, accelerations : array, shape (n_samples, n_dims, n_steps)
    """

    times: FloatArray
    positions: FloatArray
    velocities: FloatArray
    accelerations: FloatArray


def _finite(name: str, value: ArrayLike, shape: tuple[int | str, ...]) -> FloatArray:
    """Return ``value`` as a float array of ``shape`` (str entries: any size), or raise."""
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != len(shape) or any(
        isinstance(want, int) and want != got for want, got in zip(shape, array.shape, strict=True)
    ):
        wanted = ", ".join(str(s) for s in shape)
        raise ValueError(f"{name} must have shape ({wanted}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or inf")
    return array


def _positive(name: str, value: float) -> float:
    """``value`` as a float, or a ValueError unless it is a positive finite real number."""
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not (real and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _n_intervals(duration: float, dt: float, name: str = "duration") -> int:
    """Number of steps of length dt in duration; duration must be a positive multiple of dt."""
    duration, dt = _positive(name, duration), _positive("dt", dt)
    if dt > duration:
        raise ValueError(f"dt ({dt}) must not exceed {name} ({duration})")
    n = round(duration / dt)
    if abs(n * dt - duration) > _GRID_TOLERANCE * duration:
        raise ValueError(f"{name} ({duration}) must be an integer multiple of dt ({dt})")
    return n


def _foh_propagator(omega: float, step: ArrayLike) -> FloatArray:
    """Exact first-order-hold propagator of ÿ = u − ω² y − 2ω ẏ over ``step``, closed form.

    Returns an array of shape (..., 2, 4) mapping (y, ẏ, u, u̇) at the start of a step to
    (y, ẏ) at its end, for u linear over the step. It equals the top two rows of the matrix
    exponential of the system augmented with u and u̇ (critical damping: β_z = α_z / 4).
    """
    t = np.asarray(step, dtype=np.float64)
    wt = omega * t
    decay = np.exp(-wt)
    rise = -np.expm1(-wt)  # 1 − e^(−ωt) without cancellation
    step_y = (rise - wt * decay) / omega**2  # response to u = 1 from rest
    ramp_y = (t - (2.0 * rise - wt * decay) / omega) / omega**2  # response to u = t
    rows = (
        (decay * (1.0 + wt), t * decay, step_y, ramp_y),
        (-(omega**2) * t * decay, decay * (1.0 - wt), t * decay, step_y),
    )
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def _integrate(
    start: FloatArray, start_velocity: FloatArray, drive: FloatArray, omega: float, dt: float
) -> tuple[FloatArray, FloatArray]:
    """Positions and velocities, (n_steps, n_samples, n_dims), for time-major inputs ``drive``."""
    (p_yy, p_yv, g_y, h_y), (p_vy, p_vv, g_v, h_v) = _foh_propagator(omega, dt)
    # u̇ on step k is (u[k+1] − u[k]) / dt: fold it into the weights of u[k] and u[k+1].
    a_y, b_y, a_v, b_v = g_y - h_y / dt, h_y / dt, g_v - h_v / dt, h_v / dt
    y = np.empty(drive.shape)
    v = np.empty(drive.shape)
    y[0], v[0] = start, start_velocity
    for k in range(drive.shape[0] - 1):
        y[k + 1] = p_yy * y[k] + p_yv * v[k] + a_y * drive[k] + b_y * drive[k + 1]
        v[k + 1] = p_vy * y[k] + p_vv * v[k] + a_v * drive[k] + b_v * drive[k + 1]
    return y, v


class _PhaseDMP:
    """Shared machinery: phase, basis, forcing term, rollout and imitation."""

    def __init__(self, n_dims: int, n_basis: int, duration: float, dt: float) -> None:
        if not (isinstance(n_dims, int) and n_dims >= 1):
            raise ValueError(f"n_dims must be a positive integer, got {n_dims!r}")
        if not (isinstance(n_basis, int) and n_basis >= 2):
            raise ValueError(f"n_basis must be an integer >= 2, got {n_basis!r}")
        n_intervals = _n_intervals(duration, dt)
        self.n_dims = n_dims
        self.n_basis = n_basis
        self.duration = float(duration)
        self.dt = float(dt)
        self.times = np.asarray(np.arange(n_intervals + 1) * self.dt, dtype=np.float64)
        self.centres: FloatArray = np.exp(-ALPHA_X * np.linspace(0.0, 1.0, n_basis))
        spacing = np.diff(self.centres)
        self.widths: FloatArray = 1.0 / np.append(spacing, spacing[-1]) ** 2
        self._features = self.features(self.times / self.duration)
        self._omega = 0.5 * ALPHA_Z / self.duration  # √(α_z β_z) / τ
        self._stiffness = ALPHA_Z * BETA_Z / self.duration**2
        self._damping = ALPHA_Z / self.duration
        self._responses: FloatArray | None = None

    def features(self, progress: ArrayLike) -> FloatArray:
        """Forcing-term features x ψᵢ(x) / Σⱼ ψⱼ(x), shape (n_basis, n_points).

        ``progress`` is normalised time t / τ, shape (n_points,); f = weights @ features.
        """
        phase = np.exp(-ALPHA_X * np.asarray(progress, dtype=np.float64))
        psi = np.exp(-self.widths[:, None] * (phase - self.centres[:, None]) ** 2)
        return np.asarray(phase * psi / psi.sum(axis=0))

    def _check_weights(self, weights: ArrayLike) -> FloatArray:
        return _finite("weights", weights, ("n_samples", self.n_dims, self.n_basis))

    def _unit_responses(self) -> FloatArray:
        """Responses of u, y, ẏ and ÿ, shape (4, n_basis + 4, n_steps).

        Rows: one per shape weight, then unit start position, start velocity, goal and goal
        velocity, each with all other inputs zero. The scheme is linear, so every rollout is
        the superposition of these rows weighted by its own parameters (`_coefficients`).
        Computed once per instance by the time-stepping loop.
        """
        if self._responses is None:
            tau, n_basis = self.duration, self.n_basis
            drive = np.zeros((self.times.size, n_basis + 4))
            drive[:, :n_basis] = self._features.T / tau**2
            drive[:, n_basis + 2] = ALPHA_Z * BETA_Z / tau**2  # g: α_z β_z g
            drive[:, n_basis + 3] = ALPHA_Z * (tau - BETA_Z * (tau - self.times)) / tau**2  # ġ
            start, start_velocity = np.zeros(n_basis + 4), np.zeros(n_basis + 4)
            start[n_basis], start_velocity[n_basis + 1] = 1.0, 1.0
            y, v = _integrate(start, start_velocity, drive, self._omega, self.dt)
            a = drive - self._stiffness * y - self._damping * v
            self._responses = np.stack([drive.T, y.T, v.T, a.T])
        return self._responses

    @staticmethod
    def _coefficients(
        weights: FloatArray,
        start: FloatArray,
        start_velocity: FloatArray,
        goal: FloatArray,
        goal_velocity: FloatArray,
    ) -> FloatArray:
        """Superposition coefficients (n_samples, n_dims, n_basis + 4); inputs broadcast."""
        states = np.broadcast_arrays(start, start_velocity, goal, goal_velocity)
        weights = np.broadcast_to(weights, (*states[0].shape, weights.shape[-1]))
        return np.concatenate([weights, np.stack(states, axis=-1)], axis=-1)

    def _rollout(
        self,
        weights: ArrayLike,
        start: ArrayLike,
        goal: ArrayLike,
        goal_velocity: ArrayLike | None,
        start_velocity: ArrayLike | None,
    ) -> DMPResult:
        w = self._check_weights(weights)
        batch = (w.shape[0], self.n_dims)
        y0, g = _finite("start", start, batch), _finite("goal", goal, batch)
        rest = np.zeros(batch)
        gd = rest if goal_velocity is None else _finite("goal_velocity", goal_velocity, batch)
        v0 = rest if start_velocity is None else _finite("start_velocity", start_velocity, batch)
        coefficients = self._coefficients(w, y0, v0, g, gd)
        y, v, a = (coefficients @ response for response in self._unit_responses()[1:])
        return DMPResult(self.times.copy(), y, v, a)

    def _imitate(
        self,
        times: ArrayLike,
        positions: ArrayLike,
        velocities: ArrayLike | None,
        accelerations: ArrayLike | None,
        regularization: float,
        hitting: bool,
    ) -> FloatArray:
        t = _finite("times", times, ("n_steps",))
        if t.size < 3 or np.any(np.diff(t) <= 0):
            raise ValueError("times must hold at least 3 strictly increasing values")
        shape = (self.n_dims, t.size)
        y = _finite("positions", positions, shape)
        if velocities is None:
            v = np.gradient(y, t, axis=1, edge_order=2)
        else:
            v = _finite("velocities", velocities, shape)
        if accelerations is None:
            a = np.gradient(v, t, axis=1, edge_order=2)
        else:
            a = _finite("accelerations", accelerations, shape)
        if not (math.isfinite(regularization) and regularization >= 0):
            raise ValueError(f"regularization must be finite and >= 0, got {regularization}")
        # The demonstration keeps its own duration T; the weights do not depend on τ.
        elapsed = t - t[0]
        tau = elapsed[-1]
        goal = y[:, -1:]
        goal_velocity = v[:, -1:] if hitting else np.zeros_like(goal)
        moving_goal = goal - goal_velocity * (tau - elapsed)
        spring = ALPHA_Z * (BETA_Z * (moving_goal - y) + tau * (goal_velocity - v))
        target = tau**2 * a - spring
        phi = self.features(elapsed / tau)
        gram = phi @ phi.T / t.size + regularization * np.eye(self.n_basis)
        return np.asarray(np.linalg.solve(gram, phi @ target.T / t.size).T)


class DMP(_PhaseDMP):
    """Classic discrete DMP for ``n_dims`` independent dimensions.

    Parameters
    ----------
    n_dims : int
    n_basis : int, >= 2
    duration : float
        τ [s]; a positive integer multiple of ``dt``.
    dt : float
        Integration and output step [s].
    """

    def __init__(self, n_dims: int, n_basis: int = 10, duration: float = 1.0, dt: float = 0.01):
        super().__init__(n_dims, n_basis, duration, dt)

    def rollout(self, weights: ArrayLike, start: ArrayLike, goal: ArrayLike) -> DMPResult:
        """Roll out a batch from rest at ``start``.

        Parameters
        ----------
        weights : array, shape (n_samples, n_dims, n_basis)
        start, goal : array, shape (n_samples, n_dims)
        """
        return self._rollout(weights, start, goal, None, None)

    def imitate(
        self,
        times: ArrayLike,
        positions: ArrayLike,
        velocities: ArrayLike | None = None,
        accelerations: ArrayLike | None = None,
        regularization: float = 1e-8,
    ) -> FloatArray:
        """Shape weights of one demonstration by ridge regression on the forcing term.

        The demonstration's own duration T = times[-1] − times[0] is used to compute the
        target f = T²ÿ − α_z(β_z(g − y) − Tẏ) with g = positions[:, -1]. Because f and the
        weights are invariant to time scaling, a rollout with duration τ reproduces the
        demonstration time-scaled by τ / T; use ``duration = T`` to replay it.

        Parameters
        ----------
        times : array, shape (n_steps,)
        positions : array, shape (n_dims, n_steps)
        velocities, accelerations : array, shape (n_dims, n_steps), optional
            Second-order finite differences (numpy.gradient) of the positions if omitted.
        regularization : float
            Ridge added to the mean Gram matrix Φ Φᵀ / n_steps.

        Returns
        -------
        weights : array, shape (n_dims, n_basis)
        """
        return self._imitate(times, positions, velocities, accelerations, regularization, False)


class HittingDMP(_PhaseDMP):
    """Hitting DMP (Kober et al. 2010): reaches ``goal`` with ``goal_velocity`` at t = τ.

    Parameters are those of `DMP`; the default step is 2 ms.
    """

    def __init__(self, n_dims: int, n_basis: int = 10, duration: float = 1.0, dt: float = 0.002):
        super().__init__(n_dims, n_basis, duration, dt)

    def rollout(
        self,
        weights: ArrayLike,
        start: ArrayLike,
        goal: ArrayLike,
        goal_velocity: ArrayLike,
        start_velocity: ArrayLike | None = None,
    ) -> DMPResult:
        """Roll out a batch.

        Parameters
        ----------
        weights : array, shape (n_samples, n_dims, n_basis)
        start, goal, goal_velocity : array, shape (n_samples, n_dims)
        start_velocity : array, shape (n_samples, n_dims), optional
            Zero (start at rest) if omitted.
        """
        return self._rollout(weights, start, goal, goal_velocity, start_velocity)

    def imitate(
        self,
        times: ArrayLike,
        positions: ArrayLike,
        velocities: ArrayLike | None = None,
        accelerations: ArrayLike | None = None,
        regularization: float = 1e-8,
    ) -> FloatArray:
        """As `DMP.imitate`, with g and ġ the demonstration's final position and velocity.

        Returns
        -------
        weights : array, shape (n_dims, n_basis)
        """
        return self._imitate(times, positions, velocities, accelerations, regularization, True)


def flatten_weights(weights: ArrayLike) -> FloatArray:
    """(n_samples, n_dims, n_basis) → (n_samples, n_dims · n_basis), dimension-major."""
    w = _finite("weights", weights, ("n_samples", "n_dims", "n_basis"))
    return w.reshape(w.shape[0], -1).copy()


def unflatten_weights(flat: ArrayLike, n_dims: int, n_basis: int) -> FloatArray:
    """Inverse of `flatten_weights`; returns shape (n_samples, n_dims, n_basis)."""
    f = _finite("flat", flat, ("n_samples", n_dims * n_basis))
    return f.reshape(f.shape[0], n_dims, n_basis).copy()


@dataclass(frozen=True)
class ChainedParams:
    """Meta-parameters of `ChainedHittingMovement`, each row one sample.

    The flat layout (``to_flat`` / ``from_flat``) is [q1, q̇1, q2, q̇2, waiting_time]:
    4 · n_dims + 1 numbers, 29 for 7 joints.

    Attributes
    ----------
    swing_goal, swing_goal_velocity : array, shape (n_samples, n_dims)
        q1, q̇1: state of the swing-in movement at its end.
    hit_goal, hit_goal_velocity : array, shape (n_samples, n_dims)
        q2, q̇2: state of the hitting movement at its end.
    waiting_time : array, shape (n_samples,)
        Seconds between the two movements, >= 0.
    """

    swing_goal: FloatArray
    swing_goal_velocity: FloatArray
    hit_goal: FloatArray
    hit_goal_velocity: FloatArray
    waiting_time: FloatArray

    def to_flat(self) -> FloatArray:
        """Shape (n_samples, 4 · n_dims + 1)."""
        blocks = (self.swing_goal, self.swing_goal_velocity, self.hit_goal, self.hit_goal_velocity)
        return np.concatenate([*blocks, self.waiting_time[:, None]], axis=1)

    @classmethod
    def from_flat(cls, flat: ArrayLike, n_dims: int) -> ChainedParams:
        """Split a (n_samples, 4 · n_dims + 1) array. Negative waiting times are clipped to 0."""
        f = _finite("params", flat, ("n_samples", 4 * n_dims + 1))
        q1, qd1, q2, qd2 = (f[:, i * n_dims : (i + 1) * n_dims].copy() for i in range(4))
        return cls(q1, qd1, q2, qd2, np.maximum(f[:, -1], 0.0))


@dataclass(frozen=True)
class ReferenceTrajectory:
    """Joint reference for a controller.

    Attributes
    ----------
    times : array, shape (n_control_steps,)
    positions, velocities : array, shape (n_samples, n_dims, n_control_steps)
    """

    times: FloatArray
    positions: FloatArray
    velocities: FloatArray


class ChainedHittingMovement:
    """Tetherball movement: swing-in hitting DMP, waiting, hitting DMP, braking.

    Layout over an episode, per sample:

    1. swing-in, t ∈ [0, τ₁]: hitting DMP from ``start`` at rest to (q1, q̇1);
    2. waiting, t ∈ [τ₁, τ₁ + w]: the arm brakes exponentially from the swing-in's final
       state, q̇(s) = q̇(τ₁) e^(−s/T_b), coming smoothly towards rest;
    3. hitting, t ∈ [τ₁ + w, τ₁ + w + τ₂]: hitting DMP from the state where waiting ended
       (position and velocity) to (q2, q̇2);
    4. after the hit, the same exponential braking until the episode ends.

    Each segment starts from the exact final state of the one before, so the reference is
    continuous in position and velocity (not acceleration) at every junction. The waiting
    time need not be a multiple of the control step: the hitting movement is integrated on
    its own grid and sampled between grid points by the exact first-order-hold propagator
    (the scheme's own dense output). The reference is cut at the episode's end.

    Parameters
    ----------
    start : array, shape (n_dims,)
        Start posture (at rest), 7 joints for the WAM.
    swing_weights, hit_weights : array, shape (n_dims, n_basis)
        Fixed shape weights, e.g. from `HittingDMP.imitate`.
    swing_duration, hit_duration : float
        τ₁, τ₂ [s]; multiples of the control step.
    brake_time : float
        T_b [s], time constant of the braking segments.
    """

    def __init__(
        self,
        start: ArrayLike,
        swing_weights: ArrayLike,
        hit_weights: ArrayLike,
        swing_duration: float = 1.0,
        hit_duration: float = 1.0,
        brake_time: float = 0.1,
    ) -> None:
        self.start = _finite("start", start, ("n_dims",)).copy()
        self.n_dims = self.start.size
        self.swing_weights = _finite("swing_weights", swing_weights, (self.n_dims, "n_basis"))
        self.hit_weights = _finite("hit_weights", hit_weights, self.swing_weights.shape)
        self.swing_weights, self.hit_weights = self.swing_weights.copy(), self.hit_weights.copy()
        self.swing_duration = _positive("swing_duration", swing_duration)
        self.hit_duration = _positive("hit_duration", hit_duration)
        self.brake_time = _positive("brake_time", brake_time)
        self.n_params = 4 * self.n_dims + 1
        self._dmp_cache: dict[float, tuple[HittingDMP, HittingDMP]] = {}

    def reference(self, params: ArrayLike, control_dt: float, episode_duration: float) -> ReferenceTrajectory:
        """Reference positions and velocities at t = k · control_dt, k = 0 … episode/control_dt.

        Parameters
        ----------
        params : array, shape (n_samples, 4 · n_dims + 1)
            Flat [q1, q̇1, q2, q̇2, waiting_time] per sample (see `ChainedParams`).
        control_dt, episode_duration : float
            The episode duration must be a multiple of control_dt.
        """
        p = ChainedParams.from_flat(params, self.n_dims)
        dt, t_b = float(control_dt), self.brake_time
        n_episode = _n_intervals(episode_duration, control_dt, "episode_duration") + 1
        swing, hit = self._dmps(dt)
        n_swing, n_hit = swing.times.size - 1, hit.times.size - 1
        n_samples = p.waiting_time.size
        batch = (n_samples, self.n_dims)
        times = np.asarray(np.arange(n_episode) * dt, dtype=np.float64)
        y = np.empty((*batch, n_episode))
        v = np.empty((*batch, n_episode))

        # 1. Swing-in from rest at the start posture.
        n_copy = min(n_swing + 1, n_episode)
        swing_coefficients = swing._coefficients(
            self.swing_weights, self.start, np.zeros(batch), p.swing_goal, p.swing_goal_velocity
        )
        _, y_unit, v_unit, _ = swing._unit_responses()[..., :n_copy]
        np.matmul(swing_coefficients, y_unit, out=y[..., :n_copy])
        np.matmul(swing_coefficients, v_unit, out=v[..., :n_copy])
        n_after = n_episode - n_swing - 1  # episode steps after the swing-in
        if n_after <= 0:
            return ReferenceTrajectory(times, y, v)
        y1, v1 = y[..., n_swing], v[..., n_swing]
        # 2. Waiting: braking from the swing-in's final state; the hit starts where it ends.
        y_h0, v_h0 = np.empty((*batch, 1)), np.empty((*batch, 1))
        _brake_into(y_h0, v_h0, y1, v1, p.waiting_time[:, None], t_b)
        # 3. Hitting movement on its own grid, from τ₁ + w. Episode step n_swing + 1 + c lies
        # at hitting time l·dt + σ, l = c + 1 − shift: the scheme's exact propagator over σ
        # carries each hitting grid point l to it.
        hit_coefficients = hit._coefficients(
            self.hit_weights, y_h0[..., 0], v_h0[..., 0], p.hit_goal, p.hit_goal_velocity
        )
        shift = np.minimum(np.ceil(p.waiting_time / dt), n_after + 1).astype(np.intp)
        sigma = np.clip(shift * dt - p.waiting_time, 0.0, dt)
        n_local = min(n_hit, n_after + 1)  # hitting grid points that can fall in the episode
        u_unit, y_unit, v_unit, _ = hit._unit_responses()
        du_unit = np.diff(u_unit[:, : n_local + 1], axis=-1) / dt
        grid = np.stack([y_unit[:, :n_local], v_unit[:, :n_local], u_unit[:, :n_local], du_unit])
        propagator = _foh_propagator(hit._omega, sigma)  # (n_samples, 2, 4)

        # Each sample's steps after the swing-in are one window of a timeline
        # [waiting | hit | braking], with the waiting values right-aligned before the hit.
        pad = int(shift.max())
        y_line = np.empty((*batch, pad + n_after + 1))
        v_line = np.empty((*batch, pad + n_after + 1))
        since_swing = np.maximum(np.arange(pad) - pad + shift[:, None], 0) * dt  # (c + 1)·dt
        _brake_into(y_line[..., :pad], v_line[..., :pad], y1, v1, since_swing, t_b)
        hit_end = pad + n_local
        for row, line in ((0, y_line), (1, v_line)):
            dense = (propagator[:, row] @ grid.reshape(4, -1)).reshape(n_samples, -1, n_local)
            np.matmul(hit_coefficients, dense, out=line[..., pad:hit_end])
        # 4. Braking after the hit (l ≥ n_hit), from its final state.
        y2, v2 = hit_coefficients @ y_unit[:, -1], hit_coefficients @ v_unit[:, -1]
        since_hit = np.arange(n_after + 1 - n_local) * dt + sigma[:, None]
        _brake_into(y_line[..., hit_end:], v_line[..., hit_end:], y2, v2, since_hit, t_b)

        rows = np.arange(n_samples)[:, None], np.arange(self.n_dims)[None, :]
        first = (pad + 1 - shift)[:, None]
        for out, line in ((y, y_line), (v, v_line)):
            windows = np.lib.stride_tricks.sliding_window_view(line, n_after, axis=-1)
            out[..., n_swing + 1 :] = windows[*rows, first]
        return ReferenceTrajectory(times, y, v)

    def _dmps(self, dt: float) -> tuple[HittingDMP, HittingDMP]:
        """Swing-in and hitting DMPs on the control grid, cached with their unit responses."""
        if dt not in self._dmp_cache:
            n_dims, n_basis = self.swing_weights.shape
            self._dmp_cache[dt] = (
                HittingDMP(n_dims, n_basis, self.swing_duration, dt),
                HittingDMP(n_dims, n_basis, self.hit_duration, dt),
            )
        return self._dmp_cache[dt]


def _brake_into(
    y: FloatArray,
    v: FloatArray,
    position: FloatArray,
    velocity: FloatArray,
    elapsed: FloatArray,
    brake_time: float,
) -> None:
    """Write exponential braking, q̇(s) = q̇(0) e^(−s/T_b), into y and v (n_samples, n_dims, n).

    Braking starts from ``position`` and ``velocity`` (n_samples, n_dims); ``elapsed``
    (n_samples, n) is the time since then.
    """
    rise = -brake_time * np.expm1(-elapsed / brake_time)  # T_b (1 − e^(−s/T_b))
    np.matmul(np.stack([position, velocity], axis=-1), np.stack([np.ones_like(rise), rise], 1), out=y)
    np.multiply(velocity[..., None], np.exp(-elapsed / brake_time)[:, None, :], out=v)
