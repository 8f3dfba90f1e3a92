"""HiREPS and REPS as ask/tell optimisers: equivalences, convergence and versatility against truth."""

import itertools
import warnings
from dataclasses import astuple

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.special import logsumexp

from hireps import REPS, HiREPS

PEAKS = 3.0 * np.array([[np.cos(t), np.sin(t)] for t in 2 * np.pi * np.arange(3) / 3])


def three_peaks(actions):
    """Three equally good optima (reward 0) at PEAKS: −(squared distance to the closest one)."""
    return -((actions[:, None, :] - PEAKS[None]) ** 2).sum(-1).min(axis=1)


def run(opt, reward, iterations, n=None, contexts=None, rng=None):
    for _ in range(iterations):
        s = None if contexts is None else contexts(rng)
        a = opt.ask(n, contexts=s)
        opt.tell(a, reward(a, s) if contexts is not None else reward(a), contexts=s)
    return opt


def assert_same_history(a, b):
    """Bit-identical update records (NaN equal to NaN)."""
    assert len(a.history_) == len(b.history_)
    for x, y in zip(a.history_, b.history_, strict=True):
        np.testing.assert_array_equal(np.array(astuple(x), float), np.array(astuple(y), float))


def textbook_reps_update(actions, contexts, rewards, epsilon):
    """Independent contextual episodic REPS step: dual over (θ, log η) by BFGS, then weighted ML."""
    phi = contexts
    phi_hat = phi.mean(axis=0)
    r = rewards - rewards.max()

    def g(x):
        theta, eta = x[:-1], np.exp(x[-1])
        return eta * epsilon + theta @ phi_hat + eta * logsumexp((r - phi @ theta) / eta, b=1 / len(r))

    res = minimize(g, np.zeros(phi.shape[1] + 1), method="BFGS", options={"gtol": 1e-10})
    theta, eta = res.x[:-1], np.exp(res.x[-1])
    w = np.exp((r - phi @ theta) / eta)
    w /= w.sum()
    x = np.hstack([np.ones((len(r), 1)), contexts])
    beta = np.linalg.solve(x.T @ (w[:, None] * x), x.T @ (w[:, None] * actions))
    resid = actions - x @ beta
    return beta[0], beta[1:].T, (w[:, None] * resid).T @ resid


def test_reps_update_matches_a_textbook_reps():
    rng = np.random.default_rng(0)
    opt = REPS(2, context_dim=1, epsilon=0.5, init_cov=np.diag([1.0, 2.0]), rng=1)
    s = rng.uniform(-1, 1, size=(60, 1))
    a = opt.ask(contexts=s)
    r = -np.sum((a - np.array([1.0, -1.0]) * s) ** 2, axis=1)
    opt.tell(a, r, contexts=s)
    offset, gain, cov = textbook_reps_update(a, s, r, 0.5)
    np.testing.assert_allclose(opt.policy_.options.offsets[0], offset, atol=1e-5)
    np.testing.assert_allclose(opt.policy_.options.gains[0], gain, atol=1e-5)
    np.testing.assert_allclose(opt.policy_.covs_[0], cov, rtol=1e-4)
    assert opt.history_[-1].kl == pytest.approx(0.5, rel=1e-4)


@pytest.mark.parametrize("keep", [None, 150])
def test_one_option_equals_reps(keep):
    """The paper: "our approach reduces to REPS if we only use one option" — bit for bit."""
    hi = HiREPS(2, n_options=1, kappa=1.0, keep_samples=keep, init_cov=4.0, rng=7)
    reps = REPS(2, keep_samples=keep, init_cov=4.0, rng=7)
    for opt in (hi, reps):
        run(opt, three_peaks, 8, n=50)
    assert_same_history(hi, reps)
    np.testing.assert_array_equal(hi.policy_.means_, reps.policy_.means_)
    np.testing.assert_array_equal(hi.policy_.covs_, reps.policy_.covs_)
    assert all(h.xi == 0.0 for h in hi.history_)


def test_kappa_none_has_no_entropy_multiplier():
    opt = run(HiREPS(2, n_options=5, kappa=None, init_cov=9.0, rng=3), three_peaks, 10, n=60)
    assert all(h.xi == 0.0 for h in opt.history_)
    assert all(np.isnan(h.kappa) for h in opt.history_)


