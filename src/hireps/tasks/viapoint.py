"""The multi-modal via-point task of Section III-B of the paper, made precise.

A 1-D point mass (state x, ẋ; control ẍ) starts at rest at x = 0 and follows a classic DMP
(`hireps.dmp.DMP`, 10 basis functions) whose goal g = 0 is reached at τ = 1.25 s. The action is
the DMP's 10 shape weights. The movement should pass via points:

==========  ==============  ===================================================
time [s]    via points      meaning
==========  ==============  ===================================================
0.25        +0.5 or −0.5    the first choice: names the first sign of a mode
0.50        0.0             shared by every solution
0.75        +0.2 or −0.2    the second choice: names the second sign of a mode
==========  ==============  ===================================================

The via points are a constructor argument, ``ViaPoint(via_points=...)``: any via times on the control grid,
each with one or more candidate positions (the default, `PAPER_VIA_POINTS`, is the table above). The modes
keep their meaning whatever the via points: a mode is the *side* of the movement at 0.25 s and 0.75 s, so
those two times must carry via points. Removing a side's via point (e.g. only +0.5 at 0.25 s) makes the
modes on that side infeasible: they can no longer pass through a via point of their own.

Reward (paper, footnote 1)::

    R(w) = −1e4 Σₖ |x(tₖ) − vₖ(w)| − 1e-3 Σₙ ẍ(tₙ)²

with vₖ(w) the candidate at tₖ closest to x(tₖ), and n running over every step of the rollout
(t = 0, Δt, …, τ; Δt = 0.01 s, so 126 steps). Modes are named by the side taken at 0.25 s and
0.75 s: "+-" and "-+" are the two optimal solutions, "++" and "--" are worse.

Exact optima
------------
Start and goal are zero, so the rollout is linear in the weights: x = P w, ẍ = A w. Inside one
mode the reward is the convex function −1e4 ‖C w − v‖₁ − 1e-3 ‖A w‖² (C: the rows of P at the via
times). Its maximiser is the minimum-effort trajectory through the mode's via points — the
equality-constrained least squares min ‖A w‖² s.t. C w = v, solved exactly from its KKT system —
whenever every Lagrange multiplier is below the distance factor 1e4 in magnitude (exact-penalty
theorem). `mode_optima` checks that condition and raises if it fails; on this task the
multipliers are about 1e2.

With general via points a mode (a pair of sides) is a union of convex pieces, one per combination of
candidates; its optimum is the best piece. A piece whose candidate at 0.25 s or 0.75 s lies on the other
side is solved with that position held at zero instead (the mode's boundary: the distance term pulls the
movement towards the candidate with slope 1e4, more than any multiplier, so the boundary is optimal). A
mode left with such pieces only is *infeasible* (``ModeOptimum.feasible`` is False): its ``reward`` is the
supremum of the reward over the mode, paid for with 1e4 × the missing distance, and reached on the
boundary — for a "−" side, where x = 0 counts as "+", only in the limit.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..dmp import DMP

__all__ = ["CHOICE_TIMES", "MODES", "PAPER_VIA_POINTS", "ModeOptimum", "ViaPoint", "ViaPoints"]

Array = NDArray[np.float64]

ViaPoints = Mapping[float, Sequence[float]] | Sequence[tuple[float, Sequence[float]]]
"""Via points: via time [s] → candidate positions, as a mapping or a sequence of (time, candidates) pairs."""

PAPER_VIA_POINTS: tuple[tuple[float, tuple[float, ...]], ...] = (
    (0.25, (0.5, -0.5)),
    (0.5, (0.0,)),
    (0.75, (0.2, -0.2)),
)
"""The paper's via points (the default): ±0.5 at 0.25 s, 0 at 0.5 s, ±0.2 at 0.75 s."""

CHOICE_TIMES: tuple[float, float] = (0.25, 0.75)
"""The times whose sides name a mode (the first and second character of a label)."""

# Side of a position at each choice time: "+" when it is at least as close to +m as to −m, m the paper's
# candidate there. This is the sign of x with x = 0 on the "+" side (positions within 3e-17 of zero round
# to "+" too): the same labels as before via points became a parameter, bit for bit.
_SIDE_SCALES: tuple[float, float] = (0.5, 0.2)

