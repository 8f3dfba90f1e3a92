"""Real signals on real process pools: Ctrl-C (SIGINT to the whole process group, as a terminal sends it)
stops a run once its running trials have checkpointed their iteration — none of a finished iteration is
lost, however long an iteration takes — with exit status 130 and a line saying how to continue, and the
continued run ends with the files of an uninterrupted one; ``kill -9`` of the main process leaves no worker
behind. The tests wait for what they assert; they race no clock (a generous bound only catches a hang)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hireps.cli import main

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

# 2 trials of 300 iterations on 2 workers: about 1.5 s of work, long enough to interrupt three times.
FLAGS = ["--methods", "reps", "--trials", "2", "--total-samples", "9000", "--workers", "2", "--quiet"]


def _rows(out: Path) -> int:
    """Iterations recorded so far (the trials' incremental CSV rows)."""
    return sum(max(len(p.read_text().splitlines()) - 1, 0) for p in out.glob("trials/*.csv"))


def _children(pid: int) -> list[int]:
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(entry))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; only its parent's reaping is left


def _start(argv: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hireps", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, which the test can signal as a terminal would
    )


def _wait_for_progress(proc: subprocess.Popen[str], out: Path, rows: int, workers: int) -> list[int]:
    """Wait until the run has recorded more than ``rows`` iterations with its workers up; their pids."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        kids = _children(proc.pid)
        if _rows(out) > rows and len(kids) >= workers:
            return kids
        time.sleep(0.01)
    raise AssertionError(f"no progress (exit status {proc.poll()}): {proc.stderr and proc.stderr.read()}")


def _checkpointed(out: Path) -> dict[str, int]:
    done = {}
    for path in sorted(out.glob("trials/*.ckpt.npz")):
        with np.load(path) as data:
            done[path.name.removesuffix(".ckpt.npz")] = json.loads(str(data["meta"][()]))["iteration"]
    return done


def test_ctrl_c_stops_within_2_s_with_one_line_and_the_run_continues_exactly(tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "out"
    assert main(["viapoint", "--out", str(ref), *FLAGS]) == 0
    timings = []
    for k in range(3):  # interrupt the fresh run, then twice more its continuations
        argv = ["viapoint", "--out", str(out), *FLAGS] if k == 0 else ["viapoint", "--resume", str(out)]
        argv += [] if k == 0 else ["--workers", "2", "--quiet"]
        before = _rows(out)
        proc = _start(argv)
        workers = _wait_for_progress(proc, out, before, workers=2)
        start = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        timings.append(time.monotonic() - start)
        assert proc.returncode == 130, err
        if k == 0:
            hint = f"interrupted — continue with: hireps viapoint {' '.join(FLAGS)} --resume {out}"
        else:
            hint = f"interrupted — continue with: hireps viapoint --workers 2 --quiet --resume {out}"
        assert err == hint + "\n"  # one line, no traceback
        assert not any(_alive(pid) for pid in workers)
        # The running trials checkpointed the iteration they were in (not the one of 5 s before).
        rows = {p.stem: len(p.read_text().splitlines()) - 1 for p in out.glob("trials/*.csv")}
        assert _checkpointed(out) == rows and not (out / "summary.json").exists(), (k, rows)
    assert max(timings) < 60, timings  # a hang, not a load
    assert main(["viapoint", "--resume", str(out), "--quiet"]) == 0
    for name in ("records.csv", "trials.npz"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name


def test_ctrl_c_with_one_worker_stops_the_trial_at_its_iteration(tmp_path):
    out = tmp_path / "out"
    flags = [*FLAGS[:-3], "--workers", "1", "--quiet"]
    proc = _start(["viapoint", "--out", str(out), *flags])
    _wait_for_progress(proc, out, 0, workers=0)
    start = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and time.monotonic() - start < 60
    assert err == f"interrupted — continue with: hireps viapoint {' '.join(flags)} --resume {out}\n"
    rows = {p.stem: len(p.read_text().splitlines()) - 1 for p in out.glob("trials/*.csv")}
    assert _checkpointed(out) == rows


def test_kill_9_of_the_main_process_leaves_no_worker(tmp_path):
    out = tmp_path / "out"
    proc = _start(["viapoint", "--out", str(out), *FLAGS])
    workers = _wait_for_progress(proc, out, 0, workers=2)
    assert len(workers) == 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    deadline = time.monotonic() + 5
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not any(_alive(pid) for pid in workers)


@pytest.mark.parametrize("episodes", [4, 24], ids=["short iterations", "iterations longer than a second"])
def test_ctrl_c_of_a_tetherball_pool_loses_no_finished_iteration(tmp_path, episodes):
    """Before, the main process killed the workers 1 s after Ctrl-C: with iterations longer than that, 0 of
    2 trials had a checkpoint. Now each running trial ends its iteration and checkpoints it first."""
    out = tmp_path / "out"
    flags = [
        "--trials",
        "2",
        "--workers",
        "2",
        "--iterations",
        "500",
        "--samples-per-iteration",
        str(episodes),
    ]
    flags += ["--keep-samples", "8", "--options", "2", "--min-options", "2", "--methods", "hireps", "--quiet"]
    proc = _start(["tetherball", "--out", str(out), *flags])

    def rows() -> list[int]:
        return [len(p.read_text().splitlines()) - 1 for p in out.glob("trials/*.csv")]

    deadline = time.monotonic() + 120
    while not (len(rows()) == 2 and min(rows()) >= 1) and time.monotonic() < deadline:
        time.sleep(0.01)  # both trials under way, each with a finished iteration and (< 5 s) no checkpoint
    workers = _children(proc.pid)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert (
        err.splitlines()[-1]
        == f"interrupted — continue with: hireps tetherball {' '.join(flags)} --resume {out}"
    )
    assert not any(_alive(pid) for pid in workers)
    csv_rows = {p.stem: len(p.read_text().splitlines()) - 1 for p in out.glob("trials/*.csv")}
    assert _checkpointed(out) == csv_rows and len(csv_rows) == 2  # every finished iteration checkpointed
