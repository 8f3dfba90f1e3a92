"""Tetherball experiments: the exploit guard, seeded reproducibility, the commands with tiny budgets, resume
and its physics check, tetherball-degeneration, the pictures that have nothing to show."""

from __future__ import annotations

import csv
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from hireps import VersatileHiREPS, load
from hireps.cli import main
from hireps.experiments import Job, run_trial, run_trials
from hireps.experiments.tetherball import CONFIGS, TetherballRun, reference_check
from hireps.tasks.tetherball import physics_record

TINY = TetherballRun(iterations=2, samples_per_iteration=6, keep_samples=12, eval_every=1)
SMALL_HIREPS = CONFIGS["hireps"].with_params(n_options=3, min_options=2)
FLAGS = ["--iterations", "2", "--samples-per-iteration", "6"]
HIREPS_FLAGS = [*FLAGS, "--keep-samples", "12", "--options", "3", "--min-options", "2"]


def _run(spec, method, seed, directory=None, progress=None, threads=None):
    return run_trial(Job(spec, method, 0, seed), directory, threads, progress)


def assert_same(a, b) -> None:
    for c in a.records:
        np.testing.assert_array_equal(a.records[c], b.records[c], err_msg=c)
    for k in a.result:
        np.testing.assert_array_equal(a.result[k], b.result[k], err_msg=k)


def _final(direction, speed, ref_direction, ref_speed, bound):
    """A trial with only the final options filled in."""
    arrays = (direction, speed, ref_direction, ref_speed, bound)
    keys = ("option_direction", "option_speed", "reference_direction", "reference_speed", "speed_bound")
    return {k: np.array(v, dtype=float if "speed" in k else int) for k, v in zip(keys, arrays, strict=True)}


def test_exploit_guard_counts() -> None:
    """Of the winding option means: the same direction at the reference (and not faster than the physical
    bound), and of those the ones whose speed there is within 25%."""
    trials = [
        #       direction      speed                 at the reference            physical bound
        _final([1, -1, 0, 1], [2.0, 3.0, 0.0, 9.0], [1, -1, 0, 1], [1.9, 1.0, 0.0, 9.0], [20, 20, 20, 8]),
        _final([-1, 1], [4.0, 1.0], [1, 1], [4.0, 0.76], [20, 20]),
    ]
    check = reference_check(trials)
    assert check["winding_means"] == 5  # the 0-direction option does not count
    assert check["still_wind_at_reference"] == 3  # not the one too fast for its bound, nor the flipped one
    assert check["speed_agrees"] == 2  # 3.0 -> 1.0 m/s is not the same speed; 1.0 -> 0.76 is
    assert check["implausible_speed"] == 1 and check["fraction"] == pytest.approx(3 / 5)
    # At the reference trial 0 still winds both ways (its too-fast left option aside, another left one
    # survives); trial 1 winds only left there (its right option flips).
    assert check["trials_checked"] == 2 and check["trials_both_directions_at_reference"] == 1


def test_same_seed_same_trial_and_threads_do_not_matter() -> None:
    seed = np.random.SeedSequence(5)
    a, b = _run(TINY, SMALL_HIREPS, seed, threads=2), _run(TINY, SMALL_HIREPS, seed, threads=1)
    assert_same(a, b)
    assert a.records["samples"].tolist() == [6, 12]
    n = a.records["n_options"]  # 3 options, deleted no lower than min_options; one direction per live option
    assert 2 <= n[-1] <= n[0] <= 3 and len(a.result["option_direction"]) == n[-1]
    assert np.isfinite(a.records["mean_reward"]).all()
    assert np.all(a.records["options_left"] >= 0)  # every option mean simulated (eval_every = 1)


