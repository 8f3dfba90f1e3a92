"""Robot tetherball in MuJoCo (Section III-C of the paper): `Tetherball`, its scene and demonstration.

Importing it without a display (no ``DISPLAY``) and without a ``MUJOCO_GL`` choice selects MuJoCo's EGL
backend for offscreen rendering (`hireps.tasks.tetherball.drawings`): the default, GLFW, cannot open a
context there. It must happen before MuJoCo is first imported; simulation does not use it.
"""

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

from .demonstration import Demonstration, load_demonstration, synthesise
from .model import Scene, scene_xml
from .task import FAILURE_REWARD, Episodes, Tetherball, winding

__all__ = [
    "FAILURE_REWARD",
    "Demonstration",
    "Episodes",
    "Scene",
    "Tetherball",
    "load_demonstration",
    "scene_xml",
    "synthesise",
    "winding",
]
