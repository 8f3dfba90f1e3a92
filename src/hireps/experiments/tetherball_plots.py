"""Pictures of the tetherball experiments: learning curves, a Fig 7-like top view, Fig 6-like swings."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mujoco
import numpy as np
from numpy.typing import NDArray

from ..tasks.tetherball import Tetherball

if TYPE_CHECKING:
    from .tetherball import TetherballResult, TetherballSettings

__all__ = ["paddle_paths", "plot_swings", "plot_tetherball_curves", "plot_topview"]

Array = NDArray[np.float64]
_COLOURS = {1: "tab:blue", -1: "tab:red"}
_NAMES = {1: "left", -1: "right"}


def plot_tetherball_curves(
    results: Sequence[TetherballResult], settings: TetherballSettings, path: Path, title: str = ""
) -> None:
    """Mean ± std over trials of the sampling-average reward and of the fraction of winding episodes."""
    fig, (ax_r, ax_w) = plt.subplots(1, 2, figsize=(10, 3.8))
    for name in dict.fromkeys(r.method for r in results):
        rs = [r for r in results if r.method == name]
        it = np.arange(1, len(rs[0].samples) + 1)
        for ax, values in (
            (ax_r, np.array([r.mean_reward for r in rs])),
            (ax_w, np.array([r.wound for r in rs]) / settings.samples_per_iteration),
        ):
            mean, std = values.mean(axis=0), values.std(axis=0)
            (line,) = ax.plot(it, mean, label=f"{name} ({len(rs)} trials)")
            ax.fill_between(it, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    ax_r.set(xlabel="iteration", ylabel="mean reward of the iteration's episodes", title=title)
    ax_w.set(xlabel="iteration", ylabel="fraction of episodes that wind", ylim=(0, 1))
    ax_r.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_topview(task: Tetherball, options: Mapping[int, Array], path: Path) -> None:
    """Top view (Fig 7): pole, pivot, ball at rest, and the ball path of each given option mean."""
    s = task.scene
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    if options:
        signs = sorted(options)
        ep = task.simulate(np.array([options[k] for k in signs]), keep_paths=True)
        assert ep.ball_path is not None
        for k, sign in enumerate(signs):
            p = ep.ball_path[k]
            label = f"best {_NAMES[sign]} option ({ep.speed[k]:.2f} m/s)" if ep.wound[k] else "not wound"
            ax.plot(p[:, 0], p[:, 1], color=_COLOURS[sign], lw=1.2, label=label)
    ax.add_patch(plt.Circle(s.pole_xy, s.pole_radius, color="tab:gray", label="pole"))
    ax.plot(*s.pivot[:2], "k+", ms=12, label="pivot (string's top)")
    rest = (float(s.ball_rest[0]), float(s.ball_rest[1]))
    ax.add_patch(plt.Circle(rest, s.ball_radius, fill=False, color="orange", label="ball at rest"))
    ax.plot(0, 0, "ks", ms=9, label="robot base")
    ax.set(xlabel="x [m] (robot → pole)", ylabel="y [m] (left +)", aspect="equal", title="top view")
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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


def plot_swings(task: Tetherball, options: Mapping[int, Array], path: Path) -> None:
    """The two swings (Fig 6): paddle and ball paths of the given option means in three projections."""
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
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
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