@pytest.mark.slow
def test_an_executor_gives_the_serial_results() -> None:
    methods = [SMALL_HIREPS, CONFIGS["reps"]]
    spec = TetherballRun(**{**TINY.__dict__, "trials": 2, "seed": 3})
    serial = run_trials(spec, methods, workers=1, progress=False)
    with ProcessPoolExecutor(2) as pool:
        parallel = run_trials(spec, methods, executor=pool, progress=False)
    for a, b in zip(serial, parallel, strict=True):
        assert (a.method, a.trial) == (b.method, b.trial)
        assert_same(a, b)
    assert not np.array_equal(serial[0].records["mean_reward"], serial[1].records["mean_reward"])


@pytest.mark.slow
def test_reward_noise_changes_what_is_told_reproducibly() -> None:
    noisy, seed = TetherballRun(**{**TINY.__dict__, "reward_noise": 0.5}), np.random.SeedSequence(9)
    a, b, clean = (
        _run(noisy, SMALL_HIREPS, seed),
        _run(noisy, SMALL_HIREPS, seed),
        _run(TINY, SMALL_HIREPS, seed),
    )
    assert_same(a, b)
    # Same first batch (noise only enters with the first update), different after.
    assert a.records["mean_reward"][0] == clean.records["mean_reward"][0]
    assert not np.array_equal(a.result["option_means"], clean.result["option_means"])


def test_cli_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["tetherball", "--out", str(out), *FLAGS, "--quiet"]) == 0
    for name in (
        "records.csv",
        "summary.json",
        "config.json",
        "curves.png",
        "topview.png",
        "swings.png",
        "filmstrip.png",
    ):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary) == ["versatile", "trial_seconds"]
    assert 0 <= summary["versatile"]["trials_both_directions"] <= summary["versatile"]["trials_winding"] <= 1
    assert len(list(csv.DictReader((out / "records.csv").open()))) == 2
    assert "both\n" in capsys.readouterr().out.replace("both  ", "both\n")
    config = json.loads((out / "config.json").read_text())
    assert config["physics"] == physics_record() and config["methods"][0]["name"] == "versatile"
    assert (
        config["settings"]["epsilon"] is None
    )  # a setting the versatile optimiser does not use: not recorded
    saved = load(out / "trials" / "versatile-0.npz")
    assert isinstance(saved, VersatileHiREPS) and len(saved.history_) == 2  # one tell per iteration


@pytest.mark.slow
@pytest.mark.parametrize(
    "command",
    [
        ["reproduce", "fig8", "--trials", "1", "--methods", "hireps,reps"],
        ["reproduce", "fig9", "--trials", "1", "--methods", "versatile,hireps"],
        ["tetherball", "--methods", "hireps", "--max-entropy-loss", "0.02", "--cov-shrinkage", "5"],
    ],
)
def test_the_hireps_flags_reach_hireps(tmp_path: Path, command: list[str]) -> None:
    out = tmp_path / "out"
    assert main([*command, "--out", str(out), *HIREPS_FLAGS, "--quiet"]) == 0
    config = json.loads((out / "config.json").read_text())
    params = {m["name"]: m["params"] for m in config["methods"]}
    assert params["hireps"]["n_options"] == 3 and params["hireps"]["min_options"] == 2
    if "fig9" in command:
        assert config["settings"]["reward_noise"] == pytest.approx(0.2)
        assert "n_options" not in params["versatile"]
    if "--max-entropy-loss" in command:
        assert params["hireps"]["max_entropy_loss"] == 0.02 and params["hireps"]["cov_shrinkage"] == 5.0


