"""Pictures of the tetherball experiments: learning curves, a Fig 7-like top view, Fig 6-like swings.

Matplotlib's object API only (`Figure` on the Agg canvas, no pyplot state). The learning curves follow
`hireps.experiments.plotting`: medians over trials with 25–75% percentile bands (inside the attainable
range by construction: a winding fraction stays in [0, 1]), linear axes, one legend outside the axes,
a title naming the command and its budget. `read_tetherball_curves` reads them back from ``curves.csv``
(``hireps plot DIR``).
"""

from __future__ import annotations

import csv
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch
from numpy.typing import NDArray

from ..tasks.tetherball import Tetherball
from .plotting import BAND, median_band, save_figure

if TYPE_CHECKING:
    from .tetherball import TetherballResult, TetherballSettings

__all__ = [
    "TetherballCurves",
    "draw_tetherball_curves",
    "paddle_paths",
    "plot_swings",
    "plot_tetherball_curves",
    "plot_topview",
    "read_tetherball_curves",
    "tetherball_curves_figure",
    "tetherball_curves_from_results",
    "tetherball_title",
]

Array = NDArray[np.float64]
_COLOURS = {1: "tab:blue", -1: "tab:red"}
_NAMES = {1: "left", -1: "right"}

TetherballCurves = dict[str, dict[str, Array]]
"""Method → column of ``curves.csv`` (``samples``, ``mean_reward``, ``wound``, ``left``, ``right``,
``n_options``, ``options_left``, ``options_right``) → array of shape (n_trials, n_iterations)."""

_COLUMNS = ("samples", "mean_reward", "wound", "left", "right", "n_options", "options_left", "options_right")

REWARD_LABEL = "episode reward [m/s if it winds, else rad short of π]"
"""The tetherball reward: the ball's speed when it winds, otherwise max |θ − θ(0)| − π ∈ [−π, 0)."""


def tetherball_curves_from_results(results: Sequence[TetherballResult]) -> TetherballCurves:
    """Stack the per-iteration records of each method's trials (in trial order)."""
    curves: TetherballCurves = {}
    for name in dict.fromkeys(r.method for r in results):
        rs = sorted((r for r in results if r.method == name), key=lambda r: r.trial)
        curves[name] = {c: np.array([getattr(r, c) for r in rs], dtype=float) for c in _COLUMNS}
    return curves


def read_tetherball_curves(path: Path) -> TetherballCurves:
    """Read the ``curves.csv`` of a tetherball run back into `TetherballCurves`."""
    rows: dict[str, dict[int, list[dict[str, str]]]] = {}
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [
            c for c in ("method", "trial", "iteration", *_COLUMNS) if c not in (reader.fieldnames or [])
        ]
        if missing:
            raise ValueError(f"{path} is not the curves.csv of a tetherball run (no {', '.join(missing)})")
        for row in reader:
            rows.setdefault(row["method"], {}).setdefault(int(row["trial"]), []).append(row)
    curves: TetherballCurves = {}
    for method, trials in rows.items():
        ordered = [sorted(trials[k], key=lambda r: int(r["iteration"])) for k in sorted(trials)]
        if len({len(t) for t in ordered}) != 1:
            raise ValueError(f"{path}: the trials of {method} have different numbers of iterations")
        curves[method] = {c: np.array([[float(r[c]) for r in t] for t in ordered]) for c in _COLUMNS}
    return curves


def tetherball_title(
    command: str, n_trials: int, iterations: int, samples_per_iteration: int, reward_noise: float = 0.0
) -> str:
    """The learning-curve title of ``hireps tetherball`` / ``reproduce fig8|fig9``."""
    noise = f", reward noise σ = {reward_noise:g} m/s" if reward_noise else ""
    figure = {"reproduce fig8": "Fig 8, ", "reproduce fig9": "Fig 9, "}.get(command, "")
    return (
        f"hireps {command} — {figure}tetherball (simulated WAM): {n_trials} "
        f"{'trial' if n_trials == 1 else 'trials'} per method, "
        f"{iterations} iterations of {samples_per_iteration} episodes{noise}"
    )


