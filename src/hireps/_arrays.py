"""Checks and conversions shared by the optimisers: generators, finite arrays, covariances, told rows."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["as_rng", "covariance", "finite", "told_rows"]

Array = NDArray[np.float64]


def as_rng(rng: int | np.random.Generator | np.random.SeedSequence | None) -> np.random.Generator:
    """``rng`` itself if it is a Generator, else a new one seeded with it."""
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def finite(name: str, x: ArrayLike, shape: tuple[int, ...]) -> Array:
    """A float copy of ``x`` (the caller's array is never touched); ``ValueError`` for another shape, NaN or
    inf, naming ``name``."""
    arr = np.array(x, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def covariance(init_cov: ArrayLike | None, d: int, name: str = "init_cov") -> Array:
    """A (d, d) symmetric positive definite covariance from a matrix, a diagonal, a scalar or None (I)."""
    if init_cov is None:
        return np.eye(d)
    cov = np.array(init_cov, dtype=float)
    if cov.ndim == 0:
        cov = cov * np.eye(d)
    elif cov.ndim == 1:
        cov = np.diag(cov)
    cov = finite(name, cov, (d, d))
    if not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-12 * np.abs(cov).max()):
        raise ValueError(f"{name} must be symmetric")
    if np.linalg.eigvalsh(cov).min() <= 0:
        raise ValueError(f"{name} must be positive definite")
    return cov


def told_rows(asked: Array, actions: ArrayLike, rewards: ArrayLike) -> tuple[Array, Array, list[int]]:
    """(actions, rewards, their rows in ``asked``) of a ``tell``: the told actions must be distinct rows of
    the last ask (any subset, any order), finite, with one finite reward each; ``ValueError`` otherwise."""
    a = np.array(actions, dtype=float)
    if a.ndim != 2 or a.shape[1] != asked.shape[1]:
        raise ValueError(f"actions must have shape (n, {asked.shape[1]}), got {a.shape}")
    r = finite("rewards", rewards, (len(a),))
    if not np.all(np.isfinite(a)):
        raise ValueError("actions contain NaN or inf")
    if a.shape == asked.shape and np.array_equal(a, asked):
        rows = list(range(len(a)))  # the common case: everything told back in the asked order
    else:
        index = {row.tobytes(): i for i, row in enumerate(asked)}
        rows = [index.get(row.tobytes(), -1) for row in a]
    if -1 in rows:
        raise ValueError(
            f"{rows.count(-1)} told action(s) were never asked (or were asked before the last update)"
        )
    if len(set(rows)) != len(rows):
        raise ValueError("the same asked action was told twice")
    return a, r, rows
