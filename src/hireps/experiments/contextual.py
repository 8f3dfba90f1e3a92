"""Contextual gating: contextual HiREPS against contextual REPS on `ContextualViaPoint`.

Each episode draws a context s (uniform on the task's range), asks the optimiser for an action in that
context and tells it the reward. After learning, the **greedy policy** is measured: for each context, the
gating's most likely option π(o|s) and that option's mean K_o s + k_o (REPS: its single linear mean). Its
expected reward over the context distribution is averaged on a fixed grid of contexts (midpoint rule,
``grid`` points; the task is deterministic given s), and compared with the grid average of the exact
per-context optimum (`ContextualViaPoint.optimum`). ``gap`` is (optimum − greedy) / |optimum|, the relative
shortfall; the issue's goal is HiREPS within 5%. The same numbers are reported on the contexts within
``near`` of the switching context ("near the switch").

Trials run in parallel on any `concurrent.futures.Executor`; trial k of every method draws from
``SeedSequence(seed).spawn(n_trials)[k]``, so the results never depend on the number of workers.
"""

from __future__ import annotations

import argparse
import csv
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ..hireps import HiREPS
from ..tasks.contextual_viapoint import ContextualViaPoint
from ..versatile import VersatileHiREPS
from . import engine
from .engine import Job, write_records
from .methods import MethodConfig
from .results import write_json

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn, not by every worker
    from matplotlib.figure import Figure

__all__ = [
    "CONTEXTUAL_CONFIGS",
    "ContextualJob",
    "ContextualResult",
    "ContextualSettings",
    "contextual_figure",
    "contextual_title",
    "draw_contextual",
    "greedy_actions",
    "plot_contextual",
    "read_contextual",
    "run",
    "summarise_contextual",
]

Array = NDArray[np.float64]

CONTEXTUAL_CONFIGS: dict[str, MethodConfig] = {
    c.name: c
    for c in [
        MethodConfig(
            "versatile",
            "versatile",
            (("context_dim", 1),),
            reuse=False,
            description="VersatileHiREPS with contexts: one contextual CMA-ES per basin found (defaults, "
            "λ = 32), greedy choice of the option with the best value model V_o(s)",
        ),
        MethodConfig(
            "hireps",
            "hireps",
            (
                ("context_dim", 1),
                ("cov_shrinkage", 30.0),
                ("epsilon", 0.3),
                ("features", "quadratic"),
                ("min_samples_per_option", 5),
                ("n_options", 10),
            ),
            description="contextual HiREPS: Gaussian gating over 10 linear-Gaussian options, ε = 0.3, "
            "quadratic context features, ≥ 5 samples per option, covariances shrunk with 30 pseudo-samples",
        ),
        MethodConfig(
            "reps",
            "reps",
            (("context_dim", 1), ("cov_shrinkage", 11.0), ("epsilon", 0.5)),
            description="contextual REPS: one linear-Gaussian policy, ε = 0.5, linear context features, "
            "covariance shrunk with 11 pseudo-samples (the via-point REPS; quadratic features were less "
            "robust for REPS here)",
        ),
    ]
}
"""The methods of ``hireps reproduce contextual`` (constructor keywords include ``context_dim=1``)."""


@dataclass(frozen=True)
class ContextualSettings:
    """Budget and task of one contextual trial.

    Attributes
    ----------
    samples_per_iteration : int
        Episodes (contexts) per iteration.
    total_samples : int
        Budget of episodes; ⌊total / N⌋ iterations.
    keep_samples : int
        Most recent samples reused with importance weights; 0 = none.
    shift : float
        `ContextualViaPoint.shift`.
    grid : int
        Contexts of the evaluation grid.
    near : float
        Half-width of the context window around the switch reported separately.
    """

    samples_per_iteration: int = 200
    total_samples: int = 20000
    keep_samples: int = 400
    shift: float = 0.3
    grid: int = 401
    near: float = 0.25

    def __post_init__(self) -> None:
        if self.samples_per_iteration < 2:
            raise ValueError("samples_per_iteration must be >= 2")
        if self.total_samples < self.samples_per_iteration:
            raise ValueError("total_samples must be at least samples_per_iteration")
        if self.keep_samples < 0:
            raise ValueError("keep_samples must be >= 0")
        if self.grid < 2:
            raise ValueError("grid must be >= 2")
        if not self.near > 0:
            raise ValueError("near must be > 0")

    @property
    def iterations(self) -> int:
        return self.total_samples // self.samples_per_iteration

    def task(self) -> ContextualViaPoint:
        return ContextualViaPoint(shift=self.shift)

    def start(
        self, method: MethodConfig, trial: int, seed: np.random.SeedSequence, threads: int | None = None
    ) -> _ContextualTrial:
        """Trial ``trial`` of ``method`` for the engine (`hireps.experiments.engine.run_trial`)."""
        return _ContextualTrial(self, method, trial, seed)


