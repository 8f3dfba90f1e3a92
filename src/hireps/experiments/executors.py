"""Where trials run: this process, a local process pool (the default), or a Dask cluster; and interrupts.

Dask (``hireps[dask]``) is imported only when asked for: ``distributed.Client.get_executor()`` *is* a
`concurrent.futures.Executor`. Every worker runs BLAS on one thread (`THREAD_ENV`). A stopped pool (Ctrl-C, a
failed trial) cancels the trials not started and asks the running ones to stop (SIGUSR1; on a cluster,
`_ask_stop` on every worker): each ends its iteration, checkpoints and raises `TrialStopped`, however long
that takes; a second Ctrl-C kills them. Pool workers ignore SIGINT and die with the main process.
"""

from __future__ import annotations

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
from collections.abc import Iterable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures import wait as wait_for
from contextlib import AbstractContextManager, contextmanager, nullcontext, suppress
from types import FrameType
from typing import Any
from unittest.mock import patch

__all__ = ["EXECUTORS", "THREAD_ENV", "TrialStopped", "dask_executor", "local_cluster", "open_executor"]

EXECUTORS = ("local", "dask")
"""The values of ``--executor``."""
CONNECT_TIMEOUT = 5.0
"""Seconds to wait for a Dask scheduler given by address before giving up with an error."""
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Environment of every worker: one BLAS/OpenMP thread per process."""
STOP_GRACE = 1.0
"""Seconds a stopped pool waits silently for its running trials, before it says that it waits."""

_STOP_SIGNAL = signal.SIGUSR1
_stop = False  # a stop was asked for: by SIGUSR1 in a pool worker, by SIGINT within `stopping`


class TrialStopped(Exception):
    """A trial asked to stop ended its iteration and wrote its checkpoint (an Exception, not a
    KeyboardInterrupt, so that a Dask worker treats it as a task's error)."""


def stop_requested() -> bool:
    """Whether this process was asked to stop its trial (trials check it after every iteration)."""
    return _stop


def _ask_stop(signum: int = 0, frame: FrameType | None = None, value: bool = True) -> None:
    global _stop
    _stop = value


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
        # the kernel kills this process when the thread that forked it (the main process) ends
        with suppress(OSError, AttributeError):
            watched = ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0) == 0
    if not watched:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    if os.getppid() != parent:  # the parent died before the watch began
        os._exit(1)


def _wait(processes: list[Any]) -> None:
    """Wait for ``processes`` to end; after `STOP_GRACE` s say so once; a second Ctrl-C kills them."""
    try:
        deadline, said = time.monotonic() + STOP_GRACE, False
        while any(p.is_alive() for p in processes):
            if not said and time.monotonic() > deadline:
                n, said = sum(p.is_alive() for p in processes), True
                what = "to end their iteration and checkpoint (Ctrl-C again: stop at once, losing it)"
                print(f"waiting for {n} running trial(s) {what}", file=sys.stderr, flush=True)
            time.sleep(0.02)
    finally:
        for p in processes:
            if p.is_alive():
                p.kill()
            p.join(1.0)


@contextmanager
def process_pool(workers: int | None = None) -> Iterator[ProcessPoolExecutor]:
    """A `ProcessPoolExecutor` of ``workers`` processes (default: every core) whose workers ignore SIGINT
    and die with this process; shut down normally at the end of the block, stopped when it raises (the
    running trials end their iteration and checkpoint first)."""
    n = workers or os.cpu_count() or 1
    pool = ProcessPoolExecutor(n, initializer=_worker_init, initargs=(os.getpid(),))
    try:
        yield pool
    except BaseException:
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            if p.is_alive() and p.pid is not None:
                with suppress(ProcessLookupError):
                    os.kill(p.pid, _STOP_SIGNAL)
        _wait(processes)
        raise
    pool.shutdown()


@contextmanager
def stopping() -> Iterator[None]:
    """Within the block, in the main thread of a process that acts on SIGINT: the first Ctrl-C only asks
    the trial to stop (`stop_requested`), a second interrupts at once; a stop asked after the trial's last
    check raises `TrialStopped` at the end of the block. Elsewhere (a worker, another thread): nothing."""
    global _stop
    previous, main = signal.getsignal(signal.SIGINT), threading.current_thread() is threading.main_thread()
    if not main or previous is not signal.default_int_handler:
        yield
        return

    def on_sigint(signum: int, frame: FrameType | None) -> None:
        if _stop:
            raise KeyboardInterrupt
        _ask_stop()

    _stop = False
    signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        asked, _stop = _stop, False
    if asked:
        raise TrialStopped


