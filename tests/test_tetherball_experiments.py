"""Tetherball experiments: seeded reproducibility, executor = serial, CLI smoke tests with tiny budgets."""

from __future__ import annotations

import csv
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from hireps import VersatileHiREPS, load
from hireps.cli import main
from hireps.experiments import run_trials
from hireps.experiments.tetherball import (
    TETHERBALL_CONFIGS,
    TetherballResult,
    TetherballSettings,
    format_reference_check,
    physics_record,
    reference_check,
    run_tetherball_trial,
)

TINY = TetherballSettings(iterations=2, samples_per_iteration=6, keep_samples=12, eval_every=1)
SMALL_HIREPS = TETHERBALL_CONFIGS["hireps"].with_params(n_options=3, min_options=2)


def assert_same(a: TetherballResult, b: TetherballResult) -> None:
    for f in fields(TetherballResult):
        if f.name != "seconds":
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)


def _final(direction, speed, ref_direction, ref_speed, bound) -> TetherballResult:
    """A trial result with only the final options filled in."""
    one, n = np.zeros(1, dtype=np.intp), len(direction)
    return TetherballResult(
        "reps", 0, one, np.zeros(1), one, one, one, one, one, one,
        np.array(direction), np.array(speed, dtype=float), np.ones(n), np.zeros((n, 29)), 0, 0, 0.0,
        reference_direction=np.array(ref_direction), reference_speed=np.array(ref_speed, dtype=float),
        speed_bound=np.array(bound, dtype=float),
    )  # fmt: skip


def test_exploit_guard_counts() -> None:
    """Of the winding option means: the same direction at the reference (and not faster than the physical
    bound), and of those the ones whose speed there is within 25%."""
    results = [
        #       direction      speed                 at the reference            physical bound
        _final([1, -1, 0, 1], [2.0, 3.0, 0.0, 9.0], [1, -1, 0, 1], [1.9, 1.0, 0.0, 9.0], [20, 20, 20, 8]),
        _final([-1, 1], [4.0, 1.0], [1, 1], [4.0, 0.76], [20, 20]),
    ]
    check = reference_check(results)
    assert check["winding_means"] == 5  # the 0-direction option does not count
    assert check["still_wind_at_reference"] == 3  # not the one too fast for its bound, nor the flipped one
    assert check["speed_agrees"] == 2  # 3.0 -> 1.0 m/s is not the same speed; 1.0 -> 0.76 is
    assert check["implausible_speed"] == 1
    assert check["fraction"] == pytest.approx(3 / 5)
    # At the reference trial 0 still winds both ways (its too-fast left option aside, another left one
    # survives); trial 1 winds only left there (its right option flips).
    assert check["trials_checked"] == 2 and check["trials_both_directions_at_reference"] == 1
    line = format_reference_check({"reps": {"reference_check": check}})
    assert "3 / 5" in line and "(60%)" in line and "2 of them within 25% of their speed" in line
    assert "both directions at the reference in 1/2 trials" in line


def test_same_seed_same_trial_and_threads_do_not_matter() -> None:
    seed = np.random.SeedSequence(5)
    a = run_tetherball_trial(SMALL_HIREPS, TINY, 0, seed, threads=2)
    b = run_tetherball_trial(SMALL_HIREPS, TINY, 0, seed, threads=1)
    assert_same(a, b)
    assert a.samples.tolist() == [6, 12]
    # 3 options, deleted no lower than min_options; one final direction per live option
    assert 2 <= a.n_options[-1] <= a.n_options[0] <= 3 and len(a.option_direction) == a.n_options[-1]
    assert np.isfinite(a.mean_reward).all()
    # Every option mean was evaluated at every iteration (eval_every = 1).
    assert np.all(a.options_left >= 0) and np.all(a.options_right >= 0)