MODES: tuple[str, ...] = ("+-", "-+", "++", "--")
"""Mode labels: the sign of the via point taken at 0.25 s, then at 0.75 s. The first two are optimal."""


@dataclass(frozen=True)
class ModeOptimum:
    """The exact best solution inside one mode.

    Attributes
    ----------
    label : str
        Mode label, e.g. ``"+-"``.
    reward : float
        Best reward of the mode.
    weights : array, shape (action_dim,)
        DMP weights that attain it.
    via_points : array, shape (n_via,)
        The positions the optimum passes at ``ViaPoint.via_times``: the mode's via points (zero at a
        choice time where the mode has none, if infeasible).
    multipliers : array, shape (n_via,)
        Lagrange multipliers of the via-point constraints (in reward units per unit distance).
    feasible : bool
        Whether the optimum passes through a via point at every via time. If not, the mode has no via
        point on one of its sides, and ``reward`` is its supremum, on the boundary of the mode.
    """

    label: str
    reward: float
    weights: Array
    via_points: Array
    multipliers: Array
    feasible: bool = True


def _parse_via_points(via_points: ViaPoints, duration: float) -> tuple[tuple[float, tuple[float, ...]], ...]:
    """Validated via points, sorted by time; ValueError on bad input."""
    items = list(via_points.items()) if isinstance(via_points, Mapping) else list(via_points)
    parsed: list[tuple[float, tuple[float, ...]]] = []
    for item in items:
        try:
            time, candidates = item
        except (TypeError, ValueError):
            raise ValueError(f"via points: each entry must be (time, candidates), got {item!r}") from None
        if isinstance(candidates, str) or not isinstance(candidates, Sequence | np.ndarray):
            raise ValueError(f"via points at t = {time!r}: candidates must be a sequence of numbers")
        try:
            t = float(time)
            values = tuple(float(v) for v in candidates)
        except (TypeError, ValueError):
            raise ValueError(f"via points: non-numeric entry ({time!r}, {candidates!r})") from None
        if not (math.isfinite(t) and 0.0 < t <= duration):
            raise ValueError(f"via time {time!r} must lie in (0, {duration}]")
        if not values:
            raise ValueError(f"via time {t}: no candidate positions")
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"via time {t}: candidates must be finite, got {values}")
        if len(set(values)) != len(values):
            raise ValueError(f"via time {t}: repeated candidates {values}")
        parsed.append((t, values))
    times = [t for t, _ in parsed]
    if len(set(times)) != len(times):
        raise ValueError(f"via times must be distinct, got {times}")
    for t in CHOICE_TIMES:
        if t not in times:
            raise ValueError(f"modes are named by the sides at {CHOICE_TIMES} s: t = {t} needs via points")
    return tuple(sorted(parsed))


