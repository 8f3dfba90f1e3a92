"""CMA-ES (Hansen's ``cma`` package) behind the ask/tell interface of `hireps.HiREPS`.

Two adaptations make it a drop-in baseline:

* rewards are maximised here and ``cma`` minimises, so `CMAES.tell` passes −rewards;
* all randomness comes from our ``numpy.random.Generator``: ``cma``'s sampler draws through the
  ``randn`` option, which we point at the Generator, and the ``seed`` option is NaN, which ``cma``
  documents as "do nothing". With any other seed, ``cma`` would reseed numpy's *global* RNG
  (pycma issue #221).

pycma's state is a graph of Python objects that only pickle could store, so `CMAES.to_state` stores a
*replay* instead: the Generator's state at construction, the rewards told at every iteration and the column
sums of every asked batch. `CMAES.from_state` asks a fresh `CMAES` from that Generator state and tells it
those rewards again — exact, because every random draw comes from the Generator; the sums are checked bit
for bit on the way (a cheap guard against a changed pycma). Replay costs one ask and tell per stored
iteration (no task evaluation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _format

__all__ = ["CMAES", "CMAInfo"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CMAInfo:
    """Diagnostics of one CMA-ES update.

    Attributes
    ----------
    iteration : int
        Number of updates so far, this one included.
    mean_reward : float
        Mean reward of the told batch (the sampling-average reward).
    sigma : float
        Step size σ after the update.
    n_options : int
        Always 1 (one search distribution), for tables shared with HiREPS.
    """

    iteration: int
    mean_reward: float
    sigma: float
    n_options: int = 1


class CMAES:
    """CMA-ES maximising a reward, with the ask/tell contract of `hireps.HiREPS`.

    Parameters
    ----------
    action_dim : int
    popsize : int
        Samples per iteration λ; every `ask` must ask for exactly this many.
    init_mean : array, shape (action_dim,)
        Initial mean (default zeros).
    init_cov : array, shape (action_dim,) or scalar
        Initial variances of a diagonal initial covariance (default one); a full
        (action_dim, action_dim) matrix is accepted only if it is diagonal.
    rng : int, SeedSequence or Generator
        Source of every random draw.
    """

    def __init__(
        self,
        action_dim: int,
        popsize: int,
        init_mean: ArrayLike | None = None,
        init_cov: ArrayLike | float | None = None,
        rng: int | np.random.Generator | np.random.SeedSequence | None = 0,
    ) -> None:
        if not isinstance(action_dim, int | np.integer) or action_dim < 2:
            raise ValueError(
                f"action_dim must be an integer >= 2 (cma needs 2-D or more), got {action_dim!r}"
            )
        if not isinstance(popsize, int | np.integer) or popsize < 2:
            raise ValueError(f"popsize must be an integer >= 2, got {popsize!r}")
        self.action_dim = int(action_dim)
        self.popsize = int(popsize)
        self.init_mean = np.zeros(action_dim) if init_mean is None else np.array(init_mean, dtype=float)
        if self.init_mean.shape != (action_dim,):
            raise ValueError(f"init_mean must have shape ({action_dim},), got {self.init_mean.shape}")
        self._init_var = _diagonal(init_cov, self.action_dim)
        self.init_stds = np.sqrt(self._init_var)
        self.rng_ = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._rng_start = _format.generator_state(self.rng_)  # what `to_state` replays from
        self._told: list[Array] = []  # per update: the rewards told, the asked batch's column sums
        self._sums: list[Array] = []
        generator = self.rng_

        def randn(lam: int, n: int) -> Array:
            return generator.standard_normal((lam, n))

        options = {
            "popsize": self.popsize,
            "CMA_stds": self.init_stds,
            "randn": randn,
            "seed": np.nan,  # "do nothing": never touch numpy's global RNG
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
            "verb_filenameprefix": "",
            "tolfun": 0.0,  # the experiment sets the budget: no early stop on flat rewards
            "tolflatfitness": np.inf,
            "tolx": 0.0,
        }
        import cma  # here, not at module level: importing pycma takes ~1 s (it loads scipy.stats)

        self.es_ = cma.CMAEvolutionStrategy(self.init_mean.copy(), 1.0, options)
        self.history_: list[CMAInfo] = []
        self._pending: Array | None = None
        self._asks = 0  # asks since the last tell (each draws from the Generator)

    @property
    def mean_(self) -> Array:
        """Current mean of the search distribution, shape (action_dim,), in action coordinates.

        ``cma`` keeps its mean in internal coordinates scaled by ``CMA_stds``; ``gp.pheno`` maps it back.
        """
        return np.array(self.es_.gp.pheno(self.es_.mean), dtype=float)

    @property
    def means_(self) -> Array:
        """The mean as a one-row array, shape (1, action_dim), like ``HiREPS.policy_.means_``."""
        return self.mean_[None]

    def ask(self, n: int | None = None) -> Array:
        """Sample ``popsize`` actions, shape (popsize, action_dim)."""
        if n is not None and n != self.popsize:
            raise ValueError(f"this CMA-ES samples popsize={self.popsize} actions per ask, got n={n}")
        self._pending = np.array(self.es_.ask(), dtype=float)
        self._pending_sum = self._pending.sum(axis=0)
        self._asks += 1
        return self._pending.copy()

    def tell(self, actions: ArrayLike, rewards: ArrayLike) -> CMAInfo:
        """Report the rewards (maximised) of the actions of the last `ask`, in any order."""
        if self._pending is None:
            raise ValueError("tell without a pending ask: call ask first")
        a = np.array(actions, dtype=float)
        r = np.array(rewards, dtype=float)
        if a.shape != self._pending.shape or r.shape != (len(a),):
            raise ValueError(f"tell needs all {self.popsize} asked actions and one reward each")
        if not np.all(np.isfinite(r)):
            raise ValueError("rewards contain NaN or inf")
        self.es_.tell(list(a), list(-r))
        self._told.append(r)
        self._sums.append(self._pending_sum)
        self._pending, self._asks = None, 0
        info = CMAInfo(len(self.history_) + 1, float(np.mean(r)), float(self.es_.sigma))
        self.history_.append(info)
        return info

    def to_state(self) -> tuple[dict[str, Any], dict[str, Array]]:
        """``(meta, arrays)`` of a replay that rebuilds this optimiser exactly (see the module docstring)."""
        n, d = len(self._told), self.action_dim
        meta = {
            "action_dim": d,
            "popsize": self.popsize,
            "rng_start": self._rng_start,
            "asks": self._asks,
        }
        arrays = {
            "init_mean": self.init_mean,
            "init_var": self._init_var,
            "rewards": np.array(self._told).reshape(n, self.popsize),
            "action_sums": np.array(self._sums).reshape(n, d),
        }
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, Array]) -> CMAES:
        """Rebuild what `to_state` stored, by replay; ValueError if the replay does not reproduce it."""
        opt = cls(
            int(meta["action_dim"]),
            int(meta["popsize"]),
            _format.float_array(arrays, "init_mean", 1),
            _format.float_array(arrays, "init_var", 1),
            rng=_format.restore_generator(meta["rng_start"]),
        )
        rewards = _format.float_array(arrays, "rewards", 2)
        sums = _format.float_array(arrays, "action_sums", 2)
        if rewards.shape[1:] != (opt.popsize,) or sums.shape != (len(rewards), opt.action_dim):
            raise ValueError("rewards and action_sums do not fit popsize and action_dim")
        for i in range(len(rewards)):
            actions = opt.ask()
            if not np.array_equal(actions.sum(axis=0), sums[i]):
                raise ValueError(f"CMA-ES replay diverged at iteration {i + 1} (pycma changed?)")
            opt.tell(actions, rewards[i])
        for _ in range(int(meta["asks"])):
            opt.ask()
        return opt


def _diagonal(init_cov: ArrayLike | float | None, d: int) -> Array:
    if init_cov is None:
        return np.ones(d)
    cov = np.array(init_cov, dtype=float)
    if cov.ndim == 0:
        var = np.full(d, float(cov))
    elif cov.ndim == 1:
        var = cov
    else:
        if cov.shape != (d, d) or np.any(cov != np.diag(np.diag(cov))):
            raise ValueError("CMAES accepts only a diagonal init_cov")
        var = np.diag(cov).copy()
    if var.shape != (d,) or not np.all(np.isfinite(var) & (var > 0)):
        raise ValueError(f"init_cov must give {d} positive finite variances")
    return var
