"""Offscreen pictures of a tetherball episode (MuJoCo's `mujoco.Renderer`).

Rendering needs an OpenGL backend; without a display MuJoCo can use EGL (Mesa's software EGL works),
``MUJOCO_GL=egl``, which `hireps.tasks.tetherball` selects when there is no display and no choice was made.
Where no backend can be made, `renderer_or_reason` says why.

The episode is stepped with ``mj_step`` on the controls of `Tetherball.controls` (mapped to the model's
actuators by `actuator_controls`), from the task's initial state: the trajectory `Tetherball.simulate`
computes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .model import actuator_controls

if TYPE_CHECKING:
    from .task import Tetherball

__all__ = ["CAMERA", "episode_frames", "renderer_or_reason"]

Array = NDArray[np.float64]
Image = NDArray[np.uint8]

CAMERA = {"lookat": (0.9, 0.0, 1.0), "distance": 3.0, "azimuth": 90.0, "elevation": -50.0}
"""Free camera: in front of the robot and above it, looking down at 50°: both winding directions in view."""

_STATE_KIND = "mjSTATE_FULLPHYSICS"


def renderer_or_reason(task: Tetherball, height: int = 360, width: int = 480) -> tuple[object | None, str]:
    """(a `mujoco.Renderer`, "") or (None, why none could be made)."""
    import mujoco

    try:
        return mujoco.Renderer(task.model, height, width), ""
    except Exception as exc:  # any GL failure means: no pictures, and say why
        return (
            None,
            f"no OpenGL backend for MuJoCo's renderer ({type(exc).__name__}: {exc}); try MUJOCO_GL=egl",
        )


def episode_frames(task: Tetherball, action: Array, times: Sequence[float], renderer: object) -> list[Image]:
    """Rendered frames of one episode of ``action`` at the given times [s] (clipped to the episode)."""
    import mujoco

    model = task.model
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, task.initial_state, getattr(mujoco.mjtState, _STATE_KIND))
    mujoco.mj_forward(model, data)
    controls = actuator_controls(task.scene, task.controls(np.asarray(action, dtype=float)[None])[0])
    wanted = sorted({min(task.episode_steps, max(0, round(t / task.dt))) for t in times})
    camera = mujoco.MjvCamera()
    camera.lookat[:] = CAMERA["lookat"]
    camera.distance, camera.azimuth, camera.elevation = (
        CAMERA["distance"],
        CAMERA["azimuth"],
        CAMERA["elevation"],
    )
    frames: list[Image] = []
    step = 0
    for k in wanted:
        while step < k:
            data.ctrl[:] = controls[step]
            mujoco.mj_step(model, data)
            step += 1
        renderer.update_scene(data, camera)  # type: ignore[attr-defined]
        frames.append(np.asarray(renderer.render(), dtype=np.uint8).copy())  # type: ignore[attr-defined]
    return frames