def test_executor_gives_the_serial_results() -> None:
    methods = [SMALL_HIREPS, TETHERBALL_CONFIGS["reps"]]
    serial = run_trials(methods, TINY, 2, seed=3, workers=1, progress=False)
    with ProcessPoolExecutor(2) as pool:
        parallel = run_trials(methods, TINY, 2, seed=3, executor=pool, progress=False)
    assert [(r.method, r.trial) for r in parallel] == [(r.method, r.trial) for r in serial]
    for a, b in zip(serial, parallel, strict=True):
        assert_same(a, b)
    # Different trials draw differently.
    assert not np.array_equal(serial[0].mean_reward, serial[1].mean_reward)


def test_reward_noise_changes_what_is_told_reproducibly() -> None:
    noisy = TetherballSettings(**{**TINY.__dict__, "reward_noise": 0.5})
    seed = np.random.SeedSequence(9)
    a = run_tetherball_trial(SMALL_HIREPS, noisy, 0, seed)
    b = run_tetherball_trial(SMALL_HIREPS, noisy, 0, seed)
    clean = run_tetherball_trial(SMALL_HIREPS, TINY, 0, seed)
    assert_same(a, b)
    # Same first batch (noise only enters with the first update), different after.
    assert a.mean_reward[0] == clean.mean_reward[0]
    assert not np.array_equal(a.option_means, clean.option_means)


