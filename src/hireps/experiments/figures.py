"""The paper's via-point experiments (Fig 2, 3, 5) and the ``hireps viapoint`` main job, as data.

Each function returns the method configurations and run settings of one experiment; `hireps.cli` runs them
with `run_trials` and writes the results.
"""

from __future__ import annotations

from collections.abc import Sequence

from .methods import MethodConfig, get_config
from .runner import RunSettings

__all__ = ["fig2_experiment", "fig3_experiment", "kappa_label"]


def kappa_label(kappa: float | None) -> str:
    """Method name of a κ setting: ``kappa=1.0``, ``kappa=none``."""
    return "kappa=none" if kappa is None else f"kappa={kappa:g}"


def fig3_experiment(
    kappas: Sequence[float | None], method: str, baseline: str, extra: Sequence[str] = ()
) -> list[MethodConfig]:
    """Fig 3: HiREPS with each entropy bound κ (None: no bound) and REPS, and optionally other methods.

    Parameters
    ----------
    kappas : sequence of float or None
    method, baseline : str
        Names of the HiREPS and REPS configurations (`hireps.experiments.methods.CONFIGS`).
    extra : sequence of str
        Further configurations run beside them (e.g. ``versatile``, which has no κ).
    """
    base = get_config(method)
    configs = [base.with_params(name=kappa_label(k), kappa=k) for k in kappas]
    return [*configs, get_config(baseline).with_params(name="reps"), *(get_config(n) for n in extra)]


def fig2_experiment(
    sizes: Sequence[int], keep_samples: int, total_samples: int, method: str, init_std: float
) -> list[tuple[MethodConfig, RunSettings]]:
    """Fig 2: N new samples per iteration, each with and without importance-sampled reuse.

    Returns
    -------
    list of (MethodConfig, RunSettings)
        Named ``N30+IS`` (reuse of the last ``keep_samples``) and ``N30`` (no reuse), for each N.
    """
    base = get_config(method)
    runs = []
    for n in sizes:
        for keep in (keep_samples, 0):
            name = f"N{n}+IS" if keep else f"N{n}"
            runs.append((base.with_params(name=name), RunSettings(n, total_samples, keep, init_std)))
    return runs