class ViaPoint:
    """The via-point task: 10 DMP shape weights → reward, vectorised over samples.

    Parameters
    ----------
    n_basis : int
        DMP basis functions (the paper: 10); the action dimension.
    dt : float
        Control and integration step [s].
    init_std : float
        Standard deviation of every weight under the initial search distribution
        N(0, init_std² I). The default 500 puts the initial positions' standard deviation at 0.98,
        0.53 and 0.22 at the three via times, the scale of the via points: every mode is sampled
        from the start (2,000, the prototype's value, gives 3.9, 2.1 and 0.86, and slower
        learning). The optimal weights have norms 3.6e3 ("+-", "-+") and 1.9e4 ("++", "--").
    distance_factor, acceleration_factor : float
        The paper's reward factors, 1e4 and 1e-3.
    via_points : mapping or sequence of (time, candidates)
        Via time [s] (on the control grid) → candidate positions; the reward counts the distance to the
        closest candidate at each time. Both 0.25 s and 0.75 s must carry via points (they name the
        modes); at most ``n_basis`` via times. Default: `PAPER_VIA_POINTS`.

    Attributes
    ----------
    via_times : tuple of float
        The via times, increasing.
    via_choices : tuple of tuple of float
        The candidate positions at each via time.
    """

    duration: float = 1.25

    def __init__(
        self,
        n_basis: int = 10,
        dt: float = 0.01,
        init_std: float = 500.0,
        distance_factor: float = 1e4,
        acceleration_factor: float = 1e-3,
        via_points: ViaPoints = PAPER_VIA_POINTS,
    ) -> None:
        if not (np.isfinite(init_std) and init_std > 0):
            raise ValueError(f"init_std must be a positive finite number, got {init_std!r}")
        parsed = _parse_via_points(via_points, self.duration)
        if len(parsed) > n_basis:
            raise ValueError(f"{len(parsed)} via times, more than the {n_basis} DMP weights can pass")
        self.via_points = parsed
        self.via_times = tuple(t for t, _ in parsed)
        self.via_choices = tuple(c for _, c in parsed)
        self.dmp = DMP(1, n_basis, self.duration, dt)
        self.action_dim = n_basis
        self.init_std = float(init_std)
        self.distance_factor = float(distance_factor)
        self.acceleration_factor = float(acceleration_factor)
        self.times = self.dmp.times
        self.via_steps = np.array([self._step(t) for t in self.via_times], dtype=np.intp)
        self._choice_columns = tuple(self.via_times.index(t) for t in CHOICE_TIMES)
        # Responses to unit weights: x = w @ positions_basis, ẍ = w @ accelerations_basis.
        unit = self.dmp.rollout(np.eye(n_basis)[:, None, :], np.zeros((n_basis, 1)), np.zeros((n_basis, 1)))
        self._positions_basis: Array = unit.positions[:, 0, :]  # (n_basis, n_steps)
        self._accelerations_basis: Array = unit.accelerations[:, 0, :]

    def _step(self, t: float) -> int:
        k = round(t / self.dmp.dt)
        if abs(k * self.dmp.dt - t) > 1e-9:
            raise ValueError(f"via time {t} is not on the control grid of step {self.dmp.dt}")
        return k

    @property
    def init_mean(self) -> Array:
        """Mean of the initial search distribution, shape (action_dim,): zero weights (x ≡ 0)."""
        return np.zeros(self.action_dim)

    @property
    def init_cov(self) -> Array:
        """Covariance of the initial search distribution, shape (action_dim, action_dim)."""
        return self.init_std**2 * np.eye(self.action_dim)

    def _weights(self, actions: ArrayLike) -> Array:
        w = np.asarray(actions, dtype=np.float64)
        if w.ndim == 1:
            w = w[None]
        if w.ndim != 2 or w.shape[1] != self.action_dim:
            raise ValueError(f"actions must have shape (n, {self.action_dim}), got {w.shape}")
        return w

    def rollout(self, actions: ArrayLike) -> tuple[Array, Array]:
        """Positions and accelerations of each action's movement.

        Parameters
        ----------
        actions : array, shape (n, action_dim) or (action_dim,)

        Returns
        -------
        positions, accelerations : array, shape (n, n_steps)
            At ``self.times`` (t = 0 … 1.25 s).
        """
        w = self._weights(actions)
        return w @ self._positions_basis, w @ self._accelerations_basis

    def _via_positions(self, w: Array) -> Array:
        return np.asarray(w @ self._positions_basis[:, self.via_steps])  # (n, n_via)

    def via_positions(self, actions: ArrayLike) -> Array:
        """Positions at the via times, shape (n, n_via), of actions of shape (n, action_dim)."""
        return self._via_positions(self._weights(actions))

    def evaluate(self, actions: ArrayLike) -> Array:
        """Rewards R(w) (maximised), shape (n,), of actions of shape (n, action_dim)."""
        w = self._weights(actions)
        x = self._via_positions(w)
        distance = np.zeros(len(w))
        for k, choices in enumerate(self.via_choices):
            distance += np.min(np.abs(x[:, k, None] - np.array(choices)), axis=1)
        effort = np.sum((w @ self._accelerations_basis) ** 2, axis=1)
        return np.asarray(-self.distance_factor * distance - self.acceleration_factor * effort)

    def mode_of(self, actions: ArrayLike) -> NDArray[np.str_]:
        """Mode label of each action, shape (n,): the side of its position at 0.25 s and at 0.75 s.

        The side is the sign of the position, a position of exactly zero counting as "+". It does not
        depend on the via points: a mode stays the same set of movements when the task changes.
        """
        x = self._via_positions(self._weights(actions))
        first, second = (
            np.where(np.abs(x[:, k] - m) <= np.abs(x[:, k] + m), "+", "-")
            for k, m in zip(self._choice_columns, _SIDE_SCALES, strict=True)
        )
        return np.char.add(first, second)

    def constrained_optimum(self, targets: ArrayLike) -> tuple[Array, Array]:
        """Minimum-effort weights through given positions at the via times (the KKT system).

        Solves min 1e-3 ‖A w‖² s.t. C w = targets (see the module docstring) for each row of targets.

        Parameters
        ----------
        targets : array, shape (n, n_via) or (n_via,)
            Positions to pass at ``via_times``.

        Returns
        -------
        weights : array, shape (n, action_dim)
        multipliers : array, shape (n, n_via)
            Lagrange multipliers of the constraints, in reward units per unit distance.
        """
        v = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        m, d = len(self.via_steps), self.action_dim
        if v.ndim != 2 or v.shape[1] != m:
            raise ValueError(f"targets must have shape (n, {m}), got {np.shape(targets)}")
        a, c = self._accelerations_basis.T, self._positions_basis[:, self.via_steps].T  # (steps, d), (m, d)
        hessian = 2.0 * self.acceleration_factor * a.T @ a
        kkt = np.block([[hessian, c.T], [c, np.zeros((m, m))]])
        rhs = np.concatenate([np.zeros((len(v), d)), v], axis=1)
        try:
            # One right-hand side at a time: a batched solve rounds differently (defaults stay bit for bit).
            solution = np.array([np.linalg.solve(kkt, b) for b in rhs]).reshape(len(v), d + m)
        except np.linalg.LinAlgError:
            raise ValueError("the via times do not give independent constraints on the weights") from None
        return solution[:, :d], solution[:, d:]

    def mode_optima(self) -> dict[str, ModeOptimum]:
        """Each mode's exact best reward and weights, by equality-constrained least squares.

        Solves `constrained_optimum` for every combination of candidates (see the module docstring)
        and keeps, per mode, the best. Raises ``RuntimeError`` if a multiplier reaches the distance
        factor (then a constrained solution would not be the optimum of its piece).

        Returns
        -------
        dict
            Mode label → `ModeOptimum`, in the order of `MODES`.
        """
        combinations = np.array(list(itertools.product(*self.via_choices)))  # (n_comb, n_via)
        optima = {}
        for label in MODES:
            targets = combinations.copy()
            for side, k in zip(label, self._choice_columns, strict=True):
                own = (targets[:, k] >= 0) if side == "+" else (targets[:, k] < 0)
                targets[~own, k] = 0.0  # a candidate on the other side: hold the boundary
            feasible = np.all(targets == combinations, axis=1)
            weights, multipliers = self.constrained_optimum(targets)
            if np.max(np.abs(multipliers)) >= self.distance_factor:
                raise RuntimeError(f"mode {label}: a via-point multiplier reaches the distance factor")
            best = int(np.argmax(self.evaluate(weights)))
            optima[label] = ModeOptimum(
                label,
                float(self.evaluate(weights[best])[0]),  # one row: rounds as a single evaluation does
                weights[best],
                targets[best],
                multipliers[best],
                bool(feasible[best]),
            )
        return optima

    def optimum(self) -> ModeOptimum:
        """The task's exact optimum: the best of `mode_optima` (the first such mode on a tie)."""
        return max(self.mode_optima().values(), key=lambda o: o.reward)

    def mode_via_points(self, label: str) -> Array:
        """Positions of a mode's optimum at the via times, shape (n_via,): (0.5, 0, −0.2) for ``"+-"``."""
        if label not in MODES:
            raise ValueError(f"unknown mode {label!r}; modes are {MODES}")
        return self.mode_optima()[label].via_points
