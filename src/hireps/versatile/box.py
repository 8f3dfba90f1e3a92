"""The search box: bounds that every asked row respects, by reflection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

__all__ = ["Box"]


@dataclass(frozen=True)
class Box:
    """``lower <= x <= upper`` per coordinate (either may be infinite).

    A point outside is brought in by **reflection** at the bounds (periodically, so any point maps inside):
    a CMA-ES sample that would leave the box is mirrored back, and the mirrored point is the one evaluated
    and learnt from. Unlike clipping, reflection puts no probability mass exactly on a bound and keeps the
    samples' spread; an optimum on a bound is still approached, from inside.
    """

    lower: Array
    upper: Array

    @classmethod
    def of(cls, bounds: ArrayLike | None, d: int) -> Box | None:
        """A box from ``(lower, upper)`` (scalars or length-d arrays), or None for no bounds."""
        if bounds is None:
            return None
        try:
            lower, upper = list(bounds)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ValueError(
                "bounds must be a pair (lower, upper) of scalars or arrays of length d"
            ) from None
        lo = np.broadcast_to(np.asarray(lower, dtype=float), (d,)).copy()
        hi = np.broadcast_to(np.asarray(upper, dtype=float), (d,)).copy()
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
            raise ValueError("bounds contain NaN")
        if not np.all(lo < hi):
            raise ValueError("bounds must have lower < upper in every coordinate")
        return cls(lo, hi)

    def contains(self, x: Array) -> NDArray[np.bool_]:
        """Whether each row of ``x`` (n, d) lies in the box."""
        return np.asarray(np.all((x >= self.lower) & (x <= self.upper), axis=-1))

    def reflect(self, x: Array) -> Array:
        """Rows of ``x`` mirrored into the box (points inside are returned unchanged, bit for bit)."""
        out = np.array(x, dtype=float)
        for j in range(out.shape[-1]):
            lo, hi = self.lower[j], self.upper[j]
            col = out[..., j]
            outside = (col < lo) | (col > hi)
            if not np.any(outside):
                continue
            if np.isfinite(lo) and np.isfinite(hi):
                width = hi - lo
                u = np.mod(col[outside] - lo, 2 * width)
                col[outside] = lo + np.where(u > width, 2 * width - u, u)
            elif np.isfinite(lo):
                col[outside] = 2 * lo - col[outside]
            else:
                col[outside] = 2 * hi - col[outside]
            col[:] = np.clip(col, lo, hi)  # the last ulp of lo + (2w - u) could land past hi
        return out

    def width(self) -> Array:
        return self.upper - self.lower
