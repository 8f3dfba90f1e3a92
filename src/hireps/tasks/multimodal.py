"""Multi-modal benchmark functions with known global optima (CEC 2013 niching competition).

The suite follows the definitions of the low-dimensional functions of

    X. Li, A. Engelbrecht, M. G. Epitropakis. *Benchmark Functions for CEC'2013 Special Session
    and Competition on Niching Methods for Multimodal Function Optimization.* Technical report,
    RMIT University, 2013.

as **maximisation** problems on a box ``lower <= x <= upper``:

===  ========================  =  =============  ======  ==============  ======  =======
key  name                      D  box            optima  f*              radius  budget
===  ========================  =  =============  ======  ==============  ======  =======
F1   five-uneven-peak trap     1  [0, 30]        2       200             0.01    50,000
F2   equal maxima              1  [0, 1]         5       1               0.01    50,000
F3   uneven decreasing maxima  1  [0, 1]         1       1 − 1.7e-7 (*)  0.01    50,000
F4   Himmelblau                2  [-6, 6]²       4       200             0.01    50,000
F5   six-hump camel back       2  [±1.9]×[±1.1]  2       1.0316…         0.5     50,000
F6   Shubert                   2  [-10, 10]²     18      186.7309…       0.5     200,000
F7   Vincent                   2  [0.25, 10]²    36      1               0.2     200,000
F10  modified Rastrigin        2  [0, 1]²        12      -2              0.01    200,000
===  ========================  =  =============  ======  ==============  ======  =======

Notes on the definitions
------------------------
* (*) F3: the Gaussian envelope peaks at x = 0.08 but the sine factor at x = 0.15^(4/3) ≈ 0.0797, so the
  true maximum is 1 − 1.7e-7, not the 1.0 the competition rounds it to. ``optimum_value`` is the
  true maximum (`_F3_OPTIMUM`), so that every optimum has value f* to 1e-8; the difference to the
  competition's 1.0 is far below its accuracy levels (1e-1 … 1e-5).
* F5: the competition's reference code (and the stated f* = 1.031628…) negate the classic camel
  back, f = −[(4 − 2.1x² + x⁴/3)x² + xy + (−4 + 4y²)y²]. A leading factor −4, as the formula is sometimes
  quoted, would give f* ≈ 4.127 and is not what the competition evaluates; this module uses −1.
* F6, F7: their optima are closer to each other than twice the niche radius (Shubert's come in
  pairs about 0.88 apart, with r = 0.5; Vincent's first two rows are about 0.29 apart, with r = 0.2),
  but every pair is farther apart than r, which is what the peak ratio needs.

Evaluation
----------
`MultimodalFunction.raw` is the function on points inside the box (it refuses points outside).
`MultimodalFunction.evaluate` extends it to all of R^D for unconstrained optimisers (CMA-ES, REPS):
``raw(clip(x)) − 1e3 ‖x − clip(x)‖₂``, so a point outside the box is always worse than its
projection onto it, and the global optima stay the same.

Peak ratio
----------
The competition's performance measure (`peak_ratio`): of a set of solutions, keep those within
``accuracy`` of f* in value, visit them from best to worst, and count one as a newly found global
optimum when no solution counted before lies within the niche radius r of it. The peak ratio is
that count (at most the number of global optima) divided by the number of global optima: 1.0
means every global optimum was found to the given accuracy.

The locations of the global optima (`MultimodalFunction.global_optima`) are computed numerically,
once per function and cached: local maxima of a fine grid over the box, refined by L-BFGS-B, then
validated (exactly ``n_optima`` distinct points, each within 1e-8 of f* in value).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

__all__ = ["SUITE", "MultimodalFunction", "found_optima", "get_function", "peak_ratio"]

Array = NDArray[np.float64]

_OUTSIDE_PENALTY = 1e3
"""Slope of `MultimodalFunction.evaluate` per unit of Euclidean distance outside the box."""

_OPTIMUM_TOLERANCE = 1e-8
"""How close in value to f* every computed global optimum must be."""


def _five_uneven_peak_trap(x: Array) -> Array:
    """F1 on points x (n, 1) in [0, 30]: piecewise linear, peaks 200 at x = 0 and x = 30."""
    t = x[:, 0]
    conditions = [t < 2.5, t < 5.0, t < 7.5, t < 12.5, t < 17.5, t < 22.5, t < 27.5]
    pieces = [
        80.0 * (2.5 - t),
        64.0 * (t - 2.5),
        64.0 * (7.5 - t),
        28.0 * (t - 7.5),
        28.0 * (17.5 - t),
        32.0 * (t - 17.5),
        32.0 * (27.5 - t),
    ]
    return np.select(conditions, pieces, default=80.0 * (t - 27.5))


def _equal_maxima(x: Array) -> Array:
    """F2 on points x (n, 1) in [0, 1]: sin⁶(5πx), peaks 1 at x = 0.1, 0.3, …, 0.9."""
    return np.sin(5.0 * np.pi * x[:, 0]) ** 6


def _uneven_decreasing_maxima(x: Array) -> Array:
    """F3 on points x (n, 1) in [0, 1]: a Gaussian envelope times sin⁶(5π(x^¾ − 0.05))."""
    t = x[:, 0]
    envelope = np.exp(-2.0 * math.log(2.0) * ((t - 0.08) / 0.854) ** 2)
    return envelope * np.sin(5.0 * np.pi * (t**0.75 - 0.05)) ** 6


def _himmelblau(x: Array) -> Array:
    """F4 on points x (n, 2): 200 − (x² + y − 11)² − (x + y² − 7)²."""
    u, v = x[:, 0], x[:, 1]
    return 200.0 - (u**2 + v - 11.0) ** 2 - (u + v**2 - 7.0) ** 2


def _six_hump_camel_back(x: Array) -> Array:
    """F5 on points x (n, 2): −[(4 − 2.1x² + x⁴/3)x² + xy + (−4 + 4y²)y²]."""
    u, v = x[:, 0], x[:, 1]
    u2, v2 = u**2, v**2
    return -((4.0 - 2.1 * u2 + u2**2 / 3.0) * u2 + u * v + (4.0 * v2 - 4.0) * v2)


_SHUBERT_J = np.arange(1.0, 6.0)


def _shubert(x: Array) -> Array:
    """F6 on points x (n, D): −∏ᵢ Σⱼ₌₁⁵ j cos((j + 1) xᵢ + j)."""
    j = _SHUBERT_J
    sums = np.sum(j * np.cos((j + 1.0) * x[:, :, None] + j), axis=2)  # (n, D)
    return -np.prod(sums, axis=1)


def _vincent(x: Array) -> Array:
    """F7 on points x (n, D), x > 0: (1/D) Σᵢ sin(10 log xᵢ)."""
    return np.mean(np.sin(10.0 * np.log(x)), axis=1)


_RASTRIGIN_K = np.array([3.0, 4.0])


def _modified_rastrigin(x: Array) -> Array:
    """F10 on points x (n, 2): −Σᵢ (10 + 9 cos(2π kᵢ xᵢ)), k = (3, 4)."""
    return -np.sum(10.0 + 9.0 * np.cos(2.0 * np.pi * _RASTRIGIN_K * x), axis=1)


_F3_OPTIMUM = 0.9999998284544728
"""The true maximum of F3 (the competition rounds it to 1.0); checked by `global_optima`."""


def _as_points(x: ArrayLike, dim: int, what: str = "x") -> Array:
    """``x`` as a finite float array of shape (n, dim), or ValueError."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{what} must have shape (n, {dim}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite (no NaN or inf)")
    return arr


