"""Named optimiser configurations for the experiments: what to build, from hyper-parameters only.

A `MethodConfig` is a frozen, picklable description (it travels to worker processes); `MethodConfig.build`
turns it into an ask/tell optimiser for a task's initial search distribution and a random generator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from ..baselines import CMAES
from ..hireps import HiREPS
from ..reps import REPS
from ..versatile import VersatileHiREPS

__all__ = ["CONFIGS", "MethodConfig", "Optimiser", "check_methods", "get_config"]

Kind = Literal["hireps", "reps", "versatile", "cmaes"]


class Optimiser(Protocol):
    """What the experiments need of an optimiser: ask/tell and the means of its search distribution."""

    def ask(self, n: int) -> NDArray[np.float64]: ...

    def tell(self, actions: NDArray[np.float64], rewards: NDArray[np.float64]) -> Any: ...


@dataclass(frozen=True)
class MethodConfig:
    """One optimiser configuration.

    Attributes
    ----------
    name : str
        Label in tables, CSV files and ``summary.json``.
    kind : {"hireps", "reps", "versatile", "cmaes"}
        Which optimiser.
    params : tuple of (str, value) pairs
        Constructor keywords (hashable, so the config stays frozen), e.g. ``(("epsilon", 0.5),)``.
    reuse : bool
        Whether the run's ``keep_samples`` applies (CMA-ES never reuses samples).
    description : str
        One line for ``--help`` and reports.
    """

    name: str
    kind: Kind
    params: tuple[tuple[str, Any], ...] = ()
    reuse: bool = True
    description: str = field(default="", compare=False)

    def with_params(self, name: str | None = None, **params: Any) -> MethodConfig:
        """A copy with some constructor keywords replaced (and optionally a new name)."""
        merged = {**dict(self.params), **params}
        return replace(self, name=name or self.name, params=tuple(sorted(merged.items())))

    def build(
        self,
        action_dim: int,
        init_mean: NDArray[np.float64],
        init_cov: NDArray[np.float64],
        samples_per_iteration: int,
        keep_samples: int,
        rng: np.random.Generator,
    ) -> HiREPS | VersatileHiREPS | CMAES:
        """The optimiser, starting from N(init_mean, init_cov) and drawing from ``rng``."""
        kw = dict(self.params)
        keep = keep_samples if (self.reuse and keep_samples > 0) else None
        if self.kind == "hireps":
            return HiREPS(
                action_dim, init_mean=init_mean, init_cov=init_cov, keep_samples=keep, rng=rng, **kw
            )
        if self.kind == "reps":
            return REPS(action_dim, init_mean=init_mean, init_cov=init_cov, keep_samples=keep, rng=rng, **kw)
        if self.kind == "versatile":
            return VersatileHiREPS(action_dim, init_mean=init_mean, init_cov=init_cov, rng=rng, **kw)
        return CMAES(action_dim, samples_per_iteration, init_mean, np.diag(init_cov), rng=rng)


_FAITHFUL_HIREPS = MethodConfig(
    "hireps-faithful",
    "hireps",
    (("epsilon", 1.0), ("kappa", 1.0), ("n_options", 10)),
    description="HiREPS as the paper describes it: plain weighted ML, ε = 1, κ = 1 × entropy, 10 options",
)
_FAITHFUL_REPS = MethodConfig(
    "reps-faithful", "reps", (("epsilon", 1.0),), description="REPS with plain weighted ML, ε = 1"
)
# The improved configurations bound each fit's entropy loss (0.03 nats per dimension: the geometric-mean
# standard deviation shrinks by at most 3% per update), which stops the premature collapse of weighted ML;
# a tighter KL bound; 6 options (chosen on seeds 0–19 among 4, 6 and 10 options: docs/experiments.md).
CONFIGS: dict[str, MethodConfig] = {
    c.name: c
    for c in [
        MethodConfig(
            "versatile",
            "versatile",
            reuse=False,
            description="VersatileHiREPS: hill-valley discovery, per-option CMA-ES, deletion within a basin",
        ),
        MethodConfig(
            "hireps",
            "hireps",
            (("epsilon", 0.5), ("kappa", 1.0), ("max_entropy_loss", 0.03), ("n_options", 6)),
            description="HiREPS, improved: ε = 0.5, entropy loss ≤ 0.03 nats/dim per update, 6 options",
        ),
        MethodConfig(
            "reps",
            "reps",
            (("epsilon", 0.5), ("max_entropy_loss", 0.03)),
            description="REPS, improved: ε = 0.5, entropy loss ≤ 0.03 nats/dim per update",
        ),
        MethodConfig(
            "cmaes", "cmaes", reuse=False, description="CMA-ES (pycma), popsize = samples per iteration"
        ),
        _FAITHFUL_HIREPS,
        _FAITHFUL_REPS,
    ]
}
"""The named configurations; ``versatile``, ``reps`` and ``cmaes`` are those of ``hireps viapoint``."""


def get_config(name: str) -> MethodConfig:
    """The configuration called ``name`` (a key of `CONFIGS`)."""
    if name not in CONFIGS:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(CONFIGS)}")
    return CONFIGS[name]


def check_methods(
    methods: Sequence[MethodConfig], task: Any, samples_per_iteration: int, keep_samples: int
) -> None:
    """ValueError unless ``methods`` can run on ``task``: at least one, distinct names, and each builds (its
    constructor accepts its hyper-parameters and the task's initial distribution, e.g. a positive
    ``init_std``). Cheap and writes nothing: the commands call it before they touch their ``--out``."""
    if not methods:
        raise ValueError("no method given")
    names = [m.name for m in methods]
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise ValueError(f"method {twice[0]!r} given twice")
    for m in methods:
        try:
            m.build(
                task.action_dim,
                task.init_mean,
                task.init_cov,
                samples_per_iteration,
                keep_samples,
                np.random.default_rng(0),
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"method {m.name}: {exc}") from None
