"""Figures with matplotlib's object API (a `Figure` on the Agg canvas: no pyplot state).

What every figure here keeps to (the "honest figures" of issue 15):

* **Percentile bands.** Lines are medians over trials, bands the 25–75% percentiles (`BAND`). A percentile
  of the trials' values lies between their smallest and largest, so a band never leaves the attainable
  range (a via-point reward never exceeds the best mode's exact optimum, a winding fraction stays in
  [0, 1]) — unlike mean ± std.
* **Every listed method drawn in every panel.** The figure legend (outside the axes) lists each method
  once. A statistic that is undefined for some method is not silently dropped: the via-point gap to a
  mode's optimum is a median over trials in which a trial without an option in the mode counts as an
  infinite gap, so it is undefined when fewer than half the trials hold the mode (a CMA-ES trial holds
  one mode); the panel beside it draws the fraction of trials that hold each mode for every method, and
  the gap panel names the methods whose median it cannot draw.
* **Linear axes that show the final values**: the main reward panel is zoomed on the final range, a
  second panel shows the whole run; log axes only for positive quantities spanning decades (a gap).
* Titles name the experiment; every axis says its quantity and unit.

`save_figure` writes a figure in several formats (``hireps plot`` writes PNG and PDF).
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from numpy.typing import NDArray

from ..tasks.viapoint import ViaPoint
from .results import Curves

__all__ = [
    "BAND",
    "GAP_FLOOR",
    "MODE_COLOURS",
    "OPTIMAL_MODES",
    "curves_figure",
    "median_band",
    "plot_curves",
    "plot_trajectories",
    "save_figure",
    "viapoint_title",
]

MODE_COLOURS: dict[str, str] = {"+-": "tab:purple", "-+": "tab:blue", "++": "tab:orange", "--": "tab:green"}

BAND = (25.0, 75.0)
"""Percentiles of the trials' values drawn as a band around the median."""

OPTIMAL_MODES = (("+-", "-"), ("-+", "--"))
"""The two optimal via-point modes and their line styles in the mode panels."""

REWARD_UNIT = "unitless"
"""The via-point reward −1e4 Σ|x(tₖ) − vₖ| − 1e-3 Σ ẍ² of a 1-D point without physical units."""

GAP_FLOOR = 1e-3
"""Gaps below this are drawn at it (a log axis has no zero)."""


def save_figure(fig: Figure, path: Path, formats: Sequence[str] = ("png",)) -> list[Path]:
    """Write ``fig`` as ``path`` with each suffix of ``formats`` (e.g. ``png``, ``pdf``, ``svg``); returns
    the files written."""
    FigureCanvasAgg(fig)
    written = []
    for fmt in formats:
        target = path.with_suffix(f".{fmt}")
        fig.savefig(target, dpi=100)
        written.append(target)
    return written


