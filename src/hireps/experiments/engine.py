"""The one trial engine: the loop, the checkpoint, the records, the seeds, parallel trials.

An experiment (`hireps.experiments.spec.Experiment`) builds a `Trial` — task, optimiser, generators — and
the engine owns the rest, the same for every experiment:

* `run_trial` calls ``trial.step(i)`` for each iteration ``i`` and keeps the row it returns (the
  experiment's ``columns``), counts `hireps.ConstraintWarning` s, and at the end asks ``trial.finish()``
  for the trial's result: a dict of JSON scalars and numpy arrays;
* with a directory, the trial appends each row to ``{method}-{trial}.csv`` there (flushed) and writes its
  checkpoint ``{method}-{trial}.ckpt.npz`` (temp file, fsync, rename) at most every `CHECKPOINT_SECONDS`,
  after its last iteration and when asked to stop (an interrupt): the job's identity, the rows so far,
  the optimiser (`hireps.io` format) and ``trial.state()``; once finished also its result, and the final
  optimiser alone in ``{method}-{trial}.npz`` (`hireps.load`). A trial that finds its own checkpoint
  continues from it and ends with exactly the numbers of an uninterrupted run; another job's checkpoint
  is refused (ValueError naming the file);
* **seeds**: trial k of every method gets ``SeedSequence(seed).spawn(trials)[k]``, and `streams` gives
  its optimiser, its task and its noise a generator each (children 0, 2 and 1), so results depend on
  the seed only — never on the workers, the executor, or the order in which trials finish;
* `run_trials` runs the trials in this process or on any `concurrent.futures.Executor` (a default
  process pool, a Dask cluster), returning the outcomes in the order of the jobs, with one progress bar.

Checkpoint layout: ``meta`` (0-d JSON string: format, version, job, iteration, warnings, seconds,
``state``, ``result`` once finished), ``record/{column}``, ``opt/...``, ``state/...``, ``result/{name}``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, Future, as_completed
from functools import partial
from pathlib import Path
from typing import Any, TextIO

try:
    import fcntl
except ImportError:  # not POSIX: no lock
    fcntl = None  # type: ignore[assignment]

import numpy as np
from numpy.typing import NDArray

from ..hireps import ConstraintWarning
from ..io import from_arrays, save, to_arrays, write_npz_atomic
from .executors import TrialStopped, process_pool, stop_requested, stopping
from .methods import MethodConfig

__all__ = [
    "CHECKPOINT_SECONDS",
    "Job",
    "Outcome",
    "ProgressBar",
    "Trial",
    "run_trial",
    "run_trials",
    "streams",
]

Array = NDArray[np.float64]
FORMAT, VERSION = "hireps-trial", 2
CHECKPOINT_SECONDS = 5.0
"""Least wall time between two checkpoints of one trial (its last iteration and a stop always write one)."""
_clock = time.monotonic  # the clock of the checkpoints (tests replace it)


class Trial:
    """One running trial, as an experiment's ``trial`` builds it: ``iterations``, the optimiser ``opt``
    (saved whole by `hireps.io`, CMA-ES by replay) and ``step``/``finish``. A trial whose future depends on
    more (a generator, a phase) keeps it in ``state()`` and ``restore``; ``done`` ends it early."""

    iterations: int
    opt: Any
    done = False

    def step(self, i: int) -> Mapping[str, float]:
        """Run iteration ``i`` (0-based) and return its records."""
        raise NotImplementedError

    def finish(self) -> dict[str, Any]:
        """The trial's result: JSON scalars and numpy arrays."""
        raise NotImplementedError

    def state(self) -> dict[str, Any]:
        """What the trial's future depends on besides the optimiser (JSON-able)."""
        return {}

    def restore(self, state: dict[str, Any]) -> None:
        pass

    def describe(self, i: int, row: Mapping[str, float]) -> str | None:
        """A progress line after iteration ``i`` (in-process runs print it), or None."""
        return None


@dataclasses.dataclass(frozen=True)
class Streams:
    """A trial's generators, one per source of randomness, each from its own child of the trial's seed."""

    optimiser: np.random.Generator
    noise: np.random.Generator
    task: np.random.Generator


