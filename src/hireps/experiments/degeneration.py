"""Degeneration of the solution space: learn the via-point task, then remove a via point and see who copes.

The paper's case for learning several solutions (Abstract, Section I) is that a partial degeneration of the
solution space does not stop a robot that knows another solution. This experiment measures it:

1. **Learn** as ``hireps viapoint`` does (same methods, budget and seeds: trial k's learning phase is
   bit-identical to trial k of ``hireps viapoint``).
2. **Change the task**: the via point at 0.25 s on one side is removed (``ViaPoint(via_points=...)``), which
   makes the two modes on that side infeasible (`blocked_via_points`). By default the side removed is the
   one the method's own solution takes (``blocked="used"``), so every method loses the solution it uses;
   ``"+"`` or ``"-"`` remove a fixed side instead.
3. **Select, without learning**: the task is deterministic, so each option mean is evaluated once on the
   changed task and the best one is kept. HiREPS has one option mean per option (those evaluations are
   counted in ``selection_episodes``); REPS and CMA-ES have a single mean and nothing to select (0).
   The same rule gives the reward *before* the change (best option mean on the original task).
4. **Recover**: learning continues on the changed task. HiREPS and REPS first forget their reused samples
   (their rewards belong to the old task); CMA-ES keeps its state. ``samples_to_recover`` counts the new
   samples until the selected option mean is within `FOUND_WITHIN` (2.0) of the changed task's exact
   optimum (0 if it already is right after the change), or is None ("not recovered") within the budget.
   Tracking the selected mean evaluates every option mean once per iteration; these monitoring episodes
   are not counted (for any method).

Trials run in parallel on any `concurrent.futures.Executor`; trial k of every method draws from
``SeedSequence(seed).spawn(n_trials)[k]``, so results never depend on the number of workers.

Checkpoints: a trial is one `hireps.experiments.engine` trial of ``n_learn + n_recover`` iterations (the
change happens at the start of iteration ``n_learn``), checkpointed in
``DIR/trials/{method}-{trial}.ckpt.npz``; ``DIR/config.json`` is written when the run starts, and
``--resume DIR`` rebuilds the run from it, takes the finished trials from their files, continues the
others and ends with the files of an uninterrupted run (``wall_seconds`` aside). The command refuses a
DIR that holds a run unless ``--resume DIR`` or ``--overwrite`` is given (`hireps.cli`).
"""

from __future__ import annotations

import argparse
import csv
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from ..baselines import CMAES
from ..hireps import HiREPS
from ..sampling import SampleBuffer
from ..tasks.viapoint import PAPER_VIA_POINTS, ViaPoint
from ..versatile import VersatileHiREPS
from . import engine
from .engine import Job
from .methods import MethodConfig
from .results import FOUND_WITHIN, write_json

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn, not by every worker
    from matplotlib.figure import Figure

__all__ = [
    "DegenerationCurves",
    "DegenerationJob",
    "DegenerationResult",
    "DegenerationSettings",
    "blocked_via_points",
    "degeneration_curves",
    "degeneration_figure",
    "degeneration_title",
    "draw_degeneration",
    "format_degeneration_table",
    "plot_degeneration",
    "read_degeneration_curves",
    "run",
    "select_option",
    "summarise_degeneration",
]

Array = NDArray[np.float64]
Blocked = Literal["used", "+", "-"]

DEFAULT_METHODS = ("versatile", "hireps", "reps", "cmaes")


def blocked_via_points(side: str) -> tuple[tuple[float, tuple[float, ...]], ...]:
    """The paper's via points without the candidate of ``side`` ("+" or "-") at 0.25 s.

    Without +0.5 at 0.25 s the modes "+-" and "++" are infeasible and "-+" is the optimum (and vice versa).
    """
    if side not in ("+", "-"):
        raise ValueError(f"side must be '+' or '-', got {side!r}")
    (t, (plus, minus)), *rest = PAPER_VIA_POINTS
    return ((t, (minus,) if side == "+" else (plus,)), *rest)