@dataclass(frozen=True, eq=False)
class MultimodalFunction:
    """A box-constrained multi-modal maximisation problem with known global optima.

    Instances compare and hash by identity (the suite's members are singletons).

    Attributes
    ----------
    name : str
        Key and name, e.g. ``"F1 five-uneven-peak trap"``.
    dim : int
        Dimension D of the search space.
    lower, upper : ndarray, shape (dim,)
        The box (read-only arrays).
    n_optima : int
        Number of global optima.
    optimum_value : float
        Global maximum f*.
    radius : float
        Niche radius r of the peak ratio.
    budget : int
        The competition's evaluation budget.
    """

    name: str
    dim: int
    lower: Array
    upper: Array
    n_optima: int
    optimum_value: float
    radius: float
    budget: int
    function: Callable[[Array], Array] = field(repr=False)
    """The vectorised function on validated points (n, dim) -> (n,); use `raw` instead."""

    def __post_init__(self) -> None:
        lower = np.array(self.lower, dtype=np.float64).reshape(-1)
        upper = np.array(self.upper, dtype=np.float64).reshape(-1)
        if lower.shape != (self.dim,) or upper.shape != (self.dim,) or not np.all(lower < upper):
            raise ValueError(f"{self.name}: the box must be two ({self.dim},) arrays with lower < upper")
        lower.flags.writeable = False
        upper.flags.writeable = False
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    @property
    def key(self) -> str:
        """The short key, e.g. ``"F1"`` (the first word of `name`)."""
        return self.name.split()[0]

    def raw(self, x: ArrayLike) -> Array:
        """The function on points inside the box.

        Parameters
        ----------
        x : array_like, shape (n, dim)
            Points with ``lower <= x <= upper``.

        Returns
        -------
        ndarray, shape (n,)
            Function values (to be maximised).

        Raises
        ------
        ValueError
            On a wrong shape, a non-finite entry, or a point outside the box.
        """
        pts = _as_points(x, self.dim)
        if np.any(pts < self.lower) or np.any(pts > self.upper):
            raise ValueError(f"{self.name}: points must lie in the box; use evaluate() for any point")
        return np.asarray(self.function(pts), dtype=np.float64)

    def clip(self, x: ArrayLike) -> Array:
        """Project points onto the box.

        Parameters
        ----------
        x : array_like, shape (n, dim)

        Returns
        -------
        ndarray, shape (n, dim)
            ``min(max(x, lower), upper)`` componentwise.
        """
        return np.clip(_as_points(x, self.dim), self.lower, self.upper)

    def evaluate(self, x: ArrayLike) -> Array:
        """The function extended to all of R^D, for unconstrained optimisers.

        ``raw(clip(x)) − 1e3 ‖x − clip(x)‖₂``: equal to `raw` inside the box, and outside it
        strictly worse than at the projection onto the box.

        Parameters
        ----------
        x : array_like, shape (n, dim)
            Any finite points.

        Returns
        -------
        ndarray, shape (n,)
        """
        pts = _as_points(x, self.dim)
        inside = np.clip(pts, self.lower, self.upper)
        outside = np.linalg.norm(pts - inside, axis=1)
        return np.asarray(self.function(inside), dtype=np.float64) - _OUTSIDE_PENALTY * outside

    def init_mean(self) -> Array:
        """The centre of the box, shape (dim,): a neutral initial search mean."""
        return 0.5 * (self.lower + self.upper)

    def init_cov(self) -> Array:
        """A broad initial search covariance, shape (dim, dim): ``diag(((upper − lower) / 2)²)``."""
        return np.diag((0.5 * (self.upper - self.lower)) ** 2)

    def global_optima(self) -> Array:
        """The locations of the global optima, computed numerically once and cached.

        Returns
        -------
        ndarray, shape (n_optima, dim)
            A fresh copy, sorted lexicographically. Each row has `raw` value within 1e-8 of
            `optimum_value`.

        Raises
        ------
        RuntimeError
            If the numerical search does not find exactly `n_optima` optima (a bug).
        """
        return _global_optima(self).copy()