ContextualJob = Job  # the engine's job: method, settings, trial, seed


@dataclass(frozen=True)
class ContextualResult:
    """What one trial measured.

    Attributes
    ----------
    method : str
    trial : int
    mean_reward : array, shape (n_iterations,)
        Sampling-average reward of each iteration.
    greedy_reward : array, shape (n_iterations,)
        Expected reward of the greedy policy over the context grid after each iteration.
    contexts : array, shape (grid,)
    final_reward : array, shape (grid,)
        The greedy policy's reward per grid context at the end.
    final_option : array of int, shape (grid,)
        The option it chose per context (REPS: 0).
    final_mode : array of str, shape (grid,)
        The mode of the chosen option's mean per context.
    n_options : int
        Options at the end.
    constraint_warnings : int
    seconds : float
    """

    method: str
    trial: int
    mean_reward: Array
    greedy_reward: Array
    contexts: Array
    final_reward: Array
    final_option: NDArray[np.intp]
    final_mode: NDArray[np.str_]
    n_options: int
    constraint_warnings: int
    seconds: float


def greedy_actions(opt: HiREPS | VersatileHiREPS, contexts: Array) -> tuple[Array, NDArray[np.intp]]:
    """The greedy policy: per context (rows of ``contexts``, shape (n, 1)), the gating's most likely option
    and its mean (`VersatileHiREPS`: the option with the best value, `VersatileHiREPS.solutions`).
    Returns (actions (n, action_dim), options (n,))."""
    if isinstance(opt, VersatileHiREPS):
        means, _, options = opt.solutions(contexts)
        return means[:, 0], options[:, 0]
    policy = opt.policy_
    options = np.argmax(policy.gating.log_probs(contexts), axis=1).astype(np.intp)
    means = policy.option_means(contexts)  # (n, n_options, action_dim)
    return means[np.arange(len(contexts)), options], options


class _ContextualTrial:
    """One contextual trial for the engine: draw N contexts, ask, evaluate, tell; then the greedy policy."""

    result_type: ClassVar[type] = ContextualResult
    columns: ClassVar[Mapping[str, str]] = {
        "samples": "int",
        "mean_reward": "float",
        "greedy_reward": "float",
    }

    def __init__(
        self, settings: ContextualSettings, method: MethodConfig, trial: int, seed: np.random.SeedSequence
    ):
        self.settings, self.method, self.trial = settings, method, trial
        self.task, self.n, self.iterations = (
            settings.task(),
            settings.samples_per_iteration,
            settings.iterations,
        )
        t = self.task
        rng = np.random.default_rng(seed)
        opt = method.build(t.action_dim, t.init_mean, t.init_cov, self.n, settings.keep_samples, rng)
        if not isinstance(opt, HiREPS | VersatileHiREPS):
            raise ValueError(
                f"{method.name}: the contextual experiment needs HiREPS, REPS or VersatileHiREPS"
            )
        self.opt: HiREPS | VersatileHiREPS = opt
        self.grid = t.context_grid(settings.grid)

    def step(self, i: int) -> dict[str, float]:
        contexts = self.task.sample_contexts(self.n, self.opt.rng_)  # the optimiser's generator
        actions = self.opt.ask(contexts=contexts)
        rewards = self.task.evaluate(actions, contexts)
        self.opt.tell(actions, rewards, contexts=contexts)
        greedy = self.task.evaluate(greedy_actions(self.opt, self.grid)[0], self.grid).mean()
        return {"samples": (i + 1) * self.n, "mean_reward": rewards.mean(), "greedy_reward": greedy}

    def finish(
        self, records: dict[str, Array], warnings: int, seconds: float, directory: Path | None
    ) -> ContextualResult:
        actions, options = greedy_actions(self.opt, self.grid)
        return ContextualResult(
            method=self.method.name,
            trial=self.trial,
            mean_reward=records["mean_reward"].copy(),
            greedy_reward=records["greedy_reward"].copy(),
            contexts=self.grid[:, 0].copy(),
            final_reward=self.task.evaluate(actions, self.grid),
            final_option=options,
            final_mode=self.task.mode_of(actions),
            n_options=self.opt.policy_.n_options,
            constraint_warnings=warnings,
            seconds=seconds,
        )


