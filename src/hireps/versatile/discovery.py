"""Discovery: explorations of the initial distribution, repeated with growing size, each clustered into basins
by hill-valley tests; a basin that no option or archived solution holds yet gets a new option.

A *restart* draws ``size`` samples of the initial distribution (inside the box), keeps the best
``seed_fraction`` of them as candidates and clusters them by nearest-better hill-valley tests
(`ClusterStage`, after Maree et al.'s HillVallEA, GECCO 2018): every candidate is tested against its nearest
*better* point — a held solution (a live option or an archived one) counts as better than a candidate when
its reward is at least the candidate's — and joins its basin unless a valley lies between them; a candidate
that is apart from its nearest better points (d + 1 of them, at most `MAX_NEIGHBOURS`, in rounds) starts a
basin of its own. A basin with a held point is held already and is not explored again; every other basin's
best candidate becomes a `Seed`.

The next restart starts once every option of this one has finished; when a restart found no new solution as
good as the best, the next one is twice as large (HillVallEA's schedule), so the samples go to basins not yet
held, and small basins that an early exploration missed are found later.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .hillvalley import Edge, Probes, interior_points, one_basin

Array = NDArray[np.float64]

__all__ = ["MAX_NEIGHBOURS", "ClusterStage", "Discovery", "Seed"]

MAX_NEIGHBOURS = 10
"""Most nearest better points a candidate is tested against (d + 1 of them, HillVallEA's number, at most
this many), one per round, before it starts a basin: with 3, candidates of a held via-point mode whose
three nearest better points lay in other modes seeded duplicates of it."""

NOISE_REPEATS = 5
"""Candidates evaluated twice in the first restart to estimate the reward noise."""


@dataclass(frozen=True)
class Seed:
    """A basin found and not yet held: its best candidate, that candidate's reward, and the initial step
    of its option (in units of the initial standard deviation). ``refine``: the best row of an archived
    option, handed to a search of its own (it starts at once, whatever a budget has left: the row is no
    longer its option's solution)."""

    point: Array
    value: float
    step: float
    refine: bool = False


@dataclass
class ClusterStage:
    """The hill-valley clustering of one restart's candidates (points ``n_held`` ... of ``probes``).

    Points 0 ... n_held-1 are the held solutions (their rewards known; with contexts, ``held_refs`` are their
    option ids, whose means the probes follow); then the candidates, best first. A held point is a
    candidate's "better" neighbour only if its reward is at least the candidate's (with contexts, whose
    rewards are not comparable, always): a candidate better than the solution held in its basin starts that
    basin again (a solution archived before it converged does not block a better point of its basin).
    ``z`` are all points in whitened coordinates, ``edge`` the typical distance between neighbouring
    candidates there.

    ``max_probes`` (None: no limit) caps the probes of the tests, the noise repeats aside: a round that
    would pass it tests only its best candidates, up to the cap, and the clustering ends there. A candidate
    that every test so far put apart from its neighbours then starts a basin; one never tested joins its
    nearest better point (HillVallEA's untested join), so that no evidence-free candidate becomes an option.
    """

    probes: Probes
    n_held: int
    held_refs: list[int]
    z: Array
    edge: float
    fresh: bool
    neighbours: list[list[int]] = field(default_factory=list)
    failed: list[list[int]] = field(default_factory=list)
    link: list[int] = field(default_factory=list)
    edges: list[tuple[int, int, Edge]] = field(default_factory=list)
    noise_pairs: list[tuple[int, int]] = field(default_factory=list)
    max_probes: int | None = None
    spent: int = 0

    @classmethod
    def build(
        cls,
        held_x: Array,
        held_f: Array,
        held_refs: list[int],
        cand_x: Array,
        cand_f: Array,
        z: Array,
        edge: float,
        fresh: bool,
        estimate_noise: bool,
        neighbours: int = 3,
        max_probes: int | None = None,
    ) -> ClusterStage:
        """The stage and its first round of tests; ``z``: whitened (held, candidates), in that order."""
        d = cand_x.shape[1]
        probes = Probes.empty(d)
        h = len(held_x)
        probes.known(held_x.reshape(h, d), held_f)
        probes.known(cand_x, cand_f)
        stage = cls(probes, h, list(held_refs), z, float(edge), fresh, max_probes=max_probes)
        n = len(cand_x)
        for i in range(n):
            j = h + i
            dist = np.sum((z[:j] - z[j]) ** 2, axis=1)
            if not fresh:  # a held point is a better neighbour only if it is better (with contexts: always)
                dist[:h][np.asarray(held_f) < cand_f[i]] = np.inf
            near = [int(k) for k in np.argsort(dist, kind="stable")[:neighbours] if np.isfinite(dist[k])]
            stage.neighbours.append(near)
        stage.failed = [[] for _ in range(n)]
        stage.link = [-1] * n
        if estimate_noise:  # the best candidates once more (with contexts: twice, in neighbouring contexts)
            for i in range(min(NOISE_REPEATS, n)):
                x = cand_x[i : i + 1]
                if fresh:
                    group = probes.new_group()
                    a = probes.anchor(cand_x[i])
                    first, second = probes.add(np.vstack([x, x]), group, [(a, a, 0.0), (a, a, 0.0)])
                    stage.noise_pairs.append((first, second))
                else:
                    stage.noise_pairs.append((h + i, probes.add(x)[0]))
        stage._next_round()
        return stage

    @property
    def n_candidates(self) -> int:
        return len(self.link)

    def _root(self, point: int) -> int:
        """The point whose basin ``point`` joined so far (following the links)."""
        while point >= self.n_held and self.link[point - self.n_held] >= 0:
            point = self.link[point - self.n_held]
        return point

    def _next_round(self) -> bool:
        """Queue the next test of every candidate that has not joined a basin; False when none is left.

        Every candidate is tested: HillVallEA's shortcut (a candidate of the worse half closer to its nearest
        better point than the typical distance between candidates joins it untested) merged two modes of the
        contextual via-point task in 10-D, where that distance is most distances (the seeding of a tuning
        trial found 3 basins with it, 12 without).
        """
        h, n = self.n_held, self.n_candidates
        self.edges = []
        for i in range(n):
            if self.link[i] >= 0 or len(self.failed[i]) >= len(self.neighbours[i]):
                continue
            if self.max_probes is not None and self.spent >= self.max_probes:
                self._close(i)
                continue
            apart = {self._root(k) for k in self.failed[i]}
            candidates = [
                k for k in self.neighbours[i] if k not in self.failed[i] and self._root(k) not in apart
            ]
            if not candidates:
                self.failed[i] = list(self.neighbours[i])
                continue
            k = candidates[0]
            dist = float(np.linalg.norm(self.z[h + i] - self.z[k]))
            m = interior_points(dist, self.edge)
            cost = m + 2 * self.fresh
            if self.max_probes is not None and self.spent + cost > self.max_probes:
                self.spent = self.max_probes  # the cap is reached: the remaining candidates close
                self._close(i)
                continue
            refs = (None, self.held_refs[k] if (self.fresh and k < h) else None)
            self.edges.append((i, k, Edge.between(self.probes, h + i, k, m, self.fresh, refs)))
            self.spent += cost
        return bool(self.edges)

    def _close(self, i: int) -> None:
        """End candidate i's tests at the probe cap: apart (a basin of its own) if it was tested, otherwise
        joined to its nearest better point."""
        if self.failed[i]:
            self.failed[i] = list(self.neighbours[i])
        elif self.neighbours[i]:
            self.link[i] = self.neighbours[i][0]

    def noise(self) -> float:
        """σ̂ from the repeated candidates: the root mean square of their differences over √2 (NaN if none)."""
        if not self.noise_pairs:
            return float("nan")
        pairs = np.array(self.noise_pairs, dtype=np.intp)
        diffs = self.probes.values[pairs[:, 0]] - self.probes.values[pairs[:, 1]]
        return float(np.sqrt(np.mean(diffs**2) / 2))

    def advance(self, noise: float) -> bool:
        """Read this round's verdicts and queue the next round; True when the clustering is finished."""
        for i, k, edge in self.edges:
            if one_basin(self.probes, edge, noise):
                self.link[i] = k
            else:
                self.failed[i].append(k)
        return not self._next_round()

    def seeds(self, step: float, d: int) -> list[Seed]:
        """The best candidate of every basin without a held point, best first; its step (in initial standard
        deviations) is ``step``, or less where a point of another basin is closer (at most half that distance
        per coordinate: the basin's radius as the clustering saw it)."""
        h = self.n_held
        roots = np.array([*range(h), *(self._root(h + i) for i in range(self.n_candidates))])
        new = sorted({int(r) for r in roots[h:] if r >= h})
        seeds = []
        for r in new:
            others = roots != r
            nearest = (
                float(np.min(np.linalg.norm(self.z[others] - self.z[r], axis=1))) if others.any() else np.inf
            )
            radius = 0.5 * nearest / np.sqrt(d)
            seeds.append(Seed(self.probes.points[r].copy(), float(self.probes.values[r]), min(step, radius)))
        return seeds

    def to_state(self, prefix: str) -> tuple[dict[str, Any], dict[str, Array]]:
        meta, arrays = self.probes.to_state(prefix + "probes/")
        meta = {
            "probes": meta,
            "n_held": self.n_held,
            "held_refs": self.held_refs,
            "edge": self.edge,
            "fresh": self.fresh,
            "neighbours": self.neighbours,
            "failed": self.failed,
            "link": self.link,
            "edges": [[i, k, e.to_list()] for i, k, e in self.edges],
            "noise_pairs": [list(p) for p in self.noise_pairs],
            "max_probes": self.max_probes,
            "spent": self.spent,
        }
        return meta, {**arrays, prefix + "z": self.z}

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, Array], prefix: str, d: int) -> ClusterStage:
        probes = Probes.from_state(meta["probes"], arrays, prefix + "probes/", d)
        return cls(
            probes,
            int(meta["n_held"]),
            [int(r) for r in meta["held_refs"]],
            np.array(arrays[prefix + "z"], dtype=float).reshape(-1, d),
            float(meta["edge"]),
            bool(meta["fresh"]),
            [[int(k) for k in row] for row in meta["neighbours"]],
            [[int(k) for k in row] for row in meta["failed"]],
            [int(k) for k in meta["link"]],
            [(int(i), int(k), Edge.from_list(e)) for i, k, e in meta["edges"]],
            [(int(a), int(b)) for a, b in meta["noise_pairs"]],
            None if meta.get("max_probes") is None else int(meta["max_probes"]),
            int(meta.get("spent", 0)),
        )