@pytest.mark.parametrize(
    "command",
    [
        ["tetherball"],
        ["reproduce", "fig8", "--trials", "1"],
        ["reproduce", "fig9", "--trials", "1"],
        ["tetherball", "--methods", "hireps", "--max-entropy-loss", "0.02", "--cov-shrinkage", "5"],
    ],
)
def test_cli_smoke(tmp_path: Path, command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    tiny = ["--iterations", "2", "--samples-per-iteration", "6", "--keep-samples", "12", "--options", "3"]
    assert main([*command, "--out", str(out), *tiny, "--min-options", "2", "--quiet"]) == 0
    for name in ("curves.csv", "summary.json", "config.json", "curves.png", "topview.png", "swings.png"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    methods = [k for k, v in summary.items() if isinstance(v, dict)]
    expected = {"tetherball": ["versatile"], "fig8": ["versatile", "reps"], "fig9": ["versatile"]}
    name = command[1] if command[0] == "reproduce" else command[0]
    assert methods == (["hireps"] if "--methods" in command else expected[name])
    for m in methods:
        assert 0 <= summary[m]["trials_both_directions"] <= summary[m]["trials_winding"] <= 1
    rows = list(csv.DictReader((out / "curves.csv").open()))
    assert len(rows) == 2 * len(methods)
    assert "both dirs" in capsys.readouterr().out
    config = json.loads((out / "config.json").read_text())
    if "fig9" in command:
        assert config["settings"]["reward_noise"] == pytest.approx(0.2)
    params = config["methods"][0]["params"]
    if "--max-entropy-loss" in command:  # the HiREPS flags reach the HiREPS configuration
        assert params.get("max_entropy_loss") == 0.02 and params.get("cov_shrinkage") == 5.0
    elif methods[0] == "hireps":
        assert params.get("max_entropy_loss") is None and params.get("cov_shrinkage", 0.0) == 0.0


def test_cli_rejects_unknown_method(tmp_path: Path) -> None:
    assert main(["tetherball", "--out", str(tmp_path), "--methods", "nope", "--iterations", "1"]) == 2


def test_degeneration_cli_smoke(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    learned, out = tmp_path / "learned", tmp_path / "deg"
    tiny = ["--iterations", "2", "--samples-per-iteration", "6", "--keep-samples", "12", "--options", "3"]
    assert (
        main(
            [
                "reproduce",
                "fig8",
                "--methods",
                "hireps,reps",
                "--trials",
                "1",
                "--out",
                str(learned),
                *tiny,
                "--min-options",
                "2",
                "--quiet",
            ]
        )
        == 0
    )
    argv = ["reproduce", "tetherball-degeneration", "--learned", str(learned), "--out", str(out)]
    assert (
        main([*argv, "--iterations", "2", "--samples-per-iteration", "4", "--eval-every", "1", "--quiet"])
        == 0
    )
    rows = list(csv.DictReader((out / "degeneration.csv").open()))
    assert [r["method"] for r in rows] == ["hireps", "reps"]
    assert rows[1]["selection_episodes"] == "1" and rows[0]["selection_episodes"] == "3"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["hireps"]["trials"] == 1 and "samples to recover" in capsys.readouterr().out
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
    assert f"--learned {learned}" in err and "timestep 0.002 -> 0.0005" in err and not other.exists()
    (learned / "config.json").write_text(learned_config)

    # Interrupted before its second trial finished and before its files: --resume (from another working
    # directory: --learned was made absolute) runs only that trial, to the same files.
    ref = {name: (out / name).read_bytes() for name in ("degeneration.csv", "config.json")}
    for name in ("trials/reps-0.ckpt.npz", "degeneration.csv", "summary.json"):
        (out / name).unlink()
    monkeypatch.chdir(tmp_path / "learned")
    config_text = (out / "config.json").read_text()
    config = json.loads(config_text)
    del config["physics"]  # as an older hireps wrote it
    (out / "config.json").write_text(json.dumps(config))
    assert main(["reproduce", "tetherball-degeneration", "--resume", str(out), "--quiet"]) == 2
    assert f"--resume {out}: its config.json records no tetherball physics" in capsys.readouterr().err
    (out / "config.json").write_text(config_text)
    assert main(["reproduce", "tetherball-degeneration", "--resume", str(out), "--quiet"]) == 0
    assert {name: (out / name).read_bytes() for name in ref} == ref


class _Interrupt(Exception):
    pass


def _stop_after(k: int):
    def progress(line: str) -> None:
        if f"iteration {k}/" in line:
            raise _Interrupt(line)

    return progress


SMALL_VERSATILE = TETHERBALL_CONFIGS["versatile"].with_params(n_explore=8)  # reaches its hill-valley stages


@pytest.mark.parametrize("method", [SMALL_HIREPS, TETHERBALL_CONFIGS["reps"], SMALL_VERSATILE])
def test_an_interrupted_trial_resumes_to_the_uninterrupted_result(method, tmp_path: Path) -> None:
    settings = TetherballSettings(
        iterations=4, samples_per_iteration=6, keep_samples=12, eval_every=2, reward_noise=0.2
    )
    seed = np.random.SeedSequence(11)
    plain = run_tetherball_trial(method, settings, 0, seed, tmp_path / "a")
    with pytest.raises(_Interrupt):  # killed after iteration 3 was written
        run_tetherball_trial(method, settings, 0, seed, tmp_path / "b", progress=_stop_after(3))
    rows = list(csv.reader((tmp_path / "b" / "trials" / f"{method.name}-0.csv").open()))
    assert len(rows) == 1 + 3
    resumed = run_tetherball_trial(method, settings, 0, seed, tmp_path / "b")
    assert_same(plain, resumed)  # noise generator, optimiser, records: all continued exactly
    for name in (f"{method.name}-0.csv",):
        assert (tmp_path / "a" / "trials" / name).read_text() == (
            tmp_path / "b" / "trials" / name
        ).read_text()
    # A checkpoint of another run is refused, not silently continued.
    other = TetherballSettings(iterations=5, samples_per_iteration=6, keep_samples=12, eval_every=2)
    with pytest.raises(ValueError, match="different job"):
        run_tetherball_trial(method, other, 0, seed, tmp_path / "b")


def test_cli_resume_continues_and_refuses_conflicts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    flags = ["--iterations", "3", "--samples-per-iteration", "6", "--keep-samples", "12", "--options", "3"]
    flags += ["--methods", "hireps"]
    assert main(["tetherball", "--out", str(out), *flags, "--min-options", "2", "--quiet"]) == 0
    first = json.loads((out / "summary.json").read_text())
    curves = (out / "curves.csv").read_text()
    assert (out / "trials" / "hireps-0.ckpt.npz").exists()
    # As if killed after the last iteration's checkpoint, before the final files: resuming rebuilds them.
    (out / "summary.json").unlink()
    (out / "curves.csv").unlink()
    assert main(["tetherball", "--resume", str(out), "--quiet"]) == 0
    again = json.loads((out / "summary.json").read_text())
    for summary in (first, again):
        summary.pop("seconds")
        for trial in summary["hireps"]["per_trial"]:
            trial.pop("seconds")
    assert again == first and (out / "curves.csv").read_text() == curves
    assert main(["tetherball", "--resume", str(out), "--iterations", "4"]) == 2  # conflicts with the run
    assert main(["reproduce", "fig8", "--resume", str(out)]) == 2  # another command
    assert "conflicts" in capsys.readouterr().err
    # Trials simulated with another model (no flag sets it: config.json records it) are not continued.
    config_text = (out / "config.json").read_text()
    assert json.loads(config_text)["physics"] == physics_record()
    assert physics_record()["scene"]["torque_limited"] is True
    unlimited = {**physics_record()["scene"], "torque_limited": False}
    for physics, expected in [
        ({**physics_record(), "scene": unlimited}, "torque_limited False -> True"),
        ({**physics_record(), "mujoco": "0.0.1"}, "mujoco '0.0.1'"),
        ({**physics_record(), "mjcf_sha256": "0" * 64}, "MJCF (mjcf_sha256) changed"),
        (None, "records no tetherball physics"),
    ]:
        config = json.loads(config_text)
        if physics is None:
            del config["physics"]
        else:
            config["physics"] = physics
        (out / "config.json").write_text(json.dumps(config))
        checkpoint = (out / "trials" / "hireps-0.ckpt.npz").read_bytes()
        assert main(["tetherball", "--resume", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"--resume {out}" in err and expected in err and "--overwrite" in err
        assert (out / "trials" / "hireps-0.ckpt.npz").read_bytes() == checkpoint  # nothing touched
        assert json.loads((out / "config.json").read_text()) == config
    (out / "config.json").write_text(config_text)
    # A fresh run into the same directory is refused; with --overwrite it starts over (old files removed).
    fresh = ["tetherball", "--out", str(out), *flags, "--min-options", "2", "--seed", "1", "--quiet"]
    assert main(fresh) == 2
    assert main([*fresh, "--overwrite"]) == 0
    assert json.loads((out / "config.json").read_text())["seed"] == 1


def test_a_trial_waits_for_the_process_still_writing_it(tmp_path: Path) -> None:
    """Another holder of the trial's lock (an orphaned worker of a killed run) keeps a resumed trial from
    touching its files until it lets go."""
    import threading

    pytest.importorskip("fcntl")  # POSIX only: elsewhere there is no lock
    from hireps.experiments.engine import checkpoint_path, lock_trial

    (tmp_path / "trials").mkdir()
    held = lock_trial(checkpoint_path(tmp_path / "trials", SMALL_HIREPS.name, 0))
    seed = np.random.SeedSequence(2)
    worker = threading.Thread(target=run_tetherball_trial, args=(SMALL_HIREPS, TINY, 0, seed, tmp_path))
    worker.start()
    worker.join(timeout=2.0)
    csv_path = tmp_path / "trials" / f"{SMALL_HIREPS.name}-0.csv"
    assert worker.is_alive() and not csv_path.exists()  # waiting, nothing written
    held.close()
    worker.join(timeout=120)
    assert not worker.is_alive() and csv_path.exists()


def test_versatile_runs_in_the_tetherball_command(tmp_path: Path) -> None:
    out = tmp_path / "out"
    flags = ["--iterations", "3", "--samples-per-iteration", "10", "--quiet", "--methods", "versatile"]
    assert main(["tetherball", "--out", str(out), *flags]) == 0
    assert len((out / "curves.csv").read_text().splitlines()) == 1 + 3
    saved = load(out / "trials" / "versatile-0.npz")
    assert isinstance(saved, VersatileHiREPS) and saved.n_evaluations_ == 30