_GRID_POINTS = {1: 20001, 2: 801}
"""Grid points per axis of the search for optima, by dimension."""


@functools.cache
def _global_optima(fn: MultimodalFunction) -> Array:
    """Global optima of ``fn`` (n_optima, dim): grid local maxima refined by L-BFGS-B, validated."""
    axes = [np.linspace(lo, hi, _GRID_POINTS[fn.dim]) for lo, hi in zip(fn.lower, fn.upper, strict=True)]
    mesh = np.meshgrid(*axes, indexing="ij")
    grid = np.stack([m.reshape(-1) for m in mesh], axis=1)
    values = fn.raw(grid).reshape(mesh[0].shape)

    # Local maxima of the grid (ties included): no neighbour, diagonals too, is strictly higher.
    padded = np.pad(values, 1, constant_values=-np.inf)
    is_max = np.ones(values.shape, dtype=bool)
    for shift in np.ndindex(*(3,) * fn.dim):
        window = tuple(slice(int(shift[i]), int(shift[i]) + values.shape[i]) for i in range(fn.dim))
        is_max &= values >= padded[window]
    # Refine the promising ones: within 5% of the grid's value range of f*.
    threshold = fn.optimum_value - 0.05 * (fn.optimum_value - float(values.min()))
    starts = grid[(is_max & (values >= threshold)).reshape(-1)]

    bounds = list(zip(fn.lower, fn.upper, strict=True))

    def negative(z: Array) -> float:
        return -float(fn.function(np.clip(z, fn.lower, fn.upper)[None, :])[0])

    found: list[Array] = []
    for start in starts:
        result = minimize(
            negative, start, method="L-BFGS-B", bounds=bounds, options={"ftol": 1e-15, "gtol": 1e-12}
        )
        best = np.clip(result.x, fn.lower, fn.upper)
        if negative(best) > negative(start):  # keep the start when it is better (kinks, bounds)
            best = start
        if fn.optimum_value - (-negative(best)) <= _OPTIMUM_TOLERANCE:
            found.append(best)

    # Merge refinements of the same optimum (grid ties, neighbouring starts).
    distinct: list[Array] = []
    for point in found:
        if all(np.linalg.norm(point - q) > 1e-6 for q in distinct):
            distinct.append(point)
    optima = np.array(distinct, dtype=np.float64).reshape(-1, fn.dim)
    optima = optima[
        np.lexsort(np.round(optima, 6).T[::-1])
    ]  # rounded: ties in one coordinate sort by the next

    gaps = fn.optimum_value - fn.raw(optima)
    if optima.shape[0] != fn.n_optima or np.any(np.abs(gaps) > _OPTIMUM_TOLERANCE):
        raise RuntimeError(
            f"{fn.name}: found {optima.shape[0]} global optima, expected {fn.n_optima} "
            f"(largest value gap {np.max(np.abs(gaps), initial=0.0):.3g})"
        )
    optima.flags.writeable = False
    return optima


