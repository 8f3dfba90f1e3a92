r"""The HiREPS dual function, its gradient, its solver and the constraint diagnostics.

Pure functions on arrays: no state, no randomness. The optimisers in :mod:`hireps.hireps` call them once
per update; the tests call them directly.

Notation (paper, appendix A → code)
-----------------------------------
==========================  ===================  ==============================================
paper                       code                 shape / meaning
==========================  ===================  ==============================================
:math:`R_i`                 ``rewards``          (n,) return of sample *i*
:math:`\phi(s_i)`           ``features``         (n, f) context features, constant excluded
:math:`\hat\phi_0`          ``feature_mean``     (f,) observed feature average, Eq. (1)
:math:`\tilde p(o|s_i,a_i)` ``log_resp``         (n, o) log responsibilities (E-step, Eq. 4)
:math:`v_i^k`               ``log_v``            (n,) log importance weights (Sec. II-D)
:math:`\epsilon`            ``epsilon``          bound on the relative entropy, Eq. (3)
:math:`\kappa`              ``kappa``            bound on the responsibility entropy, Eq. (5)
:math:`\theta`              ``theta``            (f,) multipliers of the feature constraint
:math:`\eta`                ``eta``              multiplier of the relative-entropy bound
:math:`\xi`                 ``xi``               multiplier of the entropy bound
:math:`p(s_i,a_i,o)`        ``log_p``            (n, o) log of the normalised sample weights
==========================  ===================  ==============================================

The dual (appendix A, with :math:`\bar v_i = v_i / \sum_j v_j`) is

.. math::

    g(\theta,\eta,\xi) = \epsilon\eta + \kappa\xi + \theta^T\hat\phi_0
        + \eta \log \sum_i \bar v_i \sum_o \tilde p_{io}^{1+\xi/\eta}
          \exp\!\Big(\frac{R_i - \theta^T\phi_i}{\eta}\Big),

whose exponent :math:`a_{io} = (1+\xi/\eta)\log\tilde p_{io} + (R_i-\theta^T\phi_i)/\eta` is summed with one
log-sum-exp over options and samples together (the nested sum of the paper, flattened: it is the same
number and is safe from overflow for any η). With :math:`P_{io} \propto \bar v_i e^{a_{io}}` normalised over
*i* and *o* (Eq. 6), the gradient is

.. math::

    \partial_\theta g = \hat\phi_0 - \sum_{io} P_{io}\phi_i, \quad
    \partial_\eta g = \epsilon - \mathrm{KL}(P\,\|\,\bar v\tilde p), \quad
    \partial_\xi g = \kappa + \sum_{io} P_{io}\log\tilde p_{io},

so at the optimum the feature averages match, the KL bound (3) is tight whenever η is free, and the expected
responsibility entropy equals κ whenever ξ > 0.

Numerics, named once
--------------------
* **Reward and feature normalisation.** :func:`solve_dual` works on :math:`(R - \max R)/\sigma_R` and on
  standardised features; η, ξ and θ are scaled back. The weights are invariant to this change of units,
  and the solver sees rewards of order one whatever their scale (1e-12 or 1e12).
* **Log responsibilities floor.** ``log_resp`` below ``LOG_RESP_FLOOR`` (the log of the smallest normal
  double) is raised to it, so that :math:`0\cdot\log 0` terms are exactly zero instead of NaN.
* **η floor and caps.** ``ETA_FLOOR`` ≤ η ≤ ``ETA_CAP`` and 0 ≤ ξ ≤ ``XI_CAP`` (reward-std units): the dual
  is minimised over a closed box. A solution at a cap means the dual is unbounded: the entropy bound κ
  cannot be met within the KL bound, and :func:`solve_dual` relaxes κ to the smallest attainable value.
* **Solver acceptance.** L-BFGS-B's result is accepted when its projected gradient (KKT residual) is below
  ``GRADIENT_TOL``; otherwise η alone is found by a bounded scalar search (the fallback) and the
  solution says ``success=False``.
* **Bounds checked on the weights.** A converged solution is also checked on the weights it gives
  (`diagnostics`, within ``BOUND_SLACK``): near the η floor the dual's own KL is lost to rounding, and a
  "converged" point can break the KL bound. With an entropy bound that breaks either bound, κ is relaxed
  as for an unbounded dual (the KL bound comes first); `DualSolution.kappa` is the bound used.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize, minimize_scalar

from ._numerics import exp_nonpositive, logsumexp

Array = NDArray[np.float64]

LOG_RESP_FLOOR = float(np.log(np.finfo(np.float64).tiny))
"""Log responsibilities are floored here (≈ −708): below it a term contributes exactly zero anyway."""

ETA_FLOOR = 1e-8
"""Smallest temperature η, in units of the reward standard deviation."""

ETA_CAP = 1e8
"""Largest temperature η in the same units: beyond it the weights are uniform to double precision."""

GRADIENT_TOL = 1e-6
"""Accepted KKT residual of the dual in normalised units (nats for ∂η, ∂ξ; feature std for ∂θ)."""

XI_CAP = 1e8
"""Largest ξ in the same units: an unreachable entropy bound (κ below any attainable entropy) stops here."""

BOUND_SLACK = 1e-3
"""Relative slack of the bound check on a solution's weights; ``10 * GRADIENT_TOL`` nats are added, the
solver's own accuracy on ∂η and ∂ξ."""


