"""Executors for independent trials: a local process pool (the default) or a Dask cluster.

`run_trials` accepts any `concurrent.futures.Executor`; this module builds the two the command line offers
(``--executor local|dask``, ``--address``). Dask is imported only here and only when asked for: it is the
optional extra ``hireps[dask]``.

Why Dask and not Ray: ``distributed.Client.get_executor()`` *is* a `concurrent.futures.Executor`, so the
trial code needs no second code path; it installs from the package index with plain Python wheels (no
platform-specific binary of its own), starts a local cluster in about a second, joins an existing one by
its scheduler address, and a local cluster can be bound to 127.0.0.1 only. Ray's closest equivalent is a
multiprocessing-style ``Pool`` rather than an Executor, and it brings a large native runtime.

Threads: each trial is one process doing small matrix products, so BLAS threads would only oversubscribe
the cores. OpenBLAS and OpenMP read ``OMP_NUM_THREADS``/``OPENBLAS_NUM_THREADS`` once, when numpy is first
imported — and a Dask worker imports numpy before it runs any task, so setting them inside a task is too
late. Dask's nanny copies its ``pre-spawn-environ`` into the environment *before* it spawns a worker, but
a value already in the environment wins over that configuration; `local_cluster` therefore sets the
variables of `THREAD_ENV` to 1 in this process while it starts the workers (and restores them when the
cluster closes). Workers of a cluster you start yourself get Dask's default of 1 unless their environment
says otherwise; `dask_executor` warns when it finds a worker that does not run BLAS on one thread.

Interrupts (`process_pool`, `graceful_interrupts`): the workers of a local pool ignore SIGINT (a Ctrl-C in
the terminal reaches the whole process group; only the main process acts on it) and die with the main
process (``PR_SET_PDEATHSIG`` on Linux, else a thread that watches the parent), so a ``kill -9`` of the
main process leaves no orphans. When the main process stops the pool (an interrupt or an error) it cancels
the trials not started, asks the running ones to stop (SIGUSR1: each writes its checkpoint at the end of
its current iteration and raises), waits `STOP_GRACE` seconds and kills what is left. A trial running in
the main process itself (``--workers 1``) stops the same way at its first Ctrl-C, within
`graceful_interrupts`; a second Ctrl-C interrupts at once.
"""

from __future__ import annotations

import argparse
import asyncio
import ctypes
import glob
import os
import signal
import socket
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from types import FrameType
from typing import Any, Literal

__all__ = [
    "CONNECT_TIMEOUT",
    "EXECUTORS",
    "STOP_GRACE",
    "THREAD_ENV",
    "blas_threads",
    "dask_executor",
    "executor_from_args",
    "graceful_interrupts",
    "local_cluster",
    "open_executor",
    "process_pool",
    "stop_pool",
    "stop_requested",
    "worker_threads",
]

ExecutorKind = Literal["local", "dask"]
EXECUTORS: tuple[ExecutorKind, ...] = ("local", "dask")
"""The values of ``--executor``."""

CONNECT_TIMEOUT = 5.0
"""Seconds to wait for a Dask scheduler given by address before giving up with an error."""

THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Environment of every worker: one BLAS/OpenMP thread per process."""

STOP_GRACE = 1.0
"""Seconds a stopped pool's running trials get to checkpoint and exit before they are killed."""

_STOP_SIGNAL = signal.SIGUSR1
_stop = False  # a stop was asked for: by SIGUSR1 in a pool worker, by SIGINT within `graceful_interrupts`


def stop_requested() -> bool:
    """Whether this process was asked to stop its trial (trials check it after every iteration)."""
    return _stop


def _ask_stop(signum: int, frame: FrameType | None) -> None:
    global _stop
    _stop = True


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _worker_init(parent: int) -> None:
    """Initializer of every `process_pool` worker: ignore SIGINT, stop on SIGUSR1, die with ``parent``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(_STOP_SIGNAL, _ask_stop)
    watched = False
    if sys.platform.startswith("linux"):
        try:  # the kernel kills this process when the thread that forked it (the main process) ends
            libc = ctypes.CDLL(None, use_errno=True)
            watched = libc.prctl(1, signal.SIGKILL, 0, 0, 0) == 0  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            watched = False
    if not watched:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    if os.getppid() != parent:  # the parent died before the watch began
        os._exit(1)


def stop_pool(pool: ProcessPoolExecutor, grace: float = STOP_GRACE) -> None:
    """Shut ``pool`` down now: cancel the jobs not started, ask the running ones to checkpoint and stop
    (SIGUSR1, honoured by `process_pool` workers), and kill the workers still alive after ``grace`` s."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive() and p.pid is not None:
            try:
                os.kill(p.pid, _STOP_SIGNAL)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace
    for p in processes:
        p.join(max(deadline - time.monotonic(), 0.0))
    for p in processes:
        if p.is_alive():
            p.kill()
    for p in processes:
        p.join(1.0)