@dataclass
class Discovery:
    """The restart schedule and the exploration in progress.

    ``size``: draws of the next (or current) exploration; ``target``: draws still wanted by the exploration
    in progress (0: none running); ``x``, ``f``: its draws so far. ``seeds``: basins found and waiting for a
    free option. ``found``: solutions as good as the best found by the current restart's options.
    ``spread``: the reward standard deviation of the first exploration, the task's reward scale.
    """

    size: int
    restarts: int = 0
    target: int = 0
    x: Array = field(default_factory=lambda: np.zeros((0, 0)))
    f: Array = field(default_factory=lambda: np.zeros(0))
    seeds: list[Seed] = field(default_factory=list)
    found: int = 0
    spread: float = float("nan")

    def next_size(self) -> int:
        """Draws of the next exploration: twice the last one's when that found nothing as good as the best
        (HillVallEA's schedule)."""
        return self.size if self.found or not self.restarts else 2 * self.size

    def start(self, size: int) -> None:
        """Begin the next exploration (draws told since the last one count towards it)."""
        self.restarts += 1
        self.size = self.target = int(size)
        self.found = 0

    def wanted(self) -> int:
        """Draws of the initial distribution the exploration in progress still needs (0 if none runs)."""
        return max(0, self.target - len(self.f)) if self.target else 0

    def add(self, x: Array, f: float) -> None:
        self.x = np.vstack([self.x.reshape(-1, len(x)), x[None]])
        self.f = np.append(self.f, f)

    def finish(self) -> tuple[Array, Array]:
        """The exploration's draws, sorted best first; it is over."""
        order = np.argsort(-self.f, kind="stable")
        x, f = self.x[order], self.f[order]
        if np.isnan(self.spread):
            self.spread = float(np.std(f))
        self.target = 0
        self.x, self.f = np.zeros((0, x.shape[1])), np.zeros(0)
        return x, f

    def to_state(self, prefix: str) -> tuple[dict[str, Any], dict[str, Array]]:
        meta = {
            "size": self.size,
            "restarts": self.restarts,
            "target": self.target,
            "found": self.found,
            "spread": self.spread,
            "seeds": [[s.value, s.step, s.refine] for s in self.seeds],
        }
        seeds = np.array([s.point for s in self.seeds], dtype=float).reshape(len(self.seeds), self.x.shape[1])
        return meta, {prefix + "x": self.x, prefix + "f": self.f, prefix + "seeds": seeds}

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, Array], prefix: str, d: int) -> Discovery:
        x = np.array(arrays[prefix + "x"], dtype=float).reshape(-1, d)
        f = np.array(arrays[prefix + "f"], dtype=float)
        points = np.array(arrays[prefix + "seeds"], dtype=float).reshape(-1, d)
        if len(f) != len(x) or len(points) != len(meta["seeds"]):
            raise ValueError(f"{prefix}: inconsistent exploration or seed arrays")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(f)) and np.all(np.isfinite(points))):
            raise ValueError(f"{prefix}: exploration or seeds contain NaN or inf")
        seeds = [  # files before ``refine``: [value, step]
            Seed(p, float(v[0]), float(v[1]), bool(v[2]) if len(v) > 2 else False)
            for p, v in zip(points, meta["seeds"], strict=True)
        ]
        return cls(
            int(meta["size"]),
            int(meta["restarts"]),
            int(meta["target"]),
            x,
            f,
            seeds,
            int(meta["found"]),
            float(meta["spread"]),
        )
