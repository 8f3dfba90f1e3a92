"""Deletion and the archive: options tested for sharing a basin, and the bookkeeping of those tests.

An option *finishes* when it has converged, stalled, or cannot become the best (`hireps.versatile`'s
``_finish``): it is then *archived* — it takes no more samples, but stays a solution, keeps its values, and
is selectable by the gating. Only a hill-valley test removes an option or an archived solution: of two found
in one basin the one with the lower score goes, so the archive never loses a basin's best point.

`DuplicateStage` holds one round of such tests: every newly archived solution against its nearest other
solution (live or archived), and every `merge_every` generations each live option against its nearest. A
pair found apart is not tested again until twice as many rounds have passed as last time (`Backoff`), nor
while neither of its means has moved by a tenth of their distance.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .hillvalley import Edge, Probes

Array = NDArray[np.float64]

__all__ = ["MERGE_CONTEXTS", "Backoff", "DuplicateStage"]

MERGE_CONTEXTS = 3
"""With contexts, a pair is tested in this many groups of neighbouring contexts (one basin in all of them)."""


@dataclass
class DuplicateStage:
    """Hill-valley tests of option pairs: ``pairs[k]`` (option ids) is tested by ``edges[k]``."""

    probes: Probes
    pairs: list[tuple[int, int]] = field(default_factory=list)
    edges: list[Edge] = field(default_factory=list)

    def to_state(self, prefix: str) -> tuple[dict[str, Any], dict[str, Array]]:
        meta, arrays = self.probes.to_state(prefix + "probes/")
        return {
            "probes": meta,
            "pairs": [list(p) for p in self.pairs],
            "edges": [e.to_list() for e in self.edges],
        }, arrays

    @classmethod
    def from_state(
        cls, meta: dict[str, Any], arrays: dict[str, Array], prefix: str, d: int
    ) -> DuplicateStage:
        probes = Probes.from_state(meta["probes"], arrays, prefix + "probes/", d)
        pairs = [(int(a), int(b)) for a, b in meta["pairs"]]
        edges = [Edge.from_list(e) for e in meta["edges"]]
        if len(pairs) != len(edges):
            raise ValueError(f"{prefix}: {len(pairs)} pairs but {len(edges)} tests")
        return cls(probes, pairs, edges)


@dataclass
class Backoff:
    """Which option pairs were found apart, and when to test them again.

    ``retest[pair]`` = (round at which it may be tested again, its current wait); ``valleys[pair]`` = the two
    means (lower id first) when the last test found a valley.
    """

    round: int = 0
    retest: dict[tuple[int, int], tuple[int, int]] = field(default_factory=dict)
    valleys: dict[tuple[int, int], tuple[Array, Array]] = field(default_factory=dict)

    @staticmethod
    def key(a: int, b: int) -> tuple[int, int]:
        return (min(a, b), max(a, b))

    def waiting(self, key: tuple[int, int]) -> bool:
        """Whether the pair's back-off has not expired yet."""
        entry = self.retest.get(key)
        return entry is not None and entry[0] > self.round

    def apart(self, key: tuple[int, int], xa: Array, xb: Array) -> None:
        """The pair was found apart (``xa``, ``xb``: the means of ids key[0], key[1]): wait twice as long."""
        wait = 2 * self.retest.get(key, (0, 1))[1]
        self.retest[key] = (self.round + wait, wait)
        self.valleys[key] = (np.array(xa, dtype=float), np.array(xb, dtype=float))

    def moved(self, key: tuple[int, int], za: Array, zb: Array, whiten: Any) -> bool:
        """Whether either mean (whitened now: za, zb) moved by more than a tenth of their distance since the
        pair was found apart (True if it never was)."""
        if key not in self.valleys:
            return True
        xa, xb = self.valleys[key]
        ya, yb = whiten(np.array([xa, xb]))
        return bool(max(np.linalg.norm(za - ya), np.linalg.norm(zb - yb)) > 0.1 * np.linalg.norm(yb - ya))

    def forget(self, ids: set[int]) -> None:
        """Drop every record of pairs with a deleted option."""
        self.retest = {k: v for k, v in self.retest.items() if not (set(k) & ids)}
        self.valleys = {k: v for k, v in self.valleys.items() if not (set(k) & ids)}

    def joined(self, key: tuple[int, int]) -> None:
        self.retest.pop(key, None)
        self.valleys.pop(key, None)

    def to_state(self, prefix: str, d: int) -> tuple[dict[str, Any], dict[str, Array]]:
        meta = {"round": self.round, "retest": [[a, b, r, w] for (a, b), (r, w) in self.retest.items()]}
        pairs = np.array(list(self.valleys), dtype=np.int64).reshape(-1, 2)
        means = np.array(list(self.valleys.values()), dtype=float).reshape(-1, 2, d)
        return meta, {prefix + "valley_pairs": pairs, prefix + "valley_means": means}

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, Array], prefix: str, d: int) -> Backoff:
        pairs, means = arrays[prefix + "valley_pairs"], arrays[prefix + "valley_means"]
        if np.asarray(means).shape != (len(pairs), 2, d):
            raise ValueError(
                f"{prefix}valley_means has shape {np.shape(means)}, expected {(len(pairs), 2, d)}"
            )
        return cls(
            int(meta["round"]),
            {(int(a), int(b)): (int(r), int(w)) for a, b, r, w in meta["retest"]},
            {(int(a), int(b)): (m[0].copy(), m[1].copy()) for (a, b), m in zip(pairs, means, strict=True)},
        )
