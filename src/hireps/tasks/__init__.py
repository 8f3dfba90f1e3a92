"""Tasks: black-box reward functions of DMP parameters, vectorised over samples.

Tetherball lives in `hireps.tasks.tetherball` (imported on its own: it loads MuJoCo).
"""

from .contextual_viapoint import ContextualViaPoint
from .objective import Objective, Task, make_objective
from .viapoint import MODES, ModeOptimum, ViaPoint

__all__ = ["MODES", "ContextualViaPoint", "ModeOptimum", "Objective", "Task", "ViaPoint", "make_objective"]
