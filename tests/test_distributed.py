"""Trials on a real Dask cluster (LocalCluster on 127.0.0.1, no mocks) give the serial run's results."""

import os
import socket
import threading
import time

import numpy as np
import pytest

from hireps.cli import main
from hireps.experiments import run_trials
from hireps.experiments.executors import THREAD_ENV, dask_executor, local_cluster, worker_threads
from hireps.experiments.viapoint import ViaPointRun

BUDGET = {"samples_per_iteration": 20, "total_samples": 40, "keep_samples": 20}
SPEC = ViaPointRun(trials=2, seed=3, methods=("hireps", "reps", "cmaes"), **BUDGET)
FIG3 = ["reproduce", "fig3", "--trials", "2", "--iterations", "3", "--samples-per-iteration", "30"]
FIG3 += ["--kappas", "none", "1.0", "--quiet"]


@pytest.fixture(scope="module")
def address():
    """Scheduler address of a two-worker cluster, started while this process asks for 3 BLAS threads."""
    with pytest.MonkeyPatch.context() as mp:
        for name in THREAD_ENV:
            mp.setenv(name, "3")
        with local_cluster(2) as cluster:
            yield cluster.scheduler_address
        assert all(os.environ[name] == "3" for name in THREAD_ENV)  # restored after the cluster


def _assert_same_results(a, b):
    assert [(r.method, r.trial, r.warnings) for r in a] == [(r.method, r.trial, r.warnings) for r in b]
    for x, y in zip(a, b, strict=True):
        for u, v in [
            *zip(x.records.values(), y.records.values(), strict=True),
            *zip(x.result.values(), y.result.values(), strict=True),
        ]:
            assert u.dtype == v.dtype and np.array_equal(u, v, equal_nan=u.dtype.kind == "f")


def test_dask_trials_equal_the_serial_trials(address, tmp_path):
    serial = run_trials(SPEC, workers=1, progress=False)
    with dask_executor(address) as executor:
        distributed = run_trials(SPEC, executor=executor, progress=False, directory=tmp_path)
    _assert_same_results(serial, distributed)
    assert len(list(tmp_path.glob("*.ckpt.npz"))) == 6  # the workers checkpointed every trial


def test_workers_run_blas_on_one_thread(address):
    with dask_executor(address) as executor:
        reports = [f.result() for f in [executor.submit(worker_threads) for _ in range(4)]]
    assert all(r["pid"] != os.getpid() for r in reports)  # really other processes
    assert all(r["env"] == THREAD_ENV for r in reports)
    # The library's own count (None only where numpy does not bundle OpenBLAS): 3 if the override failed.
    assert {r["blas_threads"] for r in reports} <= {1, None}


@pytest.mark.slow
def test_cli_on_a_cluster_writes_the_serial_files_byte_for_byte(address, tmp_path):
    assert main([*FIG3, "--out", str(tmp_path / "serial"), "--workers", "1"]) == 0
    assert main([*FIG3, "--out", str(tmp_path / "dask"), "--executor", "dask", "--address", address]) == 0
    for name in ("records.csv", "trials.npz", "config.json"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "serial" / name).read_bytes(), name