@dataclass(frozen=True)
class DualSolution:
    """Minimiser of the dual and the sample weights it implies.

    Attributes
    ----------
    theta : array, shape (n_features,)
    eta, xi : float
        Lagrange multipliers in the caller's reward units.
    log_p : array, shape (n_samples, n_options)
        Normalised log weights :math:`\\log p(s_i, a_i, o)` of Eq. (6).
    success : bool
        Whether the gradient solver converged (False: the fallback was used).
    message : str
        The solver's message.
    start : (float, float)
        η and ξ in units of the reward standard deviation: a warm start for the next, similar problem.
    kappa : float or None
        The entropy bound the weights meet, in nats: the one asked for, or the smallest attainable one
        when that was unattainable within ε (``relaxed``); None without an entropy bound.
    relaxed : bool
        Whether the entropy bound asked for was relaxed.
    """

    theta: Array
    eta: float
    xi: float
    log_p: Array
    success: bool
    message: str
    start: tuple[float, float] = (1.0, 0.0)
    kappa: float | None = None
    relaxed: bool = False


def _exponents(
    theta: Array,
    eta: float,
    xi: float,
    rewards: Array,
    features: Array,
    log_resp: Array,
    log_v: Array,
) -> Array:
    """Log of the unnormalised weights :math:`\\log\\bar v_i + a_{io}`, shape (n, o)."""
    advantage = (rewards - features @ theta) / eta
    return log_v[:, None] + (1.0 + xi / eta) * log_resp + advantage[:, None]


def dual_and_weights(
    theta: Array,
    eta: float,
    xi: float,
    rewards: Array,
    features: Array,
    feature_mean: Array,
    log_resp: Array,
    log_v: Array,
    epsilon: float,
    kappa: float,
) -> tuple[float, Array, Array]:
    """Dual :math:`g(\\theta,\\eta,\\xi)`, its gradient ``[dθ..., dη, dξ]`` and the weights P.

    ``log_v`` must be normalised (``logsumexp(log_v) == 0``) and ``log_resp`` floored at
    ``LOG_RESP_FLOOR``; see the module docstring for the formulas. Also returns the normalised
    weights P (n, o) of the point, from which :func:`dual_hessian` follows cheaply.
    """
    a = _exponents(theta, eta, xi, rewards, features, log_resp, log_v)
    log_z = float(logsumexp(a))
    p = exp_nonpositive(a - log_z)
    p_sample = p.sum(axis=1)
    g = epsilon * eta + kappa * xi + float(theta @ feature_mean) + eta * log_z

    d_theta = feature_mean - features.T @ p_sample
    expected_log_resp = float(np.sum(p * log_resp))
    # KL(P || v̄ p̃) = Σ P (a − log v̄ − log p̃) − log Z, from a_io = (1+ξ/η) log p̃ + (R − θᵀφ)/η.
    kl = float(np.sum(p * (a - log_v[:, None] - log_resp))) - log_z
    d_eta = epsilon - kl
    d_xi = kappa + expected_log_resp
    grad = np.concatenate([d_theta, [d_eta, d_xi]])
    return g, grad, p


