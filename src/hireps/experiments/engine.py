"""The one trial engine of every experiment: a trial loop, its checkpoint, its records, parallel trials.

An experiment is a frozen settings dataclass with a ``start(method, trial, seed, threads)`` method that
builds a `Trial`: the running state of one trial (task, optimiser, random generators). The engine owns
everything else, the same for the via-point runs, the tetherball runs, degeneration and contextual:

* `run_trial` calls ``trial.step(i)`` for every iteration ``i`` and keeps what each returns as one row of
  the trial's per-iteration records (its `Trial.columns`), counts `hireps.ConstraintWarning` s, and at the
  end calls ``trial.finish`` for the trial's result (a dataclass);
* with a directory, the trial appends each row to ``{method}-{trial}.csv`` there (flushed), and writes its
  checkpoint ``{method}-{trial}.ckpt.npz`` (temp file, fsync, rename) at most every `CHECKPOINT_SECONDS`,
  after its last iteration and when asked to stop (`stop_requested`: an interrupt). The checkpoint holds
  the job's identity, the iterations done, the records so far and ``trial.state()`` (the optimiser in
  `hireps.io` format, other generators); once the trial has finished, also its result, so a resumed run
  takes finished trials from their files. A trial that finds its own checkpoint continues from it (the
  generator states are in it) and ends with exactly the numbers of an uninterrupted run; another job's
  checkpoint raises ValueError naming the file;
* `run_trials` seeds trial k of every method with ``SeedSequence(seed).spawn(n_trials)[k]`` and runs the
  trials on any `concurrent.futures.Executor` (or a default process pool, or in this process), returning
  results in the order of the jobs whatever the completion order, with one progress bar (and an ETA).

File layout of a checkpoint: ``meta`` (0-d JSON string: format, version, job identity, iteration, the
warning count, seconds, ``state`` (the trial's JSON state) and, when finished, ``result`` (its plain
fields)), ``record/{column}`` (float arrays, one entry per iteration done), ``state/...`` (the trial's
arrays), ``result/{field}`` (the result's arrays).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, Future, as_completed
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, Protocol, TextIO, TypeVar

try:
    import fcntl
except ImportError:  # not POSIX: no lock
    fcntl = None  # type: ignore[assignment]

import numpy as np
from numpy.typing import NDArray

from ..hireps import ConstraintWarning
from ..io import from_arrays, read_npz, to_arrays, write_npz_atomic
from .executors import executor_from_args, graceful_interrupts, process_pool, stop_requested
from .methods import MethodConfig

__all__ = [
    "CHECKPOINT_SECONDS",
    "CheckpointTimer",
    "Job",
    "ProgressBar",
    "Trial",
    "checkpoint_path",
    "format_cell",
    "job_identity",
    "lock_trial",
    "run_experiment",
    "run_jobs",
    "run_trial",
    "run_trials",
    "start_run",
    "write_json",
    "write_records",
]

Array = NDArray[np.float64]
J = TypeVar("J")
R = TypeVar("R")

CHECKPOINT_FORMAT = "hireps-trial"
CHECKPOINT_VERSION = 1
CHECKPOINT_SECONDS = 5.0
"""Least wall time between two checkpoints of one trial (its last iteration and a stop always write one)."""
_clock = time.monotonic  # the clock of `CheckpointTimer` (tests replace it)


class Trial(Protocol):
    """One running trial, as an experiment's ``start`` builds it.

    Attributes
    ----------
    iterations : int
        Iterations of the whole trial.
    columns : mapping of str to {"int", "float"}
        The per-iteration records `step` returns, in the order of the CSV columns (ints are written as
        integers, NaN as ``nan``).
    result_type : type
        The dataclass `finish` returns.
    opt : optimiser
        The trial's optimiser (`hireps.io` saves it whole, CMA-ES by replay). A trial whose future also
        depends on more (a generator, a phase) has ``state() -> (JSON-able meta, arrays)`` and
        ``restore(meta, arrays)`` for it.
    """

    iterations: int
    columns: ClassVar[Mapping[str, str]]
    result_type: ClassVar[type]
    opt: Any

    def step(self, i: int) -> Mapping[str, float]:
        """Run iteration ``i`` (0-based) and return its records. (A trial with a true ``done`` attribute
        before an iteration ends there: its later records stay NaN.)"""
        ...

    def finish(self, records: dict[str, Array], warnings: int, seconds: float, directory: Path | None) -> Any:
        """The trial's result (a dataclass), from its complete records."""
        ...


