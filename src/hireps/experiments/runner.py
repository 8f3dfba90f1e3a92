"""Trials of ask/tell optimisers on the via-point task, in parallel over a `concurrent.futures` executor.

One trial is one optimiser run from its own seed until the sample budget is spent. Trials are independent:
trial k of every method draws from ``SeedSequence(seed).spawn(n_trials)[k]``, so the results depend on the
seed only, never on the number of workers or the order in which trials finish.

Checkpoints (``checkpoint_dir``): after every iteration a trial appends its row of the learning curve to
``{method}-{trial}.csv`` (flushed); at most every `CHECKPOINT_SECONDS` of wall time, after its last
iteration and when it is asked to stop (`hireps.experiments.executors.stop_requested`: an interrupt), it
also atomically replaces ``{method}-{trial}.npz`` (temp file, fsync, rename) with the iteration count, its
per-iteration records and the optimiser's state. A trial that finds its checkpoint continues from the
iteration after it (rewriting its CSV to the checkpoint's rows and running the later iterations again,
which give the same numbers: the generator's state is in the checkpoint), and ends with exactly the
numbers of an uninterrupted run:

* HiREPS and REPS are stored whole (`hireps.io.to_arrays`, under the key prefix ``opt/``), generator
  state included;
* CMA-ES cannot be: pycma's state is Python objects, which only pickle could store. It is restored by
  *replay* instead: the checkpoint holds the rewards told at every iteration, and a fresh CMA-ES from the
  trial's seed is asked and told those rewards again. pycma is deterministic given its random draws, which
  come from our Generator, so the replay reaches the same state; the column sums of each iteration's
  asked actions are stored too and checked, bit for bit, during the replay (a cheap guard against a changed
  pycma). Replay costs one ask and tell per stored iteration (no task evaluation).
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, as_completed
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, TextIO, TypeVar

try:
    import fcntl
except ImportError:  # not POSIX: no lock
    fcntl = None  # type: ignore[assignment]

import numpy as np
from numpy.typing import NDArray

from ..baselines import CMAES
from ..hireps import ConstraintWarning, HiREPS
from ..io import from_arrays, read_npz, to_arrays, write_npz_atomic
from ..tasks.viapoint import MODES, ViaPoint
from ..versatile import VersatileHiREPS
from .executors import graceful_interrupts, process_pool, stop_requested
from .methods import MethodConfig

__all__ = [
    "CHECKPOINT_SECONDS",
    "CheckpointTimer",
    "ProgressBar",
    "RunSettings",
    "TrialJob",
    "TrialResult",
    "checkpoint_paths",
    "run_jobs",
    "run_trial",
    "run_trials",
]

Array = NDArray[np.float64]
J = TypeVar("J")
R = TypeVar("R")


@dataclass(frozen=True)
class RunSettings:
    """Budget and task settings shared by every trial of an experiment.

    Attributes
    ----------
    samples_per_iteration : int
        N, new samples per iteration (CMA-ES: its population size).
    total_samples : int
        Budget of new samples; a trial runs ⌊total / N⌋ iterations (6,200 / 30 → 206, i.e. 6,180 samples).
    keep_samples : int
        Most recent samples reused with importance weights (HiREPS, REPS); 0 = none.
    init_std : float
        Initial weight standard deviation of the task (`ViaPoint.init_std`).
    """

    samples_per_iteration: int = 30
    total_samples: int = 6200
    keep_samples: int = 200
    init_std: float = 500.0

    def __post_init__(self) -> None:
        if self.samples_per_iteration < 2:
            raise ValueError("samples_per_iteration must be >= 2")
        if self.total_samples < self.samples_per_iteration:
            raise ValueError("total_samples must be at least samples_per_iteration")
        if self.keep_samples < 0:
            raise ValueError("keep_samples must be >= 0")

    @property
    def iterations(self) -> int:
        """Number of iterations (updates) of one trial."""
        return self.total_samples // self.samples_per_iteration

    def task(self) -> ViaPoint:
        """The task these settings describe."""
        return ViaPoint(init_std=self.init_std)


@dataclass(frozen=True)
class TrialJob:
    """Everything a worker needs for one trial (small and picklable: configs and seeds, no state)."""

    method: MethodConfig
    settings: RunSettings
    trial: int
    seed: np.random.SeedSequence


@dataclass(frozen=True)
class TrialResult:
    """Per-iteration records and final state of one trial.

    Attributes
    ----------
    method : str
    trial : int
    samples : array of int, shape (n_iterations,)
        New samples drawn so far, after each iteration.
    mean_reward : array, shape (n_iterations,)
        Sampling-average reward: the mean reward of each iteration's new batch.
    n_options : array of int, shape (n_iterations,)
        Options (search distributions) after each update.
    best_mode_reward : array, shape (n_iterations, 4)
        Per mode (order of `MODES`), the best reward of an option *mean* lying in that mode after each
        update; NaN when no option mean lies in the mode.
    final_means : array, shape (n_final_options, action_dim)
        Option means at the end (CMA-ES and REPS: one row).
    final_priors : array, shape (n_final_options,)
    constraint_warnings : int
        `hireps.ConstraintWarning` s raised during the trial.
    seconds : float
        Wall-clock time of the trial (not part of any comparison of results).
    """

    method: str
    trial: int
    samples: NDArray[np.intp]
    mean_reward: Array
    n_options: NDArray[np.intp]
    best_mode_reward: Array
    final_means: Array
    final_priors: Array
    constraint_warnings: int
    seconds: float


def _means_and_priors(opt: object) -> tuple[Array, Array]:
    if isinstance(opt, HiREPS | VersatileHiREPS):
        return opt.policy_.means_, opt.policy_.priors_
    means = np.asarray(opt.means_)  # type: ignore[attr-defined]
    return means, np.ones(len(means))


def best_mode_rewards(task: ViaPoint, means: Array) -> Array:
    """Best reward of a mean in each mode, shape (4,) in the order of `MODES`; NaN where none lies."""
    rewards, modes = task.evaluate(means), task.mode_of(means)
    return np.array([rewards[modes == m].max() if np.any(modes == m) else np.nan for m in MODES])


CHECKPOINT_FORMAT = "hireps-checkpoint"
CHECKPOINT_VERSION = 1
CHECKPOINT_SECONDS = 5.0
"""Least wall time between two checkpoints of one trial (its last iteration and a stop always write one)."""
_clock = time.monotonic  # the clock of `CheckpointTimer` (tests replace it)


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


_MODE_COLUMNS = tuple(f"best_{m}" for m in MODES)
_CSV_HEADER = ("method", "trial", "iteration", "samples", "mean_reward", "n_options", *_MODE_COLUMNS)


def checkpoint_paths(checkpoint_dir: str | os.PathLike[str], method: str, trial: int) -> tuple[Path, Path]:
    """The checkpoint (``.npz``) and incremental learning curve (``.csv``) of one trial."""
    base = Path(checkpoint_dir) / f"{method}-{trial}"
    return base.with_name(base.name + ".npz"), base.with_name(base.name + ".csv")


def _csv_row(method: str, trial: int, i: int, samples: int, reward: float, n_opt: int, best: Array) -> str:
    # the formatting of `results.write_curves` (repr of floats: exact)
    cells = [method, str(trial), str(i + 1), str(samples), repr(float(reward)), str(int(n_opt))]
    return ",".join([*cells, *(repr(float(b)) for b in best)]) + "\n"


def _job_identity(job: TrialJob) -> dict[str, Any]:
    """What a checkpoint must match to belong to ``job`` (JSON-able)."""
    seed = job.seed
    return {
        "method": job.method.name,
        "kind": job.method.kind,
        "params": repr(job.method.params),
        "reuse": job.method.reuse,
        "settings": vars(job.settings),
        "trial": job.trial,
        "seed": [repr(seed.entropy), list(seed.spawn_key)],
    }


def lock_trial(checkpoint: Path) -> TextIO:
    """Hold an exclusive lock on ``checkpoint``'s trial (``.lock`` beside it) until the returned file is
    closed: waits while another process (e.g. a worker orphaned by a killed run) still writes it."""
    stem = checkpoint.name.removesuffix(".npz").removesuffix(".ckpt")  # method names may hold dots
    lock = open(checkpoint.with_name(stem + ".lock"), "a")
    if fcntl is not None:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
    return lock


def read_checkpoint(
    path: Path, fmt: str, version: int, identity: tuple[str, dict[str, Any]]
) -> tuple[dict[str, Any], dict[str, NDArray[Any]]] | None:
    """(meta, arrays) of the checkpoint file at ``path`` (its JSON under ``ckpt/meta`` popped), or None if
    there is none. ValueError unless it has format ``fmt`` and ``version`` and its ``meta[key]`` equals the
    (JSON-normalised) ``identity = (key, value)`` of the trial asking."""
    if not path.exists():
        return None
    arrays = read_npz(path)
    try:
        meta = json.loads(str(arrays.pop("ckpt/meta")[()]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a hireps checkpoint ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise ValueError(f"{path}: not a {fmt} file")
    if meta.get("version") != version:
        raise ValueError(f"{path}: checkpoint version {meta.get('version')!r}")
    key, value = identity
    if meta.get(key) != json.loads(json.dumps(value)):
        raise ValueError(f"{path}: checkpoint of a different run (method, settings or seed differ)")
    return meta, arrays


def restore_optimiser(arrays: dict[str, NDArray[Any]], like: object, where: Path) -> HiREPS | VersatileHiREPS:
    """The optimiser a checkpoint holds under its ``opt/`` keys; ValueError unless of ``like``'s type."""
    try:
        restored = from_arrays({k[4:]: v for k, v in arrays.items() if k.startswith("opt/")})
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from exc
    if type(restored) is not type(like):
        raise ValueError(f"{where}: holds a {type(restored).__name__}, not a {type(like).__name__}")
    assert isinstance(restored, HiREPS | VersatileHiREPS)
    return restored