def streams(seed: np.random.SeedSequence) -> Streams:
    """Children 0, 1, 2 of ``seed``, derived without ``seed.spawn`` (which would change ``seed``)."""
    child = [
        np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, k), pool_size=seed.pool_size)
        for k in range(3)
    ]
    return Streams(*(np.random.default_rng(c) for c in child))


@dataclasses.dataclass(frozen=True)
class Job:
    """Everything a worker needs for one trial (small and picklable: settings and seeds, no state)."""

    spec: Any
    method: MethodConfig
    trial: int
    seed: np.random.SeedSequence

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must match to belong to this job (JSON-normalised)."""
        m, s = self.method, self.seed
        identity = {
            "experiment": self.spec.command,
            "settings": dataclasses.asdict(self.spec),
            "method": [m.name, m.kind, repr(m.params)],
            "trial": self.trial,
            "seed": [repr(s.entropy), list(s.spawn_key)],
        }
        return dict(json.loads(json.dumps(identity, default=str)))


@dataclasses.dataclass(frozen=True)
class Outcome:
    """A finished trial: its per-iteration records, its result, the warnings and wall seconds it took."""

    method: str
    trial: int
    records: dict[str, Array]
    result: dict[str, Any]
    warnings: int
    seconds: float


def format_cell(value: float, kind: str) -> str:
    """A record as the CSV files write it: exact (``repr``) floats, integers, ``nan``."""
    return str(int(value)) if kind == "int" and np.isfinite(value) else repr(float(value))


def csv_line(method: str, trial: int, i: int, records: Mapping[str, Any], columns: Mapping[str, str]) -> str:
    cells = [format_cell(records[c][i], kind) for c, kind in columns.items()]
    return ",".join([method, str(trial), str(i + 1), *cells]) + "\n"


def _plain(result: dict[str, Any]) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """(JSON scalars, arrays) of a result; numpy scalars become Python ones (exactly)."""
    plain, arrays = {}, {}
    for k, v in result.items():
        if isinstance(v, np.ndarray):
            arrays[k] = v
        else:
            plain[k] = v.item() if isinstance(v, np.generic) else v
    return plain, arrays


class _TrialFiles:
    """The checkpoint and incremental CSV of one trial, under its lock (see the module docstring)."""

    def __init__(self, directory: Path, job: Job, columns: Mapping[str, str]):
        directory.mkdir(parents=True, exist_ok=True)
        self.job, self.columns, self.identity = job, columns, job.identity()
        stem = directory / f"{job.method.name}-{job.trial}"
        self.npz, self.csv, self.final = (Path(f"{stem}{x}") for x in (".ckpt.npz", ".csv", ".npz"))
        self._csv: TextIO | None = None
        # One process per trial: a worker orphaned by a killed run may still be finishing this trial; the
        # lock makes the resumed run wait for it instead of writing the same files concurrently.
        self._lock_path, self._lock = Path(f"{stem}.lock"), _lock(Path(f"{stem}.lock"))

    def load(self, iterations: int) -> tuple[dict[str, Any], dict[str, NDArray[Any]]] | None:
        """(meta, arrays) of this trial's checkpoint, None if there is none; ValueError if it is not this
        job's, or inconsistent."""
        if not self.npz.exists():
            return None
        with np.load(self.npz, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        try:
            meta = json.loads(str(arrays.pop("meta")[()]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.npz}: not a hireps checkpoint ({exc})") from exc
        if not isinstance(meta, dict) or (meta.get("format"), meta.get("version")) != (FORMAT, VERSION):
            raise ValueError(f"{self.npz}: not a {FORMAT} version {VERSION} file")
        if meta.get("job") != self.identity:
            raise ValueError(
                f"{self.npz}: the checkpoint of a different job (method, settings, trial or seed differ); "
                "start a fresh run (without --resume) or remove the file"
            )
        n = meta.get("iteration")
        if not isinstance(n, int) or not 0 <= n <= iterations:
            raise ValueError(f"{self.npz}: {n!r} iterations done, the trial has {iterations}")
        if any(arrays.get(f"record/{c}", np.zeros(0)).shape != (n,) for c in self.columns):
            raise ValueError(f"{self.npz}: its records are not of shape ({n},)")
        return meta, arrays

    def open_csv(self, rows: int, records: Mapping[str, Array]) -> None:
        """(Re)write the CSV with its header and the first ``rows`` rows, then keep it open to append."""
        m, t = self.job.method.name, self.job.trial
        lines = [",".join(["method", "trial", "iteration", *self.columns]) + "\n"]
        lines += [csv_line(m, t, i, records, self.columns) for i in range(rows)]
        self._csv = open(self.csv, "w", newline="")  # closed in close()
        self._csv.write("".join(lines))
        self._csv.flush()

    def append(self, i: int, records: Mapping[str, Array]) -> None:
        assert self._csv is not None
        self._csv.write(csv_line(self.job.method.name, self.job.trial, i, records, self.columns))
        self._csv.flush()

    def save(self, done: int, records: Mapping[str, Array], trial: Trial, meta: dict[str, Any]) -> None:
        """Replace the checkpoint: ``done`` iterations, their records, the trial's state (and result)."""
        meta = {"format": FORMAT, "version": VERSION, "job": self.identity, "iteration": done, **meta}
        arrays: dict[str, NDArray[Any]] = {f"record/{c}": records[c][:done] for c in self.columns}
        arrays.update({f"opt/{k}": v for k, v in to_arrays(trial.opt).items()})
        meta["state"] = trial.state()
        if "result" in meta:
            meta["result"], result = _plain(meta["result"])
            arrays.update({f"result/{k}": v for k, v in result.items()})
        arrays["meta"] = np.array(json.dumps(meta))
        write_npz_atomic(self.npz, arrays)

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
        self._lock_path.unlink(missing_ok=True)  # before the lock is released: `_lock` sees it and retries
        self._lock.close()


def _lock(path: Path) -> TextIO:
    """An exclusive lock on ``path`` (created), held until the returned file is closed. The holder removes
    the path before it lets go, so a waiter that got the lock on a removed file tries again."""
    while True:
        lock = open(path, "a")
        if fcntl is None:
            return lock
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        try:
            if os.stat(path).st_ino == os.fstat(lock.fileno()).st_ino:
                return lock
        except FileNotFoundError:
            pass
        lock.close()


def run_trial(
    job: Job,
    directory: str | os.PathLike[str] | None = None,
    threads: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> Outcome:
    """Run one trial to its end (a top-level function, so process pools can call it); with ``directory``
    it checkpoints there and continues from its own checkpoint — or returns the stored outcome of a trial
    that had finished. Asked to stop (`stop_requested`) it checkpoints at the end of its iteration and
    raises `TrialStopped`. ``progress`` receives the trial's ``describe`` lines."""
    if stop_requested():  # a worker told to stop: start nothing new
        raise TrialStopped
    start = time.perf_counter()
    trial = job.spec.trial(job.method, job.trial, job.seed, threads)
    n_iter, columns = trial.iterations, job.spec.columns
    records = {c: np.full(n_iter, np.nan) for c in columns}
    first, warned, seconds = 0, 0, 0.0
    files = None if directory is None else _TrialFiles(Path(directory), job, columns)
    name, k = job.method.name, job.trial
    try:
        saved = None if files is None else files.load(n_iter)
        if saved is not None:
            assert files is not None
            meta, arrays = saved
            first, warned, seconds = (
                meta["iteration"],
                int(meta["constraint_warnings"]),
                float(meta["seconds"]),
            )
            for c in columns:
                records[c][:first] = arrays[f"record/{c}"]
            if "result" in meta:
                result = {**meta["result"], **_sub(arrays, "result/")}
                return Outcome(name, k, records, result, warned, seconds)
            try:
                opt = from_arrays(_sub(arrays, "opt/"))
                if type(opt) is not type(trial.opt):
                    raise ValueError(f"holds a {type(opt).__name__}, not a {type(trial.opt).__name__}")
                trial.opt = opt
                trial.restore(meta["state"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{files.npz}: {exc}") from exc
        if files is not None:
            files.open_csv(first, records)
        last_save = _clock()
        with stopping(), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConstraintWarning)

            def meta_now(**extra: Any) -> dict[str, Any]:
                n = warned + sum(issubclass(w.category, ConstraintWarning) for w in caught)
                return {"constraint_warnings": n, "seconds": seconds + time.perf_counter() - start, **extra}

            done = first
            for i in range(first, n_iter):
                if trial.done:
                    break
                row = trial.step(i)
                done = i + 1
                for c in columns:
                    records[c][i] = row[c]
                stop = stop_requested()  # read once: a stop always finds its checkpoint written
                if files is not None:
                    files.append(i, records)
                    now = _clock()
                    # (after the last iteration, the checkpoint with the result below is the one written)
                    if (stop or now - last_save >= CHECKPOINT_SECONDS) and (stop or i < n_iter - 1):
                        files.save(i + 1, records, trial, meta_now())
                        last_save = now
                line = trial.describe(i, row)
                if progress is not None and line is not None:
                    progress(line)
                if stop:
                    raise TrialStopped
            result = trial.finish()
            meta = meta_now(result=result)
        if files is not None:
            files.save(done, records, trial, meta)
            save(trial.opt, files.final)
        return Outcome(name, k, records, result, meta["constraint_warnings"], meta["seconds"])
    finally:
        if files is not None:
            files.close()


def _sub(arrays: Mapping[str, NDArray[Any]], prefix: str) -> dict[str, NDArray[Any]]:
    return {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}


class ProgressBar:
    """A plain-text progress bar with an ETA on a stream (stderr); one line per update if not a terminal."""

    def __init__(self, total: int, label: str = "trials", stream: TextIO | None = None, width: int = 30):
        self.total, self.label, self.width, self.done = total, label, width, 0
        self.stream = sys.stderr if stream is None else stream
        self.start = time.perf_counter()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def update(self, n: int = 1) -> None:
        """Count ``n`` more finished items and redraw."""
        self.done += n
        filled = round(self.width * self.done / max(self.total, 1))
        elapsed = time.perf_counter() - self.start
        line = f"[{'#' * filled}{'.' * (self.width - filled)}] {self.done}/{self.total} {self.label}, {elapsed:.1f} s"
        if 0 < self.done < self.total:
            line += f", about {elapsed / self.done * (self.total - self.done):.0f} s left"
        self.stream.write(f"\r{line}" if self._tty else f"{line}\n")
        if self._tty and self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def run_trials(
    spec: Any,
    methods: Sequence[MethodConfig] | None = None,
    workers: int | None = None,
    executor: Executor | None = None,
    progress: bool = True,
    directory: str | os.PathLike[str] | None = None,
    lines: Callable[[str], None] | None = None,
) -> list[Outcome]:
    """Every trial of ``spec`` (an experiment) for each of ``methods`` (default ``spec.plan()``): in this
    process (``workers=1``, no executor; each trial's progress lines go to ``lines``), on ``executor``, or
    on a default pool of ``workers`` processes (every core). Outcomes ordered by method, then trial;
    ``directory``: every trial checkpoints there and continues from its checkpoint (`run_trial`)."""
    methods = spec.plan() if methods is None else list(methods)
    seeds = np.random.SeedSequence(spec.seed_value).spawn(spec.n_trials)
    jobs = [Job(spec, m, k, seeds[k]) for m in methods for k in range(spec.n_trials)]
    local = executor is None and workers == 1
    func = partial(
        run_trial, directory=directory, threads=None if local else 1, progress=lines if local else None
    )
    bar = ProgressBar(len(jobs)) if progress else None
    if local:
        out = []
        for job in jobs:
            out.append(func(job))
            bar and bar.update()
        return out
    results: list[Outcome | None] = [None] * len(jobs)

    def collect(pool: Executor) -> None:
        futures: dict[Future[Outcome], int] = {pool.submit(func, job): i for i, job in enumerate(jobs)}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            bar and bar.update()

    if executor is None:
        with process_pool(workers) as pool:  # on an exception, running trials checkpoint, then stop
            collect(pool)
    else:
        collect(executor)
    return [r for r in results if r is not None]