class Experiment(Protocol):
    """What a job's settings must offer: a frozen dataclass that starts trials."""

    def start(
        self, method: MethodConfig, trial: int, seed: np.random.SeedSequence, threads: int | None
    ) -> Trial:
        """Build trial ``trial`` of ``method`` from its seed; ``threads``: 1 in a pool worker, else None."""
        ...


@dataclasses.dataclass(frozen=True)
class Job:
    """Everything a worker needs for one trial (small and picklable: configs and seeds, no state)."""

    method: MethodConfig
    settings: Any
    trial: int
    seed: np.random.SeedSequence


def job_identity(job: Job) -> dict[str, Any]:
    """What a checkpoint must match to belong to ``job`` (JSON-normalised)."""
    m, seed = job.method, job.seed
    identity = {
        "experiment": type(job.settings).__name__,
        "method": m.name,
        "kind": m.kind,
        "params": repr(m.params),
        "reuse": m.reuse,
        "settings": dataclasses.asdict(job.settings),
        "trial": job.trial,
        "seed": [repr(seed.entropy), list(seed.spawn_key)],
    }
    return dict(json.loads(json.dumps(identity)))


class CheckpointTimer:
    """When a trial writes its next checkpoint: `CHECKPOINT_SECONDS` after its previous one (or after it
    started), and whenever ``now`` is true (its last iteration; a stop, `stop_requested`)."""

    def __init__(self) -> None:
        self.seconds = CHECKPOINT_SECONDS
        self.last = _clock()

    def due(self, now: bool = False) -> bool:
        """Whether to write a checkpoint now (if so, the next one is due `CHECKPOINT_SECONDS` later)."""
        time_now = _clock()
        if now or time_now - self.last >= self.seconds:
            self.last = time_now
            return True
        return False


def checkpoint_path(directory: str | os.PathLike[str], method: str, trial: int) -> Path:
    """The checkpoint of trial ``trial`` of ``method`` under ``directory`` (its CSV: ``.csv`` instead)."""
    return Path(directory) / f"{method}-{trial}.ckpt.npz"


def lock_trial(checkpoint: Path) -> TextIO:
    """Hold an exclusive lock on ``checkpoint``'s trial (``.lock`` beside it) until the returned file is
    closed: waits while another process (e.g. a worker orphaned by a killed run) still writes it."""
    stem = checkpoint.name.removesuffix(".npz").removesuffix(".ckpt")  # method names may hold dots
    lock = open(checkpoint.with_name(stem + ".lock"), "a")
    if fcntl is not None:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
    return lock


def format_cell(value: float, kind: str) -> str:
    """A record as the CSV files write it: exact (``repr``) floats, integers, ``nan``."""
    if kind == "int" and np.isfinite(value):
        return str(int(value))
    return repr(float(value))


def write_records(
    path: Path, columns: Mapping[str, str], rows: Sequence[tuple[str, int, Mapping[str, NDArray[Any]]]]
) -> None:
    """Write per-iteration records as CSV: ``method, trial, iteration, *columns``, one row per iteration of
    each ``(method, trial, records)``."""
    lines = [",".join(["method", "trial", "iteration", *columns]) + "\n"]
    for method, trial, records in rows:
        n = len(next(iter(records.values())))
        lines += [_csv_line(method, trial, i, records, columns) for i in range(n)]
    path.write_text("".join(lines))


def _csv_line(method: str, trial: int, i: int, records: Mapping[str, Any], columns: Mapping[str, str]) -> str:
    cells = [format_cell(records[c][i], kind) for c, kind in columns.items()]
    return ",".join([method, str(trial), str(i + 1), *cells]) + "\n"


def read_run_config(directory: Path, use: str) -> Any:
    """The parsed ``directory/config.json`` of a run; ValueError, starting with ``use`` and ``directory``
    (e.g. ``--resume DIR``), if there is none or it cannot be read."""
    path = directory / "config.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{use} {directory}: no {path} (not a hireps results directory)") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"{use} {directory}: cannot read {path} ({exc})") from exc