def dual(
    theta: Array,
    eta: float,
    xi: float,
    rewards: Array,
    features: Array,
    feature_mean: Array,
    log_resp: Array,
    log_v: Array,
    epsilon: float,
    kappa: float,
) -> tuple[float, Array]:
    """Dual :math:`g(\\theta,\\eta,\\xi)` and its gradient ``[dθ..., dη, dξ]`` (:func:`dual_and_weights`)."""
    g, grad, _ = dual_and_weights(
        theta, eta, xi, rewards, features, feature_mean, log_resp, log_v, epsilon, kappa
    )
    return g, grad


def dual_hessian(
    theta: Array,
    eta: float,
    xi: float,
    rewards: Array,
    features: Array,
    log_resp: Array,
    log_v: Array,
    weights: Array | None = None,
) -> Array:
    """Hessian of the dual in ``[θ..., η, ξ]``, shape (f + 2, f + 2); ``weights`` are the point's P if known.

    Every exponent is :math:`a_{io} = \\ell_{io} + b_{io}/\\eta` with :math:`\\ell = \\log\\tilde p` and
    :math:`b_{io} = \\xi\\ell_{io} + R_i - \\theta^T\\phi_i`, whose gradient is :math:`\\nabla a = h/\\eta`
    with :math:`h_{io} = [-\\phi_i, -b_{io}/\\eta, \\ell_{io}]`. Differentiating the gradient of the module
    docstring once more gives :math:`\\nabla^2 g = \\mathrm{Cov}_P(h)/\\eta`: positive
    semi-definite, which is the convexity of the dual.
    """
    if weights is None:
        a = _exponents(theta, eta, xi, rewards, features, log_resp, log_v)
        weights = exp_nonpositive(a - logsumexp(a))
    p = weights
    p_sample = p.sum(axis=1)
    f = features.shape[1]
    b_over_eta = (xi * log_resp + (rewards - features @ theta)[:, None]) / eta
    # Centre every component of h under P, then Cov_P(h) = Σ P h̄ h̄ᵀ block by block.
    phi_c = features - p_sample @ features
    b_c = b_over_eta - np.sum(p * b_over_eta)
    l_c = log_resp - np.sum(p * log_resp)
    pb, pl = np.sum(p * b_c, axis=1), np.sum(p * l_c, axis=1)
    cov = np.empty((f + 2, f + 2))
    cov[:f, :f] = (phi_c * p_sample[:, None]).T @ phi_c
    cov[:f, f] = phi_c.T @ pb  # (−φ)(−b/η)
    cov[:f, f + 1] = -(phi_c.T @ pl)  # (−φ)(ℓ)
    cov[f, f] = np.sum(p * b_c * b_c)
    cov[f, f + 1] = -np.sum(p * b_c * l_c)
    cov[f + 1, f + 1] = np.sum(p * l_c * l_c)
    cov[f:, :f] = cov[:f, f:].T
    cov[f + 1, f] = cov[f, f + 1]
    return cov / eta


def sample_log_weights(
    theta: Array,
    eta: float,
    xi: float,
    rewards: Array,
    features: Array,
    log_resp: Array,
    log_v: Array,
) -> Array:
    """Eq. (6): normalised :math:`\\log p(s_i,a_i,o) \\propto \\log v_i + (1+\\xi/\\eta)\\log\\tilde p
    + (R_i - \\theta^T\\phi_i)/\\eta`, shape (n_samples, n_options)."""
    log_p = _exponents(theta, eta, xi, rewards, features, log_resp, log_v)
    log_p -= logsumexp(log_p)
    # A second pass removes the rounding left when the exponents are huge (tiny η, large θ).
    return log_p - logsumexp(log_p)


def expected_entropy(log_resp: Array, log_v: Array) -> float:
    """:math:`\\sum_i \\bar v_i H(\\tilde p(\\cdot|s_i,a_i))`, the responsibility entropy under the sampling
    distribution, in nats (0 · log 0 = 0)."""
    v = exp_nonpositive(log_v - logsumexp(log_v))
    log_resp = np.maximum(log_resp, LOG_RESP_FLOOR)
    return float(-np.sum(v[:, None] * exp_nonpositive(log_resp) * log_resp))


