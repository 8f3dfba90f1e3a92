"""Contexts: checking them, a sample of their distribution, and the features of the options' value models."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["SAMPLE_SIZE", "Contexts"]

SAMPLE_SIZE = 256
"""Contexts kept as a sample of the context distribution (the first ones told)."""


@dataclass
class Contexts:
    """The context space of a contextual optimiser (``dim`` = 0: none).

    ``sample`` holds the first `SAMPLE_SIZE` contexts told (for averages over the context distribution and
    dominance checks); ``center`` c̄ is their mean when the first options start, fixed afterwards. An option's
    mean is m(s) = m + K (s − c̄) and its value model V(s) = ψ(s − c̄)ᵀβ with the features ψ of `features`.
    """

    dim: int
    sample: Array = field(default_factory=lambda: np.zeros((0, 0)))
    center: Array = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        if self.sample.shape != (len(self.sample), self.dim):
            self.sample = np.asarray(self.sample, dtype=float).reshape(-1, self.dim)
        if self.center.shape != (self.dim,):
            self.center = np.zeros(self.dim)

    @property
    def n_features(self) -> int:
        c = self.dim
        return 1 + c + c * (c + 1) // 2

    def check(self, contexts: ArrayLike | None, n: int | None = None) -> Array:
        """Contexts as an (n, dim) array; ``ValueError`` for a wrong shape, NaN or inf."""
        c = self.dim
        if not c:
            if contexts is None:
                return np.zeros((1 if n is None else n, 0))
            s = np.asarray(contexts, dtype=float)
            if s.ndim == 2 and s.shape[1] == 0:
                return np.zeros((len(s), 0))
            raise ValueError("VersatileHiREPS has no contexts (context_dim=0): do not pass contexts")
        if contexts is None:
            raise ValueError(f"this optimiser has context_dim={c}: pass contexts of shape (n, {c})")
        s = np.array(contexts, dtype=float)
        if s.ndim == 1 and c == 1:
            s = s[:, None]
        if s.ndim != 2 or s.shape[1] != c or len(s) == 0:
            raise ValueError(f"contexts must have shape (n, {c}), got {s.shape}")
        if not np.all(np.isfinite(s)):
            raise ValueError("contexts contain NaN or inf")
        if n is not None and n != len(s):
            raise ValueError(f"n={n} does not match {len(s)} contexts")
        return s

    def remember(self, s: Array) -> None:
        """Add told contexts to the sample until it is full."""
        if self.dim and len(self.sample) < SAMPLE_SIZE:
            self.sample = np.vstack([self.sample, s[: SAMPLE_SIZE - len(self.sample)]])

    def fix_center(self) -> None:
        """c̄ = the mean of the contexts seen (called once, when the first options start)."""
        if self.dim and len(self.sample):
            self.center = self.sample.mean(axis=0)

    def features(self, s: Array) -> Array:
        """ψ(u) of u = s − c̄: 1, u and the products u_i u_j (i ≤ j), shape (n, n_features)."""
        u = s - self.center
        iu = np.triu_indices(self.dim)
        quad = (u[:, :, None] * u[:, None, :])[:, iu[0], iu[1]]
        return np.hstack([np.ones((len(s), 1)), u, quad])

    def variance(self) -> float:
        """Total variance of the context sample (the gain regression's ridge is relative to it)."""
        if len(self.sample) < 2:
            return 0.0
        return float(np.trace(np.cov(self.sample.T).reshape(self.dim, self.dim)))

    def to_state(self) -> dict[str, Array]:
        return {"contexts/sample": self.sample, "contexts/center": self.center}

    @classmethod
    def from_state(cls, dim: int, arrays: dict[str, Array]) -> Contexts:
        sample = np.array(arrays.get("contexts/sample", np.zeros((0, dim))), dtype=float)
        if not sample.size:
            sample = sample.reshape(0, dim)
        if sample.ndim != 2 or sample.shape[1] != dim:
            raise ValueError(f"contexts/sample has shape {sample.shape}, expected (m, {dim})")
        center = np.array(arrays.get("contexts/center", np.zeros(dim)), dtype=float).reshape(-1)
        if center.shape != (dim,):
            raise ValueError(f"contexts/center has shape {center.shape}, expected ({dim},)")
        if not (np.all(np.isfinite(sample)) and np.all(np.isfinite(center))):
            raise ValueError("contexts/sample or contexts/center contains NaN or inf")
        return cls(dim, sample, center)