def write_json(path: Path, content: dict[str, Any]) -> None:
    """Write JSON (NaN and inf become null, so the file is standard JSON)."""

    def clean(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, float | np.floating):
            return float(x) if math.isfinite(x) else None
        if isinstance(x, np.integer):
            return int(x)
        return x

    with open(path, "w") as f:
        json.dump(clean(content), f, indent=2)
        f.write("\n")


# ---------------------------------------------------------------------------------------- result fields


def _plain(value: Any) -> bool:
    """Whether ``value`` survives a JSON round trip with its type (numpy scalars do not)."""
    if value is None or type(value) in (str, int, float, bool):
        return True
    if type(value) is list:
        return all(_plain(v) for v in value)
    if type(value) is dict:
        return all(type(k) is str and _plain(v) for k, v in value.items())
    return False


def result_to_arrays(result: Any) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """(plain fields, arrays) of a result dataclass: arrays and numpy scalars as arrays, the rest as JSON."""
    if not dataclasses.is_dataclass(result) or isinstance(result, type):
        raise TypeError(f"a trial result must be a dataclass instance, not {type(result).__name__}")
    plain: dict[str, Any] = {"__type__": type(result).__name__, "__scalars__": []}
    arrays: dict[str, NDArray[Any]] = {}
    for f in dataclasses.fields(result):
        value = getattr(result, f.name)
        if isinstance(value, np.ndarray | np.generic):
            arrays[f.name] = np.asarray(value)
            if isinstance(value, np.generic):
                plain["__scalars__"].append(f.name)
        elif _plain(value):
            plain[f.name] = value
        else:
            raise TypeError(f"{type(result).__name__}.{f.name}: cannot store a {type(value).__name__}")
    return plain, arrays


def result_from_arrays(
    result_type: type[R], plain: dict[str, Any], arrays: dict[str, NDArray[Any]], where: Path
) -> R:
    """Rebuild what `result_to_arrays` stored; ValueError (naming ``where``) unless its fields match."""
    plain = dict(plain)
    kind, scalars = plain.pop("__type__", None), set(plain.pop("__scalars__", []))
    if kind != result_type.__name__:
        raise ValueError(f"{where}: holds a {kind!r}, not a {result_type.__name__}")
    assert dataclasses.is_dataclass(result_type)
    names = [f.name for f in dataclasses.fields(result_type)]
    have = set(plain) | set(arrays)
    if have != set(names) or set(plain) & set(arrays) or not scalars <= set(arrays):
        raise ValueError(
            f"{where}: its fields do not match {result_type.__name__} "
            f"(missing: {sorted(set(names) - have)}, unknown: {sorted(have - set(names))})"
        )
    values = {n: plain[n] if n in plain else arrays[n][()] if n in scalars else arrays[n] for n in names}
    return result_type(**values)


def restore_optimiser(arrays: dict[str, NDArray[Any]], like: object) -> Any:
    """The optimiser stored in ``arrays`` (`hireps.io.to_arrays`); ValueError unless of ``like``'s type."""
    restored = from_arrays(arrays)
    if type(restored) is not type(like):
        raise ValueError(f"holds a {type(restored).__name__}, not a {type(like).__name__}")
    return restored


def _sub(arrays: Mapping[str, NDArray[Any]], prefix: str) -> dict[str, NDArray[Any]]:
    return {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}


# ---------------------------------------------------------------------------------------- one trial


