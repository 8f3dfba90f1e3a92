"""Tasks: black-box reward functions of DMP parameters, vectorised over samples."""

from .objective import Objective, Task, make_objective
from .viapoint import MODES, ModeOptimum, ViaPoint

__all__ = ["MODES", "ModeOptimum", "Objective", "Task", "ViaPoint", "make_objective"]