def _make(
    name: str,
    lower: list[float],
    upper: list[float],
    n_optima: int,
    optimum_value: float,
    radius: float,
    budget: int,
    function: Callable[[Array], Array],
) -> MultimodalFunction:
    return MultimodalFunction(
        name=name,
        dim=len(lower),
        lower=np.array(lower),
        upper=np.array(upper),
        n_optima=n_optima,
        optimum_value=optimum_value,
        radius=radius,
        budget=budget,
        function=function,
    )


SUITE: tuple[MultimodalFunction, ...] = (
    _make("F1 five-uneven-peak trap", [0.0], [30.0], 2, 200.0, 0.01, 50_000, _five_uneven_peak_trap),
    _make("F2 equal maxima", [0.0], [1.0], 5, 1.0, 0.01, 50_000, _equal_maxima),
    _make(
        "F3 uneven decreasing maxima", [0.0], [1.0], 1, _F3_OPTIMUM, 0.01, 50_000, _uneven_decreasing_maxima
    ),
    _make("F4 Himmelblau", [-6.0, -6.0], [6.0, 6.0], 4, 200.0, 0.01, 50_000, _himmelblau),
    _make(
        "F5 six-hump camel back",
        [-1.9, -1.1],
        [1.9, 1.1],
        2,
        1.031628453489877,
        0.5,
        50_000,
        _six_hump_camel_back,
    ),
    _make("F6 Shubert", [-10.0, -10.0], [10.0, 10.0], 18, 186.7309088310240, 0.5, 200_000, _shubert),
    _make("F7 Vincent", [0.25, 0.25], [10.0, 10.0], 36, 1.0, 0.2, 200_000, _vincent),
    _make("F10 modified Rastrigin", [0.0, 0.0], [1.0, 1.0], 12, -2.0, 0.01, 200_000, _modified_rastrigin),
)
"""The suite: F1–F7 and F10 of the CEC 2013 niching competition, in that order."""

_BY_KEY = {fn.key: fn for fn in SUITE}


def get_function(key: str) -> MultimodalFunction:
    """The suite's function with the given key.

    Parameters
    ----------
    key : str
        One of ``"F1"`` … ``"F7"``, ``"F10"``.

    Raises
    ------
    ValueError
        For any other key.
    """
    try:
        return _BY_KEY[key]
    except (KeyError, TypeError):
        raise ValueError(f"unknown function {key!r}; expected one of {', '.join(_BY_KEY)}") from None


def found_optima(fn: MultimodalFunction, solutions: ArrayLike, accuracy: float) -> int:
    """How many global optima a set of solutions finds (the count behind `peak_ratio`).

    Solutions are clipped to the box; those with ``f* − raw(x) <= accuracy`` are visited from the
    highest value to the lowest, and one counts as a newly found optimum when no solution counted
    before lies within ``fn.radius`` (Euclidean distance) of it.

    Parameters
    ----------
    fn : MultimodalFunction
    solutions : array_like, shape (n, dim)
        Finite points; n may be 0.
    accuracy : float
        Non-negative tolerance in value.

    Returns
    -------
    int
        The count, at most ``fn.n_optima``.

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite entry, or a negative or non-finite accuracy.
    """
    if not (math.isfinite(accuracy) and accuracy >= 0.0):
        raise ValueError(f"accuracy must be finite and non-negative, got {accuracy}")
    pts = fn.clip(solutions)
    if pts.shape[0] == 0:
        return 0
    values = fn.raw(pts)
    good = fn.optimum_value - values <= accuracy
    candidates = pts[good][np.argsort(-values[good], kind="stable")]
    seeds = np.empty((0, fn.dim))
    for point in candidates:
        if seeds.shape[0] == fn.n_optima:
            break
        if not np.any(np.linalg.norm(seeds - point, axis=1) <= fn.radius):
            seeds = np.vstack([seeds, point])
    return int(seeds.shape[0])


def peak_ratio(fn: MultimodalFunction, solutions: ArrayLike, accuracy: float) -> float:
    """The CEC 2013 peak ratio: the fraction of global optima that a set of solutions finds.

    Parameters
    ----------
    fn : MultimodalFunction
    solutions : array_like, shape (n, dim)
        Finite points (clipped to the box); n may be 0.
    accuracy : float
        Non-negative tolerance in value: a solution counts only if ``f* − raw(x) <= accuracy``.

    Returns
    -------
    float
        ``found_optima(fn, solutions, accuracy) / fn.n_optima``, in [0, 1].

    Raises
    ------
    ValueError
        As `found_optima`.
    """
    return found_optima(fn, solutions, accuracy) / fn.n_optima