def summarise_contextual(results: Sequence[ContextualResult], settings: ContextualSettings) -> dict[str, Any]:
    """Per method and context region (all contexts, near the switch |s − s*| ≤ ``near``, away from it):
    the greedy policy's expected reward (mean ± std and median over trials), its relative gap to the exact
    optimum's average, the trials within 5%, and the fraction of contexts whose chosen option is in the truly
    best mode; plus the optimum itself."""
    task = settings.task()
    grid = task.context_grid(settings.grid)
    optimum, _, optimal_mode = task.optimum(grid)
    near = np.abs(grid[:, 0] - task.threshold()) <= settings.near
    regions = {"all": np.ones(len(grid), dtype=bool), "near_switch": near, "away": ~near}
    exact = {key: float(optimum[mask].mean()) for key, mask in regions.items()}
    summary: dict[str, Any] = {"exact_optimum": exact, "methods": {}}
    for method in dict.fromkeys(r.method for r in results):
        rs = [r for r in results if r.method == method]
        cells: dict[str, Any] = {}
        for key, mask in regions.items():
            values = np.array([r.final_reward[mask].mean() for r in rs])
            gaps = (exact[key] - values) / abs(exact[key])
            modes = np.array([np.mean(r.final_mode[mask] == optimal_mode[mask]) for r in rs])
            cells[key] = {
                "greedy_reward": {
                    "mean": float(values.mean()),
                    "std": float(values.std()),
                    "median": float(np.median(values)),
                },
                "gap": {
                    "mean": float(gaps.mean()),
                    "std": float(gaps.std()),
                    "median": float(np.median(gaps)),
                },
                "within_5_percent": int(np.sum(gaps <= 0.05)),
                "optimal_mode_fraction": {"mean": float(modes.mean()), "min": float(modes.min())},
            }
        cells["optimal_mode_fraction"] = cells["all"]["optimal_mode_fraction"]["mean"]
        cells["options_used"] = float(np.mean([len(set(r.final_option.tolist())) for r in rs]))
        cells["options_final"] = float(np.mean([r.n_options for r in rs]))
        cells["sampling_average_final"] = float(np.mean([r.mean_reward[-1] for r in rs]))
        cells["constraint_warnings"] = int(sum(r.constraint_warnings for r in rs))
        cells["trials"] = len(rs)
        summary["methods"][method] = cells
    return summary


def format_contextual_table(summary: dict[str, Any]) -> str:
    """Per method: the greedy policy's expected reward, its gap to the optimum (mean ± std over trials),
    trials within 5%, and the fraction of contexts in the optimal mode — over all contexts, near the switch
    and away from it."""
    exact = summary["exact_optimum"]
    regions = (("all", "all contexts"), ("near_switch", "near the switch"), ("away", "away from it"))
    lines = [
        f"{'':<10} {'':<16} {'greedy E[R]':>18} {'gap to optimum':>19} {'≤ 5%':>6} {'optimal mode':>13}",
        f"{'':<10} {'':<16} {'mean ± std':>18} {'mean ± std':>19} {'trials':>6} {'of contexts':>13}",
    ]
    for key, label in regions:
        lines.append(f"{'optimum':<10} {label:<16} {exact[key]:>18.2f}")
    for method, c in summary["methods"].items():

        def pm(x: dict[str, float], fmt: str) -> str:
            return f"{x['mean']:{fmt}} ± {x['std']:{fmt}}"

        for key, label in regions:
            cell = c[key]
            reward, gap = pm(cell["greedy_reward"], ".2f"), pm(cell["gap"], ".1%")
            within, mode = cell["within_5_percent"], cell["optimal_mode_fraction"]["mean"]
            lines.append(
                f"{method:<10} {label:<16} {reward:>18} {gap:>19} {within:>3}/{c['trials']:<2} {mode:>13.1%}"
            )
    return "\n".join(lines)


def _write_csv(path: Path, results: Sequence[ContextualResult], settings: ContextualSettings) -> None:
    """Per method, trial and grid context: the chosen option, its mode and reward, and the exact optimum."""
    task = settings.task()
    grid = task.context_grid(settings.grid)
    optimum, _, mode = task.optimum(grid)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "trial", "context", "option", "mode", "reward", "optimum", "optimal_mode"])
        for r in results:
            for j in range(len(grid)):
                writer.writerow(
                    [
                        r.method,
                        r.trial,
                        repr(float(grid[j, 0])),
                        int(r.final_option[j]),
                        str(r.final_mode[j]),
                        repr(float(r.final_reward[j])),
                        repr(float(optimum[j])),
                        str(mode[j]),
                    ]
                )


