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
"""

from __future__ import annotations

import argparse
import asyncio
import ctypes
import glob
import os
import socket
import warnings
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from typing import Any, Literal

__all__ = [
    "CONNECT_TIMEOUT",
    "EXECUTORS",
    "THREAD_ENV",
    "add_executor_arguments",
    "blas_threads",
    "dask_executor",
    "executor_from_args",
    "local_cluster",
    "method_list",
    "method_names",
    "open_executor",
    "positive_int",
    "worker_threads",
]

ExecutorKind = Literal["local", "dask"]
EXECUTORS: tuple[ExecutorKind, ...] = ("local", "dask")
"""The values of ``--executor``."""

CONNECT_TIMEOUT = 5.0
"""Seconds to wait for a Dask scheduler given by address before giving up with an error."""

THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Environment of every worker: one BLAS/OpenMP thread per process."""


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


def positive_int(text: str) -> int:
    """An argparse ``type``: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def method_names(text: str, known: Iterable[str]) -> list[str]:
    """The names of a comma-separated ``--methods`` value, in its order; ValueError unless each is one of
    ``known`` and none is empty or given twice."""
    known = list(known)
    names = [name.strip() for name in text.split(",")]
    if not text.strip():
        raise ValueError(f"no method given; choose among {', '.join(known)}")
    if "" in names:
        raise ValueError(f"{text!r} holds an empty method name")
    unknown = [name for name in names if name not in known]
    if unknown:
        raise ValueError(f"unknown method {unknown[0]!r}; known: {', '.join(known)}")
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise ValueError(f"method {twice[0]!r} given twice")
    return names


def method_list(known: Iterable[str]) -> Callable[[str], list[str]]:
    """An argparse ``type`` for ``--methods``: `method_names` against ``known``, its ValueError an argparse
    error (exit status 2, before anything runs)."""
    known = list(known)

    def parse(text: str) -> list[str]:
        try:
            return method_names(text, known)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--executor`` and ``--address`` to the parser of a command that runs trials.

    Use with `executor_from_args`, and leave both out of a run's saved settings: they never change results.
    """
    parser.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="local",
        help="where trials run: 'local' process pool, or 'dask' (pip install 'hireps[dask]'): a local "
        "Dask cluster of --workers processes, or the cluster at --address (default: local)",
    )
    parser.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="scheduler of an existing Dask cluster, e.g. tcp://10.0.0.5:8786 (with --executor dask; "
        "unreachable: an error, never local work)",
    )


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
