"""The one trial engine: the loop, the checkpoint, the records, the seeds, parallel trials (docs/formats.md).

`run_trial` calls ``trial.step(i)`` for each iteration of a `Trial`, keeps the rows (the experiment's
``columns``), counts `hireps.ConstraintWarning` s and ends with ``trial.finish()``; in a directory it appends
the rows to ``{method}-{trial}.csv`` and checkpoints to ``{method}-{trial}.ckpt.npz``, from which a trial
continues to the numbers of an uninterrupted run. **One seeding rule**: trial k of every method gets
``SeedSequence(seed).spawn(trials)[k]``, whose children seed its optimiser, noise and task (`streams`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor, as_completed
from contextlib import nullcontext
from functools import partial
from pathlib import Path
from typing import Any, TextIO, cast

try:
    import fcntl
except ImportError:  # not POSIX: no lock
    fcntl = None  # type: ignore[assignment]

import numpy as np
from numpy.typing import NDArray

from .._format import prefixed, read_npz, sub, write_npz_atomic
from ..hireps import ConstraintWarning
from ..io import from_arrays, save, to_arrays
from .executors import TrialStopped, process_pool, stop_requested, stopping
from .methods import MethodConfig

__all__ = ["Job", "Outcome", "ProgressBar", "Trial", "run_trial", "run_trials", "streams"]

Array = NDArray[np.float64]
FORMAT, VERSION = "hireps-trial", 2
CHECKPOINT_SECONDS = 5.0
"""Least wall time between two checkpoints of one trial (its last iteration and a stop always write one)."""
_clock = time.monotonic  # the clock of the checkpoints (tests replace it)


class Trial:
    """One running trial: ``iterations``, the optimiser ``opt`` (saved whole, CMA-ES by replay), ``step``
    and ``finish``; the attributes named in ``saved`` are what else its future depends on (a generator, by
    its state; a phase), kept by ``state`` and ``restore``; ``done`` ends it early; ``describe`` gives
    in-process runs a progress line."""

    iterations: int
    opt: Any
    done = False
    saved: tuple[str, ...] = ()

    def step(self, i: int) -> Mapping[str, float]:
        raise NotImplementedError

    def finish(self) -> dict[str, Any]:
        raise NotImplementedError

    def state(self) -> dict[str, Any]:
        state = {name: getattr(self, name) for name in self.saved}
        rngs = {k: v.bit_generator.state for k, v in state.items() if isinstance(v, np.random.Generator)}
        return {**state, **rngs}

    def restore(self, state: dict[str, Any]) -> None:
        for name, value in state.items():
            if isinstance(now := getattr(self, name), np.random.Generator):
                now.bit_generator.state = value
            else:
                setattr(self, name, value)

    def describe(self, i: int, row: Mapping[str, float]) -> str | None:
        return None


@dataclasses.dataclass(frozen=True)
class Streams:
    """A trial's generators, each from its own child of the trial's seed."""

    optimiser: np.random.Generator
    noise: np.random.Generator
    task: np.random.Generator


def streams(seed: np.random.SeedSequence) -> Streams:
    """Children 0, 1, 2 of ``seed``, derived without ``seed.spawn`` (which would change ``seed``)."""
    key, size = seed.spawn_key, seed.pool_size
    children = (np.random.SeedSequence(seed.entropy, spawn_key=(*key, k), pool_size=size) for k in range(3))
    return Streams(*(np.random.default_rng(c) for c in children))


@dataclasses.dataclass(frozen=True)
class Job:
    """What a worker needs for one trial (small and picklable: settings and seeds, no state)."""

    spec: Any
    method: MethodConfig
    trial: int
    seed: np.random.SeedSequence

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must match to belong to this job (JSON-normalised)."""
        m, s = self.method, self.seed
        identity = {"experiment": self.spec.command, "settings": dataclasses.asdict(self.spec)}
        identity.update(method=[m.name, m.kind, repr(m.params)], trial=self.trial)
        identity["seed"] = [repr(s.entropy), s.spawn_key]
        return dict(json.loads(json.dumps(identity, default=str)))


@dataclasses.dataclass(frozen=True)
class Outcome:
    """A finished trial: its per-iteration records, its result, its warnings and wall seconds."""

    method: str
    trial: int
    records: dict[str, Array]
    result: dict[str, Any]
    warnings: int
    seconds: float


def csv_line(method: str, trial: int, i: int, records: Mapping[str, Any], columns: Mapping[str, str]) -> str:
    """Row ``i`` as the CSV files write it: exact (``repr``) floats, integers, ``nan``."""
    values = zip((records[c][i] for c in columns), columns.values(), strict=True)
    cells = [str(int(v)) if k == "int" and np.isfinite(v) else repr(float(v)) for v, k in values]
    return ",".join([method, str(trial), str(i + 1), *cells]) + "\n"