@contextmanager
def process_pool(workers: int | None = None) -> Iterator[ProcessPoolExecutor]:
    """A `ProcessPoolExecutor` of ``workers`` processes (default: every core) whose workers ignore SIGINT
    and die with this process; shut down normally at the end of the block, by `stop_pool` when the block
    raises (a KeyboardInterrupt, an error of a trial)."""
    pool = ProcessPoolExecutor(
        max_workers=workers or os.cpu_count() or 1, initializer=_worker_init, initargs=(os.getpid(),)
    )
    try:
        yield pool
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown()


@contextmanager
def graceful_interrupts() -> Iterator[None]:
    """Within the block, in the main thread of a process that acts on SIGINT: the first Ctrl-C only asks
    the trial to stop (`stop_requested`; it checkpoints at the end of its iteration and raises
    KeyboardInterrupt), a second one interrupts at once. Elsewhere (a worker, another thread): nothing."""
    global _stop
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.default_int_handler:  # a worker ignoring SIGINT, or someone else's handler
        yield
        return

    def on_sigint(signum: int, frame: FrameType | None) -> None:
        global _stop
        if _stop:
            raise KeyboardInterrupt
        _stop = True

    _stop = False
    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        asked, _stop = _stop, False
    if asked:  # Ctrl-C after the trial's last check: the trial is complete, but the run stops here
        raise KeyboardInterrupt


def blas_threads() -> int | None:
    """Threads of the OpenBLAS that numpy's wheel bundles in this process, or None if it cannot be asked.

    Reads the number from the library itself (``ctypes``), so it shows what the environment variables did
    rather than what they say.
    """
    import numpy as np

    libs = os.path.join(os.path.dirname(os.path.dirname(np.__file__)), "numpy.libs")
    for path in sorted(glob.glob(os.path.join(libs, "*openblas*"))):
        lib = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_"):
            if hasattr(lib, name):
                return int(getattr(lib, name)())
    return None


def worker_threads() -> dict[str, Any]:
    """What a process reports about its threads: its pid, `THREAD_ENV` as it sees it, `blas_threads`."""
    return {
        "pid": os.getpid(),
        "env": {name: os.environ.get(name) for name in THREAD_ENV},
        "blas_threads": blas_threads(),
    }


@contextmanager
def local_cluster(n_workers: int | None = None) -> Iterator[Any]:
    """A Dask ``LocalCluster`` of worker processes on this machine, closed on exit.

    One single-threaded worker per core (``n_workers``, default: every core), bound to 127.0.0.1, no
    dashboard, each worker started with `THREAD_ENV` (see the module docstring). Yields the cluster; its
    ``scheduler_address`` is what ``--address`` takes.
    """
    from distributed import LocalCluster

    saved = {name: os.environ.get(name) for name in THREAD_ENV}
    os.environ.update(THREAD_ENV)
    try:
        with LocalCluster(
            n_workers=n_workers or os.cpu_count() or 1,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            # no dashboard; the scheduler's small HTTP server on a free port of 127.0.0.1, not on 8787
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
        ) as cluster:
            yield cluster
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _probe(address: str, timeout: float) -> None:
    """Make sure a Dask scheduler answers at a TCP ``address`` within ``timeout`` seconds, or raise.

    ``Client(address, timeout=...)`` bounds only the TCP connection: an endpoint that accepts and then
    stays silent makes it wait forever. Here the whole exchange — connect, Dask's handshake, one
    ``identity`` request — runs under one deadline.
    """
    from distributed.comm import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, location = parse_address(address)
        get_backend(scheme)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"--address {address!r} is not a Dask scheduler address ({exc})") from None
    if scheme != "tcp":
        return  # tls://, inproc://, ...: left to Dask
    try:
        host, port = parse_host_port(location, default_port=8786)
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except (OSError, ValueError) as exc:
        raise ConnectionError(f"no Dask scheduler reachable at {address} ({exc})") from None
    try:
        identity = asyncio.run(asyncio.wait_for(_identity(address, timeout), timeout))
    except Exception as exc:  # a timeout, a refused handshake, or garbage from a foreign server
        reason = f"no answer within {timeout:g} s" if isinstance(exc, TimeoutError) else repr(exc)
        raise ConnectionError(f"cannot connect to a Dask scheduler at {address} ({reason})") from None
    if not isinstance(identity, dict) or identity.get("type") != "Scheduler":
        raise ConnectionError(f"{address} answers, but is not a Dask scheduler")


