"""Figures with matplotlib's object API (a `Figure`, no pyplot state), drawn from a run's files.

What every figure keeps to (the "honest figures"):

* **Percentile bands.** Lines are medians over trials, bands the 25–75% percentiles (`BAND`): a percentile
  of the trials' values lies between their extremes, so a band never leaves the attainable range (a
  via-point reward never exceeds the best mode's optimum, a winding fraction stays in [0, 1]).
* **Every listed method drawn in every panel**, each once in a legend outside the axes; a statistic that
  is undefined for a method is named on the panel, not dropped (the via-point gap of a mode that at most
  half the trials hold); a picture with nothing to show says so on it (`nothing`).
* **Linear axes that show the final values** (the via-point reward is also drawn zoomed on the final
  range); log axes only for positive quantities spanning decades (a gap).
* Titles name the command and its budget; every axis says its quantity and unit.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn, not by every worker
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "BAND",
    "GAP_FLOOR",
    "MODE_COLOURS",
    "band",
    "curves_figure",
    "figure",
    "median_band",
    "nothing",
    "tetherball_curves",
]

Array = NDArray[np.float64]
MODE_COLOURS = {"+-": "tab:purple", "-+": "tab:blue", "++": "tab:orange", "--": "tab:green"}
BAND = (25.0, 75.0)
"""Percentiles of the trials' values drawn as a band around the median."""
GAP_FLOOR = 1e-3
"""Gaps below this are drawn at it (a log axis has no zero)."""
OPTIMAL_MODES = (("+-", "-"), ("-+", "--"))  # the two optimal via-point modes and their line styles


def figure(title: str, size: tuple[float, float]) -> Figure:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained", dpi=100)
    if title:
        fig.suptitle(textwrap.fill(title, int(12 * size[0])), fontsize="medium")
    return fig


def median_band(values: Array) -> tuple[Array, ...]:
    """(low, median, high) over axis 0: the `BAND` percentiles and the median of the trials' values."""
    low, median, high = np.percentile(values, [BAND[0], 50.0, BAND[1]], axis=0)
    return low, median, high


def band(ax: Axes, x: Array, values: Array, colour: str, label: str, sign: float = 1.0, **kw: Any) -> Array:
    """Draw the median over trials (rows of ``values``, times ``sign``) and its band; returns the low edge."""
    low, median, high = (sign * v for v in median_band(values))
    ax.plot(x, median, color=colour, label=label, **kw)
    ax.fill_between(x, low, high, color=colour, alpha=0.2, linewidth=0, label=f"{label} band")
    return np.minimum(low, high)