def _write_curves(path: Path, results: Sequence[ContextualResult], n: int) -> None:
    rows = [
        (
            r.method,
            r.trial,
            {
                "samples": n * np.arange(1, len(r.mean_reward) + 1),
                "mean_reward": r.mean_reward,
                "greedy_reward": r.greedy_reward,
            },
        )
        for r in results
    ]
    write_records(path, _ContextualTrial.columns, rows)


def contextual_title(settings: ContextualSettings, n_trials: int) -> str:
    """The figure title of ``hireps reproduce contextual``."""
    episodes = settings.iterations * settings.samples_per_iteration
    return (
        f"hireps reproduce contextual — contextual via-point task (shift {settings.shift:g}): the greedy "
        f"policies after {episodes} episodes, {n_trials} trials per method"
    )


def plot_contextual(
    results: Sequence[ContextualResult],
    settings: ContextualSettings,
    path: Path,
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """`draw_contextual` of ``results`` (the greedy policies at the end, on the settings' context grid)."""
    task = settings.task()
    grid = task.context_grid(settings.grid)
    optimum, _, optimal_mode = task.optimum(grid)
    methods = list(dict.fromkeys(r.method for r in results))
    rewards = {m: np.array([r.final_reward for r in results if r.method == m]) for m in methods}
    modes = {m: np.array([r.final_mode for r in results if r.method == m]) for m in methods}
    n_trials = max((len(v) for v in rewards.values()), default=0)
    title = contextual_title(settings, n_trials)
    return draw_contextual(
        grid[:, 0], rewards, modes, optimum, optimal_mode, task.threshold(), path, title, formats
    )


def read_contextual(
    directory: Path,
) -> tuple[Array, dict[str, Array], dict[str, NDArray[np.str_]], Array, NDArray[np.str_]]:
    """``(contexts, rewards, modes, optimum, optimal_mode)`` from ``directory/contexts.csv`` (per method,
    arrays of shape (n_trials, grid)), the arguments of `draw_contextual`."""
    rows: dict[str, dict[int, list[dict[str, str]]]] = {}
    with open(directory / "contexts.csv", newline="") as f:
        for row in csv.DictReader(f):
            rows.setdefault(row["method"], {}).setdefault(int(row["trial"]), []).append(row)
    if not rows:
        raise ValueError(f"{directory / 'contexts.csv'} holds no rows")
    rewards: dict[str, Array] = {}
    modes: dict[str, NDArray[np.str_]] = {}
    first: list[dict[str, str]] = []
    for method, trials in rows.items():
        ordered = [trials[k] for k in sorted(trials)]  # each trial's rows are in grid order
        first = first or ordered[0]
        rewards[method] = np.array([[float(r["reward"]) for r in t] for t in ordered])
        modes[method] = np.array([[r["mode"] for r in t] for t in ordered])
    contexts = np.array([float(r["context"]) for r in first])
    optimum = np.array([float(r["optimum"]) for r in first])
    optimal_mode = np.array([r["optimal_mode"] for r in first])
    return contexts, rewards, modes, optimum, optimal_mode


def draw_contextual(
    x: Array,
    rewards: Mapping[str, Array],
    modes: Mapping[str, NDArray[np.str_]],
    optimum: Array,
    optimal_mode: NDArray[np.str_],
    threshold: float,
    path: Path,
    title: str = "",
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """Write `contextual_figure` as ``path`` with each suffix of ``formats``; returns the files."""
    from .plotting import save_figure

    figure = contextual_figure(x, rewards, modes, optimum, optimal_mode, threshold, title)
    return save_figure(figure, path, formats)


def contextual_figure(
    x: Array,
    rewards: Mapping[str, Array],
    modes: Mapping[str, NDArray[np.str_]],
    optimum: Array,
    optimal_mode: NDArray[np.str_],
    threshold: float,
    title: str = "",
) -> Figure:
    """Context on the x-axis: the greedy policies' rewards against the exact optimum (top: median over
    trials, 25–75% band, −reward on a log axis), and the mode of the option each trial's greedy policy
    chooses (bottom: one row per trial). Axes gids: ``rewards``, ``modes``."""
    from matplotlib.figure import Figure

    from .plotting import BAND, MODE_COLOURS, median_band

    fig = Figure(figsize=(10, 7.4), layout="constrained")
    ax_r, ax_o = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    methods = list(rewards)
    n_trials = max((len(v) for v in rewards.values()), default=0)
    for i, method in enumerate(methods):
        # Percentiles of the rewards, negated: −(25%) is the 75% percentile of −reward, and so on.
        low, median, high = median_band(rewards[method])
        ax_r.plot(x, -median, color=f"C{i}", label=f"{method} (median of {len(rewards[method])} trials)")
        ax_r.fill_between(x, -high, -low, color=f"C{i}", alpha=0.2, linewidth=0)
        for k, trial_modes in enumerate(modes[method]):
            row = i * (n_trials + 1) + k
            for mode, colour in MODE_COLOURS.items():
                sel = trial_modes == mode
                ax_o.scatter(x[sel], np.full(sel.sum(), row), s=3, color=colour, marker="s")
    ax_r.fill_between([], [], [], color="black", alpha=0.2, label=f"{BAND[0]:g}–{BAND[1]:g}% of trials")
    ax_r.plot(x, -optimum, color="black", linestyle="--", label="exact optimum")
    ax_r.axvline(threshold, color="grey", linewidth=0.8, linestyle=":", label="where the best mode switches")
    ax_r.set_yscale("log")
    ax_r.set_ylabel("−reward of the greedy policy [unitless, log]")
    ax_r.set_title("the greedy policy's reward per context (lower is better)", fontsize="medium")
    row = len(methods) * (n_trials + 1)
    for mode, colour in MODE_COLOURS.items():
        sel = optimal_mode == mode
        ax_o.scatter(x[sel], np.full(sel.sum(), row), s=3, color=colour, marker="s", label=f"mode {mode}")
    ticks = [i * (n_trials + 1) + (n_trials - 1) / 2 for i in range(len(methods))] + [row]
    ax_o.set_yticks(ticks, [*methods, "optimum"])
    ax_o.set_xlabel("context s [unitless]")
    ax_o.tick_params(labelbottom=True)
    ax_r.set_xlabel("context s [unitless]")
    ax_r.tick_params(labelbottom=True)
    ax_o.set_title("mode of the chosen option (one row per trial)", fontsize="medium")
    handles, labels = ax_r.get_legend_handles_labels()
    mode_handles, mode_labels = ax_o.get_legend_handles_labels()
    fig.legend(
        handles + mode_handles,
        labels + mode_labels,
        loc="outside lower center",
        ncol=5,
        fontsize="small",
        markerscale=3,
    )
    if title:
        fig.suptitle(textwrap.fill(title, 110), fontsize="medium")
    ax_r.set_gid("rewards")
    ax_o.set_gid("modes")
    return fig


# ------------------------------------------------------------------------------------------------------
# Command line: ``hireps reproduce contextual``
# ------------------------------------------------------------------------------------------------------


def run(
    methods: Sequence[MethodConfig],
    settings: ContextualSettings,
    config: Any,
    args: argparse.Namespace,
    run_args: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run ``methods`` on ``settings`` (checked by `hireps.experiments.commands.ContextualConfig`, whose
    ``config`` gives seed and trials; ``args``: out, workers, quiet, executor, resume), write the files,
    print the table. ``config.json`` is written first, with ``run_args`` under ``args`` for ``--resume``;
    every trial checkpoints itself in ``OUT/trials`` (`hireps.experiments.engine`), so a resumed run ends
    with the files of an uninterrupted one (``wall_seconds`` aside)."""
    record = {
        "command": "reproduce contextual",
        "seed": config.seed,
        "trials": config.trials,
        "methods": {m.name: dict(m.params) for m in methods},
        **vars(settings),
    }
    out: Path = args.out
    record_args = record if run_args is None else {**record, "args": run_args}
    results, wall = engine.run_experiment(
        methods, settings, config.trials, config.seed, args, record_args, args.workers, not args.quiet
    )
    summary = summarise_contextual(results, settings)
    write_json(out / "summary.json", {"config": record, **summary, "wall_seconds": wall})
    _write_csv(out / "contexts.csv", results, settings)
    _write_curves(out / "curves.csv", results, settings.samples_per_iteration)
    plot_contextual(results, settings, out / "contextual.png")
    n = settings.samples_per_iteration
    print(
        f"contextual via-point task (shift {settings.shift}, s ~ U(-1, 1)): {config.trials} trials, "
        f"{settings.iterations} iterations of N = {n} ({settings.iterations * n} episodes)"
    )
    print(format_contextual_table(summary))
    print(
        "greedy: the gating's most likely option's mean per context; "
        f"E[R] over {settings.grid} grid contexts;\n"
        "gap = (optimum − E[R]) / |optimum|; E[R] and gap: mean ± std over trials; ≤ 5%: trials within 5%;\n"
        f"near the switch: |s| ≤ {settings.near}; "
        "optimal mode: fraction of the contexts whose chosen option\n"
        "is in the best mode (mean over trials)."
    )
    print(f"{wall:.1f} s wall clock; results in {out}/")
    return summary