class _TrialFiles:
    """The checkpoint and incremental CSV of one trial, under its lock (see the module docstring)."""

    def __init__(self, directory: str | os.PathLike[str], job: Job, columns: Mapping[str, str]):
        Path(directory).mkdir(parents=True, exist_ok=True)
        self.job, self.columns = job, columns
        self.npz = checkpoint_path(directory, job.method.name, job.trial)
        self.csv = self.npz.with_name(self.npz.name.removesuffix(".ckpt.npz") + ".csv")
        self.identity = job_identity(job)
        self._csv: TextIO | None = None
        # One process per trial: a worker orphaned by a killed run may still be finishing this trial; the
        # lock makes the resumed run wait for it instead of writing the same files concurrently.
        self._lock = lock_trial(self.npz)  # released in close()

    def load(self, iterations: int) -> tuple[dict[str, Any], dict[str, NDArray[Any]]] | None:
        """(meta, arrays) of this trial's checkpoint, None if there is none; ValueError if it is not one
        of this job, or is inconsistent."""
        if not self.npz.exists():
            return None
        arrays = read_npz(self.npz)
        try:
            meta = json.loads(str(arrays.pop("meta")[()]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.npz}: not a hireps checkpoint ({exc})") from exc
        if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{self.npz}: not a {CHECKPOINT_FORMAT} file")
        if meta.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{self.npz}: checkpoint version {meta.get('version')!r}")
        if meta.get("job") != self.identity:
            raise ValueError(
                f"{self.npz}: the checkpoint of a different job (method, settings, trial or seed differ); "
                "start a fresh run (without --resume) or remove the file"
            )
        n = meta.get("iteration")
        if not isinstance(n, int) or not 0 <= n <= iterations:
            raise ValueError(f"{self.npz}: {n!r} iterations done, the trial has {iterations}")
        for c in self.columns:
            if arrays.get(f"record/{c}", np.zeros(0)).shape != (n,):
                raise ValueError(f"{self.npz}: record/{c} missing or not of shape ({n},)")
        return meta, arrays

    def open_csv(self, rows: int, records: Mapping[str, Array]) -> None:
        """(Re)write the CSV with its header and the first ``rows`` rows, then keep it open for appending."""
        m, t = self.job.method.name, self.job.trial
        lines = [",".join(["method", "trial", "iteration", *self.columns]) + "\n"]
        lines += [_csv_line(m, t, i, records, self.columns) for i in range(rows)]
        self._csv = open(self.csv, "w", newline="")  # closed in close()
        self._csv.write("".join(lines))
        self._csv.flush()

    def append(self, i: int, records: Mapping[str, Array]) -> None:
        assert self._csv is not None
        self._csv.write(_csv_line(self.job.method.name, self.job.trial, i, records, self.columns))
        self._csv.flush()

    def save(
        self,
        done: int,
        records: Mapping[str, Array],
        trial: Trial,
        n_warnings: int,
        seconds: float,
        result: Any = None,
    ) -> None:
        """Replace the checkpoint: ``done`` iterations, their records, the trial's state (and result)."""
        state_meta, state_arrays = trial.state() if hasattr(trial, "state") else ({}, {})
        meta: dict[str, Any] = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "job": self.identity,
            "iteration": done,
            "constraint_warnings": n_warnings,
            "seconds": seconds,
            "state": state_meta,
        }
        arrays: dict[str, NDArray[Any]] = {f"record/{c}": records[c][:done] for c in self.columns}
        arrays.update({f"opt/{k}": v for k, v in to_arrays(trial.opt).items()})
        arrays.update({f"state/{k}": v for k, v in state_arrays.items()})
        if result is not None:
            meta["result"], fields = result_to_arrays(result)
            arrays.update({f"result/{k}": v for k, v in fields.items()})
        arrays["meta"] = np.array(json.dumps(meta))
        write_npz_atomic(self.npz, arrays)

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        self._lock.close()  # releases the flock


