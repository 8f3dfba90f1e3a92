"""Small numerical kernels shared by the core modules."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

EXP_CUTOFF = -700.0
"""Exponents below this are treated as −∞ by :func:`exp_nonpositive`: such a term is < 1e-304 of the
largest one, far below double precision, and computing it would take libm's underflow path, which is 10–100×
slower than a normal ``exp`` (subnormal results)."""


def exp_nonpositive(d: Array) -> Array:
    """exp(d) for d ≤ 0 (shifted by a maximum), with terms below ``EXP_CUTOFF`` set exactly to 0."""
    return np.exp(np.maximum(d, EXP_CUTOFF)) * (d > EXP_CUTOFF)


def logsumexp(a: Array, axis: int | None = None, keepdims: bool = False) -> Array:
    """log Σ exp(a) along ``axis``, safe from overflow; rows that are all −inf give −inf.

    The same number as ``scipy.special.logsumexp`` to double precision, without its input handling, which
    costs more than the sum itself on the small arrays of an update.
    """
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(exp_nonpositive(a - m), axis=axis, keepdims=True)) + m
    return out if keepdims else np.squeeze(out, axis=axis)
