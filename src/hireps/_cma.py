r"""One generation of active CMA-ES (Hansen, "The CMA Evolution Strategy: A Tutorial", 2016), in functions.

`hireps.VersatileHiREPS` runs one such search per option, on that option's own samples only; this module holds
the state of one search and its update, nothing else.

Notation (Hansen 2016, Table 1 and Eqs. 30–47):

=================  ==========================================================================================
``m``              mean of the search distribution :math:`\mathcal N(m, \sigma^2 C)`
``sigma``          step size :math:`\sigma`
``cov``            covariance shape :math:`C`, kept with its eigendecomposition :math:`C = B D^2 B^\top`
``p_sigma, p_c``   evolution paths for the step size and the rank-one update
``weights``        recombination weights :math:`w_i`, positive for the best μ, negative (active) for the rest
``mu_eff``         variance-effective selection mass :math:`(\sum_{i\le\mu} w_i)^2 / \sum_{i\le\mu} w_i^2`
=================  ==========================================================================================

Rewards are *maximised*: the best sample is the one with the largest reward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CMAParams:
    """Hansen's (2016) strategy parameters for dimension ``d``, population ``lam`` and covariance learning
    rate factor ``alpha_cov`` (his default 2; c₁ and c_μ are proportional to it), with c₁ + c_μ scaled down
    to at most ``max_rate`` (Hansen: 1)."""

    d: int
    lam: int
    weights: Array
    mu: int
    mu_eff: float
    c_sigma: float
    d_sigma: float
    c_c: float
    c_1: float
    c_mu: float
    chi_n: float

    @classmethod
    def default(cls, d: int, lam: int, alpha_cov: float = 2.0, max_rate: float = 1.0) -> CMAParams:
        if lam < 2:
            raise ValueError(f"a CMA-ES generation needs at least 2 samples, got {lam}")
        raw = np.log((lam + 1) / 2) - np.log(np.arange(1, lam + 1))
        mu = int(np.sum(raw > 0))
        positive = raw[:mu] / raw[:mu].sum()
        mu_eff = 1.0 / float(np.sum(positive**2))
        negative = raw[mu:]
        mu_eff_neg = float(negative.sum() ** 2 / np.sum(negative**2)) if len(negative) else 0.0
        c_sigma = (mu_eff + 2) / (d + mu_eff + 5)
        d_sigma = 1 + 2 * max(0.0, np.sqrt((mu_eff - 1) / (d + 1)) - 1) + c_sigma
        c_c = (4 + mu_eff / d) / (d + 4 + 2 * mu_eff / d)
        c_1 = alpha_cov / ((d + 1.3) ** 2 + mu_eff)
        c_mu = min(1 - c_1, alpha_cov * (mu_eff - 2 + 1 / mu_eff) / ((d + 2) ** 2 + alpha_cov * mu_eff / 2))
        if c_1 + c_mu > max_rate:  # a larger α_cov saturates in few dimensions: keep c₁ + c_μ bounded
            c_1, c_mu = c_1 * max_rate / (c_1 + c_mu), c_mu * max_rate / (c_1 + c_mu)
        # Eq. (53): scale the negative weights so that C stays positive definite and the active update does
        # not remove more variance than the positive one adds.
        alpha = min(1 + c_1 / c_mu, 1 + 2 * mu_eff_neg / (mu_eff + 2), (1 - c_1 - c_mu) / (d * c_mu))
        scaled_negative = alpha * negative / np.abs(negative).sum() if len(negative) else negative
        chi_n = np.sqrt(d) * (1 - 1 / (4 * d) + 1 / (21 * d**2))  # E‖N(0, I)‖
        return cls(
            d,
            lam,
            np.concatenate([positive, scaled_negative]),
            mu,
            mu_eff,
            c_sigma,
            d_sigma,
            c_c,
            c_1,
            c_mu,
            chi_n,
        )


@dataclass
class CMAState:
    """The search distribution of one option and its CMA-ES paths (mutable: `generation` updates it)."""

    mean: Array
    sigma: float
    cov: Array
    p_sigma: Array
    p_c: Array
    generations: int = 0

    @classmethod
    def start(cls, mean: Array, sigma: float) -> CMAState:
        d = len(mean)
        return cls(np.array(mean, dtype=float), float(sigma), np.eye(d), np.zeros(d), np.zeros(d))

    def eig(self) -> tuple[Array, Array]:
        """(B, D): :math:`C = B \\operatorname{diag}(D^2) B^\\top`."""
        values, vectors = np.linalg.eigh(self.cov)
        return vectors, np.sqrt(np.maximum(values, 0.0))

    def search_cov(self) -> Array:
        """:math:`\\sigma^2 C`, the option's covariance."""
        return self.sigma**2 * self.cov

    def sample(self, n: int, rng: np.random.Generator) -> Array:
        """n draws from :math:`\\mathcal N(m, \\sigma^2 C)`, shape (n, d)."""
        b, dd = self.eig()
        z = rng.standard_normal((n, len(self.mean)))
        return self.mean + self.sigma * (z * dd) @ b.T

    def max_std(self) -> float:
        """Largest standard deviation of the search distribution, :math:`\\sigma\\sqrt{\\lambda_{max}(C)}`."""
        return self.sigma * float(np.sqrt(np.linalg.eigvalsh(self.cov)[-1]))