class _Checkpoint:
    """Reads and writes one trial's checkpoint and incremental CSV (see the module docstring)."""

    def __init__(self, checkpoint_dir: str | os.PathLike[str], job: TrialJob):
        Path(checkpoint_dir).mkdir(parents=True, exist_ok=True)
        self.job = job
        self.npz, self.csv = checkpoint_paths(checkpoint_dir, job.method.name, job.trial)
        self.identity = _job_identity(job)
        self._csv: TextIO | None = None
        # One process per trial: a worker orphaned by a killed run may still be finishing this trial; the
        # lock makes the resumed run wait for it instead of writing the same files concurrently.
        self._lock = lock_trial(self.npz)  # closed in close()

    def load(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]] | None:
        """(meta, arrays) of the existing checkpoint, or None if there is none."""
        state = read_checkpoint(self.npz, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, ("job", self.identity))
        if state is None:
            return None
        meta, arrays = state
        n = int(meta["iteration"])
        shapes = {"mean_reward": (n,), "n_options": (n,), "best_mode_reward": (n, len(MODES))}
        for key, shape in shapes.items():
            if arrays[f"ckpt/{key}"].shape != shape:
                raise ValueError(f"{self.npz}: ckpt/{key} has shape {arrays[f'ckpt/{key}'].shape}")
        return meta, arrays

    def open_csv(self, rows: int, records: tuple[Array, NDArray[np.intp], Array]) -> None:
        """(Re)write the CSV with its header and the first ``rows`` rows, then keep it open for appending."""
        mean_reward, n_options, best = records
        n = self.job.settings.samples_per_iteration
        lines = [",".join(_CSV_HEADER) + "\n"]
        lines += [
            _csv_row(
                self.job.method.name, self.job.trial, i, (i + 1) * n, mean_reward[i], n_options[i], best[i]
            )
            for i in range(rows)
        ]
        self._csv = open(self.csv, "w", newline="")  # closed in close()
        self._csv.write("".join(lines))
        self._csv.flush()

    def write(
        self,
        i: int,
        records: tuple[Array, NDArray[np.intp], Array],
        opt: object,
        cma: tuple[Array, Array] | None,
        n_warnings: int,
        seconds: float,
        save: bool = True,
    ) -> None:
        """Record iteration ``i`` (0-based) done: its CSV row, then (if ``save``) the checkpoint of
        iterations 0..i."""
        mean_reward, n_options, best = records
        n = self.job.settings.samples_per_iteration
        assert self._csv is not None
        self._csv.write(
            _csv_row(
                self.job.method.name, self.job.trial, i, (i + 1) * n, mean_reward[i], n_options[i], best[i]
            )
        )
        self._csv.flush()
        if not save:
            return
        meta = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "job": self.identity,
            "iteration": i + 1,
            "constraint_warnings": n_warnings,
            "seconds": seconds,
        }
        arrays: dict[str, NDArray[Any]] = {
            "ckpt/meta": np.array(json.dumps(meta)),
            "ckpt/mean_reward": mean_reward[: i + 1],
            "ckpt/n_options": n_options[: i + 1].astype(np.int64),
            "ckpt/best_mode_reward": best[: i + 1],
        }
        if cma is not None:
            arrays["ckpt/cma_rewards"], arrays["ckpt/cma_action_sums"] = cma[0][: i + 1], cma[1][: i + 1]
        else:
            assert isinstance(opt, HiREPS | VersatileHiREPS)
            arrays.update({f"opt/{k}": v for k, v in to_arrays(opt).items()})
        write_npz_atomic(self.npz, arrays)

    def close(self) -> None:
        """Close the CSV and release the trial's lock."""
        if self._csv is not None:
            self._csv.close()
            self._csv = None
        self._lock.close()  # releases the flock


