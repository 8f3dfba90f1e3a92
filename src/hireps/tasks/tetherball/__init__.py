"""Robot tetherball in MuJoCo (Section III-C of the paper): `Tetherball`, its scene and demonstration."""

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
