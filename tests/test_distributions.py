"""Hierarchical policy densities, sampling and weighted maximum likelihood against closed forms."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from hireps.distributions import (
    GaussianGating,
    HierarchicalPolicy,
    LinearGaussian,
    bound_entropy_loss,
    fit_gating,
    fit_linear_gaussian,
    stratified_choice,
)


def random_policy(rng, n_options=3, d=2, c=1):
    a = rng.normal(size=(n_options, d, d))
    covs = a @ np.swapaxes(a, 1, 2) + 0.5 * np.eye(d)
    options = LinearGaussian(rng.normal(size=(n_options, d, c)), rng.normal(size=(n_options, d)), covs)
    b = rng.normal(size=(n_options, c, c))
    gating = GaussianGating(
        rng.dirichlet(np.ones(n_options)),
        rng.normal(size=(n_options, c)),
        b @ np.swapaxes(b, 1, 2) + 0.5 * np.eye(c),
    )
    return HierarchicalPolicy(gating, options)


def test_log_prob_matches_scipy_mixture():
    rng = np.random.default_rng(0)
    policy = random_policy(rng)
    s = rng.normal(size=(7, 1))
    a = rng.normal(size=(7, 2))
    g = policy.gating
    expected = []
    for si, ai in zip(s, a, strict=True):
        gate = np.array(
            [
                p * multivariate_normal(m, c).pdf(si)
                for p, m, c in zip(g.priors, g.context_means, g.context_covs, strict=True)
            ]
        )
        gate /= gate.sum()
        mix = sum(
            gate[o]
            * multivariate_normal(
                policy.options.gains[o] @ si + policy.options.offsets[o], policy.options.covs[o]
            ).pdf(ai)
            for o in range(3)
        )
        expected.append(np.log(mix))
    np.testing.assert_allclose(policy.log_prob(a, s), expected, rtol=1e-10)
    resp = np.exp(policy.log_responsibilities(a, s))
    np.testing.assert_allclose(resp.sum(axis=1), 1.0)


def test_samples_have_the_option_moments():
    rng = np.random.default_rng(1)
    policy = random_policy(rng, n_options=2, c=0)
    actions, options = policy.sample(rng=np.random.default_rng(2), n=40000)
    for o in range(2):
        chosen = actions[options == o]
        np.testing.assert_allclose(chosen.mean(axis=0), policy.means_[o], atol=0.05)
        np.testing.assert_allclose(np.cov(chosen.T), policy.covs_[o], atol=0.1)
    np.testing.assert_allclose(np.bincount(options) / 40000, policy.priors_, atol=1 / 40000 + 1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_stratified_choice_gives_floor_or_ceil_counts(seed):
    rng = np.random.default_rng(seed)
    probs = rng.dirichlet(np.ones(6))
    n = 37
    counts = np.bincount(stratified_choice(np.tile(probs, (n, 1)), rng), minlength=6)
    assert counts.sum() == n
    assert np.all(counts >= np.floor(n * probs)) and np.all(counts <= np.ceil(n * probs))


def test_weighted_ml_equals_closed_form():
    rng = np.random.default_rng(3)
    n, d, c = 50, 3, 2
    actions, contexts = rng.normal(size=(n, d)), rng.normal(size=(n, c))
    weights = rng.dirichlet(np.ones(n), size=2) * np.array([[0.3], [0.7]])
    previous = random_policy(rng, n_options=2, d=d, c=c)
    fit = fit_linear_gaussian(actions, contexts, weights, previous.options, ridge=0.0, cov_floor=np.zeros(2))
    x = np.hstack([np.ones((n, 1)), contexts])
    for o in range(2):
        w = weights[o] / weights[o].sum()
        beta = np.linalg.solve(x.T @ (w[:, None] * x), x.T @ (w[:, None] * actions))
        res = actions - x @ beta
        np.testing.assert_allclose(fit.offsets[o], beta[0], atol=1e-10)
        np.testing.assert_allclose(fit.gains[o], beta[1:].T, atol=1e-10)
        np.testing.assert_allclose(fit.covs[o], (w[:, None] * res).T @ res, rtol=1e-7)
    gating = fit_gating(contexts, weights, previous.gating, cov_floor=0.0)
    np.testing.assert_allclose(gating.priors, [0.3, 0.7])
    for o in range(2):
        np.testing.assert_allclose(
            gating.context_covs[o],
            np.cov(contexts.T, aweights=weights[o], bias=True),
            rtol=1e-7,
        )


def test_noise_free_linear_data_is_recovered_exactly():
    rng = np.random.default_rng(4)
    gain, offset = rng.normal(size=(2, 3)), rng.normal(size=2)
    contexts = rng.normal(size=(30, 3))
    actions = contexts @ gain.T + offset
    previous = random_policy(rng, n_options=1, d=2, c=3)
    fit = fit_linear_gaussian(
        actions,
        contexts,
        np.full((1, 30), 1 / 30),
        previous.options,
        ridge=0.0,
        cov_floor=np.zeros(1),
    )
    np.testing.assert_allclose(fit.gains[0], gain, atol=1e-10)
    np.testing.assert_allclose(fit.offsets[0], offset, atol=1e-10)
    assert np.all(np.linalg.eigvalsh(fit.covs[0]) > 0)  # the ridge keeps a degenerate fit PD


def test_zero_weight_option_keeps_its_parameters():
    rng = np.random.default_rng(5)
    previous = random_policy(rng, n_options=2, d=2, c=0)
    weights = np.vstack([np.full(10, 0.1), np.zeros(10)])
    fit = fit_linear_gaussian(
        rng.normal(size=(10, 2)),
        np.zeros((10, 0)),
        weights,
        previous.options,
        ridge=0.0,
        cov_floor=np.zeros(2),
    )
    np.testing.assert_array_equal(fit.offsets[1], previous.options.offsets[1])
    np.testing.assert_array_equal(fit.covs[1], previous.options.covs[1])


def test_non_positive_definite_covariance_is_rejected():
    with pytest.raises(ValueError, match="positive definite"):
        LinearGaussian(np.zeros((1, 2, 0)), np.zeros((1, 2)), np.array([[[1.0, 2.0], [2.0, 1.0]]]))


def _random_spd(rng, k, d, scale=1.0):
    a = rng.normal(size=(k, d, d)) * scale
    return a @ np.swapaxes(a, 1, 2) + 1e-3 * scale**2 * np.eye(d)


@pytest.mark.parametrize("seed", range(5))
def test_entropy_loss_bound_is_tight_minimal_and_only_where_violated(seed):
    rng = np.random.default_rng(seed)
    k, d, max_loss = 6, 5, 0.1
    old = _random_spd(rng, k, d)
    # Half the estimates collapse (lose far more than 0.1 nats/dim), half barely change.
    new = np.concatenate([0.01 * _random_spd(rng, k // 2, d), 0.98 * old[k // 2 :]])
    new[0] = np.outer(np.ones(d), np.ones(d))  # rank one: log det = -inf before the bound
    out = bound_entropy_loss(new, old, max_loss)
    loss = -(np.linalg.slogdet(out)[1] - np.linalg.slogdet(old)[1]) / (2 * d)  # nats per dimension
    assert np.all(np.linalg.eigvalsh(out) > 0)
    np.testing.assert_allclose(loss[: k // 2], max_loss, rtol=1e-9)  # tight where it acts
    np.testing.assert_array_equal(out[k // 2 :], new[k // 2 :])  # untouched where it does not
    for o in range(k // 2):
        # Σ = λ Σ_old + (1 − λ) S with λ the smallest meeting the bound: a slightly smaller λ violates it.
        lam = np.linalg.lstsq((old[o] - new[o]).reshape(-1, 1), (out[o] - new[o]).reshape(-1), rcond=None)[0][
            0
        ]
        np.testing.assert_allclose(out[o], lam * old[o] + (1 - lam) * new[o], atol=1e-12)
        smaller = (lam - 1e-6) * old[o] + (1 - lam + 1e-6) * new[o]
        assert -(np.linalg.slogdet(smaller)[1] - np.linalg.slogdet(old[o])[1]) / (2 * d) > max_loss


def test_entropy_loss_bound_rejects_bad_values():
    eye = np.eye(2)[None]
    for bad in (-0.1, np.nan, np.inf):
        with pytest.raises(ValueError, match="max_entropy_loss"):
            bound_entropy_loss(eye, eye, bad)


def test_fit_with_entropy_loss_bound_keeps_the_plain_fit_mean():
    rng = np.random.default_rng(7)
    policy = random_policy(rng, n_options=3, d=3, c=1)
    a, s = rng.normal(size=(40, 3)), rng.normal(size=(40, 1))
    w = rng.dirichlet(np.ones(40) * 0.05, size=3)  # few effective samples: the plain fit collapses
    kw = dict(ridge=1e-6, cov_floor=np.zeros(3))
    plain = fit_linear_gaussian(a, s, w, policy.options, **kw)
    bounded = fit_linear_gaussian(a, s, w, policy.options, max_entropy_loss=0.05, **kw)
    plain_loss = -(np.linalg.slogdet(plain.covs)[1] - np.linalg.slogdet(policy.options.covs)[1]) / 6
    assert np.all(plain_loss > 0.05)  # the case this is about: the plain fit loses more
    np.testing.assert_array_equal(bounded.offsets, plain.offsets)
    np.testing.assert_array_equal(bounded.gains, plain.gains)
    loss = -(np.linalg.slogdet(bounded.covs)[1] - np.linalg.slogdet(policy.options.covs)[1]) / 6
    assert np.all(loss <= 0.05 + 1e-9)