def draw_tetherball_curves(
    curves: TetherballCurves, path: Path, title: str = "", formats: Sequence[str] = ("png",)
) -> list[Path]:
    """Write `tetherball_curves_figure` as ``path`` with each suffix of ``formats``; returns the files."""
    return save_figure(tetherball_curves_figure(curves, title), path, formats)


def tetherball_curves_figure(curves: TetherballCurves, title: str = "") -> Figure:
    """Three panels against the iteration, one legend below them: the mean reward of the iteration's
    episodes and the fraction of them that wind (median over trials, 25–75% band), and the fraction of
    trials whose option means wind both ways / at least one way (at the iterations where the option means
    were evaluated). The axes carry gids ``reward``, ``wound``, ``options``.
    """
    fig = Figure(figsize=(14, 5.2), layout="constrained")
    ax_r, ax_w, ax_o = fig.subplots(1, 3)
    handles: list[Line2D | Patch] = []
    for i, (name, cols) in enumerate(curves.items()):
        colour = f"C{i % 10}"
        n_trials, n_iterations = cols["samples"].shape
        per_iteration = float(cols["samples"][0, 0])  # samples = iteration × N
        it = np.arange(1, n_iterations + 1)
        for ax, values in ((ax_r, cols["mean_reward"]), (ax_w, cols["wound"] / per_iteration)):
            low, median, high = median_band(values)
            ax.plot(it, median, color=colour, linewidth=1.6, label=name)
            ax.fill_between(it, low, high, color=colour, alpha=0.2, linewidth=0, label=f"{name} band")
        evaluated = np.flatnonzero((cols["options_left"] >= 0).all(axis=0))
        left, right = cols["options_left"][:, evaluated] > 0, cols["options_right"][:, evaluated] > 0
        # "At least one way" wide and pale under "both ways", so that equal fractions stay visible.
        ax_o.plot(it[evaluated], (left | right).mean(0), color=colour, lw=5, alpha=0.3, label=f"{name} any")
        ax_o.plot(it[evaluated], (left & right).mean(0), color=colour, marker="o", ms=3, label=f"{name} both")
        handles.append(Line2D([], [], color=colour, linewidth=2, label=f"{name} ({n_trials} trials)"))
    ax_r.set_title("mean reward of the iteration's episodes", fontsize="medium")
    ax_r.set_ylabel(REWARD_LABEL)
    ax_r.axhline(0.0, color="grey", linewidth=0.8, linestyle=":")
    ax_w.set_title("episodes that wind", fontsize="medium")
    ax_w.set_ylabel("fraction of the iteration's episodes [0–1]")
    ax_o.set_title("trials whose option means wind", fontsize="medium")
    ax_o.set_ylabel("fraction of trials [0–1]")
    for ax in (ax_w, ax_o):
        ax.set_ylim(-0.03, 1.03)
    for ax in (ax_r, ax_w, ax_o):
        ax.set_xlabel("iteration [updates]")
    handles += [
        Line2D([], [], color="black", linewidth=1.6, label="median over trials (left, middle)"),
        Patch(color="black", alpha=0.2, label=f"{BAND[0]:g}–{BAND[1]:g}% of trials (left, middle)"),
        Line2D([], [], color="black", marker="o", ms=3, label="both directions (right)"),
        Line2D([], [], color="black", lw=5, alpha=0.3, label="at least one direction (right)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), fontsize="small")
    if title:
        fig.suptitle(textwrap.fill(title, 150))
    for gid, ax in (("reward", ax_r), ("wound", ax_w), ("options", ax_o)):
        ax.set_gid(gid)
    return fig


def plot_tetherball_curves(
    results: Sequence[TetherballResult],
    settings: TetherballSettings,
    path: Path,
    title: str = "",
    formats: Sequence[str] = ("png",),
) -> list[Path]:
    """`draw_tetherball_curves` of ``results``; ``title`` is the command (``tetherball``, ``reproduce
    fig8``, …), completed by `tetherball_title` with the budget."""
    curves = tetherball_curves_from_results(results)
    n_trials = max((len(c["samples"]) for c in curves.values()), default=0)
    full = (
        tetherball_title(
            title, n_trials, settings.iterations, settings.samples_per_iteration, settings.reward_noise
        )
        if title
        else ""
    )
    return draw_tetherball_curves(curves, path, full, formats)


def plot_topview(
    task: Tetherball, options: Mapping[int, Array], path: Path, formats: Sequence[str] = ("png",)
) -> list[Path]:
    """Top view (Fig 7): pole, pivot, ball at rest, and the ball path of each given option mean."""
    s = task.scene
    fig = Figure(figsize=(6.6, 5.2), layout="constrained")
    ax = fig.subplots()
    if options:
        signs = sorted(options)
        ep = task.simulate(np.array([options[k] for k in signs]), keep_paths=True)
        assert ep.ball_path is not None
        for k, sign in enumerate(signs):
            p = ep.ball_path[k]
            label = f"best {_NAMES[sign]} option ({ep.speed[k]:.2f} m/s)" if ep.wound[k] else "not wound"
            ax.plot(p[:, 0], p[:, 1], color=_COLOURS[sign], lw=1.2, label=label)
    ax.add_patch(Circle(s.pole_xy, s.pole_radius, color="tab:gray", label="pole"))
    ax.plot(*s.pivot[:2], "k+", ms=12, label="pivot (string's top)")
    rest = (float(s.ball_rest[0]), float(s.ball_rest[1]))
    ax.add_patch(Circle(rest, s.ball_radius, fill=False, color="orange", label="ball at rest"))
    ax.plot(0, 0, "ks", ms=9, label="robot base")
    ax.set(xlabel="x [m] (robot → pole)", ylabel="y [m] (left +)", aspect="equal")
    fig.suptitle("tetherball, top view (Fig 7): ball paths of the fastest winding option means", fontsize=9)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right center", fontsize=7)
    return save_figure(fig, path, formats)


def paddle_paths(task: Tetherball, actions: Array) -> Array:
    """Paddle centre per simulation step (n, episode_steps, 3), from the simulated joint angles."""
    states = task.rollout(task.controls(actions))
    model, data = task.model, mujoco.MjData(task.model)
    site = model.site("paddle_centre").id
    out = np.empty((states.shape[0], states.shape[1], 3))
    for i in range(states.shape[0]):
        for k in range(states.shape[1]):
            data.qpos[:] = states[i, k, 1 : 1 + model.nq]
            mujoco.mj_kinematics(model, data)
            out[i, k] = data.site_xpos[site]
    return out


def plot_swings(
    task: Tetherball, options: Mapping[int, Array], path: Path, formats: Sequence[str] = ("png",)
) -> list[Path]:
    """The two swings (Fig 6): paddle and ball paths of the given option means in three projections."""
    fig = Figure(figsize=(12, 4.6), layout="constrained")
    axes = fig.subplots(1, 3)
    projections = [
        (0, 1, "x", "y", "from above"),
        (0, 2, "x", "z", "from the side"),
        (1, 2, "y", "z", "from behind"),
    ]
    if options:
        signs = sorted(options)
        actions = np.array([options[k] for k in signs])
        paddle = paddle_paths(task, actions)
        ball = task.simulate(actions, keep_paths=True).ball_path
        assert ball is not None
        for ax, (i, j, a, b, name) in zip(axes, projections, strict=True):
            for k, sign in enumerate(signs):
                c = _COLOURS[sign]
                ax.plot(paddle[k, :, i], paddle[k, :, j], color=c, lw=1.5, label=f"paddle, {_NAMES[sign]}")
                ax.plot(ball[k, :, i], ball[k, :, j], color=c, lw=0.7, ls="--", label=f"ball, {_NAMES[sign]}")
            ax.set(xlabel=f"{a} [m]", ylabel=f"{b} [m]", aspect="equal", title=name)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    fig.suptitle("tetherball swings (Fig 6): paddle and ball paths of the fastest winding option means")
    return save_figure(fig, path, formats)
