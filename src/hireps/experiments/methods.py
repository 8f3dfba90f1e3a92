"""Named optimiser configurations: what to build, from hyper-parameters only (small and frozen: a
`MethodConfig` travels to worker processes)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .. import REPS, HiREPS, VersatileHiREPS
from ..baselines import CMAES

__all__ = ["CONFIGS", "MethodConfig", "get_config"]

REUSE = ("hireps", "reps")
"""The kinds that reuse samples with importance weights (``keep_samples``)."""


@dataclass(frozen=True)
class MethodConfig:
    """One optimiser configuration: its ``name`` in tables, files and ``summary.json``, its ``kind``, its
    constructor keywords ``params`` (sorted pairs: hashable) and a one-line ``description`` for ``--help``."""

    name: str
    kind: Literal["hireps", "reps", "versatile", "cmaes"]
    params: tuple[tuple[str, Any], ...] = ()
    description: str = field(default="", compare=False)

    @property
    def reuse(self) -> bool:
        """Whether the run's ``keep_samples`` applies (HiREPS and REPS)."""
        return self.kind in REUSE

    def with_params(self, name: str | None = None, **params: Any) -> MethodConfig:
        """A copy with some constructor keywords replaced (and optionally a new name)."""
        merged = {**dict(self.params), **params}
        return replace(self, name=name or self.name, params=tuple(sorted(merged.items())))

    def build(
        self, action_dim: int, init_mean: NDArray[np.float64], init_cov: NDArray[np.float64],
        samples_per_iteration: int, keep_samples: int, rng: np.random.Generator, budget: int | None = None,
    ) -> HiREPS | VersatileHiREPS | CMAES:  # fmt: skip
        """The optimiser, starting from N(init_mean, init_cov) and drawing from ``rng``; ``budget``: the
        episodes the run will give it (the versatile optimiser plans its restarts with it)."""
        kw: dict[str, Any] = dict(self.params)
        start: dict[str, Any] = {"init_mean": init_mean, "init_cov": init_cov, "rng": rng}
        if self.kind in REUSE:
            keep = keep_samples if keep_samples > 0 else None
            return (HiREPS if self.kind == "hireps" else REPS)(action_dim, keep_samples=keep, **start, **kw)
        if self.kind == "versatile":
            return VersatileHiREPS(action_dim, **start, **{"budget": budget, **kw})
        return CMAES(action_dim, samples_per_iteration, init_mean, np.diag(init_cov), rng=rng)


def catalogue(*configs: MethodConfig) -> dict[str, MethodConfig]:
    """Configurations by name, in their order (what ``--methods`` chooses among)."""
    return {c.name: c for c in configs}


# The improved configurations bound each fit's entropy loss (0.03 nats per dimension: the geometric-mean
# standard deviation shrinks by at most 3% per update), which stops the premature collapse of weighted ML;
# a tighter KL bound; 6 options (chosen on seeds 0–19 among 4, 6 and 10 options: docs/experiments.md).
CONFIGS = catalogue(
    MethodConfig(
        "versatile", "versatile", description="VersatileHiREPS: hill-valley discovery, per-option CMA-ES"
    ),
    MethodConfig(
        "hireps", "hireps", (("epsilon", 0.5), ("kappa", 1.0), ("max_entropy_loss", 0.03), ("n_options", 6)),
        description="HiREPS, improved: ε = 0.5, entropy loss ≤ 0.03 nats/dim per update, 6 options",
    ),
    MethodConfig(
        "reps", "reps", (("epsilon", 0.5), ("max_entropy_loss", 0.03)),
        description="REPS, improved: ε = 0.5, entropy loss ≤ 0.03 nats/dim per update",
    ),
    MethodConfig("cmaes", "cmaes", description="CMA-ES (pycma), popsize = samples per iteration"),
    MethodConfig(
        "hireps-faithful", "hireps", (("epsilon", 1.0), ("kappa", 1.0), ("n_options", 10)),
        description="HiREPS as the paper describes it: plain weighted ML, ε = 1, κ = 1 × entropy, 10 options",
    ),
    MethodConfig("reps-faithful", "reps", (("epsilon", 1.0),), description="REPS, plain weighted ML, ε = 1"),
)  # fmt: skip
"""The via-point configurations; ``versatile``, ``reps`` and ``cmaes`` are those of ``hireps viapoint``."""


def get_config(name: str) -> MethodConfig:
    """The configuration called ``name`` (a key of `CONFIGS`)."""
    if name not in CONFIGS:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(CONFIGS)}")
    return CONFIGS[name]
