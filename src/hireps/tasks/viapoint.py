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

Reward (paper, footnote 1)::

    R(w) = −1e4 Σₖ |x(tₖ) − vₖ(w)| − 1e-3 Σₙ ẍ(tₙ)²

with vₖ(w) the via point at tₖ closest to x(tₖ), and n running over every step of the rollout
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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..dmp import DMP

__all__ = ["MODES", "ModeOptimum", "ViaPoint"]

Array = NDArray[np.float64]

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
    via_points : array, shape (3,)
        The mode's via points at ``ViaPoint.via_times``.
    multipliers : array, shape (3,)
        Lagrange multipliers of the via-point constraints (in reward units per unit distance).
    """

    label: str
    reward: float
    weights: Array
    via_points: Array
    multipliers: Array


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
    """

    duration: float = 1.25
    via_times: tuple[float, float, float] = (0.25, 0.5, 0.75)
    via_choices: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = (
        (0.5, -0.5),
        (0.0, 0.0),
        (0.2, -0.2),
    )
    """Per via time, the via point taken by the "+" side and by the "−" side of a mode."""

    def __init__(
        self,
        n_basis: int = 10,
        dt: float = 0.01,
        init_std: float = 500.0,
        distance_factor: float = 1e4,
        acceleration_factor: float = 1e-3,
    ) -> None:
        if not (np.isfinite(init_std) and init_std > 0):
            raise ValueError(f"init_std must be a positive finite number, got {init_std!r}")
        self.dmp = DMP(1, n_basis, self.duration, dt)
        self.action_dim = n_basis
        self.init_std = float(init_std)
        self.distance_factor = float(distance_factor)
        self.acceleration_factor = float(acceleration_factor)
        self.times = self.dmp.times
        self.via_steps = np.array([self._step(t) for t in self.via_times], dtype=np.intp)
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
        return np.asarray(w @ self._positions_basis[:, self.via_steps])  # (n, 3)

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
        """Mode label of each action, shape (n,): the side of the closest via point at 0.25 s and 0.75 s.

        A position exactly between two via points counts as the "+" side.
        """
        x = self._via_positions(self._weights(actions))
        first = np.where(np.abs(x[:, 0] - 0.5) <= np.abs(x[:, 0] + 0.5), "+", "-")
        second = np.where(np.abs(x[:, 2] - 0.2) <= np.abs(x[:, 2] + 0.2), "+", "-")
        return np.char.add(first, second)

    def mode_optima(self) -> dict[str, ModeOptimum]:
        """Each mode's exact best reward and weights, by equality-constrained least squares.

        Solves the KKT system of min 1e-3 ‖A w‖² s.t. C w = v (see the module docstring) for each
        mode. Raises ``RuntimeError`` if a multiplier reaches the distance factor (then the
        constrained solution would not be the mode's optimum).

        Returns
        -------
        dict
            Mode label → `ModeOptimum`, in the order of `MODES`.
        """
        a, c = self._accelerations_basis.T, self._positions_basis[:, self.via_steps].T  # (steps, d), (3, d)
        hessian = 2.0 * self.acceleration_factor * a.T @ a
        d, m = self.action_dim, len(self.via_steps)
        kkt = np.block([[hessian, c.T], [c, np.zeros((m, m))]])
        optima = {}
        for label in MODES:
            v = self.mode_via_points(label)
            solution = np.linalg.solve(kkt, np.concatenate([np.zeros(d), v]))
            weights, multipliers = solution[:d], solution[d:]
            if np.max(np.abs(multipliers)) >= self.distance_factor:
                raise RuntimeError(f"mode {label}: a via-point multiplier reaches the distance factor")
            reward = float(self.evaluate(weights)[0])
            optima[label] = ModeOptimum(label, reward, weights, v, multipliers)
        return optima

    def mode_via_points(self, label: str) -> Array:
        """Via points of a mode, shape (3,), e.g. (0.5, 0, −0.2) for ``"+-"``."""
        if label not in MODES:
            raise ValueError(f"unknown mode {label!r}; modes are {MODES}")
        side = [0 if label[0] == "+" else 1, 0, 0 if label[1] == "+" else 1]
        return np.array([choices[s] for choices, s in zip(self.via_choices, side, strict=True)])