def _lock(path: Path) -> TextIO:
    """An exclusive lock on ``path``, held until the file returned is closed (a resumed run waits for a
    worker of a killed run that still writes the trial). The holder removes the path before it lets go,
    so a waiter that got the lock on a removed file tries again: no lock file outlives its trial."""
    while True:
        lock = open(path, "a")
        if fcntl is None:
            return lock
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        if path.exists() and os.stat(path).st_ino == os.fstat(lock.fileno()).st_ino:
            return lock
        lock.close()


class _Files:
    """The checkpoint and incremental CSV of one trial, under its lock (see the module docstring)."""

    def __init__(self, directory: Path, job: Job, columns: Mapping[str, str]):
        directory.mkdir(parents=True, exist_ok=True)
        self.job, self.columns, self.identity = job, columns, job.identity()
        self.stem = directory / f"{job.method.name}-{job.trial}"
        self.npz, self.csv = Path(f"{self.stem}.ckpt.npz"), cast("TextIO | None", None)
        self.lock = _lock(Path(f"{self.stem}.lock"))

    def load(self, iterations: int) -> tuple[dict[str, Any], dict[str, NDArray[Any]]] | None:
        """(meta, arrays) of the trial's checkpoint, None without one; ValueError if it is another job's."""
        if not self.npz.exists():
            return None
        arrays = read_npz(self.npz)
        try:
            meta = json.loads(str(arrays.pop("meta")[()]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{self.npz}: not a hireps checkpoint ({exc})") from exc
        if not isinstance(meta, dict) or (meta.get("format"), meta.get("version")) != (FORMAT, VERSION):
            raise ValueError(f"{self.npz}: not a {FORMAT} version {VERSION} file")
        if meta.get("job") != self.identity:
            why = "method, settings, trial or seed differ; start a fresh run (without --resume) or remove it"
            raise ValueError(f"{self.npz}: the checkpoint of a different job ({why})")
        n = meta.get("iteration")
        if not isinstance(n, int) or not 0 <= n <= iterations:
            raise ValueError(f"{self.npz}: {n!r} iterations done, the trial has {iterations}")
        return meta, arrays

    def open_csv(self, rows: int, records: Mapping[str, Array]) -> None:
        """(Re)write the CSV with its header and its first ``rows`` rows, then keep it open to append."""
        self.csv = open(f"{self.stem}.csv", "w", newline="")  # closed in close()
        self.csv.write(",".join(["method", "trial", "iteration", *self.columns]) + "\n")
        for i in range(rows):
            self.append(i, records)

    def append(self, i: int, records: Mapping[str, Array]) -> None:
        assert self.csv is not None
        self.csv.write(csv_line(self.job.method.name, self.job.trial, i, records, self.columns))
        self.csv.flush()

    def save(self, done: int, records: Mapping[str, Array], trial: Trial, meta: dict[str, Any]) -> None:
        """Replace the checkpoint: ``done`` iterations, their records, the trial's state (and result)."""
        meta = {"format": FORMAT, "version": VERSION, "job": self.identity, "iteration": done, **meta}
        arrays = {f"record/{c}": records[c][:done] for c in self.columns}
        arrays.update(prefixed("opt/", to_arrays(trial.opt)))
        result = meta.pop("result", None)
        if result is not None:
            scalars = {k: v for k, v in result.items() if not isinstance(v, np.ndarray)}
            meta["result"] = {k: v.item() if isinstance(v, np.generic) else v for k, v in scalars.items()}
            arrays.update(prefixed("result/", {k: v for k, v in result.items() if isinstance(v, np.ndarray)}))
        arrays["meta"] = np.array(json.dumps({**meta, "state": trial.state()}))
        write_npz_atomic(self.npz, arrays)
        if result is not None and getattr(self.job.spec, "keep_optimisers", False):
            save(trial.opt, f"{self.stem}.npz")

    def close(self) -> None:
        if self.csv is not None:
            self.csv.close()
        Path(f"{self.stem}.lock").unlink(missing_ok=True)  # before the lock is let go: see `_lock`
        self.lock.close()


def run_trial(
    job: Job, directory: str | os.PathLike[str] | None = None, threads: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> Outcome:  # fmt: skip
    """Run one trial to its end (a top-level function: process pools can call it); in ``directory`` it
    checkpoints and continues from its own checkpoint, or returns the stored outcome of a finished trial.
    Asked to stop (`stop_requested`) it checkpoints after its iteration and raises `TrialStopped`.
    ``progress`` receives the trial's ``describe`` lines."""
    if stop_requested():  # a worker told to stop: start nothing new
        raise TrialStopped
    start, name, k = time.perf_counter(), job.method.name, job.trial
    trial, columns = job.spec.trial(job.method, k, job.seed, threads), job.spec.columns
    records = {c: np.full(trial.iterations, np.nan) for c in columns}
    files = None if directory is None else _Files(Path(directory), job, columns)
    first, warned, seconds, last = 0, 0, 0.0, _clock()
    try:
        saved = None if files is None else files.load(trial.iterations)
        if files and saved:
            meta, arrays = saved
            first, warned, seconds = meta["iteration"], meta["constraint_warnings"], meta["seconds"]
            for c in columns:
                records[c][:first] = arrays[f"record/{c}"]
            if "result" in meta:
                result = {**meta["result"], **sub(arrays, "result/")}
                return Outcome(name, k, records, result, warned, seconds)
            opt = from_arrays(sub(arrays, "opt/"))
            if type(opt) is not type(trial.opt):
                what = f"holds a {type(opt).__name__}, not a {type(trial.opt).__name__}"
                raise ValueError(f"{files.npz}: {what}")
            trial.opt = opt
            trial.restore(meta["state"])
        if files:
            files.open_csv(first, records)
        with stopping(), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConstraintWarning)

            def meta_now() -> dict[str, Any]:
                n = warned + sum(issubclass(w.category, ConstraintWarning) for w in caught)
                return {"constraint_warnings": n, "seconds": seconds + time.perf_counter() - start}

            done = first
            for i in range(first, trial.iterations):
                if trial.done:
                    break
                row, done = trial.step(i), i + 1
                for c in columns:
                    records[c][i] = row[c]
                stop = stop_requested()  # read once: a stop always finds its checkpoint written
                if files:
                    files.append(i, records)
                    now = _clock()
                    # (after the last iteration, the checkpoint with the result below is the one written)
                    if stop or (now - last >= CHECKPOINT_SECONDS and i < trial.iterations - 1):
                        files.save(done, records, trial, meta_now())
                        last = now
                if progress and (line := trial.describe(i, row)):
                    progress(line)
                if stop:
                    raise TrialStopped
            result, meta = trial.finish(), meta_now()
            if files:  # inside `stopping`: a Ctrl-C now stops the run after this checkpoint, not before
                files.save(done, records, trial, {**meta, "result": result})
        return Outcome(name, k, records, result, meta["constraint_warnings"], meta["seconds"])
    finally:
        if files:
            files.close()


class ProgressBar:
    """A plain-text progress bar with an ETA on stderr; one line per update if it is not a terminal."""

    def __init__(self, total: int, label: str = "trials", stream: TextIO | None = None, width: int = 30):
        self.total, self.label, self.width, self.done = total, label, width, 0
        self.stream, self.start = sys.stderr if stream is None else stream, time.perf_counter()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def update(self) -> None:
        self.done += 1
        filled, elapsed = round(self.width * self.done / max(self.total, 1)), time.perf_counter() - self.start
        bar = "#" * filled + "." * (self.width - filled)
        line = f"[{bar}] {self.done}/{self.total} {self.label}, {elapsed:.1f} s"
        if self.done < self.total:
            line += f", about {elapsed / self.done * (self.total - self.done):.0f} s left"
        self.stream.write(f"\r{line}{chr(10) * (self.done >= self.total)}" if self.tty else f"{line}\n")
        self.stream.flush()


def run_trials(
    spec: Any, methods: Sequence[MethodConfig] | None = None, workers: int | None = None,
    executor: Executor | None = None, progress: bool = True, directory: str | os.PathLike[str] | None = None,
    lines: Callable[[str], None] | None = None,
) -> list[Outcome]:  # fmt: skip
    """Every trial of the experiment ``spec`` for each of ``methods`` (default ``spec.plan()``): in this
    process (``workers=1`` and no executor; progress lines to ``lines``), on ``executor``, or on a pool of
    ``workers`` processes (default: every core); ordered by method, then trial. In ``directory`` every trial
    checkpoints and continues from its checkpoint (`run_trial`)."""
    methods = spec.plan() if methods is None else methods
    seeds = np.random.SeedSequence(getattr(spec, "seed", 0)).spawn(spec.n_trials)
    jobs = [Job(spec, m, k, seeds[k]) for m in methods for k in range(spec.n_trials)]
    local = executor is None and workers == 1
    func = partial(
        run_trial, directory=directory, threads=None if local else 1, progress=lines if local else None
    )
    tick = ProgressBar(len(jobs)).update if progress else (lambda: None)
    results: dict[int, Outcome] = {}
    if local:
        for i, job in enumerate(jobs):
            results[i] = func(job)
            tick()
        return list(results.values())
    with process_pool(workers) if executor is None else nullcontext(executor) as pool:  # stopped on a raise
        futures = {pool.submit(func, job): i for i, job in enumerate(jobs)}
        try:
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                tick()
        except BaseException:
            stop_trials = getattr(pool, "stop_trials", None)
            if stop_trials is None:
                for f in futures:
                    f.cancel()
            else:  # a Dask executor: its running trials checkpoint first
                stop_trials(futures)
            raise
    return [results[i] for i in range(len(jobs))]
