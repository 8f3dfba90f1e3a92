"""Baseline optimisers with the ask/tell interface of `hireps.HiREPS`."""

from .cma import CMAES, CMAInfo

__all__ = ["CMAES", "CMAInfo"]