@dataclass(frozen=True)
class DegenerationSettings:
    """Budgets of one degeneration trial.

    Attributes
    ----------
    samples_per_iteration : int
        N, new samples per iteration (CMA-ES: its population size).
    learn_samples : int
        Budget on the original task (⌊budget / N⌋ iterations), as ``hireps viapoint --total-samples``.
    recover_samples : int
        Budget on the changed task.
    keep_samples : int
        Most recent samples reused with importance weights (HiREPS, REPS); 0 = none.
    init_std : float
        Initial weight standard deviation (`ViaPoint.init_std`).
    blocked : {"used", "+", "-"}
        Which side's via point at 0.25 s is removed: the side of the method's selected solution before the
        change, or a fixed side.
    tolerance : float
        Recovered: the selected option mean within this of the changed task's exact optimum.
    """

    samples_per_iteration: int = 30
    learn_samples: int = 6200
    recover_samples: int = 6200
    keep_samples: int = 200
    init_std: float = 500.0
    blocked: Blocked = "used"
    tolerance: float = FOUND_WITHIN

    def __post_init__(self) -> None:
        if self.samples_per_iteration < 2:
            raise ValueError("samples_per_iteration must be >= 2")
        for name in ("learn_samples", "recover_samples"):
            if getattr(self, name) < self.samples_per_iteration:
                raise ValueError(f"{name} must be at least samples_per_iteration")
        if self.keep_samples < 0:
            raise ValueError("keep_samples must be >= 0")
        if self.blocked not in ("used", "+", "-"):
            raise ValueError(f"blocked must be 'used', '+' or '-', got {self.blocked!r}")
        if not (np.isfinite(self.tolerance) and self.tolerance > 0):
            raise ValueError("tolerance must be a positive number")

    def start(
        self, method: MethodConfig, trial: int, seed: np.random.SeedSequence, threads: int | None = None
    ) -> _DegenerationTrial:
        """Trial ``trial`` of ``method`` for the engine (`hireps.experiments.engine.run_trial`)."""
        return _DegenerationTrial(self, method, trial, seed)


DegenerationJob = Job  # the engine's job: method, settings, trial, seed


@dataclass(frozen=True)
class DegenerationResult:
    """What one trial measured.

    Attributes
    ----------
    method : str
    trial : int
    blocked : str
        The side ("+"/"-") whose via point at 0.25 s was removed.
    before, after : float
        Reward of the selected option mean on the original task at the end of learning, and on the changed
        task right after the change (no new samples for the policy).
    before_mode, after_mode : str
        Mode of the selected option mean before and after the change.
    optimum_before, optimum_after : float
        Exact optima of the original and the changed task.
    selection_episodes : int
        Episodes spent choosing among option means after the change (HiREPS: one per option; else 0).
    samples_per_iteration : int
    samples_to_recover : int or None
        New samples on the changed task until the selected mean is within ``tolerance`` of
        ``optimum_after``; None if not within the budget.
    learn_greedy, learn_mean : array, shape (n_learn_iterations,)
        After each learning iteration: the selected mean's reward and the batch's mean reward.
    recover_greedy, recover_mean : array, shape (n_recover_iterations,)
        The same on the changed task.
    recover_options : array of int, shape (n_recover_iterations,)
        Options after each recovery iteration.
    constraint_warnings : int
    seconds : float
    """

    method: str
    trial: int
    blocked: str
    before: float
    after: float
    before_mode: str
    after_mode: str
    optimum_before: float
    optimum_after: float
    selection_episodes: int
    samples_per_iteration: int
    samples_to_recover: int | None
    learn_greedy: Array
    learn_mean: Array
    recover_greedy: Array
    recover_mean: Array
    recover_options: NDArray[np.intp]
    constraint_warnings: int
    seconds: float


def _means(opt: HiREPS | VersatileHiREPS | CMAES) -> Array:
    return opt.policy_.means_ if isinstance(opt, HiREPS | VersatileHiREPS) else opt.means_