def run_trial(
    job: Job,
    directory: str | os.PathLike[str] | None = None,
    threads: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> Any:
    """Run one trial to its end (a top-level function, so process pools can call it).

    With ``directory`` the trial checkpoints itself there and, if it finds its own checkpoint, continues
    from it — or, if that trial had finished, returns the stored result (of the trial's ``result_type``).
    The result is the same either way (``seconds`` aside, which adds up every session's time).
    ``progress`` receives the trial's ``describe(i, row)`` line after every iteration, if it has one.
    Asked to stop (an interrupt, `stop_requested`), the trial checkpoints at the end of its current
    iteration and raises KeyboardInterrupt.
    """
    if stop_requested():  # a worker told to stop: start nothing new
        raise KeyboardInterrupt
    start = time.perf_counter()
    trial = job.settings.start(job.method, job.trial, job.seed, threads)
    n_iter, columns = trial.iterations, trial.columns
    records = {c: np.full(n_iter, np.nan) for c in columns}
    first, warnings_before, seconds_before = 0, 0, 0.0
    files = None if directory is None else _TrialFiles(directory, job, columns)
    try:
        if files is not None:
            saved = files.load(n_iter)
            if saved is not None:
                meta, arrays = saved
                if "result" in meta:
                    result = _sub(arrays, "result/")
                    return result_from_arrays(trial.result_type, meta["result"], result, files.npz)
                first = meta["iteration"]
                warnings_before, seconds_before = int(meta["constraint_warnings"]), float(meta["seconds"])
                for c in columns:
                    records[c][:first] = arrays[f"record/{c}"]
                try:
                    trial.opt = restore_optimiser(_sub(arrays, "opt/"), trial.opt)
                    if hasattr(trial, "restore"):
                        trial.restore(meta["state"], _sub(arrays, "state/"))
                except (KeyError, TypeError, ValueError) as exc:
                    raise ValueError(f"{files.npz}: {exc}") from exc
            files.open_csv(first, records)
        timer = CheckpointTimer()
        with graceful_interrupts(), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConstraintWarning)

            def n_warnings() -> int:
                return warnings_before + sum(issubclass(w.category, ConstraintWarning) for w in caught)

            done = first
            for i in range(first, n_iter):
                if getattr(trial, "done", False):  # a trial may end early (e.g. once it has recovered)
                    break
                row = trial.step(i)
                done = i + 1
                for c in columns:
                    records[c][i] = row[c]
                stop = stop_requested()  # read once: a stop always finds its checkpoint written
                if files is not None:
                    files.append(i, records)
                    # (after the last iteration, the checkpoint with the result below is the one written)
                    if timer.due(stop) and (stop or i < n_iter - 1):
                        elapsed = seconds_before + time.perf_counter() - start
                        files.save(i + 1, records, trial, n_warnings(), elapsed)
                describe = getattr(trial, "describe", None)
                if progress is not None and describe is not None:
                    progress(describe(i, row))
                if stop:
                    raise KeyboardInterrupt
        seconds = seconds_before + time.perf_counter() - start
        result = trial.finish(records, n_warnings(), seconds, None if files is None else files.npz.parent)
        if files is not None:
            files.save(done, records, trial, n_warnings(), seconds, result)
        return result
    finally:
        if files is not None:
            files.close()


# ---------------------------------------------------------------------------------------- many trials


def start_run(out: Path, config: dict[str, Any], resume: bool) -> Path:
    """Write ``out/config.json`` now (atomically: a run killed at any moment leaves one to resume from) and
    return the directory of the trials' checkpoints, ``out/trials``. A fresh run (``resume`` false) first
    removes the checkpoints a previous run left there; a resumed one continues from them."""
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "config.json.tmp"
    write_json(tmp, config)
    os.replace(tmp, out / "config.json")
    trials = out / "trials"
    if not resume and trials.is_dir():
        for path in trials.glob("*.ckpt.npz*"):
            path.unlink()
    return trials


class ProgressBar:
    """A plain-text progress bar with an ETA on a stream (stderr by default); one line per update if not a
    terminal."""

    def __init__(self, total: int, label: str = "trials", stream: TextIO | None = None, width: int = 30):
        self.total, self.label, self.width = total, label, width
        self.stream = sys.stderr if stream is None else stream
        self.done = 0
        self.start = time.perf_counter()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def update(self, n: int = 1) -> None:
        """Count ``n`` more finished items and redraw."""
        self.done += n
        filled = round(self.width * self.done / max(self.total, 1))
        bar = "#" * filled + "." * (self.width - filled)
        elapsed = time.perf_counter() - self.start
        line = f"[{bar}] {self.done}/{self.total} {self.label}, {elapsed:.1f} s"
        if 0 < self.done < self.total:
            line += f", about {elapsed / self.done * (self.total - self.done):.0f} s left"
        self.stream.write(f"\r{line}" if self._tty else f"{line}\n")
        if self._tty and self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def run_trials(
    methods: Sequence[MethodConfig],
    settings: Any,
    n_trials: int,
    seed: int = 0,
    workers: int | None = None,
    executor: Executor | None = None,
    progress: bool | Callable[[int], None] = True,
    checkpoint_dir: str | os.PathLike[str] | None = None,
    lines: Callable[[str], None] | None = None,
) -> list[Any]:
    """Run ``n_trials`` independent trials of every method, in parallel: the one way every experiment runs.

    Parameters
    ----------
    methods : sequence of MethodConfig
        Names must be distinct.
    settings : an experiment's settings (e.g. `RunSettings`, `TetherballSettings`), or a list of one per
        method
    n_trials : int
    seed : int
        Root of ``numpy.random.SeedSequence(seed).spawn(n_trials)``; trial k of every method uses child k,
        so the results depend on the seed only (never on workers or the order in which trials finish).
    workers, executor, progress
        As in `run_jobs`: in this process (``workers=1``, no executor; each trial's per-iteration line goes
        to ``lines``), on any `concurrent.futures.Executor` (e.g. a Dask ``Client.get_executor()``), or a
        default pool of ``workers`` processes (every core).
    checkpoint_dir : path, optional
        Every trial checkpoints itself there and continues from its checkpoint (`run_trial`).

    Returns
    -------
    list
        The trials' results, ordered by method, then trial.
    """
    if n_trials < 1:
        raise ValueError("n_trials must be >= 1")
    per_method = list(settings) if isinstance(settings, list | tuple) else [settings] * len(methods)
    if len(per_method) != len(methods):
        raise ValueError("give one settings, or one per method")
    if len({m.name for m in methods}) != len(methods):
        raise ValueError("method names must be distinct")
    seeds = np.random.SeedSequence(seed).spawn(n_trials)
    jobs = [Job(m, s, k, seeds[k]) for m, s in zip(methods, per_method, strict=True) for k in range(n_trials)]
    local = executor is None and workers == 1
    func = partial(
        run_trial, directory=checkpoint_dir, threads=None if local else 1, progress=lines if local else None
    )
    return run_jobs(func, jobs, workers, executor, progress)


