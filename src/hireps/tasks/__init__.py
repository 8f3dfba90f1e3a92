"""Tasks: black-box reward functions of DMP parameters, vectorised over samples."""

from .viapoint import MODES, ModeOptimum, ViaPoint

__all__ = ["MODES", "ModeOptimum", "ViaPoint"]