OTHER_EXPERIMENTS = {
    "degeneration": (
        "reproduce degeneration --trials 2 --samples-per-iteration 20 --total-samples 60 "
        "--recover-samples 40 --keep-samples 20",
        ["records.csv", "trials.npz"],
    ),
    "contextual": (
        "reproduce contextual --trials 2 --samples-per-iteration 30 --total-samples 90 --keep-samples 30 "
        "--grid 11",
        ["records.csv", "trials.npz"],
    ),
    "tetherball": (
        "tetherball --trials 2 --iterations 2 --samples-per-iteration 6 --methods hireps --keep-samples 12 "
        "--options 3 --min-options 2",
        ["records.csv", "trials.npz"],
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(OTHER_EXPERIMENTS))
def test_the_other_experiments_run_on_a_cluster_too(address, tmp_path, name):
    command, files = OTHER_EXPERIMENTS[name]
    argv = [*command.split(), "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "serial"), "--workers", "1"]) == 0
    assert main([*argv, "--out", str(tmp_path / "dask"), "--executor", "dask", "--address", address]) == 0
    for file in files:
        assert (tmp_path / "dask" / file).read_bytes() == (tmp_path / "serial" / file).read_bytes(), file


@pytest.mark.slow
def test_cli_without_address_starts_its_own_cluster(tmp_path):
    before = {name: os.environ.get(name) for name in THREAD_ENV}
    vp = ["viapoint", "--methods", "reps", "--trials", "2", "--samples-per-iteration", "20"]
    vp += ["--total-samples", "40", "--keep-samples", "20", "--quiet"]
    assert main([*vp, "--out", str(tmp_path / "serial"), "--workers", "1"]) == 0
    assert main([*vp, "--out", str(tmp_path / "dask"), "--executor", "dask", "--workers", "2"]) == 0
    for name in ("records.csv", "trials.npz"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "serial" / name).read_bytes(), name
    assert {name: os.environ.get(name) for name in THREAD_ENV} == before


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_address_is_an_error_not_local_work(tmp_path, capsys):
    address = f"tcp://127.0.0.1:{_free_port()}"
    start = time.perf_counter()
    with pytest.raises(ConnectionError, match="no Dask scheduler reachable"), dask_executor(address):
        pass
    assert time.perf_counter() - start < 5.0
    out = tmp_path / "never"
    assert main([*FIG3, "--out", str(out), "--executor", "dask", "--address", address]) == 2
    assert f"no Dask scheduler reachable at {address}" in capsys.readouterr().err
    assert not (out / "curves.csv").exists() and not (out / "config.json").exists()
    assert main([*FIG3, "--out", str(out), "--address", address]) == 2  # --address without --executor dask
    assert "--address needs --executor dask" in capsys.readouterr().err


def test_a_silent_endpoint_times_out_with_an_error():
    """Something listens but does not speak Dask: an error after the timeout, not a hang."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        accepted = []
        threading.Thread(target=lambda: accepted.append(server.accept()), daemon=True).start()
        start = time.perf_counter()
        with (
            pytest.raises(ConnectionError, match="cannot connect to a Dask scheduler"),
            dask_executor(f"tcp://127.0.0.1:{server.getsockname()[1]}", timeout=1.0),
        ):
            pass
        assert time.perf_counter() - start < 10.0
        for conn, _ in accepted:
            conn.close()


@pytest.mark.slow
def test_a_relative_out_is_where_the_command_runs_not_in_the_workers_folder(address, tmp_path, monkeypatch):
    """The workers' working directory is their own: a relative --out reaches them absolute, so their
    checkpoints land in the run's directory and --resume (relative too) finds them."""
    from distributed import Client

    here, elsewhere = tmp_path / "here", tmp_path / "workers"
    here.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(here)
    dask = ["--executor", "dask", "--address", address]
    with Client(address, set_as_default=False) as client:
        before = client.run(os.getcwd)
        client.run(os.chdir, str(elsewhere))
        try:
            assert main([*FIG3, "--out", "rel", *dask]) == 0
            assert len(list((here / "rel" / "trials").glob("*.ckpt.npz"))) == 8  # 4 methods × 2 trials
            summary = (here / "rel" / "summary.json").read_bytes()
            (here / "rel" / "summary.json").unlink()
            assert main(["reproduce", "fig3", "--resume", "rel", *dask, "--quiet"]) == 0
        finally:
            for worker, cwd in before.items():
                client.run(os.chdir, cwd, workers=[worker])
    assert (here / "rel" / "summary.json").read_bytes() == summary
    assert not (elsewhere / "rel").exists()


@pytest.mark.slow
def test_ctrl_c_of_a_run_on_a_cluster_loses_no_finished_iteration(address, tmp_path):
    """The running trials on the cluster's workers end their iteration and checkpoint it before the run
    stops (`stop_trials`), and the cluster runs the next job as usual (the stop is cleared)."""
    import json
    import signal
    import subprocess
    import sys

    out = tmp_path / "out"
    flags = ["--trials", "2", "--iterations", "500", "--samples-per-iteration", "24", "--keep-samples", "8"]
    flags += ["--options", "2", "--min-options", "2", "--methods", "hireps", "--quiet"]
    argv = [sys.executable, "-m", "hireps", "tetherball", "--out", str(out), *flags, "--executor", "dask"]
    proc = subprocess.Popen(
        [*argv, "--address", address], stderr=subprocess.PIPE, text=True, start_new_session=True
    )

    def rows() -> dict[str, int]:
        return {p.stem: len(p.read_text().splitlines()) - 1 for p in out.glob("trials/*.csv")}

    deadline = time.monotonic() + 120
    while not (len(rows()) == 2 and min(rows().values()) >= 1) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    done = {}
    for path in out.glob("trials/*.ckpt.npz"):
        with np.load(path) as data:
            done[path.name.removesuffix(".ckpt.npz")] = json.loads(str(data["meta"][()]))["iteration"]
    assert done == rows() and len(done) == 2
    vp = ["viapoint", "--trials", "2", "--total-samples", "120", "--methods", "reps", "--quiet"]
    assert main([*vp, "--out", str(tmp_path / "next"), "--executor", "dask", "--address", address]) == 0
