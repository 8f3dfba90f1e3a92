"""PNG figures with matplotlib's object API (a `Figure` rendered by the Agg canvas: no pyplot state)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from ..tasks.viapoint import ViaPoint
from .results import Curves

__all__ = ["MODE_COLOURS", "plot_curves", "plot_trajectories"]

MODE_COLOURS: dict[str, str] = {"+-": "tab:purple", "-+": "tab:blue", "++": "tab:orange", "--": "tab:green"}


def _save(fig: Figure, path: Path) -> None:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100)


def plot_curves(curves: Curves, optima: Mapping[str, float], path: Path, title: str = "") -> None:
    """Learning curves: sampling-average reward (mean ± std over trials) and, for the two optimal modes,
    the median gap between the best option mean in the mode and the exact optimum.

    Parameters
    ----------
    curves : Curves
        Method → column → (n_trials, n_iterations).
    optima : mapping
        Mode label → exact optimum reward.
    path : Path
        PNG file to write.
    """
    fig = Figure(figsize=(11, 4), layout="constrained")
    ax_reward, ax_gap = fig.subplots(1, 2)
    for i, (method, cols) in enumerate(curves.items()):
        colour = f"C{i % 10}"
        x = cols["samples"][0]
        mean, std = cols["mean_reward"].mean(0), cols["mean_reward"].std(0)
        ax_reward.plot(x, mean, color=colour, label=method)
        ax_reward.fill_between(x, mean - std, mean + std, color=colour, alpha=0.2, linewidth=0)
        for mode, style in (("+-", "-"), ("-+", "--")):
            gap = optima[mode] - cols[f"best_{mode}"]
            # A trial without an option in the mode counts as an infinite gap; the median ignores nothing.
            median = np.median(np.where(np.isnan(gap), np.inf, gap), axis=0)
            ax_gap.plot(x, np.maximum(median, 1e-3), color=colour, linestyle=style, label=f"{method} {mode}")
    ax_reward.set_yscale("symlog", linthresh=100.0)
    ax_reward.set_xlabel("samples")
    ax_reward.set_ylabel("sampling-average reward")
    ax_reward.legend(fontsize="small")
    ax_gap.set_yscale("log")
    ax_gap.axhline(2.0, color="grey", linewidth=0.8, linestyle=":")
    ax_gap.set_xlabel("samples")
    ax_gap.set_ylabel("optimum − best option reward (median)")
    ax_gap.legend(fontsize="x-small", ncol=2)
    if title:
        fig.suptitle(title)
    _save(fig, path)


def plot_trajectories(
    task: ViaPoint, means: NDArray[np.float64], priors: NDArray[np.float64], path: Path, title: str = ""
) -> None:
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
    fig = Figure(figsize=(6, 4), layout="constrained")
    ax = fig.subplots()
    t = task.times
    for label, opt in task.mode_optima().items():
        ax.plot(t, task.rollout(opt.weights)[0][0], color=MODE_COLOURS[label], linestyle="--", linewidth=1)
    positions, _ = task.rollout(means)
    modes = task.mode_of(means)
    seen: set[str] = set()
    for x, mode, prior in zip(positions, modes, priors, strict=True):
        legend = None if mode in seen else f"mode {mode}"
        seen.add(mode)
        ax.plot(t, x, color=MODE_COLOURS[str(mode)], linewidth=1 + 3 * float(prior), label=legend)
    for time, choices in zip(task.via_times, task.via_choices, strict=True):
        ax.plot([time] * len(set(choices)), sorted(set(choices)), "o", color="red", fillstyle="none", ms=9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x")
    ax.legend(fontsize="small", title="options (solid), optima (dashed)", title_fontsize="small")
    ax.set_xlim(t[0], t[-1])
    if title:
        ax.set_title(title)
    _save(fig, path)
