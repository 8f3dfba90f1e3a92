"""VersatileHiREPS against truth: every peak of multi-peak functions held precisely, discovery that goes on,
an archive that never loses a solution, deletion only within a basin, bounds, exact budget accounting,
determinism, bad input and exact save/load."""

import inspect
import json

import numpy as np
import pytest

import hireps
from hireps import VersatileHiREPS
from hireps._cma import CMAParams, CMAState, generation
from hireps.versatile.hillvalley import Edge, Probes, interior_points, one_basin

SQUARE = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
# Eight peaks in 5-D, pairwise at least 2 apart.
EIGHT = np.array(
    [
        [1, 1, 1, 0, 0],
        [1, -1, -1, 0, 0],
        [-1, 1, -1, 0, 0],
        [-1, -1, 1, 0, 0],
        [0, 0, 0, 1, 1],
        [0, 0, 0, -1, -1],
        [0, 0, 0, 1, -1],
        [0, 0, 0, -1, 1],
    ],
    dtype=float,
)


def peaks(peaks, heights=None, widths=None):
    """max_p h_p − 100 ‖a − p‖² / w_p²: basin p is where the term of peak p is the largest."""
    heights = np.zeros(len(peaks)) if heights is None else np.asarray(heights, dtype=float)
    widths = np.ones(len(peaks)) if widths is None else np.asarray(widths, dtype=float)

    def f(a):
        d2 = np.sum((a[:, None, :] - peaks[None]) ** 2, axis=2) / widths**2
        return np.max(heights - 100 * d2, axis=1)

    return f


def basin_of(x, peaks_, heights=None, widths=None):
    """The peak whose term is the maximum at x (the basin x lies in)."""
    heights = np.zeros(len(peaks_)) if heights is None else np.asarray(heights, dtype=float)
    widths = np.ones(len(peaks_)) if widths is None else np.asarray(widths, dtype=float)
    d2 = np.sum((np.atleast_2d(x)[:, None, :] - peaks_[None]) ** 2, axis=2) / widths**2
    return np.argmax(heights - 100 * d2, axis=1)


def run(opt, f, iterations, n=100, noise=0.0, rng=None, each=None):
    for _ in range(iterations):
        a = opt.ask(n)
        r = f(a) if not noise else f(a) + noise * rng.standard_normal(n)
        opt.tell(a, r)
        if each is not None:
            each(opt)
    return opt