def test_same_seed_gives_identical_runs():
    runs = [
        run(HiREPS(2, n_options=6, keep_samples=120, init_cov=9.0, rng=11), three_peaks, 10, n=40)
        for _ in range(2)
    ]
    assert_same_history(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0].policy_.means_, runs[1].policy_.means_)
    other = run(HiREPS(2, n_options=6, keep_samples=120, init_cov=9.0, rng=12), three_peaks, 10, n=40)
    assert not np.array_equal(other.policy_.means_, runs[0].policy_.means_)


@pytest.mark.parametrize("keep", [None, 400])
def test_contextual_linear_quadratic_bandit_converges(keep):
    """Reward −‖a − (K s + b)‖²: the exact optimum is the linear policy K s + b."""
    gain = np.array([[1.0, -2.0], [0.5, 0.0], [0.0, 1.5]])
    bias = np.array([0.5, -1.0, 2.0])

    def reward(a, s):
        return -np.sum((a - (s @ gain.T + bias)) ** 2, axis=1)

    rng = np.random.default_rng(0)
    opt = REPS(3, context_dim=2, epsilon=0.5, init_cov=4.0, keep_samples=keep, rng=1)
    run(opt, reward, 60, contexts=lambda g: g.uniform(-1, 1, size=(100, 2)), rng=rng)
    np.testing.assert_allclose(opt.policy_.options.gains[0], gain, atol=0.02)
    np.testing.assert_allclose(opt.policy_.options.offsets[0], bias, atol=0.02)
    assert opt.history_[-1].mean_reward > -1e-3
    assert max(h.feature_error for h in opt.history_) < 1e-5


def test_hireps_keeps_an_option_at_every_peak_and_reps_collapses_to_one():
    hi = HiREPS(2, n_options=20, epsilon=0.3, kappa=1.0, init_cov=16.0, min_samples_per_option=5, rng=0)
    reps = REPS(2, epsilon=0.3, init_cov=16.0, rng=0)
    for opt in (hi, reps):
        run(opt, three_peaks, 100, n=200)

    def options_at(opt, peak):
        near = np.linalg.norm(opt.policy_.means_ - peak, axis=1) < 0.05
        return near & (opt.policy_.priors_ > 1e-3)

    for peak in PEAKS:
        assert options_at(hi, peak).any(), f"no live HiREPS option at {peak}"
    assert sum(options_at(reps, peak).any() for peak in PEAKS) == 1
    assert three_peaks(hi.policy_.means_).max() > -1e-3


def test_every_option_gets_its_minimum_samples():
    opt = HiREPS(2, n_options=8, min_samples_per_option=3, init_cov=9.0, rng=2)
    for _ in range(5):
        a = opt.ask(40)
        counts = np.bincount(opt.last_options_, minlength=opt.policy_.n_options)
        assert counts.min() >= 3
        opt.tell(a, three_peaks(a))


def test_options_are_deleted_but_never_below_the_minimum():
    opt = run(HiREPS(2, n_options=12, min_options=5, init_cov=9.0, rng=4), three_peaks, 40, n=60)
    counts = [h.n_options for h in opt.history_]
    assert counts[-1] < 12 and min(counts) >= 5
    assert all(a >= b for a, b in itertools.pairwise(counts))
    np.testing.assert_allclose(opt.policy_.priors_.sum(), 1.0)


def test_sample_reuse_uses_the_kept_samples():
    opt = run(HiREPS(2, n_options=4, keep_samples=90, init_cov=9.0, rng=5), three_peaks, 6, n=30)
    assert [h.n_samples for h in opt.history_] == [30, 60, 90, 90, 90, 90]


def test_kl_bound_holds_in_every_update():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ConstraintWarning would fail the test
        opt = run(
            HiREPS(2, n_options=6, epsilon=0.5, keep_samples=200, init_cov=9.0, rng=6),
            three_peaks,
            20,
            n=50,
        )
    assert all(h.kl <= 0.5 * 1.001 for h in opt.history_)
    assert all(h.entropy <= h.kappa * 1.001 + 1e-9 for h in opt.history_)