def _replay_cma(opt: CMAES, rewards: Array, action_sums: Array, where: Path) -> None:
    """Bring a fresh CMA-ES to the state after ``len(rewards)`` iterations by asking and telling again."""
    for i in range(len(rewards)):
        actions = opt.ask(len(rewards[i]))
        if not np.array_equal(actions.sum(axis=0), action_sums[i]):
            raise ValueError(f"{where}: CMA-ES replay diverged at iteration {i + 1} (pycma changed?)")
        opt.tell(actions, rewards[i])


def run_trial(job: TrialJob, checkpoint_dir: str | os.PathLike[str] | None = None) -> TrialResult:
    """Run one trial to the end of its budget (a top-level function, so process pools can call it).

    With ``checkpoint_dir``, the trial checkpoints itself every few seconds and, if it finds its own
    checkpoint there, continues from it (see the module docstring); the result is the same either way
    (``seconds`` aside, which then adds up the time of every session). Asked to stop (an interrupt:
    `hireps.experiments.executors.stop_requested`), it checkpoints at the end of its current iteration and
    raises KeyboardInterrupt.
    """
    if stop_requested():  # a worker told to stop: start nothing new
        raise KeyboardInterrupt
    start = time.perf_counter()
    s, task = job.settings, job.settings.task()
    rng = np.random.default_rng(job.seed)
    opt = job.method.build(
        task.action_dim, task.init_mean, task.init_cov, s.samples_per_iteration, s.keep_samples, rng
    )
    n_iter, n = s.iterations, s.samples_per_iteration
    mean_reward, n_options = np.empty(n_iter), np.empty(n_iter, dtype=np.intp)
    best = np.empty((n_iter, len(MODES)))
    records = (mean_reward, n_options, best)
    is_cma = isinstance(opt, CMAES)
    cma = (np.empty((n_iter, n)), np.empty((n_iter, task.action_dim))) if is_cma else None
    first, warnings_before, seconds_before = 0, 0, 0.0
    ckpt = None if checkpoint_dir is None else _Checkpoint(checkpoint_dir, job)
    try:
        if ckpt is not None:
            state = ckpt.load()
            if state is not None:
                meta, arrays = state
                first = int(meta["iteration"])
                if first > n_iter:
                    raise ValueError(f"{ckpt.npz}: {first} iterations, more than the run's {n_iter}")
                warnings_before, seconds_before = int(meta["constraint_warnings"]), float(meta["seconds"])
                mean_reward[:first] = arrays["ckpt/mean_reward"]
                n_options[:first] = arrays["ckpt/n_options"]
                best[:first] = arrays["ckpt/best_mode_reward"]
                if cma is not None:
                    assert isinstance(opt, CMAES)
                    cma[0][:first], cma[1][:first] = (
                        arrays["ckpt/cma_rewards"],
                        arrays["ckpt/cma_action_sums"],
                    )
                    _replay_cma(opt, cma[0][:first], cma[1][:first], ckpt.npz)
                else:
                    opt = restore_optimiser(arrays, opt, ckpt.npz)
            ckpt.open_csv(first, records)
        timer = CheckpointTimer()
        with graceful_interrupts(), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConstraintWarning)
            for i in range(first, n_iter):
                actions = opt.ask(n)
                rewards = task.evaluate(actions)
                opt.tell(actions, rewards)
                means, _ = _means_and_priors(opt)
                mean_reward[i], n_options[i] = rewards.mean(), len(means)
                best[i] = best_mode_rewards(task, means)
                stop = stop_requested()  # read once: a stop always finds its checkpoint written
                if ckpt is not None:
                    if cma is not None:
                        cma[0][i], cma[1][i] = rewards, actions.sum(axis=0)
                    n_warn = warnings_before + sum(issubclass(w.category, ConstraintWarning) for w in caught)
                    elapsed = seconds_before + time.perf_counter() - start
                    save = timer.due(stop or i == n_iter - 1)
                    ckpt.write(i, records, opt, cma, n_warn, elapsed, save=save)
                if stop:
                    raise KeyboardInterrupt
    finally:
        if ckpt is not None:
            ckpt.close()
    means, priors = _means_and_priors(opt)
    n_warnings = warnings_before + sum(issubclass(w.category, ConstraintWarning) for w in caught)
    samples = (np.arange(1, n_iter + 1) * s.samples_per_iteration).astype(np.intp)
    return TrialResult(
        job.method.name,
        job.trial,
        samples,
        mean_reward,
        n_options,
        best,
        means.copy(),
        np.asarray(priors, dtype=float).copy(),
        n_warnings,
        seconds_before + time.perf_counter() - start,
    )