def solve_dual(
    rewards: Array,
    features: Array,
    log_resp: Array,
    log_v: Array,
    epsilon: float,
    kappa: float | None,
    *,
    max_iter: int = 500,
    start: tuple[float, float] | None = None,
) -> DualSolution:
    """Minimise the dual jointly over θ, η and ξ (``kappa=None``: no entropy bound, ξ ≡ 0).

    Parameters
    ----------
    rewards : array, shape (n_samples,)
    features : array, shape (n_samples, n_features)
        Context features φ(s) without the constant (the normalisation is the log-sum-exp itself); may
        have zero columns.
    log_resp : array, shape (n_samples, n_options)
        Log responsibilities :math:`\\log\\tilde p(o|s_i,a_i)`; rows sum to one in probability.
    log_v : array, shape (n_samples,)
        Log importance weights, up to a constant.
    epsilon : float
        Relative-entropy bound, > 0.
    kappa : float or None
        Responsibility-entropy bound; ignored (ξ = 0) when None or when there is one option.

    Returns
    -------
    DualSolution
        θ, η and ξ in the units of ``rewards``, the weights of Eq. (6) and the solver status.
    """
    if not (np.isfinite(epsilon) and epsilon > 0):
        raise ValueError(f"epsilon must be finite and > 0, got {epsilon}")
    if kappa is not None and not (np.isfinite(kappa) and kappa >= 0):
        raise ValueError(f"kappa must be None or finite and >= 0, got {kappa}")
    for name, arr in (("rewards", rewards), ("features", features), ("log_v", log_v)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
    if np.any(np.isnan(log_resp)) or np.any(log_resp > 1e-9):
        raise ValueError("log_resp must hold log probabilities (≤ 0, no NaN)")
    f = features.shape[1]
    log_resp = np.maximum(log_resp, LOG_RESP_FLOOR)
    log_v = log_v - logsumexp(log_v)
    # One option has log p̃ ≡ 0: ξ would be a flat direction, so it is fixed at zero (plain REPS).
    use_xi = kappa is not None and log_resp.shape[1] > 1

    # Change of units (module docstring): weights are invariant, the solver sees order-one rewards.
    scale = float(np.std(rewards))
    if not np.isfinite(scale) or scale <= 0.0:
        scale = 1.0
    r = (rewards - np.max(rewards)) / scale
    # Standardised features: the θᵀφ̂₀ term vanishes and θ is well conditioned; the weights are unchanged.
    feature_mean = np.exp(log_v) @ features
    phi = features - feature_mean
    feature_sd = np.sqrt(np.exp(log_v) @ phi**2)
    feature_sd = np.where(feature_sd > 0, feature_sd, 1.0)
    phi = phi / feature_sd
    kappa_n = kappa if use_xi and kappa is not None else 0.0  # nats: unchanged by the reward units

    # Second change of units, by a temperature: the previous solution's η (warm start) or the η-only
    # optimum. In these units the solution has η ≈ 1, so that θ, η and ξ are equally well conditioned; σ_R
    # alone does not ensure it when a few outliers (e.g. forced exploration) set the spread.
    if start is None:
        start = (float(_fallback(r, phi, log_resp, log_v, epsilon, False)[f]), 0.0)
    temperature = float(np.clip(start[0], ETA_FLOOR, ETA_CAP))
    scale *= temperature
    r = r / temperature
    x0 = np.concatenate([np.zeros(f), [1.0], [max(start[1], 0.0) / temperature] if use_xi else []])
    x, success, message = _minimise(
        r, phi, log_resp, log_v, epsilon, kappa_n, use_xi, max_iter, x0, unit=temperature
    )
    kappa_used = kappa_n if use_xi else None
    problem = (r, phi, log_resp, log_v, epsilon)
    if use_xi and success and (_unbounded(x, f, temperature) or not _meets_bounds(x, problem, kappa_n)):
        x, success, message, kappa_used = _relax_entropy_bound(
            r, phi, log_resp, log_v, epsilon, kappa_n, max_iter, unit=temperature
        )
    if success and not _meets_bounds(x, problem, kappa_used):
        success, message = False, f"{message}; its weights break a bound"

    theta_n, eta_n = x[:f], float(x[f])
    xi_n = float(x[f + 1]) if use_xi else 0.0
    log_p = sample_log_weights(theta_n, eta_n, xi_n, r, phi, log_resp, log_v)
    return DualSolution(
        theta=theta_n * scale / feature_sd,
        eta=eta_n * scale,
        xi=xi_n * scale,
        log_p=log_p,
        success=success,
        message=message,
        start=(eta_n * temperature, xi_n * temperature),
        kappa=kappa_used,
        relaxed=kappa_used is not None and kappa_used != kappa_n,
    )


def _minimise(
    r: Array,
    phi: Array,
    log_resp: Array,
    log_v: Array,
    epsilon: float,
    kappa: float,
    use_xi: bool,
    max_iter: int,
    x0: Array | None = None,
    unit: float = 1.0,
    fallbacks: bool = True,
) -> tuple[Array, bool, str]:
    """Minimise the normalised dual: Newton first, L-BFGS-B if Newton does not reach a KKT point, the η-only
    fallback if neither does (``fallbacks=False``: Newton only). Returns ``(x, success, message)`` with
    x = [θ..., η, (ξ)] in units of ``unit`` reward standard deviations."""
    f = phi.shape[1]
    zeros_f = np.zeros(f)

    def fun(x: Array) -> tuple[float, Array]:
        theta, eta = x[:f], float(x[f])
        xi = float(x[f + 1]) if use_xi else 0.0
        g, grad = dual(theta, eta, xi, r, phi, zeros_f, log_resp, log_v, epsilon, kappa)
        return g, grad if use_xi else grad[: f + 1]

    bounds: list[tuple[float | None, float | None]] = [(None, None)] * f + [
        (ETA_FLOOR / unit, ETA_CAP / unit)
    ]
    if use_xi:
        bounds.append((0.0, XI_CAP / unit))

    if x0 is None:
        x0 = np.concatenate([zeros_f, [1.0], [0.0] if use_xi else []])
    x = _newton(r, phi, log_resp, log_v, epsilon, kappa, use_xi, max_iter, x0, unit)
    if x is not None and use_xi and _unbounded(x, f, unit):
        return x, True, "unbounded: the entropy bound is unattainable"  # solve_dual relaxes κ
    if x is not None and _projected_gradient(fun, x, bounds) <= GRADIENT_TOL:
        return x, True, "Newton converged"
    if not fallbacks:
        return x0, False, "Newton did not converge"
    res = minimize(
        fun,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"maxiter": max_iter, "ftol": 1e-12, "gtol": 1e-9},
    )
    # A line search that stalls at machine precision (ABNORMAL) still ends at the minimiser: judge the
    # result by its projected gradient, not by the solver's flag.
    x = res.x
    if np.all(np.isfinite(x)) and _projected_gradient(fun, x, bounds) <= GRADIENT_TOL:
        return x, True, f"L-BFGS-B: {res.message}"
    return (
        _fallback(r, phi, log_resp, log_v, epsilon, use_xi, unit),
        False,
        f"L-BFGS-B failed ({res.message}); used the η-only fallback",
    )


