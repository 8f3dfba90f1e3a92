"""hireps: Hierarchical Relative Entropy Policy Search for versatile motor skills."""

from .distributions import GaussianGating, HierarchicalPolicy, LinearGaussian
from .hireps import ConstraintWarning, HiREPS, UpdateInfo
from .io import load, save
from .reps import REPS
from .versatile import VersatileHiREPS, VersatileInfo

__all__ = [
    "REPS",
    "ConstraintWarning",
    "GaussianGating",
    "HiREPS",
    "HierarchicalPolicy",
    "LinearGaussian",
    "UpdateInfo",
    "VersatileHiREPS",
    "VersatileInfo",
    "load",
    "save",
]
__version__ = "0.1.0"
