"""A contextual via-point task: the context moves one via point, and the best mode switches at a threshold.

The via-point task of `hireps.tasks.viapoint` with a scalar context s, drawn uniformly from
``context_range`` and observed before each episode. The "+" via point at 0.25 s sits at 0.5 + ``shift`` × s
instead of 0.5 (an obstacle under it that grows with s); every other via point is the paper's:

==========  =========================  ===========================================
time [s]    via points                 with the defaults (shift 0.3, s ∈ [−1, 1])
==========  =========================  ===========================================
0.25        0.5 + shift·s  or  −0.5    +: from 0.2 (s = −1) to 0.8 (s = 1)
0.50        0.0
0.75        +0.2 or −0.2
==========  =========================  ===========================================

So the mode "+-" gets continuously worse as s grows (a larger excursion costs more effort), while "-+" does
not change: below the threshold s* = 0 the best movement is "+-", above it "-+". The optimal action jumps
there from one mode to the other. Inside each mode it is linear in s (the optimum of a mode is linear in its
via points), so a gating over linear-Gaussian options can represent the whole optimal policy exactly; a
single linear-Gaussian policy cannot.

Exact optimum per context: per mode, the equality-constrained least squares of `ViaPoint.mode_optima`
through that context's via points (`ViaPoint.constrained_optimum`), the best mode per context.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .viapoint import MODES, PAPER_VIA_POINTS, ViaPoint

__all__ = ["ContextualViaPoint"]

Array = NDArray[np.float64]


class ContextualViaPoint:
    """The via-point task with a context that moves the "+" via point at 0.25 s (see the module docstring).

    Parameters
    ----------
    shift : float
        The "+" via point at 0.25 s is 0.5 + shift × s.
    context_range : (float, float)
        Contexts are uniform on this interval. The "+" via point must stay above zero on all of it.
    n_basis, dt, init_std, distance_factor, acceleration_factor
        As for `ViaPoint`.
    """

    context_dim: int = 1

    def __init__(
        self,
        shift: float = 0.3,
        context_range: tuple[float, float] = (-1.0, 1.0),
        n_basis: int = 10,
        dt: float = 0.01,
        init_std: float = 500.0,
        distance_factor: float = 1e4,
        acceleration_factor: float = 1e-3,
    ) -> None:
        low, high = (float(c) for c in context_range)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"context_range must be two finite numbers, low < high, got {context_range!r}")
        if not math.isfinite(shift):
            raise ValueError(f"shift must be finite, got {shift!r}")
        if min(0.5 + shift * low, 0.5 + shift * high) <= 0:
            raise ValueError("the '+' via point 0.5 + shift·s must stay above zero on the context range")
        self.shift = float(shift)
        self.context_range = (low, high)
        self.base = ViaPoint(n_basis, dt, init_std, distance_factor, acceleration_factor)
        self.action_dim = self.base.action_dim
        self.distance_factor = self.base.distance_factor
        self.acceleration_factor = self.base.acceleration_factor
        self.init_mean = self.base.init_mean
        self.init_cov = self.base.init_cov

    def sample_contexts(self, n: int, rng: np.random.Generator) -> Array:
        """``n`` contexts, shape (n, 1), uniform on ``context_range``."""
        return rng.uniform(*self.context_range, size=(n, 1))

    def _contexts(self, contexts: ArrayLike, n: int) -> Array:
        s = np.asarray(contexts, dtype=np.float64).reshape(-1)
        if len(s) != n:
            raise ValueError(f"give one context per action: {n} actions, {len(s)} contexts")
        if not np.all(np.isfinite(s)):
            raise ValueError("contexts contain NaN or inf")
        return s

    def plus_via_point(self, contexts: ArrayLike) -> Array:
        """The "+" via point at 0.25 s per context, shape (n,)."""
        return 0.5 + self.shift * np.asarray(contexts, dtype=np.float64).reshape(-1)

    def task_at(self, context: float) -> ViaPoint:
        """The plain `ViaPoint` task of one context (slow per context; for checks and figures)."""
        (t, (_, minus)), *rest = PAPER_VIA_POINTS
        via = ((t, (float(self.plus_via_point(context)[0]), minus)), *rest)
        b = self.base
        return ViaPoint(b.action_dim, b.dmp.dt, b.init_std, b.distance_factor, b.acceleration_factor, via)

    def evaluate(self, actions: ArrayLike, contexts: ArrayLike) -> Array:
        """Rewards R(w; s) (maximised), shape (n,), of actions (n, action_dim) in contexts (n, 1)."""
        x = self.base.via_positions(actions)  # (n, 3)
        s = self._contexts(contexts, len(x))
        plus = self.plus_via_point(s)
        minus = PAPER_VIA_POINTS[0][1][1]
        distance = np.minimum(np.abs(x[:, 0] - plus), np.abs(x[:, 0] - minus))
        for k, (_, choices) in enumerate(PAPER_VIA_POINTS[1:], start=1):
            distance += np.min(np.abs(x[:, k, None] - np.array(choices)), axis=1)
        _, accelerations = self.base.rollout(actions)
        effort = np.sum(accelerations**2, axis=1)
        return np.asarray(-self.distance_factor * distance - self.acceleration_factor * effort)

    def mode_of(self, actions: ArrayLike) -> NDArray[np.str_]:
        """Mode label of each action (the sides at 0.25 s and 0.75 s, as `ViaPoint.mode_of`)."""
        return self.base.mode_of(actions)

    def mode_optima(self, contexts: ArrayLike) -> dict[str, tuple[Array, Array]]:
        """Each mode's exact optimum per context.

        Returns
        -------
        dict
            Mode label (order of `MODES`) → (rewards, shape (n,); weights, shape (n, action_dim)).
            Raises ``RuntimeError`` if a multiplier reaches the distance factor (see `ViaPoint`).
        """
        s = np.asarray(contexts, dtype=np.float64).reshape(-1)
        plus = self.plus_via_point(s)
        minus = PAPER_VIA_POINTS[0][1][1]
        optima = {}
        for label in MODES:
            targets = np.empty((len(s), 3))
            targets[:, 0] = plus if label[0] == "+" else minus
            targets[:, 1] = PAPER_VIA_POINTS[1][1][0]
            targets[:, 2] = PAPER_VIA_POINTS[2][1][0 if label[1] == "+" else 1]
            weights, multipliers = self.base.constrained_optimum(targets)
            if len(s) and np.max(np.abs(multipliers)) >= self.distance_factor:
                raise RuntimeError(f"mode {label}: a via-point multiplier reaches the distance factor")
            optima[label] = (self.evaluate(weights, s), weights)
        return optima

    def optimum(self, contexts: ArrayLike) -> tuple[Array, Array, NDArray[np.str_]]:
        """The exact optimum per context: (rewards (n,), weights (n, action_dim), mode labels (n,))."""
        optima = self.mode_optima(contexts)
        rewards = np.stack([r for r, _ in optima.values()])  # (4, n)
        best = np.argmax(rewards, axis=0)
        weights = np.stack([w for _, w in optima.values()])  # (4, n, d)
        n = rewards.shape[1]
        return rewards[best, np.arange(n)], weights[best, np.arange(n)], np.array(MODES)[best]

    def threshold(self) -> float:
        """The context where "+-" and "-+" are equally good (0 by symmetry: there the task is the paper's)."""
        return 0.0

    def context_grid(self, n: int = 401) -> Array:
        """``n`` evenly spaced contexts over ``context_range`` (midpoints), shape (n, 1): for averages."""
        low, high = self.context_range
        return (low + (np.arange(n) + 0.5) * (high - low) / n)[:, None]
