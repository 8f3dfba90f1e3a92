"""Episodic contextual REPS (Peters et al. 2010; Kupcsik et al. 2013): HiREPS with a single option.

With one option the responsibilities are all one, ξ drops out of the dual, and Table I becomes the plain
REPS update: minimise g(θ, η), weight the samples by exp((R − θᵀφ(s))/η) and refit one linear-Gaussian
policy by weighted maximum likelihood. The paper: "our approach reduces to REPS if we only use one option".
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .hireps import Features, HiREPS


class REPS(HiREPS):
    """Relative Entropy Policy Search with a linear-Gaussian search distribution N(a | K s + k, Σ).

    Parameters are those of :class:`~hireps.HiREPS` that apply to one option; the search distribution starts
    at ``N(init_mean, init_cov)``.
    """

    _KIND: ClassVar[str] = "REPS"

    def __init__(
        self,
        action_dim: int,
        context_dim: int = 0,
        epsilon: float = 1.0,
        init_mean: ArrayLike | None = None,
        init_cov: ArrayLike | None = None,
        keep_samples: int | None = None,
        features: Features = "linear",
        ridge: float = 1e-6,
        cov_shrinkage: float = 0.0,
        max_entropy_loss: float | None = None,
        kl_tolerance: float = 0.1,
        rng: int | np.random.Generator | np.random.SeedSequence | None = 0,
    ) -> None:
        super().__init__(
            action_dim,
            context_dim,
            n_options=1,
            epsilon=epsilon,
            kappa=None,
            init_mean=init_mean,
            init_cov=init_cov,
            keep_samples=keep_samples,
            min_options=1,
            features=features,
            ridge=ridge,
            cov_shrinkage=cov_shrinkage,
            max_entropy_loss=max_entropy_loss,
            kl_tolerance=kl_tolerance,
            rng=rng,
        )
