"""The trial engine, the run's files, the one summary of a quantity over trials, the table printer, CMA-ES."""

import io
import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from hireps.baselines import CMAES
from hireps.experiments import ProgressBar, run_trials, streams
from hireps.experiments.results import Table, format_table, read_data, stat, write_data, write_json
from hireps.experiments.viapoint import ViaPointRun, best_mode_rewards
from hireps.tasks import MODES, ViaPoint

BUDGET = {"samples_per_iteration": 20, "total_samples": 200, "keep_samples": 40}
TINY = ViaPointRun(seed=5, trials=3, methods=("hireps", "reps", "cmaes"), **BUDGET)


def _same(a, b):
    assert [(o.method, o.trial) for o in a] == [(o.method, o.trial) for o in b]
    for x, y in zip(a, b, strict=True):
        for c in x.records:
            np.testing.assert_array_equal(x.records[c], y.records[c])
        np.testing.assert_array_equal(x.result["final_means"], y.result["final_means"])


def test_results_do_not_depend_on_the_number_of_workers_or_the_executor():
    serial = run_trials(TINY, workers=1, progress=False)
    pooled = run_trials(TINY, workers=2, progress=False)
    with ThreadPoolExecutor(3) as pool:
        threaded = run_trials(TINY, executor=pool, progress=False)
    _same(serial, pooled)
    _same(serial, threaded)


def test_trials_are_independent_and_seeded_by_the_root_seed():
    one = ViaPointRun(trials=2, seed=0, samples_per_iteration=20, total_samples=100, methods=("reps",))
    a = run_trials(one, workers=1, progress=False)
    assert not np.array_equal(a[0].records["mean_reward"], a[1].records["mean_reward"])
    other = run_trials(ViaPointRun(**{**one.__dict__, "seed": 1}), workers=1, progress=False)
    assert not np.array_equal(a[0].records["mean_reward"], other[0].records["mean_reward"])


def test_the_seeding_rule_gives_each_source_of_randomness_its_own_child():
    seed = np.random.SeedSequence(7).spawn(3)[2]
    rngs = streams(seed)
    for k, rng in enumerate((rngs.optimiser, rngs.noise, rngs.task)):
        child = np.random.SeedSequence(7, spawn_key=(2, k))
        assert rng.random() == np.random.default_rng(child).random()
    assert seed.n_children_spawned == 0  # the trial's seed itself is left as it was


def test_budget_and_records_have_the_documented_shape():
    spec = ViaPointRun(
        trials=1, samples_per_iteration=30, total_samples=100, keep_samples=0, methods=("reps",)
    )
    (o,) = run_trials(spec, workers=1, progress=False)
    assert o.records["samples"].tolist() == [30, 60, 90]
    assert o.records["n_options"].tolist() == [1, 1, 1]
    best = [o.records[f"best_{m}"][-1] for m in MODES]
    np.testing.assert_array_equal(best, best_mode_rewards(ViaPoint(), o.result["final_means"]))


def test_the_files_of_a_run_read_back_exactly(tmp_path):
    outcomes = run_trials(TINY, workers=1, progress=False)
    write_data(tmp_path, dict(TINY.columns), outcomes)
    records, trials = read_data(tmp_path)
    assert list(records) == ["hireps", "reps", "cmaes"]
    for o in outcomes:
        for c, values in o.records.items():
            np.testing.assert_array_equal(records[o.method][c][o.trial], values)
    for o, t in zip(outcomes, trials, strict=True):
        assert (t["method"], t["trial"], t["constraint_warnings"]) == (o.method, o.trial, o.warnings)
        assert t["seconds"] == o.seconds and t["final_means"].dtype == np.float64
        np.testing.assert_array_equal(t["final_means"], o.result["final_means"])


def test_a_summary_counts_a_mode_found_only_within_two_of_its_optimum():
    task, spec = ViaPoint(), ViaPointRun(trials=2)
    optima = task.mode_optima()
    first = task.rollout(np.eye(10))[0][:, task.via_steps[0]]
    off = optima["+-"].weights + 1e-3 * first / (first @ first)  # 1e-3 off its first via point: a gap of ~10
    gap = optima["+-"].reward - task.evaluate(off)[0]
    assert gap > 2.0
    rows = [
        best_mode_rewards(task, np.stack([optima["+-"].weights, optima["-+"].weights])),
        best_mode_rewards(task, off[None]),
    ]
    records = {"m": {f"best_{m}": np.array([[r[j]] for r in rows]) for j, m in enumerate(MODES)}}
    records["m"]["mean_reward"] = np.array([[-30.0], [-40.0]])
    s = spec.summarise(records, [])["m"]
    assert s["modes"]["+-"]["found_fraction"] == 0.5 == s["modes"]["-+"]["found_fraction"]
    assert s["modes"]["++"]["found_fraction"] == 0.0 and s["modes"]["++"]["best_option_reward"] is None
    assert s["modes"]["+-"]["best_option_reward"] == pytest.approx(optima["+-"].reward - gap / 2)
    assert s["final_reward"]["mean"] == -35.0 and s["final_reward"]["std"] == 5.0


def test_stat_gives_mean_std_and_a_bootstrap_interval_that_holds_the_mean():
    values = [1.0, 2.0, 4.0, 8.0, None, float("nan")]
    s = stat(values)
    assert s["n"] == 4 and s["mean"] == 3.75 and s["std"] == pytest.approx(np.std([1, 2, 4, 8]))
    low, high = s["ci95"]
    assert 1.0 <= low < 3.75 < high <= 8.0
    assert stat(values) == s  # a fixed generator: the same interval every time
    assert stat([]) == {"mean": None, "std": None, "median": None, "ci95": None, "n": 0}
    assert stat([2.5])["ci95"] is None and stat([2.5, 2.5])["ci95"] == [2.5, 2.5]


def test_the_table_printer_aligns_cells_and_puts_the_interval_under_the_mean():
    cell = stat([1.0, 2.0, 3.0])
    text = format_table(
        Table(["method", "reward\nmean ± std"], [["a", (cell, ".1f")], ["bb", "-"]], "a note")
    )
    lines = text.splitlines()
    assert lines[1].startswith("method") and "2.0 ± 0.8" in lines[2]
    low, high = cell["ci95"]
    assert lines[3].strip() == f"[{low:.1f}, {high:.1f}]" and lines[-1] == "a note"
    assert len({len(line) for line in lines[:3]}) == 1  # aligned


def test_summary_json_is_standard_json(tmp_path):
    write_json(
        tmp_path / "s.json", {"a": float("nan"), "b": [np.float64(1.5), np.int64(2)], "c": float("inf")}
    )
    assert json.loads((tmp_path / "s.json").read_text()) == {"a": None, "b": [1.5, 2], "c": None}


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
    np.testing.assert_allclose(runs[0], 3.0, atol=1e-3)  # it maximises: the mean goes to the peak


def test_cma_rejects_a_wrong_batch():
    es = CMAES(3, 6)
    with pytest.raises(ValueError):
        es.ask(5)
    with pytest.raises(ValueError):
        es.tell(np.zeros((6, 3)), np.zeros(6))