@pytest.mark.slow
def test_degeneration_cli_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch) -> None:
    learned, out = tmp_path / "learned", tmp_path / "deg"
    fig8 = [
        "reproduce",
        "fig8",
        "--methods",
        "hireps,reps",
        "--trials",
        "1",
        "--out",
        str(learned),
        *HIREPS_FLAGS,
    ]
    assert main([*fig8, "--quiet"]) == 0
    argv = ["reproduce", "tetherball-degeneration", "--learned", str(learned), "--out", str(out)]
    assert (
        main([*argv, "--iterations", "2", "--samples-per-iteration", "4", "--eval-every", "1", "--quiet"])
        == 0
    )
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert [r["method"] for r in rows] == ["hireps", "reps"]
    assert rows[1]["selection_episodes"] == "1" and rows[0]["selection_episodes"] == "3"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["hireps"]["trials"] == 1 and "samples to" in capsys.readouterr().out
    assert (
        main(["reproduce", "tetherball-degeneration", "--out", str(out), "--overwrite"]) == 2
    )  # no --learned
    assert "--learned DIR is required" in capsys.readouterr().err
    assert main(["reproduce", "tetherball-degeneration", "--learned", str(tmp_path), "--out", str(out)]) == 2
    assert json.loads((out / "config.json").read_text())["physics"] == physics_record()
    # Optimisers learned on another model are not judged on this one.
    learned_config = (learned / "config.json").read_text()
    old_model = json.loads(learned_config)
    old_model["physics"]["scene"]["timestep"] = 0.002
    (learned / "config.json").write_text(json.dumps(old_model))
    other = tmp_path / "deg-other"
    assert main(["reproduce", "tetherball-degeneration", "--learned", str(learned), "--out", str(other)]) == 2
    err = capsys.readouterr().err
    assert (
        f"--learned {learned}" in err
        and "physics.scene.timestep 0.002 -> 0.0005" in err
        and not other.exists()
    )
    (learned / "config.json").write_text(learned_config)
    # Interrupted before its second trial finished and before its files: --resume (from another working
    # directory: --learned was made absolute) runs only that trial, to the same files.
    ref = {name: (out / name).read_bytes() for name in ("trials.npz", "records.csv", "config.json")}
    for name in ("trials/reps-0.ckpt.npz", "trials.csv", "summary.json"):
        (out / name).unlink()
    monkeypatch.chdir(learned)
    assert main(["reproduce", "tetherball-degeneration", "--resume", str(out), "--quiet"]) == 0
    assert {name: (out / name).read_bytes() for name in ref} == ref


class _Interrupt(Exception):
    pass


def _stop_after(k: int):
    def progress(line: str) -> None:
        if f"iteration {k}/" in line:
            raise _Interrupt(line)

    return progress


SMALL_VERSATILE = CONFIGS["versatile"].with_params(n_explore=8)  # reaches its hill-valley stages


SLOW = pytest.mark.slow


@pytest.mark.parametrize(
    "method",
    [SMALL_HIREPS, pytest.param(CONFIGS["reps"], marks=SLOW), pytest.param(SMALL_VERSATILE, marks=SLOW)],
    ids=["hireps", "reps", "versatile"],
)
def test_an_interrupted_trial_resumes_to_the_uninterrupted_result(method, tmp_path: Path) -> None:
    spec = TetherballRun(
        iterations=4, samples_per_iteration=6, keep_samples=12, eval_every=2, reward_noise=0.2
    )
    seed = np.random.SeedSequence(11)
    plain = _run(spec, method, seed, tmp_path / "a")
    with pytest.raises(_Interrupt):  # killed after iteration 3 was written
        _run(spec, method, seed, tmp_path / "b", progress=_stop_after(3))
    assert len((tmp_path / "b" / f"{method.name}-0.csv").read_text().splitlines()) == 1 + 3
    assert_same(plain, _run(spec, method, seed, tmp_path / "b"))  # noise generator, optimiser, records
    assert (tmp_path / "a" / f"{method.name}-0.csv").read_text() == (
        tmp_path / "b" / f"{method.name}-0.csv"
    ).read_text()
    other = TetherballRun(iterations=5, samples_per_iteration=6, keep_samples=12, eval_every=2)
    with pytest.raises(ValueError, match="different job"):  # another run's checkpoint is refused
        _run(other, method, seed, tmp_path / "b")


