"""Checkpoint and exact resume: checkpointing changes no result, and a run killed with SIGKILL at random
moments and resumed ends with the files of an uninterrupted run."""

import json
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hireps.experiments import Job, engine, get_config, run_trial
from hireps.experiments.executors import TrialStopped
from hireps.experiments.viapoint import ViaPointRun


def checkpoint_paths(directory, method, trial):
    """The checkpoint and incremental CSV of one trial."""
    return directory / f"{method}-{trial}.ckpt.npz", directory / f"{method}-{trial}.csv"


def _spec(total, n=20, keep=40):
    return ViaPointRun(samples_per_iteration=n, total_samples=total, keep_samples=keep)


def _job(name, spec, trial=0, seed=None):
    return Job(spec, get_config(name), trial, seed or np.random.SeedSequence(8).spawn(1)[0])


def _same(a, b):
    assert (a.method, a.trial, a.warnings) == (b.method, b.trial, b.warnings)
    for c in a.records:
        np.testing.assert_array_equal(a.records[c], b.records[c])  # NaN == NaN here
    for k in a.result:
        np.testing.assert_array_equal(a.result[k], b.result[k])


@pytest.mark.parametrize("name", ["hireps", "reps", "versatile", "cmaes"])
def test_checkpointing_changes_nothing_and_resumes_exactly(name, tmp_path, monkeypatch):
    job = _job(name, _spec(200), 1, np.random.SeedSequence(3).spawn(2)[1])
    plain = run_trial(job)
    _same(plain, run_trial(job, tmp_path / "a"))  # checkpointing on vs off

    # An interrupted trial of the same job (its optimiser told the same budget): stopped after iteration 5
    # with its checkpoint, then a CSV with one row too many, as a kill between the CSV row and the
    # checkpoint of iteration 6 would leave them.
    calls = []

    def stop_after_five():  # asked once before the trial starts, then after every iteration
        calls.append(1)
        return len(calls) == 6

    monkeypatch.setattr(engine, "stop_requested", stop_after_five)
    with pytest.raises(TrialStopped):
        run_trial(job, tmp_path / "b")
    monkeypatch.undo()
    npz, csv = checkpoint_paths(tmp_path / "b", name, 1)
    with np.load(npz) as data:
        assert json.loads(str(data["meta"][()]))["iteration"] == 5 and "result" not in data["meta"][()]
    with open(csv, "a") as f:
        f.write("half-written row\n")
    resumed = run_trial(job, tmp_path / "b")
    _same(plain, resumed)
    full_csv = checkpoint_paths(tmp_path / "a", name, 1)[1].read_text()
    assert csv.read_text() == full_csv and len(full_csv.splitlines()) == 1 + 10

    # A checkpoint of another run is refused.
    other = Job(job.spec, job.method, job.trial, np.random.SeedSequence(4).spawn(2)[1])
    with pytest.raises(ValueError, match="different job"):
        run_trial(other, tmp_path / "b")


def _cli(*args):
    return [sys.executable, "-m", "hireps.cli", "viapoint", *args]