def run_experiment(
    methods: Sequence[MethodConfig],
    settings: Any,
    trials: int,
    seed: int,
    args: Any,
    record: dict[str, Any],
    workers: int | None = None,
    progress: bool | Callable[[int], None] = True,
    lines: Callable[[str], None] | None = None,
) -> tuple[list[Any], float]:
    """A command's run: `start_run` in ``args.out`` (``config.json`` = ``record``; ``args.resume``: continue
    the checkpoints there) and `run_trials` on the executor of ``args`` (``--executor``, ``--address``,
    ``--workers``). Returns the results and the wall time in seconds."""
    start = time.perf_counter()
    with executor_from_args(args) as executor:  # None: a local pool of `workers`, or this process
        directory = start_run(args.out, record, getattr(args, "resume", None) is not None)
        results = run_trials(methods, settings, trials, seed, workers, executor, progress, directory, lines)
    return results, time.perf_counter() - start


def run_jobs(
    func: Callable[[J], R],
    jobs: Sequence[J],
    workers: int | None = None,
    executor: Executor | None = None,
    progress: bool | Callable[[int], None] = True,
) -> list[R]:
    """``[func(job) for job in jobs]``, in parallel; the order of ``jobs``, whatever the completion order.

    With neither an executor nor more than one worker the jobs run in this process; else on ``executor``
    (any `concurrent.futures.Executor`, e.g. a Dask ``Client.get_executor()``, left open; its pending jobs
    cancelled on an exception) or a default pool of ``workers`` processes (`process_pool`: default every
    core; on an exception — an interrupt, a failed job — pending jobs are cancelled and running ones
    asked to checkpoint and stop, killed after a second). ``progress``: True draws a `ProgressBar` on
    stderr; a callable is called with the number of finished jobs.
    """
    bar = ProgressBar(len(jobs)) if progress is True else None

    def tick(done: int) -> None:
        if bar is not None:
            bar.update()
        elif callable(progress):
            progress(done)

    if executor is None and workers == 1:
        out = []
        for i, job in enumerate(jobs):
            out.append(func(job))
            tick(i + 1)
        return out
    results: list[R | None] = [None] * len(jobs)

    def collect(pool: Executor) -> None:
        futures: dict[Future[R], int] = {}
        try:
            for i, job in enumerate(jobs):
                futures[pool.submit(func, job)] = i
            for done, future in enumerate(as_completed(futures), 1):
                results[futures[future]] = future.result()
                tick(done)
        except BaseException:  # an interrupt or a failed trial: nothing more starts
            for future in futures:
                future.cancel()
            raise

    if executor is None:
        with process_pool(workers) as pool:  # on an exception: running trials checkpoint, then stop
            collect(pool)
    else:
        collect(executor)
    return [r for r in results if r is not None]
