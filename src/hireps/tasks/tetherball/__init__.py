"""Robot tetherball in MuJoCo (Section III-C of the paper): `Tetherball`, its scene and demonstration.

Importing it without a display (no ``DISPLAY``) and without a ``MUJOCO_GL`` choice selects MuJoCo's EGL
backend for offscreen rendering (`hireps.tasks.tetherball.drawings`): the default, GLFW, cannot open a
context there. It must happen before MuJoCo is first imported; simulation does not use it.
"""

import hashlib
import json
import os
from dataclasses import asdict
from typing import Any

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

from .demonstration import Demonstration, load_demonstration, synthesise
from .model import Scene, scene_xml
from .task import FAILURE_REWARD, Episodes, Tetherball, winding

# Scene fields added after run directories began recording the scene, with the value those runs simulated: a
# field at that value is left out of the record, so that runs written before it existed still resume.
_LATER_FIELDS: dict[str, object] = {"fuse_static": False, "actuators": "servos", "explicit_weights": False}


def physics_record() -> dict[str, Any]:
    """The model this hireps simulates, as a run's ``config.json`` records it: every field of the default
    `Scene` (but the `_LATER_FIELDS` at their original value), the SHA-256 of its MJCF (the robot's masses,
    gains and torque limits are in it) and MuJoCo's version; JSON-normalised (tuples as lists)."""
    import mujoco

    scene = Scene()
    fields = {k: v for k, v in asdict(scene).items() if not (k in _LATER_FIELDS and v == _LATER_FIELDS[k])}
    record = {"scene": fields, "mjcf_sha256": hashlib.sha256(scene_xml(scene).encode()).hexdigest()}
    return dict(json.loads(json.dumps({**record, "mujoco": mujoco.__version__})))


__all__ = [
    "FAILURE_REWARD",
    "Demonstration",
    "Episodes",
    "Scene",
    "Tetherball",
    "load_demonstration",
    "physics_record",
    "scene_xml",
    "synthesise",
    "winding",
]