def select_option(task: ViaPoint, means: Array) -> tuple[int, float, int]:
    """Pick the best of several option means on a deterministic task by evaluating each once.

    Parameters
    ----------
    task : ViaPoint
    means : array, shape (n_options, action_dim)

    Returns
    -------
    (index, reward, episodes)
        The chosen option (the first of equally good ones), its reward, and the episodes spent choosing
        (``n_options``; 0 when there is a single mean and hence no choice).
    """
    rewards = task.evaluate(means)
    best = int(np.argmax(rewards))
    return best, float(rewards[best]), 0 if len(means) == 1 else len(means)


class _DegenerationTrial:
    """One degeneration trial for the engine: ``n_learn`` iterations on the task, the change (with the
    selection, at the start of iteration ``n_learn``), ``n_recover`` iterations on the changed task."""

    result_type: ClassVar[type] = DegenerationResult
    columns: ClassVar[Mapping[str, str]] = {
        "selected_reward": "float",
        "mean_reward": "float",
        "n_options": "int",
    }

    def __init__(
        self, settings: DegenerationSettings, method: MethodConfig, trial: int, seed: np.random.SeedSequence
    ):
        s = self.settings = settings
        self.method, self.trial, self.n = method, trial, s.samples_per_iteration
        self.original = self.task = ViaPoint(init_std=s.init_std)
        t = self.task
        # Built exactly as the via-point runner builds it: the learning phase is that of `hireps viapoint`.
        self.opt = method.build(
            t.action_dim, t.init_mean, t.init_cov, self.n, s.keep_samples, np.random.default_rng(seed)
        )
        self.n_learn, n_recover = s.learn_samples // self.n, s.recover_samples // self.n
        self.iterations = self.n_learn + n_recover
        self.change: dict[str, Any] | None = None  # what the change found, once it happened

    def _change(self) -> None:
        """Change the task: select before and after (each option mean evaluated once), forget old samples."""
        means = _means(self.opt)
        chosen, before, _ = select_option(self.original, means)
        before_mode = str(self.original.mode_of(means[chosen])[0])
        blocked = before_mode[0] if self.settings.blocked == "used" else self.settings.blocked
        self.task = ViaPoint(init_std=self.settings.init_std, via_points=blocked_via_points(blocked))
        chosen, after, episodes = select_option(self.task, means)
        after_mode = str(self.task.mode_of(means[chosen])[0])
        self.change = {
            "blocked": blocked,
            "before": before,
            "after": after,
            "before_mode": before_mode,
            "after_mode": after_mode,
            "selection_episodes": episodes,
        }
        if isinstance(self.opt, HiREPS):
            self.opt.buffer_ = SampleBuffer(self.opt.keep_samples)  # reused rewards belong to the old task

    def step(self, i: int) -> dict[str, float]:
        if i == self.n_learn:
            self._change()
        actions = self.opt.ask(self.n)
        rewards = self.task.evaluate(actions)
        self.opt.tell(actions, rewards)
        means = _means(self.opt)
        selected = select_option(self.task, means)[1]
        return {"selected_reward": selected, "mean_reward": rewards.mean(), "n_options": len(means)}

    def state(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        return {"change": self.change}, {}

    def restore(self, meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> None:
        if meta["change"] is not None:
            self.change = meta["change"]
            blocked = self.change["blocked"]
            self.task = ViaPoint(init_std=self.settings.init_std, via_points=blocked_via_points(blocked))

    def finish(
        self, records: dict[str, Array], warnings: int, seconds: float, directory: Path | None
    ) -> DegenerationResult:
        if self.change is None:  # no recovery iterations (never with valid settings)
            self._change()
        assert self.change is not None
        k, s = self.n_learn, self.settings
        optimum_after = self.task.optimum().reward
        greedy = records["selected_reward"][k:]
        close = np.flatnonzero(optimum_after - greedy <= s.tolerance)
        recovered: int | None = int(close[0] + 1) * self.n if len(close) else None
        if optimum_after - self.change["after"] <= s.tolerance:
            recovered = 0
        return DegenerationResult(
            method=self.method.name,
            trial=self.trial,
            optimum_before=self.original.optimum().reward,
            optimum_after=optimum_after,
            samples_per_iteration=self.n,
            samples_to_recover=recovered,
            learn_greedy=records["selected_reward"][:k].copy(),
            learn_mean=records["mean_reward"][:k].copy(),
            recover_greedy=greedy.copy(),
            recover_mean=records["mean_reward"][k:].copy(),
            recover_options=records["n_options"][k:].astype(np.intp),
            constraint_warnings=warnings,
            seconds=seconds,
            **self.change,
        )


# ------------------------------------------------------------------------------------------------------
# Results: CSV, JSON, table, figure
# ------------------------------------------------------------------------------------------------------

TRIAL_COLUMNS = (
    "method",
    "trial",
    "blocked",
    "before_mode",
    "before",
    "after_mode",
    "after",
    "optimum_before",
    "optimum_after",
    "selection_episodes",
    "samples_to_recover",
    "constraint_warnings",
)
CURVE_COLUMNS = ("method", "trial", "phase", "iteration", "samples", "selected_reward", "mean_reward")


def _mean_std(x: Sequence[float]) -> dict[str, float | None]:
    if len(x) == 0:
        return {"mean": None, "std": None}
    return {"mean": float(np.mean(x)), "std": float(np.std(x))}


def summarise_degeneration(results: Sequence[DegenerationResult]) -> dict[str, Any]:
    """Per method: before / after / samples to recover, mean ± std over trials (std with ddof 0).

    ``retained`` is before / after, the fraction of the pre-change reward kept (rewards are negative: 1 is
    no loss, 0.5 twice as bad); ``retained_95`` counts the trials that kept at least 95%.
    ``feasible_after`` counts the trials whose selected mean after the change lies in a feasible mode (on
    the side that kept its via point). ``samples_to_recover`` averages over the recovered trials only; how
    many recovered is in ``recovered``.
    """
    summary: dict[str, Any] = {}
    for method in dict.fromkeys(r.method for r in results):
        rs = [r for r in results if r.method == method]
        done = [r.samples_to_recover for r in rs if r.samples_to_recover is not None]
        retained = [r.before / r.after for r in rs]
        summary[method] = {
            "trials": len(rs),
            "before": _mean_std([r.before for r in rs]),
            "after": _mean_std([r.after for r in rs]),
            "retained": _mean_std(retained),
            "retained_95": int(sum(f >= 0.95 for f in retained)),
            "feasible_after": int(sum(r.after_mode[0] != r.blocked for r in rs)),
            "selection_episodes": _mean_std([r.selection_episodes for r in rs]),
            "recovered": len(done),
            "samples_to_recover": _mean_std([float(d) for d in done]),
            "recover_budget": len(rs[0].recover_greedy) * rs[0].samples_per_iteration,
            "sampling_average_before": _mean_std([float(r.learn_mean[-1]) for r in rs]),
            "optimum_before": rs[0].optimum_before,
            "optimum_after": rs[0].optimum_after,
            "constraint_warnings": int(sum(r.constraint_warnings for r in rs)),
        }
    return summary


def _pm(cell: dict[str, float | None], fmt: str = ".1f") -> str:
    if cell["mean"] is None or cell["std"] is None:
        return "-"
    return f"{cell['mean']:{fmt}} ± {cell['std']:{fmt}}"


def format_degeneration_table(summary: dict[str, Any]) -> str:
    """The text table (at most 100 columns): per method, the selected option mean's reward before and right
    after the change (mean ± std over trials), trials still feasible, reward retained, episodes spent
    selecting, trials recovered and samples to recover (mean ± std over the recovered trials)."""
    lines = [
        f"{'':<10} {'reward':>16} {'reward after,':>17} {'feasible':>8} {'retained':>11} {'select':>8} "
        f"{'recovered':>9} {'samples to':>13}",
        f"{'method':<10} {'before':>16} {'no learning':>17} {'(trials)':>8} {'':>11} {'episodes':>8} "
        f"{'(trials)':>9} {'recover':>13}",
    ]
    for method, s in summary.items():
        n = s["trials"]
        lines.append(
            f"{method:<10} {_pm(s['before']):>16} {_pm(s['after']):>17} {s['feasible_after']:>5}/{n:<2} "
            f"{_pm(s['retained'], '.2f'):>11} {s['selection_episodes']['mean']:>8.1f} "
            f"{s['recovered']:>6}/{n:<2} {_pm(s['samples_to_recover'], '.0f'):>13}"
        )
    return "\n".join(lines)


def _write_trials(path: Path, results: Sequence[DegenerationResult]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(TRIAL_COLUMNS)
        for r in results:
            row = [getattr(r, c) for c in TRIAL_COLUMNS]
            writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v for v in row])


def _write_curves(path: Path, results: Sequence[DegenerationResult]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CURVE_COLUMNS)
        for r in results:
            n = r.samples_per_iteration
            for phase, greedy, mean in (
                ("learn", r.learn_greedy, r.learn_mean),
                ("recover", r.recover_greedy, r.recover_mean),
            ):
                for i in range(len(greedy)):
                    writer.writerow(
                        [
                            r.method,
                            r.trial,
                            phase,
                            i + 1,
                            (i + 1) * n,
                            repr(float(greedy[i])),
                            repr(float(mean[i])),
                        ]
                    )


@dataclass(frozen=True)
class DegenerationCurves:
    """What the degeneration figure draws for one method (from results, or read back from the files).

    Attributes
    ----------
    samples : array, shape (n_points,)
        New samples so far: the learning iterations, the change (drawn at the last learning iteration),
        the recovery iterations.
    gap : array, shape (n_trials, n_points)
        Exact optimum of the current task − the selected option mean's reward (≥ 0).
    before, after : array, shape (n_trials,)
        The selected option mean's reward at the end of learning and right after the change.
    change_at : float
        Samples at which the via point was removed.
    """

    samples: Array
    gap: Array
    before: Array
    after: Array
    change_at: float


def _curves_of(
    learn: Array,
    recover: Array,
    before: Array,
    after: Array,
    optimum_before: Array,
    optimum_after: Array,
    n: int,
) -> DegenerationCurves:
    """``learn`` (n_trials, n_learn) and ``recover`` (n_trials, n_recover): the selected mean's rewards;
    the others per trial; ``n`` samples per iteration."""
    gap = np.concatenate(
        [optimum_before[:, None] - learn, (optimum_after - after)[:, None], optimum_after[:, None] - recover],
        axis=1,
    )
    n_learn, n_recover = learn.shape[1], recover.shape[1]
    x = np.concatenate([np.arange(1, n_learn + 1), [n_learn], n_learn + np.arange(1, n_recover + 1)]) * n
    return DegenerationCurves(x.astype(float), gap, before, after, float(n_learn * n))


def degeneration_curves(results: Sequence[DegenerationResult]) -> dict[str, DegenerationCurves]:
    """Per method, the arrays `draw_degeneration` draws."""
    curves = {}
    for method in dict.fromkeys(r.method for r in results):
        rs = sorted((r for r in results if r.method == method), key=lambda r: r.trial)
        curves[method] = _curves_of(
            np.array([r.learn_greedy for r in rs]),
            np.array([r.recover_greedy for r in rs]),
            np.array([r.before for r in rs]),
            np.array([r.after for r in rs]),
            np.array([r.optimum_before for r in rs]),
            np.array([r.optimum_after for r in rs]),
            rs[0].samples_per_iteration,
        )
    return curves


def read_degeneration_curves(directory: Path) -> dict[str, DegenerationCurves]:
    """`degeneration_curves` from ``directory/curves.csv`` and ``directory/trials.csv`` (``hireps plot``)."""
    trials: dict[str, dict[int, dict[str, str]]] = {}
    with open(directory / "trials.csv", newline="") as f:
        for row in csv.DictReader(f):
            trials.setdefault(row["method"], {})[int(row["trial"])] = row
    greedy: dict[tuple[str, int, str], list[tuple[int, float]]] = {}
    n = 0
    with open(directory / "curves.csv", newline="") as f:
        for row in csv.DictReader(f):
            key = (row["method"], int(row["trial"]), row["phase"])
            greedy.setdefault(key, []).append((int(row["iteration"]), float(row["selected_reward"])))
            if row["iteration"] == "1":
                n = int(row["samples"])
    curves = {}
    for method, rows in trials.items():
        ks = sorted(rows)

        def phase(name: str, method: str = method, ks: list[int] = ks) -> Array:
            return np.array([[v for _, v in sorted(greedy.get((method, k, name), []))] for k in ks])

        def column(name: str, rows: dict[int, dict[str, str]] = rows, ks: list[int] = ks) -> Array:
            return np.array([float(rows[k][name]) for k in ks])

        curves[method] = _curves_of(
            phase("learn"),
            phase("recover"),
            column("before"),
            column("after"),
            column("optimum_before"),
            column("optimum_after"),
            n,
        )
    return curves


def degeneration_title(config: dict[str, Any], n_trials: int) -> str:
    """The figure title of ``hireps reproduce degeneration``, from its ``config.json`` content."""
    blocked = config.get("blocked")
    side = "the side each trial used" if blocked == "used" else f"the {blocked} side"
    return (
        f"hireps reproduce degeneration — the via point at 0.25 s on {side} removed after "
        f"{config.get('learn_samples')} samples, then up to {config.get('recover_samples')} samples of "
        f"recovery; {n_trials} trials per method"
    )


def plot_degeneration(
    results: Sequence[DegenerationResult], path: Path, title: str = "", formats: Sequence[str] = ("png",)
) -> list[Path]:
    """`draw_degeneration` of ``results``."""
    return draw_degeneration(degeneration_curves(results), path, title, formats)


def draw_degeneration(
    curves: Mapping[str, DegenerationCurves], path: Path, title: str = "", formats: Sequence[str] = ("png",)
) -> list[Path]:
    """Write `degeneration_figure` as ``path`` with each suffix of ``formats``; returns the files."""
    from .plotting import save_figure

    return save_figure(degeneration_figure(curves, title), path, formats)


def degeneration_figure(curves: Mapping[str, DegenerationCurves], title: str = "") -> Figure:
    """Left: the gap of the selected option mean to the current task's exact optimum over samples (median
    over trials, 25–75% band, log axis), learning then recovery. Right: −reward of the selected option
    mean before the change and right after it (median, 25–75% whiskers). Axes gids: ``gap``,
    ``rewards``."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from .plotting import BAND, GAP_FLOOR, median_band

    fig = Figure(figsize=(12, 5), layout="constrained")
    ax_gap, ax_pts = fig.subplots(1, 2, width_ratios=[2, 1])
    methods = list(curves)
    handles: list[Line2D | Patch] = []
    for i, (method, c) in enumerate(curves.items()):
        colour = f"C{i % 10}"
        low, median, high = median_band(np.maximum(c.gap, GAP_FLOOR))
        # Earlier methods drawn wider: equal medians (REPS and CMA-ES after the change) stay visible.
        width = 1.2 + 2.0 * (len(methods) - 1 - i) / max(len(methods) - 1, 1)
        ax_gap.plot(c.samples, median, color=colour, linewidth=width, label=method)
        ax_gap.fill_between(c.samples, low, high, color=colour, alpha=0.2, linewidth=0)
        for offset, values, fill in ((-0.15, -c.before, "none"), (0.15, -c.after, colour)):
            lo, mid, hi = median_band(values)
            ax_pts.errorbar(
                [i + offset],
                [mid],
                yerr=[[mid - lo], [hi - mid]],
                fmt="o",
                color=colour,
                markerfacecolor=fill,
                capsize=3,
            )
        handles.append(Line2D([], [], color=colour, linewidth=2, label=f"{method} ({len(c.before)} trials)"))
    if curves:
        ax_gap.axvline(next(iter(curves.values())).change_at, color="black", linewidth=0.8)
    ax_gap.axhline(FOUND_WITHIN, color="grey", linewidth=0.8, linestyle=":")
    ax_gap.set_yscale("log")
    ax_gap.set_xlabel("samples [episodes] (vertical line: the via point is removed)")
    ax_gap.set_ylabel("exact optimum − selected option's reward [unitless, log]")
    ax_gap.set_title("the selected option mean's gap to the current task's optimum", fontsize="medium")
    ax_pts.set_xticks(range(len(methods)), methods)
    ax_pts.set_xlim(-0.6, len(methods) - 0.4)
    ax_pts.set_yscale("log")
    ax_pts.set_ylabel("−reward of the selected option mean [unitless, log]")
    ax_pts.set_title("before (open) and right after (filled) the change", fontsize="medium")
    handles += [
        Line2D([], [], color="black", label="median over trials"),
        Patch(color="black", alpha=0.2, label=f"{BAND[0]:g}–{BAND[1]:g}% of trials (whiskers: the same)"),
        Line2D([], [], color="grey", linestyle=":", linewidth=0.8, label=f"gap {FOUND_WITHIN:g}: recovered"),
        Patch(color="none", label=f"gaps below {GAP_FLOOR:g} drawn at {GAP_FLOOR:g}"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), fontsize="small")
    if title:
        fig.suptitle(textwrap.fill(title, 120), fontsize="medium")
    ax_gap.set_gid("gap")
    ax_pts.set_gid("rewards")
    return fig


# ------------------------------------------------------------------------------------------------------
# Command line: ``hireps reproduce degeneration``
# ------------------------------------------------------------------------------------------------------


def run(
    methods: Sequence[MethodConfig],
    settings: DegenerationSettings,
    config: Any,
    args: argparse.Namespace,
    run_args: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run ``methods`` on ``settings`` (checked by `hireps.experiments.commands.DegenerationConfig`, whose
    ``config`` gives seed and trials; ``args``: out, workers, quiet, executor, resume), write the files,
    print the table. ``config.json`` is written first, with ``run_args`` under ``args`` for ``--resume``."""
    record = {
        "command": "reproduce degeneration",
        "seed": config.seed,
        "trials": config.trials,
        "methods": [m.name for m in methods],
        **vars(settings),
    }
    out: Path = args.out
    record_args = record if run_args is None else {**record, "args": run_args}
    results, wall = engine.run_experiment(
        methods, settings, config.trials, config.seed, args, record_args, args.workers, not args.quiet
    )
    summary = summarise_degeneration(results)
    write_json(out / "summary.json", {"config": record, "methods": summary, "wall_seconds": wall})
    _write_trials(out / "trials.csv", results)
    _write_curves(out / "curves.csv", results)
    plot_degeneration(results, out / "degeneration.png", degeneration_title(record, config.trials))
    n = settings.samples_per_iteration
    print(
        textwrap.fill(
            f"degeneration: {config.trials} trials; learn {settings.learn_samples // n * n} samples, then "
            f"the via point at 0.25 s on the {settings.blocked} side is removed; recover up to "
            f"{settings.recover_samples // n * n} samples",
            100,
        )
    )
    print(format_degeneration_table(summary))
    optimum = summary[methods[0].name]["optimum_after"]
    print(
        "rewards: of the selected option mean (best of the option means, each evaluated once), mean ±\n"
        "std over trials; feasible: selected mean on the side that kept its via point; retained = before /\n"
        "after; select episodes: spent selecting (mean); "
        f"recovered: within {settings.tolerance} of the changed\n"
        f"task's exact optimum ({optimum:.2f}); samples to recover: mean ± std over the recovered trials."
    )
    print(f"{wall:.1f} s wall clock; results in {out}/")
    return summary
