"""The via-point runs: ``hireps viapoint`` (the main job) and the paper's Fig 2, 3 and 5 (`figures`).

A trial runs one optimiser from its own seed until the sample budget is spent: ask N, evaluate, tell. After
each update it records the sampling-average reward (the mean reward of the new batch), the options, and per
mode the best reward of an option *mean* in the mode (NaN if none lies there); a mode is *found* when that
reward is within `FOUND_WITHIN` of the mode's exact optimum (`hireps.tasks.ViaPoint.mode_optima`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .. import HiREPS, VersatileHiREPS
from ..tasks.viapoint import MODES, ViaPoint
from .engine import Trial, streams
from .methods import CONFIGS, MethodConfig
from .plotting import curves_figure
from .results import Table, stat
from .spec import Budget, Trials, keep_option, methods_option, option, positive

__all__ = ["FOUND_WITHIN", "ViaPointRun", "best_mode_rewards"]

Array = NDArray[np.float64]
FOUND_WITHIN = 2.0
"""A mode counts as found when an option mean in it has a reward within this of the mode's exact optimum."""
BEST = tuple(f"best_{m}" for m in MODES)
BEST_COLUMNS = dict.fromkeys(BEST, "float")
NOTE = (
    "held: trials ending with an option mean in the mode; best option reward: per held trial, the reward of "
    "its best option mean in the mode, mean ± std over the held trials; gap: the mode's optimum − that mean; "
    f"found: trials within {FOUND_WITHIN} of the optimum. [a, b]: 95% bootstrap interval of the mean over "
    "trials. Trial time: the trials' wall seconds, summed (with several workers, more than the run's)."
)


def means_and_priors(opt: Any) -> tuple[Array, Array]:
    """The option means (one row for REPS and CMA-ES) and their priors."""
    if isinstance(opt, HiREPS | VersatileHiREPS):
        return np.array(opt.policy_.means_, dtype=float), np.array(opt.policy_.priors_, dtype=float)
    means = np.array(opt.means_, dtype=float)
    return means, np.ones(len(means))


def best_mode_rewards(task: ViaPoint, means: Array) -> Array:
    """Best reward of a mean in each mode, shape (4,) in the order of `MODES`; NaN where none lies."""
    rewards, modes = task.evaluate(means), task.mode_of(means)
    return np.array([rewards[modes == m].max() if np.any(modes == m) else np.nan for m in MODES])


def reuse(keep: int) -> str:
    return f"reuse of the last {keep}" if keep else "no reuse"


class ViaPointTrial(Trial):
    def __init__(self, task: ViaPoint, opt: Any, n: int, iterations: int):
        self.task, self.opt, self.n, self.iterations = task, opt, n, iterations

    def step(self, i: int) -> dict[str, float]:
        actions = self.opt.ask(self.n)
        rewards = self.task.evaluate(actions)
        self.opt.tell(actions, rewards)
        means, _ = means_and_priors(self.opt)
        best = dict(zip(BEST, best_mode_rewards(self.task, means), strict=True))
        return {"samples": (i + 1) * self.n, "mean_reward": rewards.mean(), "n_options": len(means), **best}

    def finish(self) -> dict[str, Any]:
        means, priors = means_and_priors(self.opt)
        return {"final_means": means, "final_priors": priors}


