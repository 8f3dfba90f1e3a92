"""Pictures of the robot (the paper's Fig 4 and Fig 6): a filmstrip PNG and a short GIF per episode.

Frames come from `hireps.tasks.tetherball.render`; where no OpenGL backend exists the writers return the
renderer's reason and the commands print it in one line instead of the pictures.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..tasks.tetherball import Tetherball
from ..tasks.tetherball.render import episode_frames, renderer_or_reason

__all__ = ["write_animation", "write_filmstrip"]

Array = NDArray[np.float64]
Image = NDArray[np.uint8]


def _winding_time(task: Tetherball, action: Array) -> float | None:
    """When the ball has got half round the pole (None: it does not)."""
    ep = task.simulate(np.asarray(action, dtype=float)[None], keep_paths=True)
    if not ep.wound[0] or ep.ball_path is None:
        return None
    p = ep.ball_path[0]
    pole = np.asarray(task.scene.pole_xy)
    theta = np.unwrap(np.arctan2(p[:, 1] - pole[1], p[:, 0] - pole[0]))
    return float(np.argmax(np.abs(theta - theta[0]) >= np.pi) * task.dt)


def _moments(task: Tetherball, action: Array, n: int) -> list[float]:
    """``n`` times from the start to a little after the winding (or the episode's end)."""
    wound = _winding_time(task, action)
    end = task.episode_duration if wound is None else min(task.episode_duration, wound + 0.3)
    return [float(t) for t in np.linspace(0.0, end, n)]


def write_filmstrip(task: Tetherball, actions: Mapping[str, Array], path: Path, frames: int = 8) -> str:
    """One row of ``frames`` pictures per labelled action (e.g. the best left and the best right option),
    from the start through the swing-in hit, the wait and the second hit to the ball winding. Returns ""
    or why nothing was written."""
    renderer, reason = renderer_or_reason(task, 240, 320)
    if renderer is None:
        return reason
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = list(actions.items())
    fig = Figure(figsize=(2.2 * frames, 1.9 * len(rows) + 0.4), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(rows), frames))
    for r, (label, action) in enumerate(rows):
        times = _moments(task, action, frames)
        for c, (t, image) in enumerate(
            zip(times, episode_frames(task, action, times, renderer), strict=True)
        ):
            ax = axes[r, c]
            ax.imshow(image)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{t:.2f} s", fontsize="small")
            if c == 0:
                ax.set_ylabel(label, fontsize="small")
    fig.suptitle("tetherball: swing-in hit, wait, hit, winding (camera in front of the robot)")
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=90)
    renderer.close()  # type: ignore[attr-defined]
    return ""


def write_animation(task: Tetherball, action: Array, path: Path, fps: int = 15) -> str:
    """A GIF of one episode, from the start to a little after the winding, at ``fps`` frames per second of
    simulated time (Pillow, which matplotlib needs anyway). Returns "" or why nothing was written."""
    renderer, reason = renderer_or_reason(task, 240, 320)
    if renderer is None:
        return reason
    from PIL import Image as PILImage

    end = _moments(task, action, 2)[-1]
    times = np.arange(0.0, end + 1e-9, 1.0 / fps)
    images = [PILImage.fromarray(f) for f in episode_frames(task, action, list(times), renderer)]
    renderer.close()  # type: ignore[attr-defined]
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return ""
