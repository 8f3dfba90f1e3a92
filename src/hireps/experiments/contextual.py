"""Contextual versatility: the best mode switches with the context (`ContextualViaPoint`).

Each episode draws a context s (uniform on the task's range) from the trial's task generator, asks the
optimiser for an action in it and tells it the reward. After each iteration the **greedy policy** is
measured: per context, the most likely option (the versatile optimiser: the option of best value) and its
mean. Its expected reward over the contexts is averaged on a fixed grid (midpoint rule; the task is
deterministic given s) and compared with the grid average of the exact per-context optimum; ``gap`` is
(optimum − greedy) / |optimum|. The same is reported near the switching context (within `NEAR`) and away.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .. import HiREPS, VersatileHiREPS
from ..tasks.contextual_viapoint import ContextualViaPoint
from .engine import Trial, streams
from .methods import MethodConfig, catalogue
from .plotting import BAND, MODE_COLOURS, band, figure
from .results import Table, stat
from .spec import Budget, at_least, by_method, defaults, keep_option, methods_option, option, positive

__all__ = ["CONFIGS", "Contextual", "greedy_actions"]

Array = NDArray[np.float64]
NEAR = 0.25
"""Half-width of the window of contexts around the switch that is reported apart."""
REGIONS = {"all": "all contexts", "near_switch": "near the switch", "away": "away from it"}
CONFIGS = catalogue(
    MethodConfig(
        "versatile", "versatile", (("context_dim", 1),), description="VersatileHiREPS with contexts: one "
        "contextual CMA-ES per basin, greedy choice of the option with the best value V_o(s)",
    ),
    MethodConfig(
        "hireps", "hireps", (("context_dim", 1), ("cov_shrinkage", 30.0), ("epsilon", 0.3),
        ("features", "quadratic"), ("min_samples_per_option", 5), ("n_options", 10)),
        description="contextual HiREPS: Gaussian gating over 10 linear-Gaussian options, ε = 0.3, quadratic "
        "context features, ≥ 5 samples per option, covariances shrunk with 30 pseudo-samples",
    ),
    MethodConfig(
        "reps", "reps", (("context_dim", 1), ("cov_shrinkage", 11.0), ("epsilon", 0.5)),
        description="contextual REPS: one linear-Gaussian policy, ε = 0.5, linear features",
    ),
)  # fmt: skip
"""The methods of ``hireps reproduce contextual``."""


def greedy_actions(opt: HiREPS | VersatileHiREPS, contexts: Array) -> tuple[Array, NDArray[np.intp]]:
    """Per context (rows of ``contexts``, shape (n, 1)): the gating's most likely option and its mean
    (`VersatileHiREPS`: the option with the best value, `VersatileHiREPS.solutions`); (actions, options)."""
    if isinstance(opt, VersatileHiREPS):
        means, _, options = opt.solutions(contexts)
        return means[:, 0], options[:, 0]
    options = np.argmax(opt.policy_.gating.log_probs(contexts), axis=1).astype(np.intp)
    return opt.policy_.option_means(contexts)[np.arange(len(contexts)), options], options


class ContextualTrial(Trial):
    saved = ("contexts",)

    def __init__(self, spec: Contextual, task: ContextualViaPoint, opt: Any, rng: np.random.Generator):
        self.task, self.opt, self.contexts, self.grid = task, opt, rng, task.context_grid(spec.grid)
        self.n, self.iterations = spec.samples_per_iteration, spec.iterations

    def step(self, i: int) -> dict[str, float]:
        contexts = self.task.sample_contexts(self.n, self.contexts)  # the task's own generator
        actions = self.opt.ask(contexts=contexts)
        rewards = self.task.evaluate(actions, contexts)
        self.opt.tell(actions, rewards, contexts=contexts)
        greedy = self.task.evaluate(greedy_actions(self.opt, self.grid)[0], self.grid).mean()
        return {"samples": (i + 1) * self.n, "mean_reward": rewards.mean(), "greedy_reward": greedy}

    def finish(self) -> dict[str, Any]:
        actions, options = greedy_actions(self.opt, self.grid)
        out = {"final_reward": self.task.evaluate(actions, self.grid), "final_option": options}
        return {**out, "final_mode": self.task.mode_of(actions), "n_options": self.opt.policy_.n_options}


@dataclass(frozen=True)
@defaults(samples_per_iteration=200, total_samples=20000)
class Contextual(Budget):
    """The contextual versatile optimiser against contextual HiREPS and REPS where the best mode switches.

    Learns ContextualViaPoint and compares the greedy policies' expected reward over the contexts with the
    exact per-context optimum: over all contexts, near the switch and away from it.
    """

    command: ClassVar = "reproduce contextual"
    runtime: ClassVar = "about 12 s"
    columns: ClassVar = {"samples": "int", "mean_reward": "float", "greedy_reward": "float"}
    catalogue: ClassVar = CONFIGS
    pictures = ("contextual",)

    keep_samples: int | None = keep_option(400)
    shift: float = option(0.3, "via-point shift per unit of context", positive)
    grid: int = option(401, "evaluation contexts", at_least(2))
    methods: tuple[str, ...] = methods_option(tuple(CONFIGS), CONFIGS)

    def check(self) -> None:
        super().check()
        ContextualViaPoint(shift=self.shift)  # its own checks, as a ValueError

    def trial(self, method: MethodConfig, k: int, seed: np.random.SeedSequence, threads: int | None) -> Trial:
        task, rng = ContextualViaPoint(shift=self.shift), streams(seed)
        opt = self.build(method, task, rng.optimiser, self.iterations)
        return ContextualTrial(self, task, opt, rng.task)

    def _exact(self) -> tuple[ContextualViaPoint, Array, Array, NDArray[np.str_], dict[str, Any]]:
        """The task, the grid of contexts, the exact optimum and its mode on it, and the regions' masks."""
        task = ContextualViaPoint(shift=self.shift)
        grid = task.context_grid(self.grid)
        optimum, _, optimal_mode = task.optimum(grid)
        near = np.abs(grid[:, 0] - task.threshold()) <= NEAR
        regions = {"all": np.ones(len(grid), dtype=bool), "near_switch": near, "away": ~near}
        return task, grid, optimum, optimal_mode, regions

    def summarise(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """Per method and region of contexts: the greedy policy's expected reward, its relative gap to the
        exact optimum's average, the trials within 5%, and the fraction of contexts whose chosen option is
        in the truly best mode; and the optimum itself."""
        _, _, optimum, optimal_mode, regions = self._exact()
        exact = {key: float(optimum[mask].mean()) for key, mask in regions.items()}
        summary: dict[str, Any] = {"exact_optimum": exact, "methods": {}}
        for method, ts in by_method(trials).items():
            cells: dict[str, Any] = {}
            for key, mask in regions.items():
                values = np.array([t["final_reward"][mask].mean() for t in ts])
                gaps = (exact[key] - values) / abs(exact[key])
                modes = np.array([np.mean(t["final_mode"][mask] == optimal_mode[mask]) for t in ts])
                fraction = {"mean": float(modes.mean()), "min": float(modes.min())}
                cells[key] = {"greedy_reward": stat(values), "gap": stat(gaps)}
                cells[key].update(within_5_percent=int(np.sum(gaps <= 0.05)), optimal_mode_fraction=fraction)
            cells["optimal_mode_fraction"] = cells["all"]["optimal_mode_fraction"]["mean"]
            cells["options_used"] = float(np.mean([len(set(t["final_option"].tolist())) for t in ts]))
            cells["options_final"] = float(np.mean([t["n_options"] for t in ts]))
            cells["sampling_average_final"] = float(np.mean(records[method]["mean_reward"][:, -1]))
            cells["constraint_warnings"] = int(sum(t["constraint_warnings"] for t in ts))
            summary["methods"][method] = {**cells, "trials": len(ts)}
        return summary

    def report(self, summary: dict[str, Any]) -> list[Any]:
        exact = summary["exact_optimum"]
        rows: list[list[Any]] = [
            ["optimum", REGIONS[key], f"{exact[key]:.2f}", "", "", ""] for key in REGIONS
        ]
        for method, c in summary["methods"].items():
            for key, label in REGIONS.items():
                cell, trials = c[key], f"{c[key]['within_5_percent']}/{c['trials']}"
                reward, gap, share = cell["greedy_reward"], cell["gap"], cell["optimal_mode_fraction"]["mean"]
                rows.append([method, label, (reward, ".2f"), (gap, ".1%"), trials, f"{share:.1%}"])
        note = (
            f"greedy: the most likely option's mean per context; E[R] over {self.grid} grid contexts; gap = "
            "(optimum − E[R]) / |optimum|, mean ± std over trials and [95% bootstrap interval]; ≤ 5%: trials "
            f"within 5%; near the switch: |s − s*| ≤ {NEAR}; optimal mode: the fraction of the contexts "
            "whose chosen option is in the best mode (mean over trials)."
        )
        columns = ["method", "contexts", "greedy E[R]", "gap to optimum", "≤ 5%", "optimal mode\nof contexts"]
        return [Table(columns, rows, note, left=2)]

    def describe(self) -> str:
        n, it = self.samples_per_iteration, self.iterations
        task = f"contextual via-point task (shift {self.shift:g}, s ~ U(-1, 1))"
        return f"{task}: {self.trials} trials, {it} iterations of N = {n} ({it * n} episodes)"

    def figure(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """Context on the x-axis: the greedy policies' −reward against the exact optimum's (top: median,
        band, log axis), and the mode of the option each trial's greedy policy chooses (bottom: one row per
        trial). Axes gids: ``rewards``, ``modes``."""
        task, grid, optimum, optimal_mode, _ = self._exact()
        x, groups = grid[:, 0], by_method(trials)
        fig = figure(f"{self.title()}; the greedy policies at the end", (10, 7.4))
        ax_r, ax_o = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
        n = max((len(ts) for ts in groups.values()), default=0)
        for i, (method, ts) in enumerate(groups.items()):
            rewards = np.array([t["final_reward"] for t in ts])
            band(ax_r, x, rewards, f"C{i}", f"{method} (median of {len(ts)} trials)", sign=-1)
            for k, t in enumerate(ts):
                for mode, colour in MODE_COLOURS.items():
                    sel = t["final_mode"] == mode
                    ax_o.scatter(x[sel], np.full(sel.sum(), i * (n + 1) + k), s=3, color=colour, marker="s")
        ax_r.fill_between([], [], [], color="black", alpha=0.2, label=f"{BAND[0]:g}–{BAND[1]:g}% of trials")
        ax_r.plot(x, -optimum, color="black", linestyle="--", label="exact optimum")
        switch = {"linewidth": 0.8, "linestyle": ":", "label": "where the best mode switches"}
        ax_r.axvline(task.threshold(), color="grey", **switch)
        ax_r.set(yscale="log", ylabel="−reward of the greedy policy [unitless, log]", gid="rewards")
        ax_r.set_title("the greedy policy's reward per context (lower is better)", fontsize="medium")
        row = len(groups) * (n + 1)
        for mode, colour in MODE_COLOURS.items():
            sel = optimal_mode == mode
            ax_o.scatter(x[sel], np.full(sel.sum(), row), s=3, color=colour, marker="s", label=f"mode {mode}")
        ax_o.set_yticks([i * (n + 1) + (n - 1) / 2 for i in range(len(groups))] + [row], [*groups, "optimum"])
        ax_o.set_title("mode of the chosen option (one row per trial)", fontsize="medium")
        ax_o.set_gid("modes")
        for ax in (ax_r, ax_o):
            ax.set_xlabel("context s [unitless]")
            ax.tick_params(labelbottom=True)
        drawn = [(h, t) for ax in (ax_r, ax_o) for h, t in zip(*ax.get_legend_handles_labels(), strict=True)]
        handles, labels = zip(*[(h, t) for h, t in drawn if not t.endswith(" band")], strict=True)
        where: Any = "outside lower center"
        fig.legend(handles, labels, loc=where, ncol=5, fontsize="small", markerscale=3)
        return {"contextual": fig}