def distances(solutions, peaks):
    """Distance from each peak to the nearest solution."""
    return np.sqrt(np.sum((solutions[:, None] - peaks[None]) ** 2, axis=2)).min(axis=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_four_equal_peaks_all_held_precisely(seed):
    opt = run(VersatileHiREPS(2, init_cov=2.0, rng=seed), peaks(SQUARE), 60)
    assert len(opt.solutions_) == 4  # one solution per basin: no duplicate survives
    assert np.all(distances(opt.solutions_, SQUARE) < 1e-3)
    np.testing.assert_allclose(opt.solution_values_, 0.0, atol=1e-3)


def test_eight_equal_peaks_in_5d_held():
    held = [
        np.sum(
            distances(run(VersatileHiREPS(5, init_cov=1.0, rng=s), peaks(EIGHT), 150).solutions_, EIGHT)
            < 1e-2
        )
        for s in range(3)
    ]
    assert np.mean(held) >= 7.5, held


def test_noisy_peaks_held_and_not_split():
    rng = np.random.default_rng(5)
    opt = run(VersatileHiREPS(2, init_cov=2.0, rng=1), peaks(SQUARE), 60, noise=0.1, rng=rng)
    assert 0.05 < opt.noise_ < 0.2  # the noise estimate is of the right size
    assert len(opt.solutions_) == 4  # one option per basin: noise neither split nor merged them
    assert np.all(distances(opt.solutions_, SQUARE) < 0.05)


def test_deterministic_task_has_zero_noise_estimate():
    opt = run(VersatileHiREPS(2, init_cov=2.0, rng=0), peaks(SQUARE), 10)
    assert opt.noise_ == 0.0


def test_unequal_peaks_the_best_is_refined_and_the_worse_are_kept_and_marked():
    heights = [0.0, -5.0, -10.0, -20.0]
    f = peaks(SQUARE, heights)
    opt = run(VersatileHiREPS(2, init_cov=2.0, rng=3), f, 80)
    assert len(opt.solutions_) == 4  # the worse peaks are other basins: kept as solutions
    assert sorted(basin_of(opt.solutions_, SQUARE, heights)) == [0, 1, 2, 3]
    assert np.all(np.diff(opt.solution_values_) <= 0)  # best first
    np.testing.assert_allclose(opt.solution_values_[0], 0.0, atol=1e-6)
    assert np.linalg.norm(opt.solutions_[0] - SQUARE[0]) < 1e-3
    assert opt.solution_status_[0] == "converged"
    # The worse ones stopped costing samples once they could not become the best, or converged first.
    assert set(opt.solution_status_[1:]) <= {"converged", "out of contention"}
    assert np.all(opt.solution_values_[1:] <= np.array(heights[1:]) + 1e-9)


def test_duplicates_in_one_basin_are_deleted_with_a_reason():
    # A Gaussian bump in 3-D: flat tails, so a first exploration may start several options on it; they are
    # tested against each other and against the archive, and only one solution remains.
    def bump(a):
        return 100 * np.exp(-0.5 * np.sum(a**2, axis=1))

    opt = VersatileHiREPS(3, init_cov=4.0, n_explore=400, rng=0)
    run(opt, bump, 60)
    assert len(opt.solutions_) == 1
    assert np.linalg.norm(opt.solutions_[0]) < 1e-3
    reasons = [why for h in opt.history_ for _, why in h.deleted]
    assert all("same basin" in why for why in reasons)


def _edge_test(f, xa, xb, noise=0.0, m=3):
    probes = Probes.empty(len(xa))
    a, b = probes.add(np.array([xa, xb], dtype=float))
    edge = Edge.between(probes, a, b, m)
    probes.values = f(probes.points)
    return one_basin(probes, edge, noise)


def test_hill_valley_test_separates_basins_and_joins_one():
    f = peaks(np.array([[-1.0, 0.0], [1.0, 0.0]]))
    assert not _edge_test(f, [-1.1, 0.1], [0.9, -0.2])  # a valley between: two basins
    assert _edge_test(f, [-1.1, 0.1], [-0.8, -0.2])  # one hill: one basin
    # Noisy: with the noise tolerance one basin stays one, a deep valley stays two.
    rng = np.random.default_rng(0)

    def noisy(x):
        return f(x) + 0.5 * rng.standard_normal(len(x))

    assert all(_edge_test(noisy, [-1.1, 0.1], [-0.8, -0.2], noise=0.5) for _ in range(50))
    assert not any(_edge_test(noisy, [-1.1, 0.1], [0.9, -0.2], noise=0.5) for _ in range(50))
    # The number of interior points grows with the distance, one per typical neighbour distance.
    assert [interior_points(d, 1.0) for d in (0.1, 1.5, 3.2, 100.0)] == [3, 3, 4, 5]


@pytest.mark.parametrize("n", [1, 7, 30])
def test_every_ask_returns_n_rows_and_every_evaluation_is_counted(n):
    opt = VersatileHiREPS(2, init_cov=2.0, rng=0)
    f = peaks(SQUARE)
    told = probes = 0
    for _ in range(3000 // n):
        a = opt.ask(n)
        assert a.shape == (n, 2) and opt.last_probes_.shape == (n,) and opt.last_options_.shape == (n,)
        assert np.all(opt.last_options_[opt.last_probes_] == -1)
        opt.tell(a, f(a))
        told, probes = told + n, probes + int(opt.last_probes_.sum())
    assert opt.n_evaluations_ == told and opt.n_probes_ == probes > 0
    assert sum(h.n_told for h in opt.history_) == told
    assert sum(h.n_probes for h in opt.history_) == probes
    assert np.all(distances(opt.solutions_, SQUARE) < 0.05)  # one episode at a time works too


def test_ask_without_n_gives_what_the_optimiser_can_use_and_stays_within_the_budget():
    opt = VersatileHiREPS(2, init_cov=2.0, budget=5000, rng=0)
    f = peaks(SQUARE)
    assert len(opt.ask()) == opt._discovery.size  # the first exploration
    opt._release_pending(set())
    while opt.n_evaluations_ < 5000:
        a = opt.ask()
        assert 1 <= len(a) <= 5000 - opt.n_evaluations_
        opt.tell(a, f(a))
    assert opt.n_evaluations_ == 5000
    assert np.all(distances(opt.solutions_, SQUARE) < 1e-3)


def test_untold_probes_are_asked_again_and_subsets_in_any_order_work():
    opt = VersatileHiREPS(2, init_cov=2.0, rng=0)
    f = peaks(SQUARE)
    rng = np.random.default_rng(1)
    for _ in range(100):
        a = opt.ask(40)
        keep = rng.permutation(40)[:25]  # a random subset, shuffled
        opt.tell(a[keep], f(a[keep]))
    assert len(opt.solutions_) == 4 and np.all(distances(opt.solutions_, SQUARE) < 1e-2)


def test_same_seed_same_run_and_other_seed_differs():
    f = peaks(SQUARE)
    a = run(VersatileHiREPS(2, init_cov=2.0, rng=7), f, 15)
    b = run(VersatileHiREPS(2, init_cov=2.0, rng=7), f, 15)
    c = run(VersatileHiREPS(2, init_cov=2.0, rng=8), f, 15)
    np.testing.assert_array_equal(a.solutions_, b.solutions_)
    assert repr(a.history_) == repr(b.history_)  # repr: NaN fields compare equal, floats exactly
    assert not np.array_equal(a.solutions_, c.solutions_)


# ------------------------------------------------------------------------------------------------------
# Discovery that goes on, and the archive
# ------------------------------------------------------------------------------------------------------


def _archive_snapshot(opt):
    return {
        int(i): (x.copy(), float(v))
        for i, x, v, archived in zip(
            opt.option_ids_,
            [opt._point(o) for o in opt._options],
            [opt._score(o) for o in opt._options],
            opt.archived_,
            strict=True,
        )
        if archived
    }


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_archive_never_loses_a_solution_and_restarts_never_reseed_an_archived_basin(seed):
    """Six peaks of unequal heights and widths in 2-D. After every update: an archived solution that is gone
    was replaced by a solution of its basin at least as good; a newly started option never starts in a basin
    that an archived solution held when its exploration began."""
    centres = np.array([[2.0, 2.0], [-2.0, 2.0], [2.0, -2.0], [-2.0, -2.0], [0.0, 0.0], [3.0, 0.0]])
    heights = np.array([0.0, -1.0, -2.0, 0.0, -3.0, -0.5])
    widths = np.array([1.0, 0.7, 1.2, 0.5, 0.8, 0.4])
    f = peaks(centres, heights, widths)
    opt = VersatileHiREPS(2, init_cov=4.0, rng=seed)
    archive = _archive_snapshot(opt)
    held_at_restart: set[int] = set()
    restarts_seen = opt._discovery.restarts
    restarts_with_seeds = 0
    for _ in range(150):
        a = opt.ask(60)
        opt.tell(a, f(a))
        now = _archive_snapshot(opt)
        for i, (x, v) in archive.items():
            if i in now:
                continue
            basin = basin_of(x, centres, heights, widths)[0]
            others = [
                opt._score(o)
                for o in opt._options
                if basin_of(opt._point(o), centres, heights, widths)[0] == basin
            ]
            assert others and max(others) >= v - 1e-12, (i, basin, v, others)
        info = opt.history_[-1]
        if info.seeded:
            new = opt._options[-info.seeded :]
            starts = {int(basin_of(o.seed_point, centres, heights, widths)[0]) for o in new}
            if opt._discovery.restarts > 1:
                restarts_with_seeds += 1
            assert not (starts & held_at_restart), (starts, held_at_restart)
        if opt._discovery.restarts != restarts_seen:  # a new exploration: what the archive holds now
            restarts_seen = opt._discovery.restarts
            held_at_restart = {int(basin_of(x, centres, heights, widths)[0]) for x, _ in now.values()}
        archive = now
    assert opt._discovery.restarts >= 3
    assert sorted(set(basin_of(opt.solutions_, centres, heights, widths))) == list(range(6))


def test_a_small_basin_the_first_exploration_misses_is_found_by_a_later_restart():
    """A broad peak at the initial mean and a narrow, higher one off to the side (about one draw in 700 of
    the initial distribution is good enough there to be a candidate): the first exploration (64 draws)
    misses it, later and larger ones find it; its option starts in a later restart and refines it."""
    top = np.array([2.5, 2.5])
    f = peaks(np.array([[0.0, 0.0], top]), heights=[0.0, 5.0], widths=[3.0, 0.3])
    for seed in range(4):
        opt = VersatileHiREPS(2, init_cov=4.0, rng=seed)
        for _ in range(300):
            a = opt.ask(50)
            opt.tell(a, f(a))
            if np.linalg.norm(opt.solutions_[0] - top) < 1e-3 and opt.solution_status_[0] != "live":
                break
        started = [h.restarts for h in opt.history_ if h.seeded]
        assert started[0] == 1  # the first exploration found the broad peak only
        assert np.linalg.norm(opt.solutions_[0] - top) < 1e-3, (seed, opt.solutions_[:2])
        np.testing.assert_allclose(opt.solution_values_[0], 5.0, atol=1e-6)
        assert max(started) > 1  # the narrow peak's option came from a later restart
        assert len(opt.solutions_) == 2  # and the broad one is kept


@pytest.mark.parametrize("seed", range(6))
def test_every_asked_row_lies_in_the_box(seed):
    rng = np.random.default_rng(seed)
    d = int(rng.integers(1, 5))
    lower = rng.uniform(-3, 0, d)
    upper = lower + rng.uniform(0.1, 4, d)
    if seed == 5:  # a half-open box
        upper[0] = np.inf
    centre = rng.uniform(-4, 4, (3, d))  # optima inside and outside the box

    def f(a):
        return -np.min(np.sum((a[:, None] - centre[None]) ** 2, axis=2), axis=1)

    init_mean = np.where(np.isfinite(upper), (lower + upper) / 2, lower + 1.0)
    opt = VersatileHiREPS(d, init_mean=init_mean, init_cov=4.0, bounds=(lower, upper), rng=seed)
    for _ in range(60):
        a = opt.ask(int(rng.integers(1, 80)))
        assert np.all(a >= lower) and np.all(a <= upper)
        opt.tell(a, f(a))
    assert np.all(opt.solutions_ >= lower) and np.all(opt.solutions_ <= upper)


def test_an_optimum_on_a_bound_is_reached_from_inside():
    """The five-uneven-peak trap (CEC 2013 F1): both optima, 200 at x = 0 and x = 30, lie on the bounds."""
    from hireps.tasks.multimodal import get_function, peak_ratio

    fn = get_function("F1")
    opt = VersatileHiREPS(1, bounds=(fn.lower, fn.upper), budget=fn.budget, rng=0)
    while opt.n_evaluations_ < fn.budget:
        a = opt.ask()
        assert np.all((a >= 0) & (a <= 30))
        opt.tell(a, fn.raw(a))
    assert peak_ratio(fn, opt.solutions_, 1e-5) == 1.0
    np.testing.assert_allclose(np.sort(opt.solutions_[:2, 0]), [0.0, 30.0], atol=1e-6)


def test_the_budget_plans_the_restarts():
    f = peaks(SQUARE)
    opt = VersatileHiREPS(2, init_cov=2.0, budget=3000, rng=0)
    while opt.n_evaluations_ < 3000:
        a = opt.ask(50)
        opt.tell(a, f(a))
        # no exploration starts unless it leaves as many evaluations again for its options
        if opt.phase_ == "explore" and opt.history_[-1].restarts > 1:
            assert 2 * opt._discovery.size <= 3000 - (opt.n_evaluations_ - len(opt._discovery.f))
    assert np.all(distances(opt.solutions_, SQUARE) < 1e-3)


def test_a_clustering_takes_at_most_half_of_what_a_budget_has_left():
    # A rugged, noisy 20-D reward (valleys along almost every chord) and a small budget told 15 at a time,
    # as on the robot (fig9: 1,500 episodes): every candidate fails test after test against its nearest
    # better points. Uncapped, the clustering asked probes to the end of the budget and no option ever
    # searched; capped, its tests take at most half of what was left when it began.
    d, n, budget = 20, 15, 1500
    noise = np.random.default_rng(2)

    def f(x):
        return np.cos(3 * np.pi * x).sum(axis=1) + 0.1 * noise.standard_normal(len(x))

    opt = VersatileHiREPS(d, budget=budget, rng=1)
    started, searching = None, 0
    while opt.n_evaluations_ < budget:
        a = opt.ask(n)
        opt.tell(a, f(a))
        if opt.phase_ == "seed" and started is None:
            started = opt.n_evaluations_ - n
        searching += opt.phase_ == "search"
    noise_repeats = 5
    assert started is not None and opt.n_probes_ <= (budget - started) // 2 + noise_repeats
    assert searching >= 30 and len(opt.solutions_) == opt.n_options


def test_at_the_end_of_a_budget_options_that_cannot_catch_up_get_the_low_share():
    # The via-point task at the paper's 6,180 samples: at the end two options lie 9 below the best. Their
    # recent improvement extrapolated over 50 generations reached the best (three equal shares); over the
    # generations the budget still pays for (5 each) it does not, so the best option draws the most.
    from hireps.tasks import ViaPoint

    task = ViaPoint()
    opt = VersatileHiREPS(10, task.init_mean, task.init_cov, budget=6180, rng=0)
    for _ in range(206):
        a = opt.ask(30)
        info = opt.tell(a, task.evaluate(a))
    values, shares = np.array(info.values), np.array(info.shares)
    best = int(np.argmax(values))
    behind = values < values[best] - 5
    assert behind.sum() == 2
    np.testing.assert_allclose(shares[behind], opt.low_share * shares[best])


def test_a_capped_clustering_lets_tested_candidates_stand_apart_and_joins_untested_ones():
    from hireps.versatile.discovery import ClusterStage

    # four candidates on a line in a valley-everywhere reward; each test has 3 interior points
    x = np.array([[0.0], [1.0], [2.0], [3.0]])
    f = np.array([4.0, 3.0, 2.0, 1.0])
    stage = ClusterStage.build(
        np.zeros((0, 1)), np.zeros(0), [], x, f, x.copy(), 1.0, False, False, neighbours=3, max_probes=7
    )
    # the first round fits two tests (candidates 1 and 2; candidate 0 has no better point)
    assert [(i, k) for i, k, _ in stage.edges] == [(1, 0), (2, 1)] and stage.spent == 7
    stage.probes.values[np.isnan(stage.probes.values)] = -10.0  # deep valleys: both tests fail
    assert stage.advance(0.0)  # the cap is reached: the clustering is over
    assert stage.link == [-1, -1, -1, 2]  # 1 and 2 apart (tested), 3 joined its nearest better (untested)
    assert [s.value for s in stage.seeds(0.15, 1)] == [4.0, 3.0, 2.0]


# ------------------------------------------------------------------------------------------------------
# Parameters, state and bad input
# ------------------------------------------------------------------------------------------------------


def test_the_last_two_batches_of_a_budget_hold_no_probes():
    # Chord points between basins are often far worse than either end (the via-point task: thousands below
    # the modes); at the end of a budget a test could save nothing, so none is asked there. This seed once
    # tested a solution archived in the second-to-last batch: the last batch's mean reward was -103.
    from hireps.tasks import ViaPoint

    task = ViaPoint()
    rng = np.random.default_rng(np.random.SeedSequence(0).spawn(1)[0].spawn(3)[0])
    opt = VersatileHiREPS(10, task.init_mean, task.init_cov, budget=20_000, rng=rng)
    probes = []
    for _ in range(100):
        a = opt.ask(200)
        probes.append(int(opt.last_probes_.sum()))
        opt.tell(a, task.evaluate(a))
    assert sum(probes) > 0 and probes[-2:] == [0, 0]


def test_get_params_are_the_constructor_arguments_and_rebuild_the_optimiser():
    args = dict(
        action_dim=2,
        init_mean=[0.5, -0.5],
        init_cov=[[2.0, 0.3], [0.3, 1.0]],
        n_options=5,
        popsize=12,
        bounds=([-3.0, -3.0], [3.0, np.inf]),
        budget=4000,
    )
    opt = VersatileHiREPS(**args, rng=3)
    params = opt.get_params()
    assert list(params) == [p for p in inspect.signature(VersatileHiREPS).parameters if p != "rng"]
    for key, value in args.items():
        assert params[key] == (list(map(list, value)) if key == "bounds" else value), key
    assert json.loads(json.dumps(params)) == params
    rebuilt = VersatileHiREPS(**params, rng=3)
    f = peaks(SQUARE)
    run(opt, f, 5)
    run(rebuilt, f, 5)
    np.testing.assert_array_equal(opt.solutions_, rebuilt.solutions_)
    assert (
        "n_options=5" in repr(opt)
        and "budget=4000" in repr(opt)
        and repr(opt).startswith("VersatileHiREPS(2")
    )


@pytest.mark.parametrize("stop", [1, 2, 3, 8, 25, 60])  # explore, clustering, search, merges, restarts
@pytest.mark.parametrize("pending", [False, True])
@pytest.mark.parametrize("reuse", [False, True])
def test_save_load_continues_bit_identically(tmp_path, stop, pending, reuse):
    f = peaks(SQUARE)
    rng = np.random.default_rng(2)
    ref = VersatileHiREPS(2, init_cov=2.0, reuse=reuse, rng=4)
    cut = VersatileHiREPS(2, init_cov=2.0, reuse=reuse, rng=4)
    noise = [1e-3 * rng.standard_normal(50) for _ in range(80)]
    for i in range(80):
        if i == stop:
            a = cut.ask(50) if pending else None
            cut.save(tmp_path / "opt.npz")
            cut = hireps.load(tmp_path / "opt.npz")
            assert isinstance(cut, VersatileHiREPS)
            if pending:
                np.testing.assert_array_equal(cut._pending[1], a)
        for opt in (ref, cut):
            if not (opt is cut and pending and i == stop):
                a = opt.ask(50)
            else:
                a = cut._pending[1].copy()
            opt.tell(a, f(a) + noise[i])
    np.testing.assert_array_equal(ref.solutions_, cut.solutions_)
    np.testing.assert_array_equal(ref.policy_.covs_, cut.policy_.covs_)
    assert repr(ref.history_) == repr(cut.history_)
    assert ref.rng_.bit_generator.state == cut.rng_.bit_generator.state


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="action_dim"):
        VersatileHiREPS(0)
    with pytest.raises(ValueError, match="n_options"):
        VersatileHiREPS(2, n_options=0)
    with pytest.raises(ValueError, match="low_share"):
        VersatileHiREPS(2, low_share=0.0)
    with pytest.raises(ValueError, match="popsize"):
        VersatileHiREPS(2, popsize=2)
    with pytest.raises(ValueError, match="init_cov"):
        VersatileHiREPS(2, init_cov=-np.eye(2))
    with pytest.raises(ValueError, match="budget"):
        VersatileHiREPS(2, budget=0)
    with pytest.raises(ValueError, match="reuse"):
        VersatileHiREPS(2, reuse=1)
    with pytest.raises(ValueError, match="bounds"):
        VersatileHiREPS(2, bounds=([0.0, 0.0], [1.0, 0.0]))
    with pytest.raises(ValueError, match="bounds"):
        VersatileHiREPS(2, bounds=[0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="inside bounds"):
        VersatileHiREPS(2, init_mean=[5.0, 0.0], bounds=(-1.0, 1.0))
    opt = VersatileHiREPS(2)
    with pytest.raises(ValueError, match="pending ask"):
        opt.tell(np.zeros((1, 2)), [0.0])
    for n in (0, -1, 2.5):
        with pytest.raises(ValueError, match="n >= 1"):
            opt.ask(n)
    with pytest.raises(ValueError, match="contexts"):
        opt.ask(3, contexts=np.zeros((3, 1)))
    a = opt.ask(3)
    with pytest.raises(ValueError, match="NaN or inf"):
        opt.tell(a, [0.0, np.nan, 1.0])
    with pytest.raises(ValueError, match="NaN or inf"):
        opt.tell(a, [0.0, np.inf, 1.0])
    with pytest.raises(ValueError, match="shape"):
        opt.tell(a, [0.0, 1.0])
    with pytest.raises(ValueError, match="never asked"):
        opt.tell(a + 1.0, [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="twice"):
        opt.tell(a[[0, 0]], [0.0, 1.0])
    opt.tell(a, [0.0, 1.0, 2.0])  # the failed tells changed nothing


def test_one_cma_generation_matches_the_equations_on_a_sphere():
    """The CMA-ES update itself: on a sphere a single option converges linearly, σ adapts both ways."""
    d = 5
    p = CMAParams.default(d, 24)
    np.testing.assert_allclose(p.weights[: p.mu].sum(), 1.0)
    assert p.weights[p.mu :].sum() < 0
    rng = np.random.default_rng(0)
    state = CMAState.start(np.full(d, 3.0), 1.0)
    for _ in range(150):
        x = state.sample(24, rng)
        generation(state, x, -np.sum(x**2, axis=1), p, max_std=10.0)
    assert np.linalg.norm(state.mean) < 1e-6 and state.sigma < 1e-5
    grow = CMAState.start(np.full(d, 1e3), 1e-2)  # far away, tiny step: σ must grow
    for _ in range(30):
        x = grow.sample(24, rng)
        generation(grow, x, -np.sum(x**2, axis=1), p, max_std=1e6)
    assert grow.sigma > 1.0


def test_a_corrupted_file_is_refused(tmp_path):
    opt = run(VersatileHiREPS(2, init_cov=2.0, rng=0), peaks(SQUARE), 8)
    opt.save(tmp_path / "ok.npz")
    arrays = dict(np.load(tmp_path / "ok.npz"))
    for key, bad in [("state/options/0/mean", np.nan), ("state/priors", np.inf)]:
        broken = dict(arrays)
        broken[key] = np.full_like(arrays[key], bad)
        np.savez(tmp_path / "bad.npz", **broken)
        with pytest.raises(ValueError):
            hireps.load(tmp_path / "bad.npz")
    broken = dict(arrays)
    broken["state/options/0/cov"] = arrays["state/options/0/cov"][:, :1]
    np.savez(tmp_path / "bad.npz", **broken)
    with pytest.raises(ValueError, match="shape"):
        hireps.load(tmp_path / "bad.npz")
    meta = json.loads(str(arrays["meta"]))
    meta["options"][0]["status"] = "lost"
    broken = {**arrays, "meta": np.array(json.dumps(meta))}
    np.savez(tmp_path / "bad.npz", **broken)
    with pytest.raises(ValueError, match="status"):
        hireps.load(tmp_path / "bad.npz")


# ------------------------------------------------------------------------------------------------------
# Contexts
# ------------------------------------------------------------------------------------------------------

SWITCH = 0.2


def _two_linear_peaks(x, s):
    """R(x; s) = max of two peaks whose optima move linearly with s: A (height −s) is the best below
    s* = 0.2, B (height s − 0.4) above. The optimal policy is piecewise linear in s with a jump at s*."""
    s = np.asarray(s)[:, 0]
    pa = np.stack([1 + 0.5 * s, -np.ones_like(s)], axis=1)
    pb = np.stack([-np.ones_like(s), 1 - 0.3 * s], axis=1)
    ra = -s - 10 * np.sum((x - pa) ** 2, axis=1)
    rb = (s - 0.4) - 10 * np.sum((x - pb) ** 2, axis=1)
    return np.maximum(ra, rb)


def _learn_contextual(seed, iterations=60, stop=None, path=None):
    rng = np.random.default_rng(seed + 1000)
    opt = VersatileHiREPS(2, np.zeros(2), 4 * np.eye(2), context_dim=1, rng=seed)
    for i in range(iterations):
        s = rng.uniform(-1, 1, (100, 1))
        a = opt.ask(contexts=s)
        if i == stop and path is not None:
            opt.save(path)  # with the ask pending
            opt = hireps.load(path)
        opt.tell(a, _two_linear_peaks(a, s), contexts=s)
    return opt


@pytest.mark.parametrize("seed", [0, 1])
def test_contextual_greedy_policy_switches_at_the_true_context_and_is_exact(seed):
    opt = _learn_contextual(seed)
    grid = np.linspace(-1, 1, 201)[:, None]
    means, values, options = opt.solutions(grid)
    greedy = means[:, 0]
    optimum = np.maximum(-grid[:, 0], grid[:, 0] - 0.4)
    assert np.max(optimum - _two_linear_peaks(greedy, grid)) < 1e-4  # the exact per-context optimum
    pa = np.stack([1 + 0.5 * grid[:, 0], -np.ones(len(grid))], axis=1)
    pb = np.stack([-np.ones(len(grid)), 1 - 0.3 * grid[:, 0]], axis=1)
    expected = np.where(grid < SWITCH, pa, pb)
    away = np.abs(grid[:, 0] - SWITCH) > 0.02
    np.testing.assert_allclose(greedy[away], expected[away], atol=1e-3)
    chose_b = greedy[:, 0] < 0
    switch = grid[np.argmax(chose_b), 0]
    assert np.all(chose_b[grid[:, 0] > switch]) and not np.any(chose_b[grid[:, 0] < switch])
    assert abs(switch - SWITCH) <= 0.02
    assert np.all(np.diff(values, axis=1) <= 0)  # best first
    # Two options are greedy, each in part of the contexts (a restart may have added a third, a backup).
    assert len(set(options[:, 0])) == 2
    probs = opt.gating_probs(grid)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0)
    np.testing.assert_array_equal(np.argmax(probs, axis=1), options[:, 0])
    policy = opt.policy_
    assert policy.context_dim == 1 and policy.n_options == len(opt.option_ids_)
    np.testing.assert_allclose(policy.option_means(grid)[np.arange(len(grid)), options[:, 0]], greedy)
    np.testing.assert_allclose(np.exp(policy.gating.log_probs(grid)).sum(axis=1), 1.0)


def test_a_contextual_quadratic_in_10d_is_solved_exactly_from_batches_larger_than_lambda():
    # One mode whose optimum moves with the context; 200 contexts per ask, λ = 32: a generation ranks only
    # samples drawn from the option's current distribution (several generations on one batch once kept
    # every greedy action about 2.3 from the optimum, σ growing while the covariance collapsed).
    task = np.random.default_rng(5)
    offset, gain = task.uniform(-2, 2, 10), 0.5 * task.standard_normal(10)
    contexts = np.random.default_rng(6)
    opt = VersatileHiREPS(10, init_cov=4.0, context_dim=1, budget=20_000, rng=7)
    for _ in range(100):
        s = contexts.uniform(-1, 1, (200, 1))
        a = opt.ask(contexts=s)
        opt.tell(a, -np.sum((a - offset - gain * s) ** 2, axis=1), contexts=s)
    grid = np.linspace(-1, 1, 101)[:, None]
    greedy = opt.solutions(grid)[0][:, 0]
    assert np.max(np.linalg.norm(greedy - offset - gain * grid, axis=1)) < 1e-3


def test_a_batch_larger_than_lambda_is_one_generation_of_all_its_samples():
    opt = VersatileHiREPS(2, np.zeros(2), np.eye(2), rng=0)
    f = peaks(SQUARE[:1])
    while not any(o.live for o in opt._options):
        a = opt.ask()
        opt.tell(a, f(a))
    (o,) = [o for o in opt._options if o.live]
    before = o.cma.generations
    a = opt.ask(5 * o.lam)
    assert np.all(opt.last_options_ == 0)
    opt.tell(a, f(a))
    assert o.cma.generations == before + 1 and not o.pending_f


def test_contextual_runs_are_deterministic_and_resume_bit_identically(tmp_path):
    a = _learn_contextual(3, iterations=12)
    b = _learn_contextual(3, iterations=12)
    c = _learn_contextual(3, iterations=12, stop=7, path=tmp_path / "ctx.npz")
    grid = np.linspace(-1, 1, 11)[:, None]
    for other in (b, c):
        np.testing.assert_array_equal(a.solutions(grid)[0], other.solutions(grid)[0])
        np.testing.assert_array_equal(a.values(grid), other.values(grid))
        assert repr(a.history_) == repr(other.history_)  # (NaN != NaN)
        assert a.rng_.bit_generator.state == other.rng_.bit_generator.state


def test_contextual_bad_contexts_are_refused():
    opt = VersatileHiREPS(2, context_dim=1)
    with pytest.raises(ValueError, match="contexts"):
        opt.ask(5)  # no contexts
    for bad in (np.full((3, 2), 0.1), np.array([[0.1], [np.nan]]), np.zeros((0, 1))):
        with pytest.raises(ValueError, match="contexts"):
            opt.ask(contexts=bad)
    with pytest.raises(ValueError, match="does not match"):
        opt.ask(4, contexts=np.zeros((3, 1)))
    s = np.linspace(-1, 1, 6)[:, None]
    a = opt.ask(contexts=s)
    with pytest.raises(ValueError, match="told contexts differ"):
        opt.tell(a, np.zeros(6), contexts=s + 1)
    with pytest.raises(ValueError, match="contexts"):
        opt.solutions(np.array([[np.inf]]))
    with pytest.raises(ValueError, match="no contexts"):
        VersatileHiREPS(2).ask(3, contexts=np.zeros((3, 1)))
    with pytest.raises(ValueError, match="context_dim"):
        VersatileHiREPS(2, context_dim=-1)
    with pytest.raises(ValueError, match="popsize"):
        VersatileHiREPS(2, context_dim=2, popsize=6)


def test_contextual_probes_of_one_test_share_neighbouring_contexts():
    opt = VersatileHiREPS(2, np.zeros(2), 4 * np.eye(2), context_dim=1, rng=0)
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, (200, 1))
    a = opt.ask(contexts=s)
    opt.tell(a, _two_linear_peaks(a, s), contexts=s)  # the exploration: the clustering tests start
    s = rng.uniform(-1, 1, (200, 1))
    opt.ask(contexts=s)
    stage = opt._stage
    assert stage is not None and opt.last_probes_.any()
    rank = np.empty(200, dtype=int)
    rank[np.argsort(s[:, 0], kind="stable")] = np.arange(200)
    rows = np.flatnonzero(opt.last_probes_)
    point_row = {int(p): r for r, p in zip(rows, opt._pending[3][rows], strict=True)}
    groups: dict[int, list[int]] = {}
    for p, r in point_row.items():
        groups.setdefault(stage.probes.groups[p], []).append(rank[r])
    assert len(groups) > 1
    for ranks in groups.values():  # each group on consecutive context ranks
        assert max(ranks) - min(ranks) == len(ranks) - 1


def _two_contextual_modes(rng):
    """A 10-D two-mode contextual quadratic: mode m's optimum o_m + g_m s moves with s (offsets at least
    2.5 apart in [-2, 2]^10, gains ~ N(0, 0.25 I)); mode A is better below s = 0.2, mode B above."""
    while True:
        offsets = rng.uniform(-2, 2, (2, 10))
        if np.linalg.norm(offsets[0] - offsets[1]) >= 2.5:
            break
    gains = 0.5 * rng.standard_normal((2, 10))

    def reward(x, s):
        u = s[:, 0]
        heights = np.stack([2 * (0.2 - u), 2 * (u - 0.2)], axis=1)
        optima = offsets[None] + gains[None] * u[:, None, None]
        return np.max(heights - np.sum((x[:, None] - optima) ** 2, axis=2), axis=1)

    return reward, offsets, gains


def _contextual_run(seed, iterations, check=None):
    task_seed, context_seed, opt_seed = np.random.SeedSequence(0).spawn(5)[seed].spawn(3)
    reward, offsets, gains = _two_contextual_modes(np.random.default_rng(task_seed))
    contexts = np.random.default_rng(context_seed)
    opt = VersatileHiREPS(10, init_cov=4.0, context_dim=1, budget=20_000, rng=np.random.default_rng(opt_seed))
    for _ in range(iterations):
        s = contexts.uniform(-1, 1, (200, 1))
        a = opt.ask(contexts=s)
        before = {o.id: o for o in opt._options if o.live}
        widening = {i for i, o in before.items() if not o.narrowing()}
        info = opt.tell(a, reward(a, s), contexts=s)
        if check is not None:
            check(info, widening)
    return opt, offsets, gains


def test_with_contexts_a_search_that_is_still_widening_is_never_deleted_as_a_duplicate():
    # A seed's search starts with a small step and widens while it looks for its slope; meanwhile its linear
    # mean is no point of its basin. Here (seed 0) the previous rule deleted the second mode's option at the
    # 6th update, widening (largest std 2.0, its widest), as "in the same basin" as the first mode's.
    def check(info, widening):
        for i, _ in info.deleted:
            assert i not in widening

    opt, offsets, gains = _contextual_run(0, 30, check)
    assert len(opt._options) == 2  # one option per mode, each near its mode's optimum at every context
    for s in (-0.5, 0.5):
        means = opt.solutions([[s]])[0][0]
        optima = offsets + gains * s
        assert np.min(np.linalg.norm(means[:, None] - optima[None], axis=2), axis=0).max() < 0.5


def test_with_a_budget_a_restart_starts_when_what_is_left_pays_once_for_an_option():
    # Seed 4's first exploration seeds both options in one mode; the one kept settles after 8,892 samples,
    # at the 51st of 100 updates. What is left (~9,800) pays once for that, not three times (the previous
    # rule): the restart finds the other mode, and the greedy policy is the per-context optimum on both sides.
    opt, offsets, gains = _contextual_run(4, 100)
    assert opt.history_[-1].restarts >= 2
    assert opt.n_evaluations_ == 20_000
    for s in (-0.6, 0.6):
        greedy = opt.solutions([[s]])[0][0, 0]
        best = offsets[0 if s < 0.2 else 1] + gains[0 if s < 0.2 else 1] * s
        assert np.linalg.norm(greedy - best) < 0.05


def test_with_a_budget_a_late_restart_starts_only_the_options_that_what_is_left_pays_for():
    # Himmelblau (CEC 2013 F4), the competition's 50,000 evaluations: the four optima are held long before
    # the end, and the last restart's clustering seeds a dozen basins with ~1,600 evaluations left. Before,
    # all twelve started and shared them: the run ended with 16 solutions, 12 of them unconverged searches.
    from hireps.tasks.multimodal import get_function

    fn = get_function("F4")
    opt = VersatileHiREPS(2, bounds=(fn.lower, fn.upper), budget=fn.budget, rng=0)
    while opt.n_evaluations_ < fn.budget:
        a = opt.ask()
        opt.tell(a, fn.raw(a))
    assert opt.history_[-1].restarts >= 5
    assert opt.solution_status_ == ("converged",) * 4
    assert np.all(opt.solution_values_ > fn.optimum_value - 1e-8)


def test_the_budget_holds_back_a_late_restarts_seeds_but_never_an_archived_options_best_row():
    # At the end of Himmelblau's budget nothing is affordable: a basin's seed waits, but the best row that an
    # archived option handed to a search of its own (it is no longer that option's solution) starts.
    from hireps.tasks.multimodal import get_function
    from hireps.versatile.discovery import Seed

    fn = get_function("F4")
    opt = VersatileHiREPS(2, bounds=(fn.lower, fn.upper), budget=fn.budget, rng=0)
    while opt.n_evaluations_ < fn.budget - 100:
        a = opt.ask(min(50, fn.budget - 100 - opt.n_evaluations_))
        opt.tell(a, fn.raw(a))
    assert not any(o.live for o in opt._options) and opt._finish_samples() > 100
    row = np.array([0.5, 0.5])
    opt._discovery.seeds = [Seed(row, float(fn.raw(row[None])[0]), 0.01)]
    assert opt._start_seeds() == 0 and len(opt._discovery.seeds) == 1
    opt._discovery.seeds.insert(0, Seed(row, float(fn.raw(row[None])[0]), 0.01, refine=True))
    assert opt._start_seeds() == 1 and opt._options[-1].live
    assert np.array_equal(opt._options[-1].seed_point, row) and len(opt._discovery.seeds) == 1


def test_with_reuse_an_option_converges_on_fewer_new_evaluations():
    # A 5-D quadratic: without reuse the option converges after 1,152 evaluations (48 generations of 24),
    # with reuse after about 700 (each generation carries about half of the last one's samples over).
    c = np.array([1.0, -2.0, 0.5, 3.0, -1.0])

    def f(x):
        return -np.sum((x - c) ** 2, axis=1)

    cost = {}
    for reuse in (False, True):
        opt = VersatileHiREPS(5, init_cov=16.0, budget=6000, reuse=reuse, rng=0)
        while not opt._options or opt._options[0].live:
            a = opt.ask()
            opt.tell(a, f(a))
        o = opt._options[0]
        assert o.why == "converged" and o.best_f > -1e-8
        cost[reuse] = (o.samples, o.samples / o.cma.generations)
    assert cost[False][1] >= 24
    assert cost[True][1] < 0.6 * 24 and cost[True][0] < 0.75 * cost[False][0]


def test_a_generation_steps_by_its_fresh_samples_when_others_were_carried_over():
    # Half of a generation's samples carried over from the last one, at the mean and best: ranked again they
    # keep the mean where it is and shorten the step-size path (σ shrinks); fed by the fresh samples alone,
    # which lie one unit away, the path is long (σ grows). The mean and covariance follow every sample.
    d, lam = 4, 24
    p = CMAParams.default(d, lam, 8.0, max_rate=0.4)
    rng = np.random.default_rng(0)
    x = np.vstack([np.zeros((lam // 2, d)), 0.3 * rng.standard_normal((lam // 2, d)) + 1.0])
    f = np.concatenate([np.zeros(lam // 2), -np.sum(x[lam // 2 :] ** 2, axis=1)])
    fresh = np.arange(lam) >= lam // 2
    states = {}
    for mask in (None, fresh, np.ones(lam, dtype=bool)):
        state = CMAState.start(np.zeros(d), 0.3)
        generation(state, x, f, p, np.inf, 0.0, mask)
        states["none" if mask is None else int(mask.sum())] = state
    assert states["none"].sigma == states[lam].sigma  # all fresh: the plain generation
    np.testing.assert_array_equal(states["none"].mean, states[lam // 2].mean)  # the mean follows every sample
    assert states[lam // 2].sigma > 0.3 > states["none"].sigma


def test_the_best_row_of_a_stalled_search_gets_a_search_of_its_own():
    # Vincent (CEC 2013 F7): 36 optima whose basins narrow towards the lower bound. A search that keeps its
    # breadth without beating a lucky best row is archived as stalled; before, that row stayed its solution,
    # 1e-4 to 5e-3 below the optimum (2 of 36 optima missed at 1e-4 in each of two tuning runs).
    from hireps.tasks.multimodal import get_function

    fn = get_function("F7")
    opt = VersatileHiREPS(2, bounds=(fn.lower, fn.upper), budget=fn.budget, rng=0)
    refined = 0
    while opt.n_evaluations_ < 12_000:
        before = {o.id: (o.best_x.copy(), o.best_f, o.last_f, o.seed_value) for o in opt._options if o.live}
        a = opt.ask()
        info = opt.tell(a, fn.raw(a))
        for i, why in info.archived:
            x, best, last, start = before[i]
            if why == "stalled" and best > last and best > start + 1e-6:
                new = [o for o in opt._options if o.id != i and np.array_equal(o.seed_point, x)]
                assert len(new) == 1 and new[0].live and new[0].best_f == best
                refined += 1
    assert refined >= 1
