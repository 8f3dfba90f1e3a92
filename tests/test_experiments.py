"""Trial runner, results files and the CMA-ES baseline."""

import io
import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from hireps.baselines import CMAES
from hireps.experiments import (
    RunSettings,
    TrialResult,
    curves_from_results,
    get_config,
    read_curves,
    run_trials,
    summarise,
)
from hireps.experiments.engine import ProgressBar
from hireps.experiments.results import format_table, write_curves, write_json
from hireps.experiments.runner import best_mode_rewards
from hireps.tasks import MODES, ViaPoint

TINY = RunSettings(samples_per_iteration=20, total_samples=200, keep_samples=40)
METHODS = [get_config(n) for n in ("hireps", "reps", "cmaes")]


def _same(a: list[TrialResult], b: list[TrialResult]) -> None:
    assert [(r.method, r.trial) for r in a] == [(r.method, r.trial) for r in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.mean_reward, y.mean_reward)
        np.testing.assert_array_equal(x.best_mode_reward, y.best_mode_reward)
        np.testing.assert_array_equal(x.final_means, y.final_means)


def test_results_do_not_depend_on_the_number_of_workers():
    serial = run_trials(METHODS, TINY, n_trials=3, seed=5, workers=1, progress=False)
    pooled = run_trials(METHODS, TINY, n_trials=3, seed=5, workers=2, progress=False)
    with ThreadPoolExecutor(3) as pool:
        threaded = run_trials(METHODS, TINY, n_trials=3, seed=5, executor=pool, progress=False)
    _same(serial, pooled)
    _same(serial, threaded)


def test_trials_are_independent_and_seeded():
    results = run_trials(METHODS[:1], TINY, n_trials=2, seed=0, workers=1, progress=False)
    assert not np.array_equal(results[0].mean_reward, results[1].mean_reward)
    other = run_trials(METHODS[:1], TINY, n_trials=2, seed=1, workers=1, progress=False)
    assert not np.array_equal(results[0].mean_reward, other[0].mean_reward)


def test_budget_and_records_have_the_documented_shape():
    s = RunSettings(samples_per_iteration=30, total_samples=100, keep_samples=0)
    (r,) = run_trials([get_config("reps")], s, n_trials=1, workers=1, progress=False)
    assert s.iterations == 3
    assert r.samples.tolist() == [30, 60, 90]
    assert r.best_mode_reward.shape == (3, len(MODES))
    assert r.n_options.tolist() == [1, 1, 1]
    # Best-mode records agree with the task on the final means.
    np.testing.assert_array_equal(r.best_mode_reward[-1], best_mode_rewards(ViaPoint(), r.final_means))


def _result_with_means(task: ViaPoint, means: np.ndarray, trial: int = 0) -> TrialResult:
    best = best_mode_rewards(task, means)[None]
    return TrialResult(
        "m",
        trial,
        np.array([30]),
        np.array([-1.0]),
        np.array([len(means)]),
        best,
        means,
        np.ones(len(means)),
        0,
        0.0,
    )


def test_summary_counts_a_mode_found_only_within_two_of_its_optimum():
    task = ViaPoint()
    optima = task.mode_optima()
    exact = np.stack([optima["+-"].weights, optima["-+"].weights])
    # Trial 1 holds "+-" only, 1e-3 off its first via point: a gap of about 1e4 × 1e-3 = 10.
    first = task.rollout(np.eye(10))[0][:, task.via_steps[0]]
    off = optima["+-"].weights + 1e-3 * first / (first @ first)
    results = [_result_with_means(task, exact, 0), _result_with_means(task, off[None], 1)]
    gap = optima["+-"].reward - task.evaluate(off)[0]
    assert gap > 2.0
    summary = summarise(results, task)["m"]
    assert summary["modes"]["+-"]["found_fraction"] == 0.5
    assert summary["modes"]["-+"]["found_fraction"] == 0.5
    assert summary["modes"]["++"]["found_fraction"] == 0.0
    assert summary["modes"]["++"]["best_option_reward"] is None
    assert summary["modes"]["-+"]["best_option_reward"] == pytest.approx(optima["-+"].reward)
    assert summary["modes"]["+-"]["best_option_reward"] == pytest.approx(optima["+-"].reward - gap / 2)
    assert summary["modes"]["+-"]["optimum"] == optima["+-"].reward
    table = format_table(summarise(results, task), curves_from_results(results))
    assert "+-" in table and "1/2" in table and "mean ± std over trials" in table


def test_curves_csv_round_trips(tmp_path):
    results = run_trials(METHODS, TINY, n_trials=2, seed=3, workers=1, progress=False)
    write_curves(tmp_path / "curves.csv", results)
    back, direct = read_curves(tmp_path / "curves.csv"), curves_from_results(results)
    assert list(back) == list(direct)
    for method in direct:
        for column, values in direct[method].items():
            np.testing.assert_array_equal(back[method][column], values)


def test_summary_json_is_standard_json_with_the_schema(tmp_path):
    results = run_trials(METHODS, TINY, n_trials=2, seed=3, workers=1, progress=False)
    write_json(tmp_path / "summary.json", summarise(results, ViaPoint()))
    content = json.loads((tmp_path / "summary.json").read_text())
    assert set(content) == {"hireps", "reps", "cmaes"}
    for entry in content.values():
        assert set(entry) == {"mean_reward", "modes"}
        assert set(entry["modes"]) == set(MODES)
        for cell in entry["modes"].values():
            assert set(cell) == {"optimum", "best_option_reward", "found_fraction"}


def test_progress_bar_counts_to_the_total():
    stream = io.StringIO()
    bar = ProgressBar(4, stream=stream)
    for _ in range(4):
        bar.update()
    lines = stream.getvalue().splitlines()
    assert lines[-1].startswith("[" + "#" * 30 + "] 4/4 trials") and "left" not in lines[-1]
    assert all(", about " in line and line.endswith(" s left") for line in lines[:-1])  # the ETA


def test_cma_leaves_the_global_rng_alone_and_is_reproducible():
    before = np.random.get_state()  # noqa: NPY002 (the global state is what this test watches)
    runs = []
    for _ in range(2):
        es = CMAES(
            5, 12, init_mean=np.zeros(5), init_cov=[4.0, 4.0, 9.0, 1.0, 4.0], rng=np.random.default_rng(7)
        )
        for _ in range(80):
            a = es.ask(12)
            es.tell(a, -np.sum((a - 3.0) ** 2, axis=1))
        runs.append(es.mean_)
    after = np.random.get_state()  # noqa: NPY002
    assert before[0] == after[0] and np.array_equal(before[1], after[1]) and before[2:] == after[2:]
    np.testing.assert_array_equal(runs[0], runs[1])
    # It maximises: the mean, in action coordinates, goes to the reward's peak at (3, …, 3).
    np.testing.assert_allclose(runs[0], 3.0, atol=1e-3)


def test_cma_rejects_a_wrong_batch():
    es = CMAES(3, 6)
    with pytest.raises(ValueError):
        es.ask(5)
    with pytest.raises(ValueError):
        es.tell(np.zeros((6, 3)), np.zeros(6))
