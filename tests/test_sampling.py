"""Importance-sampled sample reuse (Section II-D)."""

import numpy as np
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from hireps.distributions import GaussianGating, HierarchicalPolicy, LinearGaussian
from hireps.sampling import SampleBuffer, SamplingDistribution


def gaussian(mean, var):
    d = len(mean)
    options = LinearGaussian(np.zeros((1, d, 0)), np.array([mean], float), var * np.eye(d)[None])
    return SamplingDistribution(
        HierarchicalPolicy(GaussianGating(np.ones(1), np.zeros((1, 0)), np.zeros((1, 0, 0))), options),
        0.0,
    )


def draw(q, n, rng):
    return q.policy.sample(rng=rng, n=n)[0]


def test_importance_weights_are_one_with_a_single_distribution():
    rng = np.random.default_rng(0)
    buf = SampleBuffer(capacity=100)
    q = gaussian([0.0, 0.0], 1.0)
    a = draw(q, 20, rng)
    buf.add(a, np.zeros((20, 0)), rng.normal(size=20), 1, q)
    np.testing.assert_array_equal(buf.log_importance_weights(), 0.0)


def test_importance_weights_follow_the_balance_heuristic():
    rng = np.random.default_rng(1)
    buf = SampleBuffer(capacity=25)
    qs = [gaussian([0.0], 1.0), gaussian([0.5], 0.8), gaussian([1.0], 0.5)]
    batches = [draw(q, 10, rng) for q in qs]
    for k, (q, a) in enumerate(zip(qs, batches, strict=True)):
        buf.add(a, np.zeros((10, 0)), np.zeros(10), k, q)
    # capacity 25: the oldest batch keeps its 5 newest samples
    assert len(buf) == 25
    kept = np.vstack(batches)[5:]
    np.testing.assert_array_equal(buf.actions, kept)
    counts = np.array([5, 10, 10])
    dens = np.column_stack([multivariate_normal(q.policy.means_[0], q.policy.covs_[0]).pdf(kept) for q in qs])
    expected = np.log(dens[:, -1] / (dens @ (counts / counts.sum())))
    np.testing.assert_allclose(buf.log_importance_weights(), expected, rtol=1e-9)


def test_distributions_without_kept_samples_are_dropped():
    rng = np.random.default_rng(2)
    buf = SampleBuffer(capacity=None)
    for k in range(3):
        q = gaussian([float(k)], 1.0)
        buf.add(draw(q, 8, rng), np.zeros((8, 0)), np.zeros(8), k, q)
        assert list(buf.distributions) == [k]
        assert len(buf) == 8


def test_reweighted_old_samples_estimate_the_newest_distribution():
    """Self-normalised importance sampling over the kept mixture is consistent for q_k."""
    rng = np.random.default_rng(3)
    buf = SampleBuffer(capacity=30000)
    qs = [gaussian([0.0], 1.0), gaussian([0.7], 1.0), gaussian([1.2], 0.6)]
    for k, q in enumerate(qs):
        buf.add(draw(q, 10000, rng), np.zeros((10000, 0)), np.zeros(10000), k, q)
    log_v = buf.log_importance_weights()
    w = np.exp(log_v - logsumexp(log_v))
    assert abs(w @ buf.actions[:, 0] - 1.2) < 0.02
    assert abs(w @ (buf.actions[:, 0] - 1.2) ** 2 - 0.6) < 0.03