@pytest.mark.slow
def test_cli_resume_continues_and_refuses_other_physics(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    flags = [*HIREPS_FLAGS[:-4], "--iterations", "3", "--methods", "reps"]
    assert main(["tetherball", "--out", str(out), *flags, "--quiet"]) == 0
    first, records = json.loads((out / "summary.json").read_text()), (out / "records.csv").read_text()
    # As if killed after the last iteration's checkpoint, before the final files: resuming rebuilds them.
    (out / "summary.json").unlink()
    (out / "records.csv").unlink()
    assert main(["tetherball", "--resume", str(out), "--quiet"]) == 0
    again = json.loads((out / "summary.json").read_text())
    assert (out / "records.csv").read_text() == records
    assert again["reps"]["reference_check"] == first["reps"]["reference_check"]
    assert main(["tetherball", "--resume", str(out), "--iterations", "4"]) == 2  # conflicts with the run
    assert main(["reproduce", "fig8", "--resume", str(out)]) == 2  # another command
    assert "conflicts" in capsys.readouterr().err
    # Trials simulated with another model (no flag sets it: config.json records it) are not continued.
    config_text = (out / "config.json").read_text()
    unlimited = {**physics_record()["scene"], "torque_limited": False}
    for physics, expected in [
        ({**physics_record(), "scene": unlimited}, "physics.scene.torque_limited False -> True"),
        ({**physics_record(), "mujoco": "0.0.1"}, "physics.mujoco '0.0.1'"),
        ({**physics_record(), "mjcf_sha256": "0" * 64}, "physics.mjcf_sha256 '000"),
        (None, "physics not recorded"),
    ]:
        config = json.loads(config_text)
        config["physics"] = physics
        (out / "config.json").write_text(json.dumps(config))
        checkpoint = (out / "trials" / "reps-0.ckpt.npz").read_bytes()
        assert main(["tetherball", "--resume", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"--resume {out}" in err and expected in err and "--overwrite" in err
        assert (out / "trials" / "reps-0.ckpt.npz").read_bytes() == checkpoint  # nothing touched
    (out / "config.json").write_text(config_text)
    fresh = ["tetherball", "--out", str(out), *flags, "--seed", "1", "--quiet"]
    assert main(fresh) == 2  # a fresh run into the same directory is refused; with --overwrite it starts over
    assert main([*fresh, "--overwrite"]) == 0
    assert json.loads((out / "config.json").read_text())["settings"]["seed"] == 1


def test_a_trial_waits_for_the_process_still_writing_it(tmp_path: Path) -> None:
    """Another holder of the trial's lock (an orphaned worker of a killed run) keeps a resumed trial from
    touching its files until it lets go; then no lock file is left."""
    import threading

    pytest.importorskip("fcntl")  # POSIX only: elsewhere there is no lock
    from hireps.experiments.engine import _lock

    tmp_path.mkdir(exist_ok=True)
    held = _lock(tmp_path / "hireps-0.lock")
    worker = threading.Thread(target=_run, args=(TINY, SMALL_HIREPS, np.random.SeedSequence(2), tmp_path))
    worker.start()
    worker.join(timeout=2.0)
    assert worker.is_alive() and not (tmp_path / "hireps-0.csv").exists()  # waiting, nothing written
    (tmp_path / "hireps-0.lock").unlink()  # as the holder does when it lets go
    held.close()
    worker.join(timeout=120)
    assert not worker.is_alive() and (tmp_path / "hireps-0.csv").exists()
    assert not (tmp_path / "hireps-0.lock").exists()


def test_pictures_with_nothing_to_show_say_so() -> None:
    """Before, swings.png with no winding option was three empty, unlabelled axes."""
    from hireps.tasks.tetherball import Tetherball
    from hireps.tasks.tetherball.drawings import swings, topview

    task = Tetherball(threads=1)
    for fig in (swings(task, {}), topview(task, {})):
        notes = [t.get_text() for ax in fig.axes for t in ax.texts if t.get_gid() == "nothing"]
        assert notes == ["no option mean winds: no path to draw"]
    (ax,) = topview(task, {}).axes
    low, high = ax.get_xlim()
    assert high - low > 2 * task.scene.string_length  # the whole reach of the string, not a strip
