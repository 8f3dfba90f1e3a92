"""The dual g(θ, η, ξ) and its solver, checked against mathematical truth."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.special import logsumexp

from hireps._dual import ETA_FLOOR, diagnostics, dual, dual_hessian, sample_log_weights, solve_dual


def random_problem(rng, n=40, n_options=3, n_features=2, reward_scale=1.0):
    rewards = reward_scale * rng.normal(size=n)
    features = rng.normal(size=(n, n_features))
    logits = 2.0 * rng.normal(size=(n, n_options))
    log_resp = logits - logsumexp(logits, axis=1, keepdims=True)
    log_v = rng.normal(scale=0.5, size=n)
    log_v -= logsumexp(log_v)
    return rewards, features, log_resp, log_v


def entropy_of(log_resp, log_v):
    return float(-np.sum(np.exp(log_v)[:, None] * np.exp(log_resp) * log_resp))


@pytest.mark.parametrize("seed", range(5))
def test_dual_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    rewards, features, log_resp, log_v = random_problem(rng)
    feature_mean = rng.normal(size=2)
    theta, eta, xi = rng.normal(size=2), rng.uniform(0.3, 3.0), rng.uniform(0.0, 2.0)

    def g(x):
        return dual(x[:2], x[2], x[3], rewards, features, feature_mean, log_resp, log_v, 0.7, 0.4)

    x = np.concatenate([theta, [eta, xi]])
    _, grad = g(x)
    h = 1e-6
    numeric = np.array([(g(x + h * e)[0] - g(x - h * e)[0]) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("seed", range(5))
def test_dual_is_convex_along_random_lines(seed):
    rng = np.random.default_rng(seed)
    rewards, features, log_resp, log_v = random_problem(rng)
    x0 = np.array([*rng.normal(size=2), 1.5, 0.5])
    direction = rng.normal(size=4)
    direction[2:] *= 0.2  # stay inside η > 0, ξ ≥ 0
    ts = np.linspace(-1.0, 1.0, 41)
    values = np.array(
        [
            dual(x[:2], x[2], x[3], rewards, features, np.zeros(2), log_resp, log_v, 0.5, 0.8)[0]
            for x in (x0 + t * direction for t in ts)
        ]
    )
    second_differences = values[:-2] - 2 * values[1:-1] + values[2:]
    assert np.all(second_differences >= -1e-10 * np.abs(values).max())


def assert_kkt(sol, rewards, features, log_resp, log_v, epsilon, kappa):
    """The solution is the minimiser: zero gradient where free, the right sign at the bounds."""
    scale = np.std(rewards)
    r = (rewards - rewards.max()) / scale
    phi = features - np.exp(log_v - logsumexp(log_v)) @ features
    sd = np.std(phi, axis=0)
    _, grad = dual(
        sol.theta * sd / scale,
        sol.eta / scale,
        sol.xi / scale,
        r,
        phi / sd,
        np.zeros(features.shape[1]),
        log_resp,
        log_v - logsumexp(log_v),
        epsilon,
        kappa if kappa is not None else 0.0,
    )
    f = features.shape[1]
    np.testing.assert_allclose(grad[:f], 0.0, atol=1e-5)
    if sol.eta / scale > 10 * ETA_FLOOR:
        assert abs(grad[f]) < 1e-5
    if kappa is not None and sol.xi > 0:
        assert abs(grad[f + 1]) < 1e-5 or grad[f + 1] > 0


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("epsilon", [0.1, 1.0])
def test_kl_bound_is_tight_and_features_match(seed, epsilon):
    rng = np.random.default_rng(seed)
    rewards, features, log_resp, log_v = random_problem(rng, n=80)
    sol = solve_dual(rewards, features, log_resp, log_v, epsilon, None)
    assert sol.success
    diag = diagnostics(sol.log_p, log_resp, log_v, features)
    # With continuous rewards the bound is active: η is free and the KL equals ε.
    assert diag.kl == pytest.approx(epsilon, rel=1e-4)
    assert diag.kl_marginal <= diag.kl + 1e-12
    assert diag.feature_error < 1e-5
    assert np.exp(logsumexp(sol.log_p)) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_entropy_bound_holds_when_active(seed):
    rng = np.random.default_rng(seed)
    rewards, features, log_resp, log_v = random_problem(rng, n=80, n_options=4)
    free = solve_dual(rewards, features, log_resp, log_v, 1.0, None)
    free_entropy = diagnostics(free.log_p, log_resp, log_v, features).entropy
    kappa = 0.9 * free_entropy  # strictly below what the unbounded solution has: the bound binds
    sol = solve_dual(rewards, features, log_resp, log_v, 1.0, kappa)
    diag = diagnostics(sol.log_p, log_resp, log_v, features)
    assert sol.xi > 0
    assert diag.entropy == pytest.approx(kappa, rel=1e-4)
    assert diag.kl == pytest.approx(1.0, rel=1e-4)
    assert_kkt(sol, rewards, features, log_resp, log_v, 1.0, kappa)


def test_inactive_entropy_bound_equals_no_bound():
    rng = np.random.default_rng(3)
    rewards, features, log_resp, log_v = random_problem(rng, n_options=4)
    unbounded = solve_dual(rewards, features, log_resp, log_v, 0.5, None)
    loose = solve_dual(rewards, features, log_resp, log_v, 0.5, 1e3)
    assert unbounded.xi == 0.0 and loose.xi == 0.0
    np.testing.assert_allclose(loose.log_p, unbounded.log_p, atol=1e-6)


def test_kappa_none_means_xi_zero_in_the_weights():
    rng = np.random.default_rng(4)
    rewards, features, log_resp, log_v = random_problem(rng)
    sol = solve_dual(rewards, features, log_resp, log_v, 0.5, None)
    expected = sample_log_weights(sol.theta, sol.eta, 0.0, rewards, features, log_resp, log_v)
    np.testing.assert_allclose(sol.log_p, expected, atol=1e-9)


@pytest.mark.parametrize("n_options", [1, 3])
def test_constant_rewards_give_uniform_weights(n_options):
    rng = np.random.default_rng(0)
    _, features, log_resp, _ = random_problem(rng, n_options=n_options)
    log_v = np.zeros(40)
    sol = solve_dual(np.full(40, -7.0), features, log_resp, log_v, 1.0, 1.0)
    marginal = np.exp(logsumexp(sol.log_p, axis=1))
    assert np.all(np.isfinite(sol.log_p))
    np.testing.assert_allclose(marginal, 1.0 / 40, rtol=1e-6)


@pytest.mark.parametrize("c", [1e-9, 1e-3, 10.0, 1e9])
def test_reward_scaling_scales_eta_and_keeps_weights(c):
    rng = np.random.default_rng(5)
    rewards, features, log_resp, log_v = random_problem(rng, n_options=3)
    base = solve_dual(rewards, features, log_resp, log_v, 0.8, 1.0)
    scaled = solve_dual(c * rewards, features, log_resp, log_v, 0.8, 1.0)
    assert scaled.eta == pytest.approx(c * base.eta, rel=1e-9)
    assert scaled.xi == pytest.approx(c * base.xi, rel=1e-9, abs=1e-12 * c)
    np.testing.assert_allclose(scaled.log_p, base.log_p, atol=1e-9)


def test_one_sample_gets_all_the_weight():
    sol = solve_dual(np.array([3.0]), np.zeros((1, 0)), np.zeros((1, 1)), np.zeros(1), 1.0, None)
    assert np.exp(sol.log_p) == pytest.approx(np.ones((1, 1)))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    log10_scale=st.floats(-12, 12),
    n=st.integers(1, 60),
    n_options=st.integers(1, 6),
    kappa=st.one_of(st.none(), st.floats(0.0, 10.0)),
    epsilon=st.floats(1e-3, 5.0),
    duplicated=st.booleans(),
    heavy_tailed=st.booleans(),
)
def test_solution_is_finite_and_respects_kl(
    seed, log10_scale, n, n_options, kappa, epsilon, duplicated, heavy_tailed
):
    rng = np.random.default_rng(seed)
    rewards, features, log_resp, log_v = random_problem(rng, n=n, n_options=n_options)
    if heavy_tailed:
        rewards = rng.standard_cauchy(n)
    if duplicated:
        rewards = np.round(rewards)
    rewards = rewards * 10.0**log10_scale
    sol = solve_dual(rewards, features, log_resp, log_v, epsilon, kappa)
    assert np.all(np.isfinite(sol.log_p)) or np.all(np.isfinite(np.exp(sol.log_p)))
    assert np.isfinite(sol.eta) and sol.eta > 0 and np.isfinite(sol.xi) and sol.xi >= 0
    assert np.exp(logsumexp(sol.log_p)) == pytest.approx(1.0, abs=1e-9)
    diag = diagnostics(sol.log_p, log_resp, log_v, features)
    assert diag.kl <= epsilon * 1.1 + 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_dual_hessian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    rewards, features, log_resp, log_v = random_problem(rng)
    x = np.array([*rng.normal(size=2), rng.uniform(0.3, 3.0), rng.uniform(0.0, 2.0)])

    def grad(x):
        return dual(x[:2], x[2], x[3], rewards, features, np.zeros(2), log_resp, log_v, 0.5, 0.3)[1]

    h = 1e-6
    numeric = np.array([(grad(x + h * e) - grad(x - h * e)) / (2 * h) for e in np.eye(4)])
    hess = dual_hessian(x[:2], x[2], x[3], rewards, features, log_resp, log_v)
    np.testing.assert_allclose(hess, numeric, rtol=1e-5, atol=1e-8)
    assert np.all(np.linalg.eigvalsh(hess) >= -1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_solver_agrees_with_a_general_purpose_minimiser(seed):
    """solve_dual (Newton) against scipy's L-BFGS-B on the raw, unnormalised dual."""
    rng = np.random.default_rng(seed)
    rewards, features, log_resp, log_v = random_problem(rng, n=60, n_options=3)
    log_v = log_v - logsumexp(log_v)
    kappa = 0.95 * entropy_of(log_resp, log_v)
    feature_mean = np.exp(log_v) @ features

    def fun(x):
        return dual(x[:2], x[2], x[3], rewards, features, feature_mean, log_resp, log_v, 0.6, kappa)

    ref = minimize(
        fun,
        np.array([0, 0, 1.0, 0]),
        jac=True,
        method="L-BFGS-B",
        bounds=[(None, None)] * 2 + [(1e-8, None), (0, None)],
        options={"ftol": 1e-14, "gtol": 1e-10},
    )
    sol = solve_dual(rewards, features, log_resp, log_v, 0.6, kappa)
    assert sol.success
    assert fun(np.concatenate([sol.theta, [sol.eta, sol.xi]]))[0] <= ref.fun + 1e-9
    np.testing.assert_allclose([sol.eta, sol.xi], ref.x[2:], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(sol.theta, ref.x[:2], rtol=1e-4, atol=1e-6)