def _newton(
    r: Array,
    phi: Array,
    log_resp: Array,
    log_v: Array,
    epsilon: float,
    kappa: float,
    use_xi: bool,
    max_iter: int,
    x0: Array,
    unit: float = 1.0,
) -> Array | None:
    """Damped Newton on [θ, log η, ξ] with the analytic Hessian, ξ ≥ 0 by an active set, backtracking
    (Armijo) line search. Quadratic convergence makes it a handful of evaluations; None if it stalls."""
    f = phi.shape[1]
    n_var = f + 1 + int(use_xi)
    zeros_f = np.zeros(f)

    def fun(x: Array) -> tuple[float, Array, Array]:
        xi = float(x[f + 1]) if use_xi else 0.0
        g, grad, p = dual_and_weights(
            x[:f], float(x[f]), xi, r, phi, zeros_f, log_resp, log_v, epsilon, kappa
        )
        return g, grad[:n_var], p

    x = x0.copy()
    g, grad, p = fun(x)
    low, high = float(np.log(ETA_FLOOR / unit)), float(np.log(ETA_CAP / unit))
    for _ in range(max_iter):
        eta = float(x[f])
        xi = float(x[f + 1]) if use_xi else 0.0
        n_free = n_var - int(use_xi and xi <= 0.0 and grad[f + 1] >= 0.0)  # ξ held at its bound 0
        if np.max(np.abs(grad[:n_free])) <= 1e-2 * GRADIENT_TOL:
            return x
        # Gradient and Hessian in ρ = log η: g_ρ = η g_η, H_ρρ = η² H_ηη + η g_η.
        hess = dual_hessian(x[:f], eta, xi, r, phi, log_resp, log_v, p)[:n_free, :n_free]
        hess[f, :] *= eta
        hess[:, f] *= eta
        hess[f, f] += eta * grad[f]
        g_free = grad[:n_free].copy()
        g_free[f] *= eta
        hess.flat[:: n_free + 1] += 1e-12 * max(1.0, float(np.trace(hess)))
        try:
            step = np.linalg.solve(hess, -g_free)
        except np.linalg.LinAlgError:
            step = -g_free
        slope = float(g_free @ step)
        if not (np.isfinite(slope) and slope < 0):
            step, slope = -g_free, -float(g_free @ g_free)
        limit = min(1.0, 2.0 / max(abs(float(step[f])), 1e-300))  # at most a factor e² in η per iteration
        step, slope = step * limit, slope * limit
        rho = float(np.log(eta))
        t = 1.0
        while t > 1e-12:
            x_new = x.copy()
            x_new[:f] += t * step[:f]
            x_new[f] = np.exp(min(max(rho + t * float(step[f]), low), high))
            if n_free > f + 1:
                x_new[f + 1] = min(max(xi + t * float(step[f + 1]), 0.0), XI_CAP / unit)
            g_new, grad_new, p_new = fun(x_new)
            if g_new <= g + 1e-4 * t * slope:
                break
            t *= 0.5
        else:
            return x  # no decrease left at double precision: the caller judges the KKT residual
        if g - g_new <= 1e-15 * max(1.0, abs(g)) and t < 1.0:
            return x_new
        if use_xi and _unbounded(x_new, f, unit):
            return x_new  # heading for a cap: the dual is unbounded, no minimiser to converge to
        x, g, grad, p = x_new, g_new, grad_new, p_new
    return None