@dataclass(frozen=True)
class ViaPointBase(Trials):
    """What every via-point command shares: the task, the trial, the summary, the table and the curves."""

    columns: ClassVar = {"samples": "int", "mean_reward": "float", "n_options": "int", **BEST_COLUMNS}
    catalogue: ClassVar = CONFIGS
    pictures: ClassVar[tuple[str, ...]] = ("curves",)

    init_std: float = option(500.0, "initial std of every DMP weight", positive)

    def n_iterations(self, method: MethodConfig) -> int:
        return int(self.iterations)  # type: ignore[attr-defined]

    def trial(self, method: MethodConfig, k: int, seed: np.random.SeedSequence, threads: int | None) -> Trial:
        task, iterations = ViaPoint(init_std=self.init_std), self.n_iterations(method)
        opt = self.build(method, task, streams(seed).optimiser, iterations)  # the task is deterministic
        return ViaPointTrial(task, opt, self.batch(method), iterations)

    def summarise(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """Per method: the final sampling-average reward, and per mode its exact ``optimum``, the trials that
        ``held`` an option mean in it and ``found`` it, and the best option mean's reward over the held
        trials (``best_option_reward`` its mean, None if no trial holds the mode)."""
        optima, summary = ViaPoint().mode_optima(), {}
        for method, cols in records.items():
            modes: dict[str, dict[str, Any]] = {}
            for m in MODES:
                best, optimum = cols[f"best_{m}"][:, -1], optima[m].reward
                held = ~np.isnan(best)
                found = held & (optimum - np.where(held, best, -np.inf) <= FOUND_WITHIN)
                mean, fraction = float(np.mean(best[held])) if held.any() else None, float(np.mean(found))
                modes[m] = dict(optimum=optimum, best_option_reward=mean, found_fraction=fraction)
                modes[m].update(held=int(held.sum()), found=int(found.sum()), best_option=stat(best[held]))
            final = cols["mean_reward"][:, -1]
            summary[method] = dict(mean_reward=float(np.mean(final)), final_reward=stat(final), modes=modes)
        return summary

    def report(self, summary: dict[str, Any]) -> list[Any]:
        methods = {k: v for k, v in summary.items() if k != "trial_seconds"}
        seconds = summary.get("trial_seconds", {})
        reward, time = "final sampling-avg reward\nmean ± std over trials", "trial time [s]\n(wall, summed)"
        titles = ["method", reward, time]
        rows = [[m, (s["final_reward"], ".1f"), f"{seconds.get(m, np.nan):.1f}"] for m, s in methods.items()]
        modes = []
        for mode in MODES:
            for k, (m, s) in enumerate(methods.items()):
                c, n = s["modes"][mode], s["final_reward"]["n"]
                best = c["best_option_reward"]
                gap = "-" if best is None else f"{c['optimum'] - best:.3g}"
                head = [mode, f"{c['optimum']:.2f}"] if k == 0 else ["", ""]
                counts = [f"{c['held']}/{n}", (c["best_option"], ".2f"), gap, f"{c['found']}/{n}"]
                modes.append([*head, m, *counts])
        columns = ["mode", "optimum", "method", "held", "best option reward", "gap", "found"]
        return [Table(titles, rows), "", Table(columns, modes, NOTE, left=3)]

    def figure(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        optima = {m: o.reward for m, o in ViaPoint().mode_optima().items()}
        return {"curves": curves_figure(records, optima, self.title())}


@dataclass(frozen=True)
class ViaPointRun(Budget, ViaPointBase):
    """The main job: the versatile optimiser, REPS and CMA-ES on the via-point task.

    A 1-D point moved by a 10-basis DMP through via points at 0.25 s (±0.5), 0.5 s (0) and 0.75 s (∓0.2):
    four modes, two of them optimal. Every method runs --trials independent trials of ⌊total / N⌋
    iterations. Prints per method the final sampling-average reward and, per mode, in how many trials an
    option mean ends in it (held), the best such option mean's reward, its gap to the mode's exact optimum
    and in how many trials it came within 2.0 (found), as mean ± std over trials and a 95% bootstrap
    interval. Writes records.csv, trials.csv, summary.json, config.json and curves.png.
    """

    command: ClassVar = "viapoint"
    runtime: ClassVar = "about 10 s"

    keep_samples: int | None = keep_option(200)
    methods: tuple[str, ...] = methods_option(("versatile", "reps", "cmaes"), CONFIGS)
    faithful: bool = option(False, "also run hireps (improved), hireps-faithful and reps-faithful")

    def configs(self) -> list[MethodConfig]:
        extra = ("hireps", "hireps-faithful", "reps-faithful") if self.faithful else ()
        return [CONFIGS[n] for n in dict.fromkeys((*self.methods, *extra))]

    def describe(self) -> str:
        n, it = self.samples_per_iteration, self.iterations
        what = f"via-point task: {self.trials} trials, {it} iterations of N = {n} ({it * n} samples)"
        return f"{what}, {reuse(max(self.keep(m) for m in self.configs()))}"
