"""The experiments: each a frozen settings dataclass (`spec.Experiment`) over one engine (`engine`: the trial
loop, checkpoints, seeds, parallel trials) and one results layer (`results`: the run directory, its files,
the table and the figures). The commands of ``hireps`` are `hireps.cli.SPECS`."""

from .engine import Job, Outcome, ProgressBar, run_trial, run_trials, streams
from .methods import CONFIGS, MethodConfig, get_config
from .spec import Experiment

__all__ = [
    "CONFIGS",
    "Experiment",
    "Job",
    "MethodConfig",
    "Outcome",
    "ProgressBar",
    "get_config",
    "run_trial",
    "run_trials",
    "streams",
]