def median_band(values: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """(low, median, high) over axis 0: the `BAND` percentiles and the median of the trials' values."""
    low, median, high = np.percentile(values, [BAND[0], 50.0, BAND[1]], axis=0)
    return low, median, high


def viapoint_title(config: Mapping[str, Any]) -> str:
    """The figure title of a via-point command, from its ``config.json`` content."""
    command = str(config.get("command", ""))
    trials = config.get("trials", "?")
    n, keep = config.get("samples_per_iteration"), config.get("keep_samples")
    reuse = f"reuse of the last {keep}" if keep else "no reuse"
    if command == "viapoint":
        what = f"via-point task, {trials} trials per method, N = {n} new samples per iteration, {reuse}"
    elif command == "reproduce fig3":
        what = f"Fig 3, entropy bound κ against REPS: {trials} trials, N = {n}, {reuse}"
    elif command == "reproduce fig2":
        what = (
            f"Fig 2, N new samples per iteration with (+IS: reuse of the last {keep}) and without reuse: "
            f"{trials} trials"
        )
    elif command == "reproduce fig5":
        what = f"Fig 5 run, {config.get('method')}: {trials} trial(s), N = {n}, {reuse}"
    else:
        return f"hireps {command}".strip()
    return f"hireps {command} — {what}"


def _method_handles(curves: Curves) -> list[Line2D]:
    """One legend entry per method; a method whose curves equal an earlier one's (fig2's N200 and N200+IS:
    reusing the last 200 of 200 samples reuses nothing) says so, since its lines hide the earlier ones."""
    handles = []
    methods = list(curves)
    for i, (method, cols) in enumerate(curves.items()):
        label = f"{method} ({cols['mean_reward'].shape[0]} trials"
        for earlier in methods[:i]:
            other = curves[earlier]
            if set(other) == set(cols) and all(
                other[k].shape == cols[k].shape and np.array_equal(other[k], cols[k], equal_nan=True)
                for k in cols
            ):
                label += f"; identical to {earlier}, hiding it"
                break
        handles.append(Line2D([], [], color=f"C{i % 10}", linewidth=2, label=label + ")"))
    return handles


def plot_curves(
    curves: Curves,
    optima: Mapping[str, float],
    path: Path,
    title: str = "",
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """Write `curves_figure` as ``path`` with each suffix of ``formats``; returns the files written."""
    return save_figure(curves_figure(curves, optima, title), path, formats)


def curves_figure(curves: Curves, optima: Mapping[str, float], title: str = "") -> Figure:
    """Learning curves of a via-point run, panels sharing the x-axis (samples) and one legend below them:

    * sampling-average reward, zoomed on the final range (linear), and over the whole run (linear):
      median over trials and the 25–75% band; the best mode's exact optimum dotted;
    * per optimal mode ("+-" solid, "-+" dashed): the median over trials of the gap between the mode's
      exact optimum and the best option mean in the mode (log axis), where that median is defined (more
      than half the trials hold an option in the mode; the panel names the lines it cannot draw), and in
      one panel per mode the fraction of trials that hold one.

    The axes carry gids: ``reward-final``, ``reward-all``, ``gap``, ``held +-``, ``held -+``.

    Parameters
    ----------
    curves : Curves
        Method → column → (n_trials, n_iterations).
    optima : mapping
        Mode label → exact optimum reward.
    title : str
        Figure title (`viapoint_title`).
    """
    methods = list(curves)
    best = max(optima.values())
    fig = Figure(figsize=(12, 9), layout="constrained")
    grid = fig.add_gridspec(4, 2)
    ax_final = fig.add_subplot(grid[0:2, 0])
    ax_all = fig.add_subplot(grid[0:2, 1], sharex=ax_final)
    ax_gap = fig.add_subplot(grid[2:4, 0], sharex=ax_final)
    # One panel per mode: a method's two fractions are often equal (a CMA-ES run holds 3/10 of each).
    ax_held = {
        mode: fig.add_subplot(grid[2 + k, 1], sharex=ax_final) for k, (mode, _) in enumerate(OPTIMAL_MODES)
    }
    final_low: list[float] = []
    overall_low: list[float] = []
    not_drawn: dict[str, list[str]] = {"everywhere": [], "at the end": []}
    for i, (method, cols) in enumerate(curves.items()):
        colour = f"C{i % 10}"
        x = cols["samples"][0]
        low, median, high = median_band(cols["mean_reward"])
        for ax in (ax_final, ax_all):
            ax.plot(x, median, color=colour, linewidth=1.6, label=method)
            ax.fill_between(x, low, high, color=colour, alpha=0.2, linewidth=0, label=f"{method} band")
        final_low.append(min(float(low[-1]), float(median[-1])))
        overall_low.append(float(np.min(low)))
        n_trials = cols["mean_reward"].shape[0]
        for mode, style in OPTIMAL_MODES:
            gap = optima[mode] - cols[f"best_{mode}"]
            held = ~np.isnan(gap)
            # A trial without an option in the mode counts as an infinite gap: the median is finite only
            # while more than half the trials hold the mode.
            gap_median = np.median(np.where(held, gap, np.inf), axis=0)
            defined = np.isfinite(gap_median)
            drawn = np.where(defined, np.maximum(gap_median, GAP_FLOOR), np.nan)
            ax_gap.plot(x, drawn, color=colour, linestyle=style, linewidth=1.4, label=f"{method} {mode}")
            if not defined.any():
                not_drawn["everywhere"].append(f"{method} {mode}")
            elif not defined[-1]:
                not_drawn["at the end"].append(f"{method} {mode}")
            # Earlier methods drawn wider, so that identical fractions of several methods stay visible.
            width = 1.2 + 2.4 * (len(methods) - 1 - i) / max(len(methods) - 1, 1)
            ax_held[mode].plot(
                x,
                held.sum(axis=0) / n_trials,
                color=colour,
                linestyle=style,
                linewidth=width,
                alpha=0.85,
                drawstyle="steps-post",
                label=f"{method} {mode}",
            )

    # The zoomed panel: from below every method's final median and 25% percentile up to the optimum.
    top = best
    bottom = min(final_low) if final_low else best - 1.0
    span = max(top - bottom, 1e-6 * max(abs(top), 1.0))
    zoom = (bottom - 0.3 * span, top + 0.08 * span)
    for ax in (ax_final, ax_all):
        ax.axhline(best, color="black", linewidth=0.9, linestyle=":")
    ax_final.set_ylim(*zoom)
    ax_final.set_title("sampling-average reward, zoomed on the final range", fontsize="medium")
    ax_final.set_ylabel(f"sampling-average reward [{REWARD_UNIT}]")
    everything = min([*overall_low, zoom[0]])
    ax_all.set_ylim(everything - 0.03 * (top - everything), top + 0.03 * (top - everything))
    ax_all.axhspan(*zoom, color="0.85", zorder=0, linewidth=0)
    ax_all.set_title("sampling-average reward, the whole run (grey: the zoomed range)", fontsize="medium")
    ax_all.set_ylabel(f"sampling-average reward [{REWARD_UNIT}]")

    ax_gap.set_yscale("log")
    ax_gap.axhline(2.0, color="grey", linewidth=0.8, linestyle=":")
    ax_gap.set_title(
        "optimal modes: gap of the best option mean in the mode (median over trials)", fontsize="medium"
    )
    ax_gap.set_ylabel(f"mode's optimum − best option's reward [{REWARD_UNIT}, log]")
    notes = [
        f"not drawn {where}: {', '.join(items)}" for where, items in not_drawn.items() if items
    ]  # median undefined: no more than half the trials hold the mode (fraction: right)
    if notes:
        text = (
            "median undefined (at most half the trials hold the mode; see the right panel) —\n"
            + "\n".join(textwrap.fill(n, 70) for n in notes)
        )
        ax_gap.text(
            0.02,
            0.03,
            text,
            transform=ax_gap.transAxes,
            fontsize="x-small",
            va="bottom",
            bbox={"facecolor": "white", "edgecolor": "0.7", "alpha": 0.9},
            gid="not-drawn",
        )
    for mode, ax in ax_held.items():
        ax.set_ylim(-0.04, 1.04)
        ax.axhline(0.5, color="grey", linewidth=0.8, linestyle=":")
        ax.set_title(f"mode {mode}: trials holding an option mean in the mode", fontsize="medium")
        ax.set_ylabel("fraction of trials [0–1]", fontsize="small")
    for ax in (ax_final, ax_all, ax_gap, *ax_held.values()):
        ax.set_xlabel("samples [episodes]")
        ax.tick_params(labelbottom=True)

    keys = [
        Line2D([], [], color="black", linewidth=1.6, label="median over trials"),
        Patch(color="black", alpha=0.2, label=f"{BAND[0]:g}–{BAND[1]:g}% of trials"),
        Line2D([], [], color="black", linestyle=":", linewidth=0.9, label=f"best mode's optimum {best:.2f}"),
        Line2D([], [], color="black", linestyle="-", label="mode +- (bottom panels)"),
        Line2D([], [], color="black", linestyle="--", label="mode -+ (bottom panels)"),
        Line2D([], [], color="grey", linestyle=":", linewidth=0.8, label="gap 2.0 ('found') / half"),
    ]
    handles = [*_method_handles(curves), *keys]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), fontsize="small")
    if title:
        fig.suptitle(textwrap.fill(title, 140))
    for gid, ax in (("reward-final", ax_final), ("reward-all", ax_all), ("gap", ax_gap)):
        ax.set_gid(gid)
    for mode, ax in ax_held.items():
        ax.set_gid(f"held {mode}")
    return fig


