"""Trials of ask/tell optimisers on the via-point task, in parallel over a `concurrent.futures` executor.

One trial is one optimiser run from its own seed until the sample budget is spent. Trials are independent:
trial k of every method draws from ``SeedSequence(seed).spawn(n_trials)[k]``, so the results depend on the
seed only, never on the number of workers or the order in which trials finish.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from ..hireps import ConstraintWarning, HiREPS
from ..tasks.viapoint import MODES, ViaPoint
from .methods import MethodConfig

__all__ = ["ProgressBar", "RunSettings", "TrialJob", "TrialResult", "run_trial", "run_trials"]

Array = NDArray[np.float64]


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
    if isinstance(opt, HiREPS):
        return opt.policy_.means_, opt.policy_.priors_
    means = np.asarray(opt.means_)  # type: ignore[attr-defined]
    return means, np.ones(len(means))


def best_mode_rewards(task: ViaPoint, means: Array) -> Array:
    """Best reward of a mean in each mode, shape (4,) in the order of `MODES`; NaN where none lies."""
    rewards, modes = task.evaluate(means), task.mode_of(means)
    return np.array([rewards[modes == m].max() if np.any(modes == m) else np.nan for m in MODES])


def run_trial(job: TrialJob) -> TrialResult:
    """Run one trial to the end of its budget (a top-level function, so process pools can call it)."""
    start = time.perf_counter()
    s, task = job.settings, job.settings.task()
    rng = np.random.default_rng(job.seed)
    opt = job.method.build(
        task.action_dim, task.init_mean, task.init_cov, s.samples_per_iteration, s.keep_samples, rng
    )
    n_iter = s.iterations
    mean_reward, n_options = np.empty(n_iter), np.empty(n_iter, dtype=np.intp)
    best = np.empty((n_iter, len(MODES)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConstraintWarning)
        for i in range(n_iter):
            actions = opt.ask(s.samples_per_iteration)
            rewards = task.evaluate(actions)
            opt.tell(actions, rewards)
            means, _ = _means_and_priors(opt)
            mean_reward[i], n_options[i] = rewards.mean(), len(means)
            best[i] = best_mode_rewards(task, means)
    means, priors = _means_and_priors(opt)
    n_warnings = sum(issubclass(w.category, ConstraintWarning) for w in caught)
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
        time.perf_counter() - start,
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
    bar = ProgressBar(len(jobs)) if progress is True else None

    def tick(done: int) -> None:
        if bar is not None:
            bar.update()
        elif callable(progress):
            progress(done)

    results: list[TrialResult | None] = [None] * len(jobs)
    if executor is None and workers == 1:
        for i, job in enumerate(jobs):
            results[i] = run_trial(job)
            tick(i + 1)
        return [r for r in results if r is not None]
    own = executor is None
    pool = ProcessPoolExecutor(max_workers=workers or os.cpu_count()) if executor is None else executor
    try:
        futures: dict[Future[TrialResult], int] = {
            pool.submit(run_trial, job): i for i, job in enumerate(jobs)
        }
        for done, future in enumerate(as_completed(futures), 1):
            results[futures[future]] = future.result()
            tick(done)
    finally:
        if own:
            pool.shutdown(cancel_futures=True)
    return [r for r in results if r is not None]