def legend(fig: Figure, methods: Mapping[str, str], keys: list[Any], ncol: int = 4) -> None:
    """One legend below the axes: each method once, ``name (its text)``, in its colour, then ``keys``."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = [
        Line2D([], [], color=f"C{i % 10}", lw=2, label=f"{m} ({text})")
        for i, (m, text) in enumerate(methods.items())
    ]
    handles += [
        Line2D([], [], color="black", lw=1.6, label="median over trials"),
        Patch(color="black", alpha=0.2, label=f"{BAND[0]:g}–{BAND[1]:g}% of trials"),
        *keys,
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), ncol), fontsize="small")


def nothing(ax: Axes, text: str) -> None:
    """Say on the axes that there is nothing to draw (no empty, unlabelled axes)."""
    ax.text(
        0.5, 0.5, textwrap.fill(text, 50), ha="center", va="center", transform=ax.transAxes, gid="nothing"
    )
    ax.set_axis_off()


def curves_figure(
    records: Mapping[str, Mapping[str, Array]], optima: Mapping[str, float], title: str
) -> Figure:
    """Learning curves of a via-point run, sharing the x-axis (samples), one legend below:

    * the sampling-average reward zoomed on the final range and over the whole run (median, band; the best
      mode's exact optimum dotted);
    * per optimal mode ("+-" solid, "-+" dashed), the median gap between its exact optimum and the best
      option mean in it (log axis), where defined: a trial without an option in the mode counts as an
      infinite gap, so the median exists while more than half the trials hold the mode (the panel names
      the lines it cannot draw); and in one panel per mode the fraction of trials that hold one.

    Axes gids: ``reward-final``, ``reward-all``, ``gap``, ``held +-``, ``held -+``.
    """
    from matplotlib.lines import Line2D

    best, methods = max(optima.values()), list(records)
    fig = figure(title, (12, 9))
    grid = fig.add_gridspec(4, 2)
    ax_final = fig.add_subplot(grid[0:2, 0])
    ax_all, ax_gap = (
        fig.add_subplot(grid[0:2, 1], sharex=ax_final),
        fig.add_subplot(grid[2:4, 0], sharex=ax_final),
    )
    ax_held = {
        mode: fig.add_subplot(grid[2 + k, 1], sharex=ax_final) for k, (mode, _) in enumerate(OPTIMAL_MODES)
    }
    final_low, overall_low = [], []
    not_drawn: dict[str, list[str]] = {"everywhere": [], "at the end": []}
    names = {}
    for i, (method, cols) in enumerate(records.items()):
        colour, x, n_trials = f"C{i % 10}", cols["samples"][0], len(cols["mean_reward"])
        for ax in (ax_final, ax_all):
            low = band(ax, x, cols["mean_reward"], colour, method, linewidth=1.6)
        final_low.append(float(min(low[-1], np.median(cols["mean_reward"][:, -1]))))
        overall_low.append(float(np.min(low)))
        for mode, style in OPTIMAL_MODES:
            gap = optima[mode] - cols[f"best_{mode}"]
            held = ~np.isnan(gap)
            median = np.median(np.where(held, gap, np.inf), axis=0)
            drawn = np.where(np.isfinite(median), np.maximum(median, GAP_FLOOR), np.nan)
            ax_gap.plot(x, drawn, color=colour, linestyle=style, linewidth=1.4, label=f"{method} {mode}")
            if not np.isfinite(median).any():
                not_drawn["everywhere"].append(f"{method} {mode}")
            elif not np.isfinite(median[-1]):
                not_drawn["at the end"].append(f"{method} {mode}")
            width = 1.2 + 2.4 * (len(methods) - 1 - i) / max(
                len(methods) - 1, 1
            )  # equal fractions stay visible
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
        names[method] = f"{n_trials} trials"
        for earlier in methods[:i]:  # e.g. fig2's N200 and N200+IS: reusing 200 of 200 samples reuses nothing
            if all(np.array_equal(records[earlier][k], cols[k], equal_nan=True) for k in cols):
                names[method] += f"; identical to {earlier}, hiding it"
                break
    bottom = min(final_low) if final_low else best - 1.0
    span = max(best - bottom, 1e-6 * max(abs(best), 1.0))
    zoom = (bottom - 0.3 * span, best + 0.08 * span)
    everything = min([*overall_low, zoom[0]])
    ax_final.set_ylim(*zoom)
    ax_all.set_ylim(everything - 0.03 * (best - everything), best + 0.03 * (best - everything))
    ax_all.axhspan(*zoom, color="0.85", zorder=0, linewidth=0)
    for ax, what in (
        (ax_final, "zoomed on the final range"),
        (ax_all, "the whole run (grey: the zoomed range)"),
    ):
        ax.axhline(best, color="black", linewidth=0.9, linestyle=":")
        ax.set(title=f"sampling-average reward, {what}", ylabel="sampling-average reward [unitless]")
    ax_gap.set_yscale("log")
    ax_gap.axhline(2.0, color="grey", linewidth=0.8, linestyle=":")
    ax_gap.set(
        title="optimal modes: gap of the best option mean in the mode (median over trials)",
        ylabel="mode's optimum − best option's reward [unitless, log]",
    )
    notes = [f"not drawn {where}: {', '.join(items)}" for where, items in not_drawn.items() if items]
    if notes:
        text = "median undefined (at most half the trials hold the mode; see the right panel) —\n"
        ax_gap.text(
            0.02,
            0.03,
            text + "\n".join(textwrap.fill(n, 70) for n in notes),
            transform=ax_gap.transAxes,
            fontsize="x-small",
            va="bottom",
            bbox={"facecolor": "white", "edgecolor": "0.7"},
            gid="not-drawn",
        )
    for mode, ax in ax_held.items():
        ax.set_ylim(-0.04, 1.04)
        ax.axhline(0.5, color="grey", linewidth=0.8, linestyle=":")
        ax.set_title(f"mode {mode}: trials holding an option mean in the mode")
        ax.set_ylabel("fraction of trials [0–1]", fontsize="small")
        ax.set_gid(f"held {mode}")
    for gid, ax in (
        ("reward-final", ax_final),
        ("reward-all", ax_all),
        ("gap", ax_gap),
        *((None, a) for a in ax_held.values()),
    ):
        ax.set_xlabel("samples [episodes]")
        ax.tick_params(labelbottom=True)
        ax.title.set_fontsize("medium")
        if gid:
            ax.set_gid(gid)
    legend(
        fig,
        names,
        [
            Line2D([], [], color="black", ls=":", lw=0.9, label=f"best mode's optimum {best:.2f}"),
            Line2D([], [], color="black", ls="-", label="mode +- (bottom panels)"),
            Line2D([], [], color="black", ls="--", label="mode -+ (bottom panels)"),
            Line2D([], [], color="grey", ls=":", lw=0.8, label="gap 2.0 ('found') / half"),
        ],
    )
    return fig


def tetherball_curves(records: Mapping[str, Mapping[str, Array]], n: int, title: str) -> Figure:
    """Tetherball's learning curves against the iteration (``n`` episodes each): the mean reward of its
    episodes and the fraction of them that wind (median, band), and the fraction of trials whose option means
    wind both ways / at least one way where they were simulated. Axes gids ``reward``, ``wound``,
    ``options``."""
    from matplotlib.lines import Line2D

    fig = figure(title, (14, 5.2))
    ax_r, ax_w, ax_o = fig.subplots(1, 3)
    for i, (name, cols) in enumerate(records.items()):
        colour, it = f"C{i % 10}", np.arange(1, cols["samples"].shape[1] + 1)
        band(ax_r, it, cols["mean_reward"], colour, name, linewidth=1.6)
        band(ax_w, it, cols["wound"] / n, colour, name, linewidth=1.6)
        done = np.flatnonzero(np.isfinite(cols["options_left"]).all(axis=0))
        left, right = cols["options_left"][:, done] > 0, cols["options_right"][:, done] > 0
        # "at least one way" wide and pale under "both ways": equal fractions stay visible
        ax_o.plot(it[done], (left | right).mean(0), color=colour, lw=5, alpha=0.3, label=f"{name} any")
        ax_o.plot(it[done], (left & right).mean(0), color=colour, marker="o", ms=3, label=f"{name} both")
    ax_r.axhline(0.0, color="grey", linewidth=0.8, linestyle=":")
    ax_r.set(
        title="mean reward of the iteration's episodes",
        ylabel="reward [m/s if it winds, else rad short of π]",
    )
    ax_w.set(
        title="episodes that wind", ylabel="fraction of the iteration's episodes [0–1]", ylim=(-0.03, 1.03)
    )
    ax_o.set(title="trials whose option means wind", ylabel="fraction of trials [0–1]", ylim=(-0.03, 1.03))
    for gid, ax in (("reward", ax_r), ("wound", ax_w), ("options", ax_o)):
        ax.set(xlabel="iteration [updates]", gid=gid)
        ax.title.set_fontsize("medium")
    keys = [Line2D([], [], color="black", marker="o", ms=3, label="both directions (right)")]
    keys.append(Line2D([], [], color="black", lw=5, alpha=0.3, label="at least one direction (right)"))
    legend(fig, {m: f"{len(c['samples'])} trials" for m, c in records.items()}, keys)
    return fig