@pytest.mark.slow
def test_kill_9_and_resume_gives_the_uninterrupted_files(tmp_path):
    flags = ["--trials", "2", "--workers", "1", "--total-samples", "4500", "--quiet"]
    ref, out = tmp_path / "ref", tmp_path / "out"
    subprocess.run(_cli("--out", str(ref), *flags), check=True, capture_output=True, timeout=120)

    def rows_now():  # iterations recorded so far, over every trial (CSV rows)
        if not (out / "trials").is_dir():
            return 0
        return sum(max(len(f.read_text().splitlines()) - 1, 0) for f in (out / "trials").glob("*.csv"))

    rand = random.Random(0)
    interrupted_midway, done, log = 0, 0, []
    for k in range(3):
        resume = (out / "config.json").exists()
        cmd = (
            _cli("--resume", str(out), "--workers", "1", "--quiet")
            if resume
            else _cli("--out", str(out), *flags)
        )
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        delay = rand.uniform(0.8, 2.5)
        if k == 1:  # once, a moment *during* the iterations: after the first new row, on a loaded machine too
            deadline = time.monotonic() + 60
            while proc.poll() is None and rows_now() <= done and time.monotonic() < deadline:
                time.sleep(0.01)
            delay = rand.uniform(0.0, 0.3)
        time.sleep(delay)
        finished = proc.poll() is not None
        if not finished:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        now = rows_now()
        # mid-way: killed after it had made progress, before it had finished
        if not finished and now > done and not (out / "summary.json").exists():
            interrupted_midway += 1
        log.append((resume, finished, now))
        done = now
    assert interrupted_midway >= 1, log

    cmd = _cli("--resume", str(out), "--workers", "1", "--quiet")
    if not (out / "config.json").exists():
        cmd = _cli("--out", str(out), *flags)
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    for name in ("records.csv", "trials.npz"):
        assert (out / name).read_bytes() == (ref / name).read_bytes()
    summaries = [json.loads((d / "summary.json").read_text()) for d in (out, ref)]
    for summary in summaries:
        del summary["trial_seconds"]  # wall time
    assert summaries[0] == summaries[1]
    for path in (ref / "trials").glob("*.csv"):  # the incremental curves too
        assert (out / "trials" / path.name).read_text() == path.read_text()


def test_resume_refuses_a_missing_or_conflicting_config(tmp_path):
    from hireps.cli import main

    assert main(["viapoint", "--resume", str(tmp_path / "none"), "--quiet"]) == 2
    out = tmp_path / "run"
    tiny = ["--trials", "1", "--total-samples", "60", "--methods", "reps", "--workers", "1", "--quiet"]
    assert main(["viapoint", "--out", str(out), *tiny]) == 0
    assert json.loads((out / "config.json").read_text())["settings"]["trials"] == 1
    assert main(["viapoint", "--resume", str(out), "--trials", "2"]) == 2
    assert main(["reproduce", "fig2", "--resume", str(out)]) == 2
    assert main(["viapoint", "--resume", str(out), "--trials", "1", "--quiet"]) == 0  # agreeing flag: fine


# ------------------------------------------------------------------------------------------------------
# Checkpoints every few seconds: a checkpoint older than the last iteration done, and stops
# ------------------------------------------------------------------------------------------------------


class _Crash(Exception):
    """A kill -9 in the middle of a trial (nothing after it runs; the files stay as they are)."""


def _fake_clock(monkeypatch, crash_at=None, on_call=None):
    """Replace the checkpoint clock by one that advances 1 s per call and raises `_Crash` at call
    ``crash_at`` (or calls ``on_call(n)``); with CHECKPOINT_SECONDS = 3 a trial checkpoints every third
    iteration."""
    calls = [0]

    def clock():
        calls[0] += 1
        if calls[0] == crash_at:
            raise _Crash
        if on_call is not None:
            on_call(calls[0])
        return float(calls[0])

    monkeypatch.setattr(engine, "_clock", clock)
    monkeypatch.setattr(engine, "CHECKPOINT_SECONDS", 3.0)
    return calls


def _checkpointed(npz):
    with np.load(npz) as data:
        return json.loads(str(data["meta"][()]))["iteration"]


@pytest.mark.parametrize("name", ["hireps", "reps", "versatile", "cmaes"])
def test_a_checkpoint_older_than_the_last_iteration_resumes_exactly(name, tmp_path, monkeypatch):
    job = _job(name, _spec(300))  # 15 iterations
    plain = run_trial(job, tmp_path / "a")
    # clock calls: 1 when the trial starts, then one per iteration; checkpoints at iterations 3, 6, 9; the
    # crash in the 11th iteration's bookkeeping, after its CSV row.
    _fake_clock(monkeypatch, crash_at=12)
    with pytest.raises(_Crash):
        run_trial(job, tmp_path / "b")
    npz, csv = checkpoint_paths(tmp_path / "b", name, 0)
    assert _checkpointed(npz) == 9 and len(csv.read_text().splitlines()) == 1 + 11
    monkeypatch.undo()
    resumed = run_trial(job, tmp_path / "b")  # re-runs iterations 10..15 from the checkpoint of 9
    _same(plain, resumed)
    assert csv.read_text() == checkpoint_paths(tmp_path / "a", name, 0)[1].read_text()
    assert _checkpointed(npz) == 15  # the last iteration always writes one


