"""Experiments on the via-point task: configurations, parallel trials, results files and figures."""

from .methods import CONFIGS, MethodConfig, get_config
from .results import FOUND_WITHIN, Curves, curves_from_results, read_curves, summarise
from .runner import ProgressBar, RunSettings, TrialJob, TrialResult, run_trial, run_trials

__all__ = [
    "CONFIGS",
    "FOUND_WITHIN",
    "Curves",
    "MethodConfig",
    "ProgressBar",
    "RunSettings",
    "TrialJob",
    "TrialResult",
    "curves_from_results",
    "get_config",
    "read_curves",
    "run_trial",
    "run_trials",
    "summarise",
]