def plot_trajectories(
    task: ViaPoint,
    means: NDArray[np.float64],
    priors: NDArray[np.float64],
    path: Path,
    title: str = "",
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """Fig 5: the option means' trajectories, coloured by mode, against the via points, with the exact
    optimal trajectory of each mode dashed.

    Parameters
    ----------
    task : ViaPoint
    means : array, shape (n_options, action_dim)
    priors : array, shape (n_options,)
        Line width grows with the prior.
    path : Path
    """
    fig = Figure(figsize=(8, 4.2), layout="constrained")
    ax: Axes = fig.subplots()
    t = task.times
    for label, opt in task.mode_optima().items():
        ax.plot(
            t,
            task.rollout(opt.weights)[0][0],
            color=MODE_COLOURS[label],
            linestyle="--",
            linewidth=1,
            label=f"optimum {label} ({opt.reward:.2f})",
        )
    positions, _ = task.rollout(means)
    modes = task.mode_of(means)
    seen: set[str] = set()
    for x, mode, prior in zip(positions, modes, priors, strict=True):
        legend = None if mode in seen else f"options in mode {mode}"
        seen.add(mode)
        ax.plot(t, x, color=MODE_COLOURS[str(mode)], linewidth=1 + 3 * float(prior), label=legend)
    first = True
    for time, choices in zip(task.via_times, task.via_choices, strict=True):
        values = sorted(set(choices))
        ax.plot(
            [time] * len(values),
            values,
            "o",
            color="red",
            fillstyle="none",
            ms=9,
            label="via points" if first else None,
        )
        first = False
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("position x [unitless]")
    fig.legend(
        *ax.get_legend_handles_labels(),
        fontsize="small",
        title="solid: option means (width ∝ prior)\ndashed: each mode's exact optimum",
        title_fontsize="small",
        loc="outside right center",
    )
    ax.set_xlim(t[0], t[-1])
    if title:
        fig.suptitle(textwrap.fill(title, 100), fontsize="medium")
    return save_figure(fig, path, formats)
