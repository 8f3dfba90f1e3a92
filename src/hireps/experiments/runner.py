"""The via-point experiments' trials (``hireps viapoint``, ``reproduce fig2|fig3|fig5``) on the trial engine.

One trial is one optimiser run from its own seed until the sample budget is spent; `RunSettings.start`
builds it for `hireps.experiments.engine`, which runs, checkpoints, resumes and parallelises it (trial k
of every method draws from ``SeedSequence(seed).spawn(n_trials)[k]``, so the results depend on the seed
only, never on the number of workers or the order in which trials finish). Every optimiser is checkpointed
whole in `hireps.io` format, CMA-ES by replay (`hireps.baselines.CMAES.to_state`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from ..hireps import HiREPS
from ..tasks.viapoint import MODES, ViaPoint
from ..versatile import VersatileHiREPS
from .engine import Job
from .methods import MethodConfig

__all__ = [
    "RunSettings",
    "TrialJob",
    "TrialResult",
    "best_mode_rewards",
]

Array = NDArray[np.float64]
TrialJob = Job  # the engine's job: method, settings, trial, seed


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

    def start(
        self, method: MethodConfig, trial: int, seed: np.random.SeedSequence, threads: int | None = None
    ) -> _ViaPointTrial:
        """Trial ``trial`` of ``method`` for the engine (`hireps.experiments.engine.run_trial`)."""
        return _ViaPointTrial(self, method, trial, seed)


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


_BEST = tuple(f"best_{m}" for m in MODES)


class _ViaPointTrial:
    """One via-point trial for the engine: ask N, evaluate, tell; records the curve of `TrialResult`."""

    result_type: ClassVar[type] = TrialResult
    columns: ClassVar[Mapping[str, str]] = {
        "samples": "int",
        "mean_reward": "float",
        "n_options": "int",
        **dict.fromkeys(_BEST, "float"),
    }

    def __init__(self, settings: RunSettings, method: MethodConfig, trial: int, seed: np.random.SeedSequence):
        self.settings, self.method, self.trial = settings, method, trial
        self.task, self.n = settings.task(), settings.samples_per_iteration
        self.iterations = settings.iterations
        t = self.task
        rng = np.random.default_rng(seed)
        self.opt = method.build(t.action_dim, t.init_mean, t.init_cov, self.n, settings.keep_samples, rng)

    def step(self, i: int) -> dict[str, float]:
        actions = self.opt.ask(self.n)
        rewards = self.task.evaluate(actions)
        self.opt.tell(actions, rewards)
        means, _ = _means_and_priors(self.opt)
        best = best_mode_rewards(self.task, means)
        row = {"samples": (i + 1) * self.n, "mean_reward": rewards.mean(), "n_options": len(means)}
        return {**row, **dict(zip(_BEST, best, strict=True))}

    def finish(
        self, records: dict[str, Array], warnings: int, seconds: float, directory: Path | None
    ) -> TrialResult:
        means, priors = _means_and_priors(self.opt)
        return TrialResult(
            self.method.name,
            self.trial,
            records["samples"].astype(np.intp),
            records["mean_reward"].copy(),
            records["n_options"].astype(np.intp),
            np.stack([records[c] for c in _BEST], axis=1),
            means.copy(),
            np.asarray(priors, dtype=float).copy(),
            warnings,
            seconds,
        )