def test_a_first_ctrl_c_in_process_checkpoints_and_stops_the_trial(tmp_path, monkeypatch):
    """--workers 1: a real SIGINT during the trial; it ends its iteration, checkpoints, raises
    KeyboardInterrupt; a second run continues to the uninterrupted result."""
    job = _job("reps", _spec(300))
    plain = run_trial(job)
    _fake_clock(monkeypatch, on_call=lambda n: os.kill(os.getpid(), signal.SIGINT) if n == 6 else None)
    with pytest.raises(TrialStopped):
        run_trial(job, tmp_path)
    npz, csv = checkpoint_paths(tmp_path, "reps", 0)
    rows = len(csv.read_text().splitlines()) - 1
    assert 5 <= rows < 15 and _checkpointed(npz) == rows  # checkpointed at the stop, not 3 iterations back
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler restored
    monkeypatch.undo()
    _same(plain, run_trial(job, tmp_path))


def test_a_worker_asked_to_stop_checkpoints_and_starts_nothing_new(tmp_path, monkeypatch):
    """As in a pool worker (SIGINT ignored): the stop request (SIGUSR1's handler) makes the trial
    checkpoint at the end of its iteration and raise, and no later trial starts."""
    from hireps.experiments import executors

    monkeypatch.setattr(executors, "_stop", False)  # restored afterwards
    job = _job("cmaes", _spec(300))
    plain = run_trial(job)
    _fake_clock(monkeypatch, on_call=lambda n: executors._ask_stop(signal.SIGUSR1, None) if n == 5 else None)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # what a worker's initializer does
    try:
        with pytest.raises(TrialStopped):
            run_trial(job, tmp_path)
        npz, csv = checkpoint_paths(tmp_path, "cmaes", 0)
        assert _checkpointed(npz) == 5 == len(csv.read_text().splitlines()) - 1
        other = Job(job.spec, job.method, 1, job.seed)
        with pytest.raises(TrialStopped):  # the stop holds: a next trial does not start
            run_trial(other, tmp_path)
        assert not checkpoint_paths(tmp_path, "cmaes", 1)[1].exists()
    finally:
        signal.signal(signal.SIGINT, previous)
    monkeypatch.undo()
    _same(plain, run_trial(job, tmp_path))


@pytest.mark.slow
def test_a_tetherball_checkpoint_older_than_the_last_iteration_resumes_exactly(tmp_path, monkeypatch):
    from hireps.experiments.tetherball import CONFIGS, TetherballRun

    method = CONFIGS["hireps"].with_params(n_options=3, min_options=2)
    spec = TetherballRun(
        iterations=7, samples_per_iteration=6, keep_samples=12, eval_every=2, reward_noise=0.2
    )
    job = Job(spec, method, 0, np.random.SeedSequence(11))
    plain = run_trial(job, tmp_path / "a")
    _fake_clock(monkeypatch, crash_at=6)  # checkpoint at iteration 3; crash in the 5th, after its CSV row
    with pytest.raises(_Crash):
        run_trial(job, tmp_path / "b")
    npz, csv = checkpoint_paths(tmp_path / "b", "hireps", 0)
    assert _checkpointed(npz) == 3 and len(csv.read_text().splitlines()) == 1 + 5
    monkeypatch.undo()
    resumed = run_trial(job, tmp_path / "b")
    assert csv.read_text() == (tmp_path / "a" / "hireps-0.csv").read_text()
    _same(plain, resumed)
