r"""Gating and shares: which option draws each sample, and which option the policy chooses.

**Shares** (one rule, with contexts or without): at each context, an option that could still become the best
— its value, plus what it may still gain (its recent improvement per generation extrapolated over
``horizon`` generations, plus ``optimism`` reward spreads), reaches the best value there — is a *contender*
and gets a full share; the others get ``low_share`` of one, so they keep converging as precise backups but
cost little. Without contexts there is one "context".

**Gating**: without contexts, the priors :math:`p(o)` follow the paper's KL-bounded update
:math:`p'(o)\propto p(o)\exp(V_o/\eta)` with :math:`\mathrm{KL}(p'\|p)\le\epsilon_g` (the options as the
samples; `kl_bounded_priors`). With contexts, :math:`\pi(o|s)\propto\exp((V_o(s)-\max_o V_o(s))/\eta)` with η
the median reward spread of the options (`contextual_gating`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..distributions import GaussianGating

Array = NDArray[np.float64]

__all__ = ["contextual_gating", "gaussian_summary", "kl_bounded_priors", "shares"]


def shares(values: Array, spreads: Array, gains: Array, optimism: float, low_share: float) -> Array:
    """Shares of the next samples, shape (n, k), from the options' values per context ``values`` (n, k),
    reward ``spreads`` (k,) and possible ``gains`` (k,); each row sums to 1."""
    reach = values + gains + optimism * spreads
    contender = reach >= values.max(axis=1, keepdims=True)
    w = np.where(contender, 1.0, low_share)
    return np.asarray(w / w.sum(axis=1, keepdims=True))


def kl_bounded_priors(priors: Array, values: Array, epsilon: float) -> Array:
    """p'(o) ∝ p(o) exp(V_o / η) with the smallest η such that KL(p'‖p) ≤ ε (bisection on log η); every
    prior stays at least 1e-12 (a prior of zero would make an option unselectable for ever)."""
    log_p = np.log(np.maximum(priors, 1e-300))
    advantage = values - values.max()
    if np.all(advantage == 0):
        return priors.copy()

    def tilt(log_eta: float) -> tuple[Array, float]:
        logits = log_p + advantage / np.exp(log_eta)
        logits -= logits.max()
        new = np.exp(logits)
        new /= new.sum()
        return new, float(np.sum(new * (np.log(np.maximum(new, 1e-300)) - log_p)))

    scale = float(np.abs(advantage).max())
    lo, hi = np.log(scale) - 30.0, np.log(scale) + 30.0
    new, kl = tilt(lo)
    if kl > epsilon:
        for _ in range(60):
            mid = (lo + hi) / 2
            if tilt(mid)[1] > epsilon:
                lo = mid
            else:
                hi = mid
        new, _ = tilt(hi)
    new = np.maximum(new, 1e-12)
    return np.asarray(new / new.sum())


def contextual_gating(values: Array, spreads: Array) -> Array:
    """π(o|s) ∝ exp((V_o(s) − max V(s)) / η), η the median finite reward spread; shape (n, k)."""
    finite = spreads[np.isfinite(spreads)]
    eta = max(float(np.median(finite)) if len(finite) else 1.0, 1e-300)
    p = np.exp((values - values.max(axis=1, keepdims=True)) / eta)
    return np.asarray(p / p.sum(axis=1, keepdims=True))


def gaussian_summary(r: Array, s: Array) -> GaussianGating:
    """p(o) N(s | μ_o, Σ_o) moment-matched to gating probabilities ``r`` (m, k) on contexts ``s`` (m, c)."""
    m, c = s.shape
    total = r.sum(axis=0)
    priors = np.maximum(total / m, 1e-12)
    spread = np.cov(s.T).reshape(c, c) if m > 1 else np.eye(c)
    floor = 1e-6 * float(np.trace(spread)) / c + 1e-12
    means = np.empty((len(total), c))
    covs = np.empty((len(total), c, c))
    for j, tj in enumerate(total):
        if tj > 1e-9:
            means[j] = r[:, j] @ s / tj
            diff = s - means[j]
            covs[j] = (diff.T * r[:, j]) @ diff / tj + floor * np.eye(c)
        else:
            means[j], covs[j] = s.mean(axis=0), spread + floor * np.eye(c)
    return GaussianGating(priors / priors.sum(), means, covs)
