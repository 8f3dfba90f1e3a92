"""The experiments: method configurations, the one trial engine (`run_trials` for every experiment's
settings: `RunSettings`, `TetherballSettings`, `DegenerationSettings`, `ContextualSettings`), results
files, tables and figures."""

from .engine import Job, ProgressBar, run_trial, run_trials
from .methods import CONFIGS, MethodConfig, get_config
from .results import FOUND_WITHIN, Curves, curves_from_results, read_curves, summarise
from .runner import RunSettings, TrialJob, TrialResult

__all__ = [
    "CONFIGS",
    "FOUND_WITHIN",
    "Curves",
    "Job",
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
