"""Pictures of tetherball episodes: a top view (the paper's Fig 7), the swings (Fig 6), a filmstrip and a GIF
(Fig 4), of given actions (e.g. the fastest winding option mean per direction).

Matplotlib's object API (a `Figure`, no pyplot state). The top view always shows the whole scene, and a
picture with no action to show says so on it. The filmstrip and GIF are rendered offscreen
(`hireps.tasks.tetherball.render`); where no OpenGL backend exists they return the renderer's reason.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import NDArray

from .render import episode_frames, renderer_or_reason

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .task import Tetherball

__all__ = ["filmstrip", "paddle_paths", "swings", "topview", "write_animation"]

Array = NDArray[np.float64]
COLOURS = {1: "tab:blue", -1: "tab:red"}
NAMES = {1: "left", -1: "right"}
NOTHING = "no option mean winds: no path to draw"


def _figure(size: tuple[float, float], title: str, dpi: int = 100) -> Figure:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained", dpi=dpi)
    fig.suptitle(title, fontsize=9)
    return fig


def _nothing(ax: object, text: str = NOTHING) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, gid="nothing")  # type: ignore[attr-defined]


def topview(task: Tetherball, options: Mapping[int, Array]) -> Figure:
    """Top view: the pole, the pivot, the ball at rest, the robot's base and the ball path of each given
    action (``options``: direction +1 / −1 → action), on axes that hold the whole reach of the string."""
    from matplotlib.patches import Circle

    s = task.scene
    fig = _figure((6.6, 5.2), "tetherball, top view (Fig 7): ball paths of the fastest winding option means")
    ax = fig.subplots()
    signs = sorted(options)
    if signs:
        ep = task.simulate(np.array([options[k] for k in signs]), keep_paths=True)
        assert ep.ball_path is not None
        for k, sign in enumerate(signs):
            label = f"best {NAMES[sign]} option ({ep.speed[k]:.2f} m/s)" if ep.wound[k] else "not wound"
            ax.plot(ep.ball_path[k][:, 0], ep.ball_path[k][:, 1], color=COLOURS[sign], lw=1.2, label=label)
    else:
        _nothing(ax)
    ax.add_patch(Circle(s.pole_xy, s.pole_radius, color="tab:gray", label="pole"))
    ax.plot(*s.pivot[:2], "k+", ms=12, label="pivot (string's top)")
    ax.add_patch(
        Circle(
            (s.ball_rest[0], s.ball_rest[1]), s.ball_radius, fill=False, color="orange", label="ball at rest"
        )
    )
    ax.plot(0, 0, "ks", ms=9, label="robot base")
    reach = s.string_length + 0.2
    ax.set(xlim=(min(-0.3, s.pivot[0] - reach), s.pivot[0] + reach), ylim=(-reach, reach), aspect="equal")
    ax.set(xlabel="x [m] (robot → pole)", ylabel="y [m] (left +)")
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right center", fontsize=7)
    return fig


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


def swings(task: Tetherball, options: Mapping[int, Array]) -> Figure:
    """The swings (Fig 6): paddle and ball paths of the given actions in three projections."""
    title = "tetherball swings (Fig 6): paddle and ball paths of the fastest winding option means"
    signs = sorted(options)
    if not signs:
        fig = _figure((6, 2.5), title)
        ax = fig.subplots()
        _nothing(ax)
        ax.set_axis_off()
        return fig
    fig = _figure((12, 4.6), title)
    actions = np.array([options[k] for k in signs])
    paddle, ball = paddle_paths(task, actions), task.simulate(actions, keep_paths=True).ball_path
    assert ball is not None
    views = [
        (0, 1, "x", "y", "from above"),
        (0, 2, "x", "z", "from the side"),
        (1, 2, "y", "z", "from behind"),
    ]
    axes = fig.subplots(1, 3)
    for ax, (i, j, a, b, name) in zip(axes, views, strict=True):
        for k, sign in enumerate(signs):
            c, side = COLOURS[sign], NAMES[sign]
            ax.plot(paddle[k, :, i], paddle[k, :, j], color=c, lw=1.5, label=f"paddle, {side}")
            ax.plot(ball[k, :, i], ball[k, :, j], color=c, lw=0.7, ls="--", label=f"ball, {side}")
        ax.set(xlabel=f"{a} [m]", ylabel=f"{b} [m]", aspect="equal", title=name)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    return fig


def _moments(task: Tetherball, action: Array, n: int) -> list[float]:
    """``n`` times from the start to a little after the ball has got half round the pole (or the end)."""
    ep = task.simulate(np.asarray(action, dtype=float)[None], keep_paths=True)
    end = task.episode_duration
    if ep.wound[0] and ep.ball_path is not None:
        p, pole = ep.ball_path[0], np.asarray(task.scene.pole_xy)
        theta = np.unwrap(np.arctan2(p[:, 1] - pole[1], p[:, 0] - pole[0]))
        end = min(end, float(np.argmax(np.abs(theta - theta[0]) >= np.pi) * task.dt) + 0.3)
    return [float(t) for t in np.linspace(0.0, end, n)]


def filmstrip(task: Tetherball, actions: Mapping[str, Array], frames: int = 8) -> Figure | str:
    """One row of ``frames`` pictures per labelled action, from the start through the swing-in hit, the
    wait and the second hit to the ball winding; or why it cannot be rendered."""
    renderer, reason = renderer_or_reason(task, 240, 320)
    if renderer is None:
        return reason
    title = "tetherball: swing-in hit, wait, hit, winding (camera in front of the robot)"
    fig = _figure((2.2 * frames, 1.9 * len(actions) + 0.4), title, dpi=90)
    axes = np.atleast_2d(fig.subplots(len(actions), frames))
    for r, (label, action) in enumerate(actions.items()):
        times = _moments(task, action, frames)
        for c, (t, image) in enumerate(
            zip(times, episode_frames(task, action, times, renderer), strict=True)
        ):
            ax = axes[r, c]
            ax.imshow(image)
            ax.set(xticks=[], yticks=[])
            ax.set_title(f"{t:.2f} s", fontsize="small")
            if c == 0:
                ax.set_ylabel(label, fontsize="small")
    renderer.close()  # type: ignore[attr-defined]
    return fig


def write_animation(task: Tetherball, action: Array, path: Path, fps: int = 15) -> str:
    """A GIF of one episode, from the start to a little after the winding, at ``fps`` frames per second of
    simulated time (Pillow, which matplotlib needs anyway); "" or why nothing was written."""
    renderer, reason = renderer_or_reason(task, 240, 320)
    if renderer is None:
        return reason
    from PIL import Image

    times = np.arange(0.0, _moments(task, action, 2)[-1] + 1e-9, 1.0 / fps)
    images = [Image.fromarray(f) for f in episode_frames(task, action, list(times), renderer)]
    renderer.close()  # type: ignore[attr-defined]
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return ""