def generation(
    state: CMAState,
    x: Array,
    rewards: Array,
    p: CMAParams,
    max_std: float,
    min_std: float = 0.0,
    fresh: NDArray[np.bool_] | None = None,
) -> None:
    """One active CMA-ES generation on the λ = ``p.lam`` samples ``x`` (λ, d) with ``rewards`` (λ,), in place.

    ``max_std`` caps :math:`\\sigma\\sqrt{\\lambda_{max}(C)}` (an option never grows broader than that);
    ``min_std`` is its floor (σ would otherwise shrink to underflow on a kink, e.g. an optimum on a bound).
    ``fresh`` (with samples reused from the last generation: True for the samples drawn for this one): the
    step-size path is fed by the fresh samples alone, ranked among themselves — a reused sample that was
    selected last time lies near the new mean, and ranked again it shortens the path, shrinking σ early.
    """
    if x.shape != (p.lam, p.d) or rewards.shape != (p.lam,):
        raise ValueError(f"a generation needs {p.lam} samples of dimension {p.d}, got {x.shape}")
    b, dd = state.eig()
    dd = np.maximum(dd, 1e-7 * dd.max())  # condition number of C at most 1e14
    c_inv_sqrt = (b / dd) @ b.T
    order = np.argsort(-rewards, kind="stable")  # best first
    y = (x[order] - state.mean) / state.sigma  # (λ, d)
    w = p.weights
    y_w = w[: p.mu] @ y[: p.mu]
    old_mean = state.mean
    state.mean = state.mean + state.sigma * y_w  # Eq. (41), c_m = 1

    # Step-size path and cumulative step-size adaptation, Eqs. (43) and (44).
    kept = (1 - p.c_sigma) * state.p_sigma
    path = kept + np.sqrt(p.c_sigma * (2 - p.c_sigma) * p.mu_eff) * (c_inv_sqrt @ y_w)  # every sample's
    state.p_sigma = path
    if fresh is not None and 2 <= int(np.sum(fresh)) < len(fresh):
        ranked = np.argsort(-rewards[fresh], kind="stable")
        raw = np.log((len(ranked) + 1) / 2) - np.log(np.arange(1, len(ranked) + 1))
        w_fresh = raw[raw > 0] / raw[raw > 0].sum()
        step = w_fresh @ ((x[fresh][ranked[: len(w_fresh)]] - old_mean) / state.sigma)
        mu_eff = 1.0 / float(np.sum(w_fresh**2))
        state.p_sigma = kept + np.sqrt(p.c_sigma * (2 - p.c_sigma) * mu_eff) * (c_inv_sqrt @ step)
    g = state.generations + 1
    norm_ps = float(np.linalg.norm(state.p_sigma))
    # the stall indicator of the rank-one update follows every sample's path
    h_sigma = (
        float(np.linalg.norm(path)) / np.sqrt(1 - (1 - p.c_sigma) ** (2 * g))
        < (1.4 + 2 / (p.d + 1)) * p.chi_n
    )

    # Rank-one path and the active covariance update, Eqs. (45)–(47).
    state.p_c = (1 - p.c_c) * state.p_c + h_sigma * np.sqrt(p.c_c * (2 - p.c_c) * p.mu_eff) * y_w
    w_cov = w.copy()
    negative = w < 0
    if np.any(negative):
        mahal = np.sum((y[negative] @ c_inv_sqrt.T) ** 2, axis=1)
        w_cov[negative] *= p.d / np.maximum(mahal, 1e-300)
    delta_h = (1 - h_sigma) * p.c_c * (2 - p.c_c)
    cov = (
        (1 + p.c_1 * delta_h - p.c_1 - p.c_mu * float(w.sum())) * state.cov
        + p.c_1 * np.outer(state.p_c, state.p_c)
        + p.c_mu * (y.T * w_cov) @ y
    )
    cov = (cov + cov.T) / 2
    values, vectors = np.linalg.eigh(cov)
    if np.all(np.isfinite(values)) and values[-1] > 0:
        if values[0] < 1e-14 * values[-1]:  # keep C positive definite with condition number <= 1e14
            cov = (vectors * np.maximum(values, 1e-14 * values[-1])) @ vectors.T
        state.cov = cov
    # else: the active update removed all variance (possible in 1-D); C stays as it was
    state.sigma *= float(np.exp(min(1.0, (p.c_sigma / p.d_sigma) * (norm_ps / p.chi_n - 1))))
    state.generations = g

    # Guard: the largest standard deviation stays in [min_std, max_std].
    top = state.max_std()
    if not np.isfinite(top) or top > max_std:
        state.sigma = max_std / float(np.sqrt(np.linalg.eigvalsh(state.cov)[-1]))
    elif top < min_std:
        state.sigma = min_std / float(np.sqrt(np.linalg.eigvalsh(state.cov)[-1]))