async def _identity(address: str, timeout: float) -> Any:
    from distributed.comm import connect
    from distributed.core import send_recv

    comm = await connect(address, timeout=timeout)
    try:
        return await send_recv(comm, op="identity")
    finally:
        comm.abort()


@contextmanager
def dask_executor(
    address: str | None = None, n_workers: int | None = None, timeout: float = CONNECT_TIMEOUT
) -> Iterator[Executor]:
    """A `concurrent.futures.Executor` on a Dask cluster (``Client.get_executor()``), closed on exit.

    Parameters
    ----------
    address : str, optional
        Scheduler of an existing cluster, e.g. ``tcp://10.0.0.5:8786``. Without it, a `local_cluster` is
        started for the duration of the block.
    n_workers : int, optional
        Workers of the local cluster (default: every core); not allowed with ``address``.
    timeout : float
        Seconds to wait for the scheduler at ``address``. An address that cannot be reached raises
        ``ConnectionError`` — there is no fallback to local work.

    Every trial must be able to import the same ``hireps`` on the workers, and with ``checkpoint_dir`` the
    workers write the checkpoints, so the directory must be the same path on a shared file system.
    """
    from distributed import Client

    if address is None:
        with local_cluster(n_workers) as cluster, Client(cluster, set_as_default=False) as client:
            yield client.get_executor()
        return
    if n_workers is not None:
        raise ValueError("the number of workers of an existing cluster (--address) is the cluster's own")
    _probe(address, timeout)
    try:
        client = Client(address, timeout=timeout, set_as_default=False)
    except Exception as exc:
        raise ConnectionError(f"cannot connect to a Dask scheduler at {address} ({exc})") from None
    with client:
        if not client.scheduler_info().get("workers"):
            warnings.warn(f"the Dask cluster at {address} has no workers yet", RuntimeWarning, stacklevel=3)
        reports = client.run(worker_threads)
        crowded = sorted(w for w, r in reports.items() if r["blas_threads"] not in (None, 1))
        if crowded:
            warnings.warn(
                f"Dask workers {', '.join(crowded)} run BLAS on more than one thread; start them with "
                "OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 to avoid oversubscribing their cores",
                RuntimeWarning,
                stacklevel=3,
            )
        yield client.get_executor()


@contextmanager
def executor_from_args(args: argparse.Namespace) -> Iterator[Executor | None]:
    """`open_executor` of parsed ``--executor``, ``--address`` and ``--workers`` (absent: defaults)."""
    kind, address = getattr(args, "executor", "local"), getattr(args, "address", None)
    with open_executor(kind, address, getattr(args, "workers", None)) as executor:
        yield executor


@contextmanager
def open_executor(
    kind: str = "local",
    address: str | None = None,
    workers: int | None = None,
    timeout: float = CONNECT_TIMEOUT,
) -> Iterator[Executor | None]:
    """The executor of ``--executor KIND [--address ADDR] [--workers N]``, for `run_trials`.

    ``local`` yields None: `run_trials` then makes its own process pool of ``workers`` processes (or runs in
    this process for ``workers=1``). ``dask`` yields `dask_executor` (``workers`` = local cluster size).
    """
    if kind not in EXECUTORS:
        raise ValueError(f"unknown executor {kind!r}; choose one of {', '.join(EXECUTORS)}")
    if kind == "local":
        if address is not None:
            raise ValueError("--address needs --executor dask")
        yield None
        return
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ValueError("--executor dask needs Dask: pip install 'hireps[dask]'") from None
    with dask_executor(address, workers, timeout) as executor:
        yield executor