def _unbounded(x: Array, f: int, unit: float = 1.0) -> bool:
    """η or ξ ran to its cap: the dual decreases without bound, the entropy bound is unattainable."""
    return bool(x[f] >= 0.5 * ETA_CAP / unit or x[f + 1] >= 0.5 * XI_CAP / unit)


def _meets_bounds(x: Array, problem: tuple[Array, Array, Array, Array, float], kappa: float | None) -> bool:
    """Whether the weights of the normalised solution ``x`` meet the KL bound and (``kappa`` not None)
    the entropy bound, within `BOUND_SLACK` (``problem``: r, φ, log p̃, log v̄, ε)."""
    r, phi, log_resp, log_v, epsilon = problem
    f = phi.shape[1]
    xi = float(x[f + 1]) if len(x) > f + 1 else 0.0
    diag = diagnostics(
        sample_log_weights(x[:f], float(x[f]), xi, r, phi, log_resp, log_v), log_resp, log_v, phi
    )
    slack = 10 * GRADIENT_TOL
    kl_ok = diag.kl <= epsilon * (1 + BOUND_SLACK) + slack
    return kl_ok and (kappa is None or diag.entropy <= kappa * (1 + BOUND_SLACK) + slack)


def _relax_entropy_bound(
    r: Array,
    phi: Array,
    log_resp: Array,
    log_v: Array,
    epsilon: float,
    kappa: float,
    max_iter: int,
    unit: float = 1.0,
) -> tuple[Array, bool, str, float]:
    """κ below any entropy reachable within the KL bound makes the dual unbounded (η or ξ reaches its
    cap), or leaves a solution whose weights break a bound. The KL bound comes first: bisect for the
    smallest attainable κ' between κ and the entropy of the solution without the entropy bound, and use
    it; returns the solution, success, the message and κ'."""
    x_free, _, _ = _minimise(r, phi, log_resp, log_v, epsilon, 0.0, False, max_iter, unit=unit)
    f = phi.shape[1]
    free_log_p = sample_log_weights(x_free[:f], float(x_free[f]), 0.0, r, phi, log_resp, log_v)
    low, high = kappa, float(-np.sum(exp_nonpositive(free_log_p) * log_resp))
    best = np.concatenate([x_free, [0.0]])
    problem = (r, phi, log_resp, log_v, epsilon)
    for _ in range(12):  # κ' to 1/4096 of the bracket
        mid = 0.5 * (low + high)
        # Newton alone: near the unattainable side the problem is unbounded, and failing fast is the answer.
        x, ok, _ = _minimise(r, phi, log_resp, log_v, epsilon, mid, True, 50, unit=unit, fallbacks=False)
        if ok and not _unbounded(x, f, unit) and _meets_bounds(x, problem, mid):
            high, best = mid, x
        else:
            low = mid
    return best, True, f"entropy bound {kappa:.4g} unattainable within epsilon; relaxed to {high:.4g}", high