def test_entropy_loss_bound_holds_for_every_option_in_every_update():
    max_loss, d = 0.05, 2
    opt = HiREPS(
        d, n_options=4, min_options=4, max_entropy_loss=max_loss, keep_samples=60, init_cov=9.0, rng=8
    )
    plain = HiREPS(d, n_options=4, min_options=4, keep_samples=60, init_cov=9.0, rng=8)
    losses, plain_losses = [], []
    for o, out in ((opt, losses), (plain, plain_losses)):
        for _ in range(15):
            before = np.linalg.slogdet(o.policy_.options.covs)[1]
            run(o, three_peaks, 1, n=20)
            out.append((before - np.linalg.slogdet(o.policy_.options.covs)[1]) / (2 * d))
    assert np.max(losses) <= max_loss + 1e-9
    assert np.max(losses) >= 0.99 * max_loss  # it binds: without it the fits lose far more
    assert np.max(plain_losses) > 10 * max_loss


def test_entropy_loss_bound_stops_the_premature_collapse_on_the_via_point_task():
    """Plain weighted ML collapses its covariance on the via-point task's sharp ridges and stalls several
    reward units from its mode's exact optimum (median of these seeds > 4); with the bound REPS converges."""
    from hireps.tasks import ViaPoint

    task = ViaPoint()
    optima = task.mode_optima()
    gaps = {}
    for bound in (None, 0.03):
        gaps[bound] = []
        for seed in range(3):
            opt = REPS(
                10,
                epsilon=0.5,
                init_mean=task.init_mean,
                init_cov=task.init_cov,
                keep_samples=200,
                max_entropy_loss=bound,
                rng=seed,
            )
            run(opt, task.evaluate, 206, n=30)
            mean = opt.policy_.means_
            gaps[bound].append(optima[task.mode_of(mean)[0]].reward - task.evaluate(mean)[0])
    assert np.median(gaps[None]) > 4.0
    assert np.median(gaps[0.03]) < 2.0


def test_option_means_shapes():
    opt = HiREPS(3, context_dim=2, n_options=4, rng=0)
    s = np.zeros((5, 2))
    assert opt.policy_.option_means(s).shape == (5, 4, 3)
    with pytest.raises(AttributeError):
        _ = opt.policy_.means_
    opt0 = HiREPS(3, n_options=4, rng=0)
    assert opt0.policy_.means_.shape == (4, 3)
    assert opt0.ask(6).shape == (6, 3)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"epsilon": 0.0}, "epsilon"),
        ({"epsilon": float("nan")}, "epsilon"),
        ({"kappa": -1.0}, "kappa"),
        ({"init_cov": np.array([[1.0, 2.0], [2.0, 1.0]])}, "positive definite"),
        ({"init_cov": np.array([[1.0, 0.5], [0.0, 1.0]])}, "symmetric"),
        ({"init_mean": np.zeros(3)}, "init_mean"),
        ({"init_mean": np.array([0.0, np.nan])}, "NaN"),
        ({"n_options": 0}, "n_options"),
        ({"keep_samples": -1}, "keep_samples"),
        ({"max_entropy_loss": -0.1}, "max_entropy_loss"),
        ({"max_entropy_loss": float("inf")}, "max_entropy_loss"),
    ],
)
def test_bad_hyper_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HiREPS(2, **kwargs)


def test_bad_tell_raises_and_names_the_problem():
    opt = HiREPS(2, n_options=3, rng=0)
    with pytest.raises(ValueError, match="ask first"):
        opt.tell(np.zeros((1, 2)), np.zeros(1))
    a = opt.ask(10)
    with pytest.raises(ValueError, match="NaN"):
        opt.tell(a, np.full(10, np.nan))
    with pytest.raises(ValueError, match="shape"):
        opt.tell(a, np.zeros(9))
    with pytest.raises(ValueError, match="shape"):
        opt.tell(a[:, :1], np.zeros(10))
    with pytest.raises(ValueError, match="never asked"):
        opt.tell(a + 1.0, np.zeros(10))
    with pytest.raises(ValueError, match="twice"):
        opt.tell(np.vstack([a, a[:1]]), np.zeros(11))
    opt.tell(a[::-1][:7], np.zeros(7))  # any subset, any order
    with pytest.raises(ValueError, match="ask first"):
        opt.tell(a, np.zeros(10))


