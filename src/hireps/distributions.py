r"""The hierarchical policy :math:`\pi(a|s)=\sum_o\pi(a|s,o)\pi(o|s)` and its weighted maximum likelihood.

Notation (paper → code)
-----------------------
==============================  =====================  ==========================================
paper                           code                   shape
==============================  =====================  ==========================================
:math:`\pi(o|s)`                ``GaussianGating``     prior × Gaussian over contexts per option
:math:`p(o)`                    ``priors``             (n_options,)
:math:`\pi(a|s,o)`              ``LinearGaussian``     :math:`\mathcal N(a\,|\,K_o s + k_o, \Sigma_o)`
:math:`K_o, k_o, \Sigma_o`      ``gains, offsets,      (n_options, action_dim, context_dim),
                                covs``                 (n_options, action_dim), (n_options, d, d)
:math:`w(s_i,a_i,o)`            ``weights``            (n_options, n_samples), Eq. (7)
==============================  =====================  ==========================================

Weighted maximum likelihood (Eq. 7) splits into one weighted linear regression per option for
:math:`\pi(a|s,o)` and, for the gating, the weighted joint model :math:`p(o)\,\mathcal N(s|\mu_o,\Sigma^s_o)`
whose Bayes posterior is :math:`\pi(o|s)`. Every fitted covariance is made symmetric and given a small ridge
(``COV_JITTER`` × its mean variance + an absolute floor) so that it is positive definite; a non-finite fit
raises instead of propagating.

All objects are immutable: an update builds a new policy, so old sampling distributions can be kept as they
were for importance sampling.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dtrtri

from ._format import float_array
from ._numerics import logsumexp

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

COV_JITTER = 1e-9
"""Relative ridge added to every fitted covariance: jitter × mean of its diagonal."""

LOG_2PI = float(np.log(2.0 * np.pi))


def regularize_cov(covs: Array, floor: float | Array) -> Array:
    """Symmetrise a stack of covariances (..., d, d) and add ``COV_JITTER × mean variance + floor`` to
    the diagonal."""
    covs = 0.5 * (covs + np.swapaxes(covs, -1, -2))
    d = covs.shape[-1]
    mean_var = np.trace(covs, axis1=-2, axis2=-1) / d
    ridge = COV_JITTER * np.abs(mean_var) + floor
    return covs + np.asarray(ridge)[..., None, None] * np.eye(d)


@dataclass(frozen=True)
class _GaussianFactors:
    """Cholesky factor of a stack of covariances: inverse factor and log-determinant."""

    inv_chol: Array  # (k, d, d), L⁻¹ with L Lᵀ = Σ
    chol: Array  # (k, d, d)
    log_det: Array  # (k,)

    @classmethod
    def of(cls, covs: Array, what: str) -> _GaussianFactors:
        if not np.all(np.isfinite(covs)):
            raise ValueError(f"{what}: covariance is not finite")
        try:
            chol = np.asarray(np.linalg.cholesky(covs), dtype=np.float64)
        except np.linalg.LinAlgError as exc:
            raise ValueError(f"{what}: covariance is not positive definite") from exc
        diag = np.diagonal(chol, axis1=-2, axis2=-1)
        log_det = 2.0 * np.sum(np.log(diag), axis=-1)
        inv_chol = np.empty_like(chol)
        for k, lower in enumerate(chol):  # LAPACK's triangular inverse: 5× faster than a general inverse
            inv_chol[k], info = dtrtri(lower, lower=1)
            if info != 0:
                raise ValueError(f"{what}: covariance is not positive definite")
        return cls(inv_chol=inv_chol, chol=chol, log_det=log_det)


def _gaussian_log_density(x: Array, means: Array, factors: _GaussianFactors) -> Array:
    """log N(x_i | μ_ki, Σ_k), shape (k, n), for points ``x`` (n, d) and means (k, d) or (k, d, n).

    Works in the (k, d, n) layout so that each whitening product L_k⁻¹(x − μ) is one contiguous matrix
    product (numpy hands a stack of contiguous matrices to BLAS; a transposed view takes a slow loop).
    """
    d = x.shape[1]
    xt = np.ascontiguousarray(x.T)  # (d, n)
    if means.ndim == 2:  # one mean per option: L⁻¹x − L⁻¹μ
        z = factors.inv_chol @ xt - factors.inv_chol @ means[:, :, None]
    else:
        z = factors.inv_chol @ (xt[None] - means)
    return -0.5 * (np.einsum("kdn,kdn->kn", z, z) + factors.log_det[:, None] + d * LOG_2PI)


@dataclass(frozen=True)
class LinearGaussian:
    """Option policies :math:`\\pi(a|s,o)=\\mathcal N(a\\,|\\,K_o s+k_o,\\Sigma_o)`, one per option.

    Parameters
    ----------
    gains : array, shape (n_options, action_dim, context_dim)
    offsets : array, shape (n_options, action_dim)
    covs : array, shape (n_options, action_dim, action_dim)
    """

    gains: Array
    offsets: Array
    covs: Array
    _factors: _GaussianFactors = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_factors", _GaussianFactors.of(self.covs, "option policy"))

    def means(self, contexts: Array) -> Array:
        """Option means :math:`K_o s + k_o`, shape (n_contexts, n_options, action_dim)."""
        means_t = self._means_t(contexts)
        if means_t.ndim == 2:
            return np.broadcast_to(means_t, (len(contexts), *means_t.shape)).copy()
        return np.moveaxis(means_t, 2, 0)

    def _means_t(self, contexts: Array) -> Array:
        """Means laid out (n_options, action_dim, n_contexts); (n_options, action_dim) without contexts."""
        if contexts.shape[1] == 0:
            return self.offsets
        return self.gains @ contexts.T + self.offsets[:, :, None]

    def log_prob(self, actions: Array, contexts: Array) -> Array:
        """:math:`\\log\\pi(a_i|s_i,o)`, shape (n_samples, n_options)."""
        return _gaussian_log_density(actions, self._means_t(contexts), self._factors).T

    def sample(self, options: IntArray, contexts: Array, rng: np.random.Generator) -> Array:
        """One action per row from the option given in ``options``; shape (n, action_dim)."""
        n, d = len(options), self.offsets.shape[1]
        mean = np.einsum("ndc,nc->nd", self.gains[options], contexts) + self.offsets[options]
        noise = rng.standard_normal((n, d))
        return mean + np.einsum("nde,ne->nd", self._factors.chol[options], noise)

    def select(self, keep: IntArray) -> LinearGaussian:
        return LinearGaussian(self.gains[keep], self.offsets[keep], self.covs[keep])


@dataclass(frozen=True)
class GaussianGating:
    """Gating :math:`\\pi(o|s)\\propto p(o)\\,\\mathcal N(s|\\mu_o,\\Sigma^s_o)`; without contexts just p(o).

    Parameters
    ----------
    priors : array, shape (n_options,)
        :math:`p(o)`, summing to one.
    context_means : array, shape (n_options, context_dim)
    context_covs : array, shape (n_options, context_dim, context_dim)
    """

    priors: Array
    context_means: Array
    context_covs: Array
    _factors: _GaussianFactors | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        has_context = self.context_means.shape[1] > 0
        factors = _GaussianFactors.of(self.context_covs, "gating") if has_context else None
        object.__setattr__(self, "_factors", factors)

    def log_probs(self, contexts: Array) -> Array:
        """:math:`\\log\\pi(o|s_i)`, shape (n_contexts, n_options); rows sum to one."""
        with np.errstate(divide="ignore"):
            log_prior = np.log(self.priors)
        if self._factors is None:
            return np.broadcast_to(log_prior, (len(contexts), len(self.priors))).copy()
        log_density = _gaussian_log_density(contexts, self.context_means, self._factors)
        log_joint = log_prior[None] + log_density.T
        return log_joint - logsumexp(log_joint, axis=1, keepdims=True)

    def select(self, keep: IntArray) -> GaussianGating:
        priors = self.priors[keep]
        return GaussianGating(priors / priors.sum(), self.context_means[keep], self.context_covs[keep])


@dataclass(frozen=True)
class HierarchicalPolicy:
    """:math:`\\pi(a|s)=\\sum_o\\pi(a|s,o)\\pi(o|s)`: a Gaussian gating over linear-Gaussian options."""

    gating: GaussianGating
    options: LinearGaussian

    @property
    def n_options(self) -> int:
        return len(self.gating.priors)

    @property
    def action_dim(self) -> int:
        return int(self.options.offsets.shape[1])

    @property
    def context_dim(self) -> int:
        return int(self.options.gains.shape[2])

    @property
    def priors_(self) -> Array:
        """:math:`p(o)`, shape (n_options,)."""
        return self.gating.priors

    @property
    def means_(self) -> Array:
        """Option means, shape (n_options, action_dim); only without contexts."""
        if self.context_dim:
            raise AttributeError("means_ exists only for context_dim == 0; use option_means(contexts)")
        return self.options.offsets

    @property
    def covs_(self) -> Array:
        """Option covariances :math:`\\Sigma_o`, shape (n_options, action_dim, action_dim)."""
        return self.options.covs

    def _contexts(self, contexts: Array | None, n: int | None = None) -> Array:
        if contexts is None:
            if self.context_dim:
                raise ValueError(f"this policy needs contexts of shape (n, {self.context_dim})")
            return np.zeros((n if n is not None else 1, 0))
        s = np.asarray(contexts, dtype=float)
        if s.ndim != 2 or s.shape[1] != self.context_dim:
            raise ValueError(f"contexts must have shape (n, {self.context_dim}), got {s.shape}")
        return s

    def option_means(self, contexts: Array | None = None) -> Array:
        """Shape (n_contexts, n_options, action_dim); without contexts, n_contexts = 1."""
        return self.options.means(self._contexts(contexts))

    def log_gating(self, contexts: Array, floor: float = 0.0) -> Array:
        """log of the gating mixed with the uniform distribution, :math:`(1-\\lambda)\\pi(o|s)+\\lambda/O`."""
        log_g = self.gating.log_probs(contexts)
        if floor <= 0.0:
            return log_g
        if floor >= 1.0:
            return np.full_like(log_g, -np.log(self.n_options))
        return np.logaddexp(np.log1p(-floor) + log_g, np.log(floor / self.n_options))

    def log_joint(self, actions: Array, contexts: Array, floor: float = 0.0) -> Array:
        """:math:`\\log\\pi(o|s_i)+\\log\\pi(a_i|s_i,o)`, shape (n_samples, n_options)."""
        return self.log_gating(contexts, floor) + self.options.log_prob(actions, contexts)

    def log_prob(self, actions: Array, contexts: Array | None = None, floor: float = 0.0) -> Array:
        """:math:`\\log\\pi(a_i|s_i)`, shape (n_samples,)."""
        actions = np.asarray(actions, dtype=float).reshape(-1, self.action_dim)
        s = self._contexts(contexts, len(actions))
        return logsumexp(self.log_joint(actions, s, floor), axis=1)

    def log_responsibilities(
        self, actions: Array, contexts: Array, log_options: Array | None = None
    ) -> Array:
        """E-step, Eq. (4): :math:`\\log p(o|s_i,a_i)`, shape (n_samples, n_options); ``log_options`` are
        the option densities :math:`\\log\\pi(a_i|s_i,o)` when already known."""
        if log_options is None:
            log_options = self.options.log_prob(actions, contexts)
        log_j = self.log_gating(contexts) + log_options
        return log_j - logsumexp(log_j, axis=1, keepdims=True)

    def sample(
        self,
        contexts: Array | None = None,
        rng: np.random.Generator | None = None,
        *,
        n: int | None = None,
        floor: float = 0.0,
    ) -> tuple[Array, IntArray]:
        """Draw one action per context (or ``n`` actions without contexts).

        Options are drawn from the (floored) gating by stratified inverse-CDF sampling: without contexts
        every option gets ⌊n q(o)⌋ or ⌈n q(o)⌉ of the n draws (systematic sampling), so a floor λ
        guarantees each option at least ⌊λ n / O⌋ samples. Returns ``(actions, options)``.
        """
        if rng is None:
            raise ValueError("sample needs an rng (numpy.random.Generator)")
        s = self._contexts(contexts, n)
        log_q = self.log_gating(s, floor)
        options = stratified_choice(np.exp(log_q), rng)
        return self.options.sample(options, s, rng), options

    def select(self, keep: IntArray) -> HierarchicalPolicy:
        """The policy restricted to the options ``keep`` (priors renormalised)."""
        return HierarchicalPolicy(self.gating.select(keep), self.options.select(keep))

    def to_state(self) -> tuple[dict[str, Any], dict[str, Array]]:
        """(JSON-able metadata, named arrays) of the policy: `from_state` rebuilds it exactly.

        The arrays are ``gating/priors``, ``gating/context_means``, ``gating/context_covs``,
        ``options/gains``, ``options/offsets`` and ``options/covs`` (float64); the metadata is empty.
        """
        g, o = self.gating, self.options
        arrays = {
            "gating/priors": g.priors,
            "gating/context_means": g.context_means,
            "gating/context_covs": g.context_covs,
            "options/gains": o.gains,
            "options/offsets": o.offsets,
            "options/covs": o.covs,
        }
        return {}, {key: np.asarray(value, dtype=np.float64) for key, value in arrays.items()}

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, Array]) -> HierarchicalPolicy:
        """Rebuild what `to_state` described; ``ValueError`` (or ``KeyError``) for anything inconsistent:
        dtypes, dimensions, shapes, non-finite values, priors that are not a distribution, covariances that
        are not positive definite."""
        priors = float_array(arrays, "gating/priors", 1)
        gains = float_array(arrays, "options/gains", 3)
        offsets = float_array(arrays, "options/offsets", 2)
        covs = float_array(arrays, "options/covs", 3)
        means = float_array(arrays, "gating/context_means", 2)
        ccovs = float_array(arrays, "gating/context_covs", 3)
        o, d, c = gains.shape
        expected = {
            "priors": ((o,), priors.shape),
            "offsets": ((o, d), offsets.shape),
            "covs": ((o, d, d), covs.shape),
            "context_means": ((o, c), means.shape),
            "context_covs": ((o, c, c), ccovs.shape),
        }
        for name, (want, got) in expected.items():
            if want != got:
                raise ValueError(f"{name} has shape {got}, expected {want}")
        if np.any(priors < 0) or not np.isclose(priors.sum(), 1.0):
            raise ValueError("priors must be non-negative and sum to one")
        return cls(GaussianGating(priors, means, ccovs), LinearGaussian(gains, offsets, covs))


def stratified_choice(probs: Array, rng: np.random.Generator) -> IntArray:
    """One category per row of ``probs`` (n, k) with stratified uniforms (i + U)/n in random order.

    With identical rows this is systematic sampling: category j is drawn ⌊n p_j⌋ or ⌈n p_j⌉ times.
    """
    n = len(probs)
    u = (rng.permutation(n) + rng.random()) / n
    cdf = np.cumsum(probs, axis=1)
    cdf /= cdf[:, -1:]
    return np.minimum((cdf < u[:, None]).sum(axis=1), probs.shape[1] - 1).astype(np.intp)


def fit_linear_gaussian(
    actions: Array,
    contexts: Array,
    weights: Array,
    previous: LinearGaussian,
    *,
    ridge: float,
    cov_floor: Array,
    cov_shrinkage: float = 0.0,
    max_entropy_loss: float | None = None,
) -> LinearGaussian:
    """Weighted ML of every option's linear-Gaussian policy (Eq. 7).

    Parameters
    ----------
    actions : array, shape (n_samples, action_dim)
    contexts : array, shape (n_samples, context_dim)
    weights : array, shape (n_options, n_samples)
        Non-negative sample weights per option; an option whose weights are all zero keeps its
        previous parameters.
    previous : LinearGaussian
        The current option policies (kept for zero-weight options; shrinkage target).
    ridge : float
        Ridge on the gains, relative to the weighted second moment of the contexts.
    cov_floor : array, shape (n_options,)
        Absolute variance added to each covariance's diagonal.
    cov_shrinkage : float
        Pseudo-samples of the previous covariance mixed into the fit: Σ = (n_eff Σ_ML + ν Σ_old)/(n_eff + ν),
        n_eff the option's effective sample size. 0 is the paper's plain weighted ML.
    max_entropy_loss : float or None
        Most entropy an option's covariance may lose in this fit, in nats per action dimension; a fit that
        would lose more is moved towards the previous covariance just enough (`bound_entropy_loss`). None:
        no bound (the paper).
    """
    n_options = weights.shape[0]
    totals = weights.sum(axis=1)
    alive = totals > 0
    w = np.where(alive[:, None], weights / np.where(alive, totals, 1.0)[:, None], 0.0)
    x = np.hstack([np.ones((len(actions), 1)), contexts])  # (n, 1 + c)

    wx = w[:, None, :] * x.T[None]  # (o, 1 + c, n)
    gram = wx @ x
    penalty = np.zeros(x.shape[1])
    if contexts.shape[1]:
        penalty[1:] = ridge * (np.trace(gram[:, 1:, 1:], axis1=1, axis2=2) + 1.0).mean()
    gram = gram + np.diag(penalty)
    gram[~alive] = np.eye(x.shape[1])  # any invertible matrix: these options keep their old fit
    beta = np.linalg.solve(gram, wx @ actions)  # (o, 1 + c, d)

    # Σ_o = Σ_i w_oi r_oi r_oiᵀ with residuals r = a − βᵀx, in the (o, d, n) layout for one BLAS product each.
    residuals_t = actions.T[None] - beta[:, 0, :, None]  # (o, d, n)
    if contexts.shape[1]:
        residuals_t -= np.swapaxes(beta[:, 1:, :], 1, 2) @ contexts.T
    scaled_t = residuals_t * np.sqrt(w)[:, None, :]
    covs = scaled_t @ np.swapaxes(scaled_t, 1, 2)
    if cov_shrinkage > 0:
        with np.errstate(divide="ignore"):
            n_eff = np.where(alive, 1.0 / np.sum(w**2, axis=1), 0.0)
        mix = (n_eff / (n_eff + cov_shrinkage))[:, None, None]
        covs = mix * covs + (1.0 - mix) * previous.covs
    if max_entropy_loss is not None:
        covs = bound_entropy_loss(covs, previous.covs, max_entropy_loss)
    covs = regularize_cov(covs, cov_floor)

    offsets = np.where(alive[:, None], beta[:, 0, :], previous.offsets)
    gains = np.where(alive[:, None, None], np.swapaxes(beta[:, 1:, :], 1, 2), previous.gains)
    covs = np.where(alive[:, None, None], covs, previous.covs)
    if not (np.all(np.isfinite(offsets)) and np.all(np.isfinite(gains))):
        raise ValueError("weighted maximum likelihood produced non-finite option parameters")
    assert offsets.shape[0] == n_options
    return LinearGaussian(gains, offsets, covs)


def bound_entropy_loss(covs: Array, previous: Array, max_loss: float) -> Array:
    """Covariances whose entropy is at most ``max_loss`` nats per dimension below the previous ones.

    Each estimate S (a stack (k, d, d), positive semi-definite) that loses more is replaced by the convex
    combination Σ = λ Σ_old + (1 − λ) S with the smallest λ ∈ [0, 1] meeting the bound, as in the
    entropy-controlled regularisation of weighted ML (Abdolmaleki et al., Humanoids 2015) and the entropy-loss
    bound of MORE (Abdolmaleki et al., NIPS 2015). With μ_j the eigenvalues of Σ_old⁻¹ S,
    log det Σ − log det Σ_old = Σ_j log(λ + (1 − λ) μ_j), concave and increasing to 0 at λ = 1, so the λ
    is found by bisection on that scalar function. Estimates that lose less are returned unchanged.
    """
    if not (np.isfinite(max_loss) and max_loss >= 0):
        raise ValueError(f"max_entropy_loss must be a finite number >= 0, got {max_loss!r}")
    d = covs.shape[-1]
    chol = np.linalg.cholesky(previous)
    inv_chol = np.linalg.inv(chol)
    whitened = inv_chol @ covs @ np.swapaxes(inv_chol, -1, -2)
    mu = np.clip(np.linalg.eigvalsh(0.5 * (whitened + np.swapaxes(whitened, -1, -2))), 0.0, None)
    target = -2.0 * d * max_loss  # the bound on log det Σ − log det Σ_old (entropy = ½ log det + const)

    def change(lam: Array) -> Array:
        with np.errstate(divide="ignore"):
            return np.sum(np.log(lam[:, None] + (1.0 - lam[:, None]) * mu), axis=1)

    violated = change(np.zeros(len(mu))) < target
    if not np.any(violated):
        return covs
    lo, hi = np.zeros(len(mu)), np.ones(len(mu))
    for _ in range(50):  # the interval halves each time: λ to ~1e-15
        mid = 0.5 * (lo + hi)
        ok = change(mid) >= target
        hi, lo = np.where(ok, mid, hi), np.where(ok, lo, mid)
    lam = np.where(violated, hi, 0.0)[:, None, None]
    return lam * previous + (1.0 - lam) * covs


def fit_gating(
    contexts: Array, weights: Array, previous: GaussianGating, *, cov_floor: float
) -> GaussianGating:
    """Weighted ML of the gating (Eq. 7): :math:`p(o)=\\sum_i w_{oi}` and per-option context Gaussians.

    ``weights`` (n_options, n_samples) must sum to one over all entries.
    """
    priors = weights.sum(axis=1)
    priors = priors / priors.sum()
    if contexts.shape[1] == 0:
        return GaussianGating(priors, previous.context_means, previous.context_covs)
    alive = priors > 0
    w = np.where(alive[:, None], weights / np.where(alive, priors, 1.0)[:, None], 0.0)
    means = w @ contexts
    diffs = np.sqrt(w)[:, :, None] * (contexts[None] - means[:, None])
    covs = regularize_cov(np.swapaxes(diffs, 1, 2) @ diffs, cov_floor)
    means = np.where(alive[:, None], means, previous.context_means)
    covs = np.where(alive[:, None, None], covs, previous.context_covs)
    return GaussianGating(priors, means, covs)
