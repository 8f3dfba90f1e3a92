"""Hostile inputs to a whole update (Hypothesis): the policy never turns NaN, covariances stay positive
definite, and the KL bound and the recorded entropy bound hold whenever the update reports success."""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hireps import HiREPS

REWARD_KINDS = ("normal", "constant", "cauchy", "duplicated", "one_outlier")


def rewards_of(kind, n, rng):
    if kind == "constant":
        return np.full(n, 3.0)
    if kind == "cauchy":
        return rng.standard_cauchy(n)
    if kind == "duplicated":
        return np.repeat(rng.normal(size=(n + 1) // 2), 2)[:n]
    if kind == "one_outlier":
        r = np.zeros(n)
        r[rng.integers(n)] = 1.0
        return r
    return rng.normal(size=n)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31),
    log10_scale=st.floats(-12, 12),
    kind=st.sampled_from(REWARD_KINDS),
    n=st.integers(1, 40),
    n_options=st.sampled_from([1, 2, 5, 20]),
    kappa=st.sampled_from([None, 1e-9, 0.5, 1.0, 1e6]),
    epsilon=st.sampled_from([1e-4, 0.5, 5.0]),
    context_dim=st.sampled_from([0, 2]),
    keep=st.sampled_from([None, 60]),
    near_singular=st.booleans(),
)
def test_updates_stay_finite_and_bounded(
    seed, log10_scale, kind, n, n_options, kappa, epsilon, context_dim, keep, near_singular
):
    rng = np.random.default_rng(seed)
    opt = HiREPS(
        3,
        context_dim=context_dim,
        n_options=n_options,
        epsilon=epsilon,
        kappa=kappa,
        keep_samples=keep,
        min_options=1,
        rng=seed,
    )
    for _ in range(3):
        s = rng.normal(size=(n, context_dim)) if context_dim else None
        if near_singular and context_dim:
            s[:, 1] = s[:, 0] * (1 + 1e-12)  # collinear context features
        a = opt.ask(n, contexts=s)
        r = rewards_of(kind, n, rng) * 10.0**log10_scale
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            info = opt.tell(a, r, contexts=s)
        policy = opt.policy_
        for array in (policy.priors_, policy.options.offsets, policy.options.gains, policy.covs_):
            assert np.all(np.isfinite(array))
        assert np.all(np.linalg.eigvalsh(policy.covs_) > 0)
        assert policy.priors_.sum() == pytest.approx(1.0)
        assert np.isfinite(info.eta) and info.eta > 0 and info.xi >= 0
        if info.dual_success:
            assert info.kl <= epsilon * 1.1 + 1e-9
            assert np.isnan(info.kappa) or info.entropy <= info.kappa * 1.1 + 1e-6


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_rewards_and_contexts_raise(bad):
    opt = HiREPS(2, context_dim=1, n_options=2, rng=0)
    s = np.zeros((4, 1))
    a = opt.ask(contexts=s)
    with pytest.raises(ValueError, match="NaN or inf"):
        opt.tell(a, np.array([0.0, bad, 0.0, 0.0]), contexts=s)
    with pytest.raises(ValueError, match="NaN or inf"):
        opt.ask(contexts=np.array([[bad]]))
