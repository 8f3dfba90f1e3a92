"""Figures with matplotlib's object API (a `Figure`, no pyplot state), drawn from a run's files.

What every figure keeps to (the "honest figures"): lines are medians over trials and bands the 25–75%
percentiles (`BAND`), which never leave the attainable range; every listed method is drawn in every panel,
once in a legend outside the axes, and a statistic undefined for a method is named on the panel, not
dropped; a picture with nothing to show says so (`nothing`); linear axes show the final values, log axes
only positive quantities spanning decades; titles name the command and its budget, axes their unit.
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

__all__ = ["BAND", "GAP_FLOOR", "MODE_COLOURS", "band", "curves_figure", "figure", "median_band", "nothing"]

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

    each = enumerate(methods.items())
    handles: list[Any] = [Line2D([], [], color=f"C{i % 10}", lw=2, label=f"{m} ({t})") for i, (m, t) in each]
    handles += [Line2D([], [], color="black", lw=1.6, label="median over trials")]
    handles += [Patch(color="black", alpha=0.2, label=f"{BAND[0]:g}–{BAND[1]:g}% of trials"), *keys]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), ncol), fontsize="small")


def nothing(ax: Axes, text: str) -> None:
    """Say on the axes that there is nothing to draw (no empty, unlabelled axes)."""
    kw: dict[str, Any] = {"ha": "center", "va": "center", "transform": ax.transAxes, "gid": "nothing"}
    ax.text(0.5, 0.5, textwrap.fill(text, 50), **kw)
    ax.set_axis_off()


def curves_figure(records: Mapping[str, Mapping[str, Array]], optima: Mapping[str, float], title: str) -> Any:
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
    ax_all, ax_gap = (fig.add_subplot(cell, sharex=ax_final) for cell in (grid[0:2, 1], grid[2:4, 0]))
    ax_held = {mode: fig.add_subplot(grid[2 + k, 1], sharex=ax_final) for k, mode in enumerate(("+-", "-+"))}
    final_low, overall_low, names = [], [], {}
    not_drawn: dict[str, list[str]] = {"everywhere": [], "at the end": []}
    for i, (method, cols) in enumerate(records.items()):
        colour, x, n_trials = f"C{i % 10}", cols["samples"][0], len(cols["mean_reward"])
        for ax in (ax_final, ax_all):
            low = band(ax, x, cols["mean_reward"], colour, method, linewidth=1.6)
        final_low.append(float(min(low[-1], np.median(cols["mean_reward"][:, -1]))))
        overall_low.append(float(np.min(low)))
        width = 1.2 + 2.4 * (len(methods) - 1 - i) / max(len(methods) - 1, 1)  # equal fractions stay visible
        for mode, style in OPTIMAL_MODES:
            gap = optima[mode] - cols[f"best_{mode}"]
            held, label = ~np.isnan(gap), f"{method} {mode}"
            median = np.median(np.where(held, gap, np.inf), axis=0)
            drawn = np.where(np.isfinite(median), np.maximum(median, GAP_FLOOR), np.nan)
            ax_gap.plot(x, drawn, color=colour, linestyle=style, linewidth=1.4, label=label)
            if not np.isfinite(median[-1]):
                not_drawn["at the end" if np.isfinite(median).any() else "everywhere"].append(label)
            fraction = held.sum(axis=0) / n_trials
            steps: dict[str, Any] = {"linestyle": style, "alpha": 0.85, "drawstyle": "steps-post"}
            ax_held[mode].plot(x, fraction, color=colour, linewidth=width, label=label, **steps)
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
    whole = "the whole run (grey: the zoomed range)"
    for ax, what in ((ax_final, "zoomed on the final range"), (ax_all, whole)):
        ax.axhline(best, color="black", linewidth=0.9, linestyle=":")
        ax.set(title=f"sampling-average reward, {what}", ylabel="sampling-average reward [unitless]")
    ax_gap.set_yscale("log")
    ax_gap.axhline(2.0, color="grey", linewidth=0.8, linestyle=":")
    ax_gap.set(title="optimal modes: gap of the best option mean in the mode (median over trials)")
    ax_gap.set(ylabel="mode's optimum − best option's reward [unitless, log]")
    notes = [f"not drawn {where}: {', '.join(items)}" for where, items in not_drawn.items() if items]
    if notes:
        text = "median undefined (at most half the trials hold the mode; see the right panel) —\n"
        text += "\n".join(textwrap.fill(n, 70) for n in notes)
        box = {"facecolor": "white", "edgecolor": "0.7"}
        kw: dict[str, Any] = {"fontsize": "x-small", "va": "bottom", "bbox": box, "gid": "not-drawn"}
        ax_gap.text(0.02, 0.03, text, transform=ax_gap.transAxes, **kw)
    for mode, ax in ax_held.items():
        ax.set_ylim(-0.04, 1.04)
        ax.axhline(0.5, color="grey", linewidth=0.8, linestyle=":")
        ax.set_title(f"mode {mode}: trials holding an option mean in the mode")
        ax.set_ylabel("fraction of trials [0–1]", fontsize="small")
    gids = ("reward-final", "reward-all", "gap", "held +-", "held -+")
    for gid, ax in zip(gids, (ax_final, ax_all, ax_gap, *ax_held.values()), strict=True):
        ax.set(xlabel="samples [episodes]", gid=gid)
        ax.tick_params(labelbottom=True)
        ax.title.set_fontsize("medium")
    keys = [Line2D([], [], color="black", ls=":", lw=0.9, label=f"best mode's optimum {best:.2f}")]
    keys += [Line2D([], [], color="black", ls=s, label=f"mode {m} (bottom panels)") for m, s in OPTIMAL_MODES]
    keys += [Line2D([], [], color="grey", ls=":", lw=0.8, label="gap 2.0 ('found') / half")]
    legend(fig, names, keys)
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
    ax_r.set_title("mean reward of the iteration's episodes")
    ax_r.set(ylabel="reward [m/s if it winds, else rad short of π]")
    ax_w.set_title("episodes that wind")
    ax_w.set(ylabel="fraction of the iteration's episodes [0–1]", ylim=(-0.03, 1.03))
    ax_o.set(title="trials whose option means wind", ylabel="fraction of trials [0–1]", ylim=(-0.03, 1.03))
    for gid, ax in (("reward", ax_r), ("wound", ax_w), ("options", ax_o)):
        ax.set(xlabel="iteration [updates]", gid=gid)
        ax.title.set_fontsize("medium")
    keys = [Line2D([], [], color="black", marker="o", ms=3, label="both directions (right)")]
    keys.append(Line2D([], [], color="black", lw=5, alpha=0.3, label="at least one direction (right)"))
    legend(fig, {m: f"{len(c['samples'])} trials" for m, c in records.items()}, keys)
    return fig