def _projected_gradient(
    fun: Callable[[Array], tuple[float, Array]],
    x: Array,
    bounds: list[tuple[float | None, float | None]],
) -> float:
    """Largest gradient component that is not blocked by an active bound (KKT residual)."""
    _, grad = fun(x)
    blocked = np.array(
        [
            (lo is not None and xi <= lo and gi > 0) or (hi is not None and xi >= hi and gi < 0)
            for xi, gi, (lo, hi) in zip(x, grad, bounds, strict=True)
        ],
        dtype=bool,
    )
    return float(np.max(np.abs(np.where(blocked, 0.0, grad)), initial=0.0))


def _fallback(
    r: Array, phi: Array, log_resp: Array, log_v: Array, epsilon: float, use_xi: bool, unit: float = 1.0
) -> Array:
    """η alone by bounded scalar minimisation of the (convex) dual in log η, θ = 0, ξ = 0."""
    f = phi.shape[1]
    zeros_f = np.zeros(f)

    def g_of_log_eta(log_eta: float) -> float:
        return dual(zeros_f, np.exp(log_eta), 0.0, r, phi, zeros_f, log_resp, log_v, epsilon, 0.0)[0]

    bounds = (np.log(ETA_FLOOR / unit), np.log(ETA_CAP / unit))
    res = minimize_scalar(g_of_log_eta, bounds=bounds, method="bounded")
    return np.concatenate([zeros_f, [float(np.exp(res.x))], [0.0] if use_xi else []])


@dataclass(frozen=True)
class Diagnostics:
    """Constraint diagnostics of one set of sample weights (all in nats except ``feature_error``).

    Attributes
    ----------
    kl : float
        :math:`\\sum P\\log(P/(\\bar v\\tilde p))`, the quantity bounded by ε in Eq. (3).
    kl_marginal : float
        :math:`\\sum_i P_i\\log(P_i/\\bar v_i)` with :math:`P_i=\\sum_o P_{io}`: the KL of the new sample
        distribution against the sampling distribution; never larger than ``kl``.
    entropy : float
        :math:`-\\sum P\\log\\tilde p`, the expected responsibility entropy bounded by κ in Eq. (5).
    feature_error : float
        Largest violation of Eq. (1), :math:`\\max_j|\\sum_i P_i\\phi_{ij}-\\hat\\phi_{0j}|`, divided by the
        feature's standard deviation.
    ess : float
        Effective sample size :math:`(\\sum P_i)^2/\\sum P_i^2` of the marginal weights.
    """

    kl: float
    kl_marginal: float
    entropy: float
    feature_error: float
    ess: float


def diagnostics(log_p: Array, log_resp: Array, log_v: Array, features: Array) -> Diagnostics:
    """Measure how well the weights ``log_p`` (n, o) satisfy the constraints of the dual."""
    log_resp = np.maximum(log_resp, LOG_RESP_FLOOR)
    log_v = log_v - logsumexp(log_v)
    p = exp_nonpositive(log_p)
    p_sample = p.sum(axis=1)
    log_p_sample = logsumexp(log_p, axis=1)
    with np.errstate(invalid="ignore"):
        kl = float(np.sum(np.where(p > 0, p * (log_p - log_v[:, None] - log_resp), 0.0)))
        kl_marginal = float(np.sum(np.where(p_sample > 0, p_sample * (log_p_sample - log_v), 0.0)))
    entropy = float(-np.sum(p * log_resp))
    if features.shape[1]:
        v = np.exp(log_v)
        target = v @ features
        spread = np.sqrt(v @ (features - target) ** 2)
        spread = np.where(spread > 0, spread, 1.0)
        feature_error = float(np.max(np.abs(p_sample @ features - target) / spread))
    else:
        feature_error = 0.0
    ess = float(1.0 / np.sum(p_sample**2))
    return Diagnostics(kl, kl_marginal, entropy, feature_error, ess)