class ProgressBar:
    """A plain-text progress bar on a stream (stderr by default); one line per update if not a terminal."""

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
        self.stream.write(f"\r{line}" if self._tty else f"{line}\n")
        if self._tty and self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def run_trials(
    methods: Sequence[MethodConfig],
    settings: RunSettings | Sequence[RunSettings],
    n_trials: int,
    seed: int = 0,
    workers: int | None = None,
    executor: Executor | None = None,
    progress: bool | Callable[[int], None] = True,
    checkpoint_dir: str | os.PathLike[str] | None = None,
) -> list[TrialResult]:
    """Run ``n_trials`` independent trials of every method, in parallel.

    Parameters
    ----------
    methods : sequence of MethodConfig
        Method names must be distinct.
    settings : RunSettings or sequence of RunSettings
        Shared by every method, or one per method.
    n_trials : int
    seed : int
        Root of ``numpy.random.SeedSequence(seed).spawn(n_trials)``; trial k of every method uses child k.
    workers : int, optional
        Processes of the default `ProcessPoolExecutor` (default: every core); 1 runs the trials in this
        process. Ignored when ``executor`` is given.
    executor : concurrent.futures.Executor, optional
        Any executor, e.g. a Dask ``Client.get_executor()``.
    progress : bool or callable
        True draws a `ProgressBar` on stderr; a callable is called with the number of finished trials.
    checkpoint_dir : path, optional
        Every trial checkpoints itself there after each iteration and resumes from its checkpoint if it
        finds one (`run_trial`); results are identical with or without.

    Returns
    -------
    list of TrialResult
        Ordered by method, then trial — independent of the workers and of completion order.
    """
    if n_trials < 1:
        raise ValueError("n_trials must be >= 1")
    per_method = [settings] * len(methods) if isinstance(settings, RunSettings) else list(settings)
    if len(per_method) != len(methods):
        raise ValueError("give one RunSettings, or one per method")
    if len({m.name for m in methods}) != len(methods):
        raise ValueError("method names must be distinct")
    seeds = np.random.SeedSequence(seed).spawn(n_trials)
    jobs = [
        TrialJob(m, s, k, seeds[k]) for m, s in zip(methods, per_method, strict=True) for k in range(n_trials)
    ]
    return run_jobs(partial(run_trial, checkpoint_dir=checkpoint_dir), jobs, workers, executor, progress)


def run_jobs(
    func: Callable[[J], R],
    jobs: Sequence[J],
    workers: int | None = None,
    executor: Executor | None = None,
    progress: bool | Callable[[int], None] = True,
) -> list[R]:
    """``[func(job) for job in jobs]``, in parallel; the order of ``jobs``, whatever the completion order.

    ``workers``, ``executor`` and ``progress`` as in `run_trials`: with neither an executor nor more than
    one worker the jobs run in this process; a default pool (`process_pool`) is shut down at the end, and
    on an exception (an interrupt, a failed job) stopped at once: pending jobs cancelled, running ones
    asked to checkpoint and stop, killed after a second (`executors.stop_pool`); a given executor is left
    open, its pending jobs cancelled on an exception.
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
