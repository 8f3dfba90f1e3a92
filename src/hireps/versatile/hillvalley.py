r"""Hill-valley tests: are two points in one basin of the reward?

Points :math:`x_a, x_b` with rewards :math:`f_a, f_b` share a basin unless some interior point
:math:`y_t = x_a + t (x_b - x_a)` falls below the *chord*: :math:`f(y_t) < (1-t) f_a + t f_b - \tau_t`.
A concave piece always passes. The test is stricter than Ursem's (HillVallEA's), which asks only that no
interior point be worse than the worse end: the chord also sees the kink between two concave basins when
both ends lie far below the valley's floor, where Ursem's test joins them (16 equal peaks in 10-D: 14 of 16
held with Ursem's test, 16 of 16 with the chord; the CEC 2013 suite: the same peak ratio). The number of
interior points grows with the distance (`interior_points`), so that a long segment is probed as densely as
a short one. With noisy rewards the tolerance is :math:`\tau_t = z\hat\sigma\sqrt{1 + (1-t)^2 + t^2}`,
with :math:`\hat\sigma` the estimated noise (zero on a deterministic task).

Every evaluation a test needs is a *probe*: a row of a later ``ask``. `Probes` holds them; with contexts, the
probes of one test are asked together on rows of neighbouring contexts (a *group*), and probes may be
*recipes* — points made at ask time from options' means at each row's own context.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = ["NOISE_Z", "Edge", "Probes", "interior_points", "one_basin"]

NOISE_Z = 3.0
"""Standard errors of noise a probe may fall short by before it counts as a valley."""

MIN_INTERIOR = 3
"""Fewest interior points of one test (¼, ½, ¾: one or two missed the valleys between modes of the
contextual via-point task in 10-D, where neighbouring samples are about as far apart as any two)."""

MAX_INTERIOR = 5
"""Most interior points of one test."""


def interior_points(distance: float, edge: float) -> int:
    """How many interior points test a segment of this length: one per ``edge`` (the typical distance between
    neighbouring samples), at least `MIN_INTERIOR` and at most `MAX_INTERIOR`."""
    if not np.isfinite(distance) or edge <= 0:
        return MAX_INTERIOR
    return int(np.clip(1 + np.floor(distance / edge), MIN_INTERIOR, MAX_INTERIOR))


@dataclass
class Probes:
    """Points to evaluate and their rewards (NaN until told), in the order they are asked (``queue``).

    ``groups[i]`` >= 0 puts probe i in a group asked together on neighbouring contexts (-1: no group).
    ``recipes[i]`` = (a, b, t) makes probe i at ask time as x_a + t (x_b − x_a), where a reference >= 0 is an
    option id (its mean at the row's context) and r < 0 the fixed point ``anchors[-r - 1]``; None:
    ``points[i]`` is fixed.
    """

    points: Array
    values: Array = field(default_factory=lambda: np.zeros(0))
    queue: list[int] = field(default_factory=list)
    groups: list[int] = field(default_factory=list)
    recipes: list[tuple[int, int, float] | None] = field(default_factory=list)
    anchors: Array = field(default_factory=lambda: np.zeros((0, 0)))

    @classmethod
    def empty(cls, d: int) -> Probes:
        return cls(np.zeros((0, d)), anchors=np.zeros((0, d)))

    def __len__(self) -> int:
        return len(self.points)

    def known(self, x: Array, values: Array) -> list[int]:
        """Add points whose rewards are known already (not asked)."""
        start = len(self.points)
        self.points = np.vstack([self.points, x])
        self.values = np.concatenate([self.values, np.asarray(values, dtype=float)])
        self.groups += [-1] * len(x)
        self.recipes += [None] * len(x)
        return list(range(start, start + len(x)))

    def add(
        self, x: Array, group: int = -1, recipes: list[tuple[int, int, float]] | None = None
    ) -> list[int]:
        """Queue points to be evaluated; returns their indices."""
        start = len(self.points)
        self.points = np.vstack([self.points, x])
        self.values = np.concatenate([self.values, np.full(len(x), np.nan)])
        self.groups += [group] * len(x)
        self.recipes += list(recipes) if recipes is not None else [None] * len(x)
        new = list(range(start, start + len(x)))
        self.queue.extend(new)
        return new

    def anchor(self, x: Array) -> int:
        """A fixed point for recipes; returns its (negative) reference."""
        self.anchors = np.vstack([self.anchors.reshape(-1, self.points.shape[1]), x[None]])
        return -len(self.anchors)

    def new_group(self) -> int:
        return max(self.groups, default=-1) + 1

    def done(self) -> bool:
        return bool(np.all(np.isfinite(self.values)))

    def take(self, n: int) -> list[list[int]]:
        """Up to ``n`` queued probes, as groups (a group is taken whole, or alone in parts if larger than
        n)."""
        taken: list[list[int]] = []
        count = 0
        while self.queue and count < n:
            first = self.queue[0]
            g = self.groups[first]
            members = [first] if g < 0 else [q for q in self.queue if self.groups[q] == g]
            if taken and count + len(members) > n:
                break
            members = members[: n - count]
            taken.append(members)
            count += len(members)
            chosen = set(members)
            self.queue = [q for q in self.queue if q not in chosen]
        return taken

    def give_back(self, untold: list[int]) -> None:
        """Probes asked but not told go back to the front of the queue (a group as a whole)."""
        grouped = {self.groups[p] for p in untold if self.groups[p] >= 0}
        back = list(untold)
        if grouped:
            back = sorted(
                {
                    *untold,
                    *(i for i, g in enumerate(self.groups) if g in grouped and np.isnan(self.values[i])),
                }
            )
        self.queue[:0] = [p for p in back if p not in self.queue]

    def to_state(self, prefix: str) -> tuple[dict[str, Any], dict[str, Array]]:
        meta = {
            "queue": self.queue,
            "groups": self.groups,
            "recipes": [None if r is None else [int(r[0]), int(r[1]), float(r[2])] for r in self.recipes],
        }
        return meta, {
            prefix + "points": self.points,
            prefix + "values": self.values,
            prefix + "anchors": self.anchors,
        }

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, Array], prefix: str, d: int) -> Probes:
        points = np.array(arrays[prefix + "points"], dtype=float).reshape(-1, d)
        values = np.array(arrays[prefix + "values"], dtype=float)
        anchors = np.array(arrays[prefix + "anchors"], dtype=float).reshape(-1, d)
        n = len(points)
        if values.shape != (n,) or len(meta["groups"]) != n or len(meta["recipes"]) != n:
            raise ValueError(f"{prefix}: points, values, groups and recipes differ in length")
        if not np.all(np.isfinite(points)) or not np.all(np.isfinite(anchors)):
            raise ValueError(f"{prefix}points contains NaN or inf")
        queue = [int(i) for i in meta["queue"]]
        if any(not 0 <= i < n for i in queue):
            raise ValueError(f"{prefix}queue refers to a probe that does not exist")
        recipes = [None if r is None else (int(r[0]), int(r[1]), float(r[2])) for r in meta["recipes"]]
        return cls(points, values, queue, [int(g) for g in meta["groups"]], recipes, anchors)


@dataclass(frozen=True)
class Edge:
    """One test: ends ``a`` and ``b`` and the interior probes at fractions ``t``, all indices into one
    `Probes`. With contexts the ends are evaluated again beside the interior points (``fresh_a``,
    ``fresh_b``) and those rewards are compared (the first ones were in other contexts)."""

    a: int
    b: int
    interior: tuple[int, ...]
    t: tuple[float, ...]
    fresh_a: int = -1
    fresh_b: int = -1

    @classmethod
    def between(
        cls,
        probes: Probes,
        a: int,
        b: int,
        m: int,
        fresh: bool = False,
        refs: tuple[int | None, int | None] = (None, None),
    ) -> Edge:
        """Queue the probes of a test of points a and b with m interior points.

        ``fresh`` (contexts): the ends are evaluated again with the interior points, as one group; ``refs``
        make an end the mean of that option (its id) at each row's context instead of the fixed point.
        """
        t = tuple(float(j) / (m + 1) for j in range(1, m + 1))
        xa, xb = probes.points[a], probes.points[b]
        interior = np.array([xa + tj * (xb - xa) for tj in t])
        if not fresh:
            return cls(a, b, tuple(probes.add(interior)), t)
        ra = refs[0] if refs[0] is not None else probes.anchor(xa)
        rb = refs[1] if refs[1] is not None else probes.anchor(xb)
        group = probes.new_group()
        ends = probes.add(np.array([xa, xb]), group, [(ra, ra, 0.0), (rb, rb, 0.0)])
        inner = probes.add(interior, group, [(ra, rb, tj) for tj in t])
        return cls(a, b, tuple(inner), t, ends[0], ends[1])

    def to_list(self) -> list[Any]:
        return [self.a, self.b, list(self.interior), list(self.t), self.fresh_a, self.fresh_b]

    @classmethod
    def from_list(cls, x: list[Any]) -> Edge:
        a, b, interior, t, fa, fb = x
        return cls(
            int(a), int(b), tuple(int(i) for i in interior), tuple(float(v) for v in t), int(fa), int(fb)
        )


def one_basin(probes: Probes, edge: Edge, noise: float) -> bool:
    """The test's verdict from the told rewards (``noise`` σ̂ >= 0): no interior point falls below the chord,
    f(y_t) >= (1 − t) f_a + t f_b − τ_t with τ_t = z σ̂ √(1 + (1 − t)² + t²) (the standard deviation of f(y_t)
    minus the chord, z times)."""
    v = probes.values
    fa = v[edge.fresh_a] if edge.fresh_a >= 0 else v[edge.a]
    fb = v[edge.fresh_b] if edge.fresh_b >= 0 else v[edge.b]
    rounding = 1e-12 * (abs(fa) + abs(fb))  # a linear piece lies on its chord up to rounding
    for t, y in zip(edge.t, edge.interior, strict=True):
        chord = (1 - t) * fa + t * fb - NOISE_Z * noise * np.sqrt(1 + (1 - t) ** 2 + t**2)
        if v[y] < chord - rounding:
            return False
    return True