def blas_threads() -> int | None:
    """Threads of the OpenBLAS that numpy's wheel bundles in this process (asked of the library itself),
    or None if it cannot be asked."""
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
    return dict(pid=os.getpid(), env={k: os.environ.get(k) for k in THREAD_ENV}, blas_threads=blas_threads())


@contextmanager
def local_cluster(n_workers: int | None = None) -> Iterator[Any]:
    """A Dask ``LocalCluster`` of single-threaded worker processes (default: one per core) on 127.0.0.1,
    without dashboard, each started with `THREAD_ENV` (a value already in the environment wins over Dask's
    ``pre-spawn-environ``, so it is set in this process while they start); closed on exit."""
    from distributed import LocalCluster

    n, kw = n_workers or os.cpu_count() or 1, {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
    with patch.dict(os.environ, THREAD_ENV), LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
        scheduler_kwargs=kw,
    ) as cluster:  # fmt: skip
        yield cluster


def _probe(address: str, timeout: float) -> None:
    """Make sure a Dask scheduler answers at ``address`` within ``timeout`` seconds, or raise: connect,
    Dask's handshake and one ``identity`` request under one deadline (``Client(timeout=...)`` bounds only
    the connection, and an endpoint that accepts and stays silent would make it wait forever)."""
    from distributed.comm import connect, parse_address, parse_host_port
    from distributed.comm.registry import get_backend
    from distributed.core import send_recv

    try:
        scheme, location = parse_address(address)
        get_backend(scheme)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"--address {address!r} is not a Dask scheduler address ({exc})") from None
    if scheme != "tcp":
        return  # tls://, inproc://, ...: left to Dask
    try:
        socket.create_connection(parse_host_port(location, default_port=8786), timeout=timeout).close()
    except (OSError, ValueError) as exc:
        raise ConnectionError(f"no Dask scheduler reachable at {address} ({exc})") from None

    async def identity() -> Any:
        comm = await connect(address, timeout=timeout)
        try:
            return await send_recv(comm, op="identity")
        finally:
            comm.abort()

    try:
        answer = asyncio.run(asyncio.wait_for(identity(), timeout))
    except Exception as exc:  # a timeout, a refused handshake, or garbage from a foreign server
        reason = f"no answer within {timeout:g} s" if isinstance(exc, TimeoutError) else repr(exc)
        raise ConnectionError(f"cannot connect to a Dask scheduler at {address} ({reason})") from None
    if not isinstance(answer, dict) or answer.get("type") != "Scheduler":
        raise ConnectionError(f"{address} answers, but is not a Dask scheduler")


@contextmanager
def dask_executor(
    address: str | None = None, n_workers: int | None = None, timeout: float = CONNECT_TIMEOUT
) -> Iterator[Executor]:
    """An Executor on a Dask cluster: the one at ``address`` (unreachable: ``ConnectionError``, never local
    work), or a `local_cluster` of ``n_workers``. On a cluster at ``address`` its ``stop_trials(futures)``
    asks the running trials to checkpoint and stop, and waits for them (a local cluster's workers are in
    the terminal's process group: its Ctrl-C closes them, and their trials keep their last periodic
    checkpoint). Checkpoints are written by the workers: the same path on a shared file system."""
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
        threads = client.run(worker_threads).items()
        if crowded := sorted(w for w, r in threads if r["blas_threads"] not in (None, 1)):
            what = f"Dask workers {', '.join(crowded)} run BLAS on more than one thread; start them with "
            what += "OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 to avoid oversubscribing their cores"
            warnings.warn(what, RuntimeWarning, stacklevel=3)
        executor = client.get_executor()

        def stop_trials(futures: Iterable[Future[Any]]) -> None:
            with suppress(Exception):  # a local cluster that the terminal's Ctrl-C reached is closing already
                client.run(_ask_stop)  # every running trial ends its iteration, checkpoints and raises
                wait_for(list(futures))
                client.run(_ask_stop, value=False)  # the cluster runs the next job as usual

        executor.stop_trials = stop_trials
        yield executor


def open_executor(
    kind: str = "local", address: str | None = None, workers: int | None = None
) -> AbstractContextManager[Executor | None]:
    """The executor of ``--executor KIND [--address ADDR] [--workers N]``: None for ``local`` (the engine
    makes its own pool, or runs in this process for one worker), else `dask_executor`."""
    if kind not in EXECUTORS:
        raise ValueError(f"unknown executor {kind!r}; choose one of {', '.join(EXECUTORS)}")
    if kind == "local":
        if address is not None:
            raise ValueError("--address needs --executor dask")
        return nullcontext()
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ValueError("--executor dask needs Dask: pip install 'hireps[dask]'") from None
    return dask_executor(address, workers)