def test_contextual_ask_and_tell_validate_contexts():
    opt = HiREPS(2, context_dim=1, n_options=2, rng=0)
    with pytest.raises(ValueError, match="contexts"):
        opt.ask(5)
    with pytest.raises(ValueError, match="NaN"):
        opt.ask(contexts=np.array([[np.inf]]))
    s = np.linspace(0, 1, 4)[:, None]
    a = opt.ask(contexts=s)
    with pytest.raises(ValueError, match="differ"):
        opt.tell(a, np.zeros(4), contexts=s + 1)


def test_callers_arrays_are_not_mutated():
    opt = HiREPS(2, n_options=3, keep_samples=50, rng=0)
    a = opt.ask(20)
    r = three_peaks(a)
    a_copy, r_copy = a.copy(), r.copy()
    opt.tell(a, r)
    np.testing.assert_array_equal(a, a_copy)
    np.testing.assert_array_equal(r, r_copy)


def test_gating_picks_the_right_option_for_the_context():
    """The best action jumps from −2 to +2 at s = 0: no linear policy follows it, gated options can."""

    def reward(a, s):
        return -np.sum((a - np.where(s > 0, 2.0, -2.0)) ** 2, axis=1)

    rng = np.random.default_rng(0)
    draw = lambda g: g.uniform(-1, 1, size=(100, 1))  # noqa: E731
    hi = HiREPS(1, context_dim=1, n_options=6, epsilon=0.5, init_cov=4.0, min_samples_per_option=3, rng=0)
    reps = REPS(1, context_dim=1, epsilon=0.5, init_cov=4.0, rng=0)
    run(hi, reward, 60, contexts=draw, rng=rng)
    run(reps, reward, 60, contexts=draw, rng=np.random.default_rng(0))

    s = np.concatenate([np.linspace(-1, -0.2, 9), np.linspace(0.2, 1, 9)])[:, None]
    chosen = np.exp(hi.policy_.gating.log_probs(s)).argmax(axis=1)
    greedy = hi.policy_.option_means(s)[np.arange(len(s)), chosen]
    np.testing.assert_allclose(greedy[:, 0], np.where(s[:, 0] > 0, 2.0, -2.0), atol=0.05)
    linear = reps.policy_.option_means(s)[:, 0]
    assert reward(greedy, s).mean() > reward(linear, s).mean() + 0.5


def _one_outlier_run(kappa: float) -> list[tuple[object, list[str]]]:
    """The case the fuzz test found: 20 options in 3-D, ε = 0.5, three updates of 16 samples whose rewards
    are all 0 but one 1 (``default_rng(0)``); each update's info and the warnings it raised."""
    import warnings

    from hireps import ConstraintWarning

    rng = np.random.default_rng(0)
    opt = HiREPS(3, n_options=20, epsilon=0.5, kappa=kappa, min_options=1, rng=0)
    out = []
    for _ in range(3):
        a = opt.ask(16)
        r = np.zeros(16)
        r[rng.integers(16)] = 1.0
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConstraintWarning)
            info = opt.tell(a, r)
        out.append((info, [str(w.message) for w in caught]))
    return out


def test_an_unattainable_entropy_bound_is_relaxed_the_kl_bound_holds_and_both_are_recorded():
    """κ = 1e-9 × the entropy cannot be met within ε = 0.5: every update keeps KL ≤ ε, records the κ it
    used (relaxed, warned about) and meets it; none reports success with a bound broken (before the fix
    the third update reported success with KL 0.627 and η at its floor)."""
    for k, (info, messages) in enumerate(_one_outlier_run(kappa=1e-9)):
        assert info.kl <= 0.5 * (1 + 1e-3) + 1e-5, (k, info)
        assert info.kappa > 1e-6, (k, info)  # the relaxed bound, not the requested 1e-9 × entropy
        assert info.entropy <= info.kappa * (1 + 1e-3) + 1e-5, (k, info)
        assert info.dual_success, (k, info)
        assert any("relaxed" in m for m in messages), (k, messages)


def test_an_update_never_reports_success_while_a_bound_is_broken():
    for kappa in (1e-9, 0.5, 1.0):
        for info, _ in _one_outlier_run(kappa):
            kl_ok = info.kl <= 0.5 * 1.1 + 1e-9
            entropy_ok = np.isnan(info.kappa) or info.entropy <= info.kappa * 1.1 + 1e-6
            assert not info.dual_success or (kl_ok and entropy_ok), info
