r"""The versatile optimiser: a HiREPS-style mixture whose every option converges precisely in its basin.

`VersatileHiREPS` keeps the outer structure of the paper — a gating over Gaussian options, learned by
ask/tell, with a relative-entropy-bounded update of the gating and option deletion — and changes what made
the paper's update lose modes (``docs/algorithm.md``, "The versatile optimiser"):

1. **Discovery.** The first ``n_explore`` samples come from the initial search distribution. Their best fifth
   is clustered by *hill-valley tests*: a candidate joins the basin of its nearest better candidate unless a
   valley lies between them. One option starts on the best point of every basin found.
2. **Per-option search.** Each option is :math:`\mathcal N(m_o, \sigma_o^2 C_o)` updated by its own active
   CMA-ES generations on its own samples only (`hireps._cma`): step-size control plays the role of a trust
   region *per option*, so an option's convergence rate depends on its own samples, not on a temperature set
   by the leading option.
3. **Allocation that cannot collapse.** Every option that could still become the best (its value plus an
   optimistic multiple of its reward spread reaches the leader's value) gets an equal share of each batch; the
   others get ``low_share`` of it, so they keep converging as precise backups but cost little.
4. **Deletion only within a basin.** Periodically each option is hill-valley tested against its nearest
   option; of two options in one basin the worse is deleted. Options in different basins are never deleted.
5. **Gating.** The priors :math:`p(o)` follow the KL-bounded update :math:`p'(o)\propto p(o)\exp(V_o/\eta)`,
   :math:`\mathrm{KL}(p'\|p)\le\epsilon_g` (the paper's bound, with the options as the samples).

**Hill-valley test** (chord form): points :math:`x_a, x_b` with rewards :math:`f_a, f_b` share a basin iff at
:math:`y_t = x_a + t (x_b - x_a)`, :math:`t \in \{1/4, 1/2, 3/4\}`,
:math:`f(y_t) \ge (1-t) f_a + t f_b - \tau_t`. With deterministic rewards :math:`\tau_t = 0`; with noisy ones
:math:`\tau_t = 3\hat\sigma\sqrt{1 + (1-t)^2 + t^2}`, with :math:`\hat\sigma` the reward noise, estimated by
re-evaluating a few points once (exactly zero for a deterministic task).

Every evaluation the method needs for its tests (a *probe*) is one of the rows ``ask(n)`` returns — marked in
``last_probes_`` — so every evaluation is a real episode and counts against the budget.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _format
from ._cma import CMAParams, CMAState, generation
from .distributions import GaussianGating, HierarchicalPolicy, LinearGaussian, stratified_choice
from .hireps import _as_rng, _covariance, _finite, told_rows

__all__ = ["VersatileHiREPS", "VersatileInfo"]

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

_PHASES = ("explore", "seed", "search")
_CHORD = (0.25, 0.5, 0.75)
_NOISE_Z = 3.0
_FAR = 100.0  # options more than this many σ apart, both ways, are not tested for one basin
_TRACE = 10  # generations over which an option's rate of improvement is measured
_CONTEXT_SAMPLE = 256  # contexts kept as a sample of the context distribution
_MERGE_CONTEXTS = 3  # contextual deletion: a pair is hill-valley tested in this many places of the contexts
_GAIN_RIDGE = 0.1  # ridge of the gain regression, relative to the variance of the contexts


@dataclass(frozen=True)
class VersatileInfo:
    """What happened in one `VersatileHiREPS.tell`.

    Attributes
    ----------
    iteration : int
        Number of ``tell`` calls so far, this one included.
    phase : {"explore", "seed", "search"}
        Phase after the update: sampling the initial distribution, clustering it into basins, or searching
        with options.
    n_options : int
        Live options after the update.
    n_told : int
        Rows told (probes included).
    n_probes : int
        Probes among them.
    probes_total : int
        Probes told since the start.
    mean_reward : float
        Mean reward of every told row, probes included (what the robot experienced).
    noise : float
        Estimated reward noise σ̂ (0 for a deterministic task; NaN before it is estimated).
    option_ids : tuple of int
        Stable identifiers of the live options.
    shares : tuple of float
        Their shares of the next batch.
    values : tuple of float
        Their values V_o: mean reward of their last CMA-ES generation (the seed's reward before the first).
    sigmas : tuple of float
        Their largest standard deviation σ_o √λ_max(C_o).
    deleted : tuple of (int, str)
        Options deleted in this update and why.
    seeded : int
        Options started in this update.
    """

    iteration: int
    phase: str
    n_options: int
    n_told: int
    n_probes: int
    probes_total: int
    mean_reward: float
    noise: float
    option_ids: tuple[int, ...]
    shares: tuple[float, ...]
    values: tuple[float, ...]
    sigmas: tuple[float, ...]
    deleted: tuple[tuple[int, str], ...] = ()
    seeded: int = 0


@dataclass
class _Option:
    id: int
    cma: CMAState
    value: float
    spread: float = float("inf")
    trace: list[float] = field(default_factory=list)  # values of the last generations, oldest first
    pending_x: list[Array] = field(default_factory=list)
    pending_f: list[float] = field(default_factory=list)
    # Contextual options: mean m(s) = cma.mean + gains (s − c̄), value model V(s) = ψ(s − c̄)ᵀ beta.
    gains: Array = field(default_factory=lambda: np.zeros((0, 0)))
    beta: Array = field(default_factory=lambda: np.zeros(0))
    value_range: tuple[float, float] = (-np.inf, np.inf)  # V(s) is clipped to the rewards it was fitted on
    pending_s: list[Array] = field(default_factory=list)
    # Where the option started (its basin's best exploration point), its reward there, its initial step, and
    # whether it is itself a re-seed (then it is not re-seeded again).
    seed_point: Array = field(default_factory=lambda: np.zeros(0))
    seed_value: float = float("nan")
    seed_step: float = float("nan")
    reseeded: bool = False


@dataclass
class _Stage:
    """Hill-valley tests in progress: their points, known rewards (NaN: not yet told) and the probe queue."""

    kind: str  # "seed1", "seed2", "merge" or "reseed"
    points: Array
    values: Array
    queue: list[int]
    tests: list[list[int]]  # [a, b, y_1/4, y_1/2, y_3/4] point indices
    noise_pairs: list[list[int]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    # Contextual tests: the probes of one group are asked together, in neighbouring contexts (-1: no group).
    groups: list[int] = field(default_factory=list)

    def add_points(self, x: Array, group: int = -1) -> list[int]:
        start = len(self.points)
        self.points = np.vstack([self.points, x])
        self.values = np.concatenate([self.values, np.full(len(x), np.nan)])
        self.groups = [*self.groups, *([-1] * (start - len(self.groups))), *([group] * len(x))]
        new = list(range(start, start + len(x)))
        self.queue.extend(new)
        return new

    def new_group(self) -> int:
        return max(self.groups, default=-1) + 1

    def add_test(self, a: int, b: int, fresh: bool = False) -> None:
        """A chord test of points a and b. ``fresh``: the end points are evaluated again, with the interior
        points, as one group of neighbouring contexts (their first rewards were in other contexts); the test
        is then [a, b, y_1/4, y_1/2, y_3/4, a', b'] and compares the fresh rewards."""
        t = np.array(_CHORD)[:, None]
        interior = self.points[a] + t * (self.points[b] - self.points[a])
        if not fresh:
            self.tests.append([a, b, *self.add_points(interior)])
            return
        ends = self.add_points(self.points[[a, b]], self.new_group())
        ys = self.add_points(interior, self.groups[ends[0]])
        self.tests.append([a, b, *ys, *ends])

    def done(self) -> bool:
        return bool(np.all(np.isfinite(self.values)))

    def one_basin(self, test: list[int], noise: float) -> bool:
        a, b, *ys = test
        if len(ys) == 5:  # a contextual test: the fresh rewards of the end points
            ys, (a, b) = ys[:3], ys[3:]
        fa, fb = self.values[a], self.values[b]
        rounding = 1e-12 * (abs(fa) + abs(fb))  # a linear piece lies on its chord up to rounding
        for t, y in zip(_CHORD, ys, strict=True):
            tol = _NOISE_Z * noise * np.sqrt(1 + (1 - t) ** 2 + t**2) + rounding
            if self.values[y] < (1 - t) * fa + t * fb - tol:
                return False
        return True


class VersatileHiREPS:
    """A versatile mixture search that finds every basin it can and converges one option precisely in each.

    Ask/tell like `hireps.HiREPS`; rewards are maximised.

    Parameters
    ----------
    action_dim : int
        Dimension of an action.
    init_mean : array, shape (action_dim,)
        Centre of the initial search distribution (default zeros).
    init_cov : array, shape (action_dim, action_dim), (action_dim,) or scalar
        Covariance of the initial search distribution (default identity); it should cover the region where
        solutions may lie.
    n_options : int
        Most options at once (the number of live options is the method's: one per basin found, at most this).
    n_explore : int or None
        Samples of the initial distribution before the basins are clustered; None: ``max(150, 15 d)``.
    seed_fraction : float
        Fraction of the best exploration samples that are clustered into basins.
    popsize : int or None
        Samples per CMA-ES generation of each option (λ); None: 24, or 24 + 8 × ``context_dim`` with contexts
        (a contextual generation also fits a value model and the gains: on the contextual via-point task
        λ = 32 put the greedy policy within 5% of the optimum in 29 of 30 tuning trials, λ = 24 in 26).
    alpha_cov : float
        Hansen's α_cov, the factor of CMA-ES's covariance learning rates c₁ and c_μ (his default: 2). The
        via-point's L1 ridges are learnt far faster with 8 (both optimal modes at 12,390 samples in 37 of 40
        tuning trials, against 20 of 40 with 2; ``docs/algorithm.md``). c₁ + c_μ is capped at 0.4 (what
        α_cov = 2 gives in 3-D), where a larger α_cov would replace the covariance every generation.
    seed_step : float
        Initial step size of an option as a fraction of the initial standard deviation σ₀ = √(tr Σ₀ / d),
        reduced where the nearest other basin's seed is closer (at most half that distance per sample).
    low_share : float
        Share, relative to a contender's, of an option that can no longer become the best: its value, plus
        ``horizon`` × its improvement per generation over its last 10 generations, plus ``optimism`` × its
        reward spread, stays below the leader's value.
    optimism : float or None
        How many reward standard deviations an option may still gain; None: ``2 + √(d/2)`` (the expected
        gap between a Gaussian's mean reward and the reward at its mean near a quadratic optimum is √(d/2)
        standard deviations).
    horizon : float
        Generations over which an option's recent rate of improvement is extrapolated (see ``low_share``).
    discovery : float or None
        Rediscovery: once every option has converged (reward spread below 1e-6 of the exploration's), and at
        least ``discovery`` × 2^k × ``n_explore`` option samples after the k-th one, explore the initial
        distribution again and start options in basins no option holds. None (default): never — each
        exploration is a batch of episodes from the broad initial distribution, which costs the sampling
        average (via-point at 24,780 samples: −197 against −30.4).
    merge_every : float
        A deletion round starts after every ``merge_every`` × λ × (live options) option samples.
    epsilon_gating : float
        Bound on KL(p'‖p) of each gating update.
    context_dim : int
        Dimension of the context s (0: none). With contexts each option's mean is linear in s,
        m_o(s) = m_o + K_o (s − c̄), learnt by a contextual CMA-ES generation (`_contextual_generation`);
        each option has a value model V_o(s) (quadratic in s); batches are shared per context (an option best
        in part of the context space is a contender there); the greedy choice is argmax_o V_o(s)
        (`solutions`); hill-valley tests run on probes in neighbouring contexts. c̄ is the mean of the first
        contexts told.
    rng : int, SeedSequence or Generator
        Source of all randomness.
    """

    def __init__(
        self,
        action_dim: int,
        init_mean: ArrayLike | None = None,
        init_cov: ArrayLike | None = None,
        n_options: int = 12,
        n_explore: int | None = None,
        seed_fraction: float = 0.2,
        popsize: int | None = None,
        alpha_cov: float = 8.0,
        seed_step: float = 0.15,
        low_share: float = 0.25,
        optimism: float | None = None,
        merge_every: float = 2.0,
        horizon: float = 50.0,
        discovery: float | None = None,
        epsilon_gating: float = 0.1,
        context_dim: int = 0,
        rng: int | np.random.Generator | np.random.SeedSequence | None = 0,
    ) -> None:
        d = action_dim
        if not isinstance(d, int | np.integer) or d < 1:
            raise ValueError(f"action_dim must be an integer >= 1, got {d!r}")
        d = int(d)
        if not isinstance(context_dim, int | np.integer) or isinstance(context_dim, bool) or context_dim < 0:
            raise ValueError(f"context_dim must be an integer >= 0, got {context_dim!r}")
        c = int(context_dim)
        n_features = 1 + c + c * (c + 1) // 2
        if c and popsize is not None and popsize < n_features + 2:
            raise ValueError(
                f"popsize must be at least {n_features + 2} with {c} context dimensions (the value model of "
                f"each generation has {n_features} coefficients), got {popsize!r}"
            )
        integers: list[tuple[str, int | None, int]] = [
            ("n_options", n_options, 1),
            ("n_explore", n_explore, 2),
            ("popsize", popsize, 4),
        ]
        for name, count, least in integers:
            if count is not None and (not isinstance(count, int | np.integer) or count < least):
                raise ValueError(f"{name} must be an integer >= {least}, got {count!r}")
        for name, value, low, high in [
            ("seed_fraction", seed_fraction, 0.0, 1.0),
            ("seed_step", seed_step, 0.0, np.inf),
            ("low_share", low_share, 0.0, 1.0),
            ("merge_every", merge_every, 0.0, np.inf),
            ("epsilon_gating", epsilon_gating, 0.0, np.inf),
            ("alpha_cov", alpha_cov, 0.0, np.inf),
            ("horizon", horizon + 1.0, 0.0, np.inf),  # horizon >= 0
        ]:
            if not (np.isfinite(value) and low < value <= high):
                raise ValueError(f"{name} must be a finite number in ({low}, {high}], got {value!r}")
        if optimism is not None and not (np.isfinite(optimism) and optimism >= 0):
            raise ValueError(f"optimism must be None or a finite number >= 0, got {optimism!r}")
        self.action_dim = d
        self.context_dim = c
        self.init_mean = np.zeros(d) if init_mean is None else _finite("init_mean", init_mean, (d,))
        self.init_cov = _covariance(init_cov, d)
        self.n_options = int(n_options)
        self.n_explore = None if n_explore is None else int(n_explore)
        self.seed_fraction = float(seed_fraction)
        self.popsize = None if popsize is None else int(popsize)
        self.alpha_cov = float(alpha_cov)
        self.seed_step = float(seed_step)
        self.low_share = float(low_share)
        self.optimism = None if optimism is None else float(optimism)
        self.merge_every = float(merge_every)
        self.horizon = float(horizon)
        if discovery is not None and not (np.isfinite(discovery) and discovery > 0):
            raise ValueError(f"discovery must be None or a finite number > 0, got {discovery!r}")
        self.discovery = None if discovery is None else float(discovery)
        self.epsilon_gating = float(epsilon_gating)

        self._explore_n = self.n_explore or max(150, 15 * d)
        self._lam = self.popsize or max(24 + 8 * c, 2 * n_features)
        self._optimism = self.optimism if self.optimism is not None else 2 + np.sqrt(d / 2)
        self._cma = CMAParams.default(d, self._lam, self.alpha_cov, max_rate=0.4)  # 0.4: α_cov = 2 in 3-D
        self._chol0 = np.linalg.cholesky(self.init_cov)
        self._sigma0 = float(np.sqrt(np.trace(self.init_cov) / d))
        self._max_std = 2 * float(np.sqrt(np.linalg.eigvalsh(self.init_cov)[-1]))
        self._min_std = 1e-12 * self._sigma0

        self.rng_ = _as_rng(rng)
        self.history_: list[VersatileInfo] = []
        self.noise_ = float("nan")
        self.last_options_: IntArray = np.zeros(0, dtype=np.intp)
        self.last_probes_: NDArray[np.bool_] = np.zeros(0, dtype=bool)
        self.n_evaluations_ = 0
        self.n_probes_ = 0
        self._phase = "explore"
        self._options: list[_Option] = []
        self._priors = np.zeros(0)
        self._next_id = 0
        self._explore_x = np.zeros((0, d))
        self._explore_f = np.zeros(0)
        self._stage: _Stage | None = None
        self._since_merge = 0
        self._merge_round = 0
        self._explore_target = self._explore_n  # exploration samples wanted now (0: not exploring)
        self._since_discovery = 0
        self._discoveries = 0
        self._explore_spread = float("nan")  # reward std of the first exploration: the task's reward scale
        self._backoff: dict[tuple[int, int], tuple[int, int]] = {}  # pair -> (retest at round, wait)
        # pair -> the two means (lower id first) when the last test found a valley between them
        self._valleys: dict[tuple[int, int], tuple[Array, Array]] = {}
        # Contexts: a sample of the context distribution (the first contexts told, for averages over contexts
        # and dominance checks) and its centre c̄, fixed when the options start.
        self._ctx_sample = np.zeros((0, c))
        self._ctx_center = np.zeros(c)
        self._pending_s = np.zeros((0, c))
        self._asks = 0
        # the last ask: (id, actions, owner option id per row (-1: none), stage point per row (-1: none))
        self._pending: tuple[int, Array, IntArray, IntArray] | None = None

    # ----------------------------------------------------------------------------------------------
    # What a user reads
    # ----------------------------------------------------------------------------------------------

    @property
    def phase_(self) -> str:
        """ "explore", "seed" or "search"."""
        return self._phase

    def _order(self) -> IntArray:
        values = np.array([o.value for o in self._options])
        return np.argsort(-values, kind="stable").astype(np.intp)

    @property
    def solutions_(self) -> Array:
        """Means of the live options, best value first, shape (k, action_dim); before the search: the
        initial mean. With contexts: at the centre c̄ of the contexts seen, ordered by the value averaged over
        them (`solutions` gives them per context)."""
        if not self._options:
            return self.init_mean[None].copy()
        return np.array([self._options[i].cma.mean for i in self._order()])

    @property
    def solution_values_(self) -> Array:
        """Values of `solutions_` (mean reward of each option's last generation), shape (k,)."""
        if not self._options:
            return np.full(1, np.nan)
        return np.array([self._options[i].value for i in self._order()])

    @property
    def option_ids_(self) -> IntArray:
        """Stable identifiers of the live options (in `policy_` order)."""
        return np.array([o.id for o in self._options], dtype=np.intp)

    @property
    def policy_(self) -> HierarchicalPolicy:
        """The mixture: gating and options N(K_o s + k_o, σ_o² C_o) (one option N(μ₀, Σ₀) before the search
        starts).

        Without contexts the gating is the priors p(o). With contexts the gating that chooses is
        `gating_probs` (from each option's value model); ``policy_.gating`` is its Gaussian summary
        p(o) N(s | μ_o, Σ_o), moment-matched on the contexts seen, for the paper's form of the policy.
        """
        d, c = self.action_dim, self.context_dim
        if not self._options:
            gains, means, covs = np.zeros((1, d, c)), self.init_mean[None], self.init_cov[None]
        else:
            gains = np.array([o.gains for o in self._options]).reshape(len(self._options), d, c)
            means = np.array([o.cma.mean for o in self._options]) - gains @ self._ctx_center
            covs = np.array([o.cma.search_cov() for o in self._options])
        k = len(means)
        if not c:
            priors = self._priors if self._options else np.ones(1)
            gating = GaussianGating(priors.copy(), np.zeros((k, 0)), np.zeros((k, 0, 0)))
        else:
            gating = self._gaussian_gating()
        return HierarchicalPolicy(gating, LinearGaussian(gains, means.copy(), covs.copy()))

    def shares_(self, contexts: ArrayLike | None = None) -> Array:
        """Each live option's share of the next batch (`policy_` order); with contexts, per context
        (shape (n, k); the average over the contexts seen when ``contexts`` is None)."""
        if self.context_dim:
            s = self._ctx_sample if contexts is None else self._check_contexts(contexts)
            shares = self._row_shares(s)
            return shares if contexts is not None else shares.mean(axis=0)
        return self._shares()

    def values(self, contexts: ArrayLike) -> Array:
        """Value of every live option per context, shape (n, k) (`policy_` order): the mean reward its
        last generation's value model predicts at s (contextual), or its value V_o for every row."""
        s = self._check_contexts(contexts)
        if not self._options:
            return np.full((len(s), 1), np.nan)
        if not self.context_dim:
            return np.tile([o.value for o in self._options], (len(s), 1))
        return self._values_at(s)

    def solutions(self, contexts: ArrayLike) -> tuple[Array, Array, IntArray]:
        """Per context, the options' means and values, best first.

        Returns
        -------
        means : array, shape (n, k, action_dim)
            ``means[i, 0]`` is the greedy action in context i: the mean of the option with the best value.
        values : array, shape (n, k)
            Their values (`values`), descending along each row.
        options : array of int, shape (n, k)
            Their indices in `policy_` order.
        """
        s = self._check_contexts(contexts)
        d = self.action_dim
        if not self._options:
            return (
                np.tile(self.init_mean, (len(s), 1, 1)),
                np.full((len(s), 1), np.nan),
                np.zeros((len(s), 1), dtype=np.intp),
            )
        values = self.values(s)
        order = np.argsort(-values, axis=1, kind="stable").astype(np.intp)
        means = np.empty((len(s), len(self._options), d))
        for j, o in enumerate(self._options):
            means[:, j] = self._option_means(o, s)
        rows = np.arange(len(s))[:, None]
        return means[rows, order], values[rows, order], order

    def gating_probs(self, contexts: ArrayLike) -> Array:
        """π(o|s), shape (n, k): ∝ exp((V_o(s) − max V(s)) / η), η the median reward spread of the options'
        last generations (so an option a few spreads below the best is rarely chosen); without contexts the
        priors p(o)."""
        s = self._check_contexts(contexts)
        if not self._options:
            return np.ones((len(s), 1))
        if not self.context_dim:
            return np.tile(self._priors, (len(s), 1))
        values = self._values_at(s)
        spreads = np.array([o.spread for o in self._options])
        finite = spreads[np.isfinite(spreads)]
        eta = max(float(np.median(finite)) if len(finite) else 1.0, 1e-300)
        logits = (values - values.max(axis=1, keepdims=True)) / eta
        p = np.exp(logits)
        return np.asarray(p / p.sum(axis=1, keepdims=True))

    def _gaussian_gating(self) -> GaussianGating:
        """p(o) N(s | μ_o, Σ_o) moment-matched to `gating_probs` on the contexts seen."""
        c = self.context_dim
        s = self._ctx_sample
        if not self._options or not len(s):
            k = max(1, len(self._options))
            cov = np.cov(s.T).reshape(c, c) if len(s) > 1 else np.eye(c)
            return GaussianGating(
                np.full(k, 1 / k), np.tile(self._ctx_center, (k, 1)), np.tile(cov, (k, 1, 1))
            )
        r = self.gating_probs(s)  # (m, k)
        total = r.sum(axis=0)
        priors = np.maximum(total / len(s), 1e-12)
        spread = np.cov(s.T).reshape(c, c) if len(s) > 1 else np.eye(c)
        floor = 1e-6 * float(np.trace(spread)) / c + 1e-12
        means = np.empty((len(total), c))
        covs = np.empty((len(total), c, c))
        for j, tj in enumerate(total):
            if tj > 1e-9:
                means[j] = r[:, j] @ s / tj
                diff = s - means[j]
                covs[j] = (diff.T * r[:, j]) @ diff / tj + floor * np.eye(c)
            else:
                means[j], covs[j] = s.mean(axis=0), spread + floor * np.eye(c)
        return GaussianGating(priors / priors.sum(), means, covs)

    def _check_contexts(self, contexts: ArrayLike | None, n: int | None = None) -> Array:
        """Contexts as an (n, context_dim) array; ``ValueError`` for a wrong shape, NaN or inf."""
        c = self.context_dim
        if not c:
            if contexts is None:
                return np.zeros((1 if n is None else n, 0))
            s = np.asarray(contexts, dtype=float)
            if s.ndim == 2 and s.shape[1] == 0:
                return np.zeros((len(s), 0))
            raise ValueError("VersatileHiREPS has no contexts (context_dim=0): do not pass contexts")
        if contexts is None:
            raise ValueError(f"this optimiser has context_dim={c}: pass contexts of shape (n, {c})")
        s = np.array(contexts, dtype=float)
        if s.ndim == 1 and c == 1:
            s = s[:, None]
        if s.ndim != 2 or s.shape[1] != c or len(s) == 0:
            raise ValueError(f"contexts must have shape (n, {c}), got {s.shape}")
        if not np.all(np.isfinite(s)):
            raise ValueError("contexts contain NaN or inf")
        if n is not None and n != len(s):
            raise ValueError(f"n={n} does not match {len(s)} contexts")
        return s

    def _features(self, s: Array) -> Array:
        """Value-model features ψ(u) of u = s − c̄: 1, u and the products u_i u_j (i ≤ j), shape (n, p)."""
        u = s - self._ctx_center
        iu = np.triu_indices(self.context_dim)
        quad = (u[:, :, None] * u[:, None, :])[:, iu[0], iu[1]]
        return np.hstack([np.ones((len(s), 1)), u, quad])

    def _values_at(self, s: Array) -> Array:
        """V_o(s) of every option, shape (n, k)."""
        betas = np.array([o.beta for o in self._options])  # (k, p)
        low, high = np.array([o.value_range for o in self._options]).T
        return np.asarray(np.clip(self._features(s) @ betas.T, low, high))

    def _option_means(self, o: _Option, s: Array) -> Array:
        """Mean of option ``o`` per context, shape (n, d)."""
        if not self.context_dim:
            return np.tile(o.cma.mean, (len(s), 1))
        return np.asarray(o.cma.mean + (s - self._ctx_center) @ o.gains.T)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the whole optimiser state to an ``.npz`` file (no pickle); :func:`hireps.load` reads it."""
        _format.save(path, "VersatileHiREPS", self.to_state(), prefix="state/")

    # ----------------------------------------------------------------------------------------------
    # ask / tell
    # ----------------------------------------------------------------------------------------------

    def ask(self, n: int | None = None, contexts: ArrayLike | None = None) -> Array:
        """``n`` actions to evaluate, probes first (``last_probes_``), then samples of the options.

        ``last_options_`` gives the option index (in `policy_` order) that drew each row; -1 for probes and
        for draws of the initial distribution. With contexts (``context_dim`` > 0) pass ``contexts`` of shape
        (n, context_dim) instead of ``n``: row i is the action for context i (probes and draws of the initial
        distribution do not depend on it).
        """
        if self.context_dim:
            s = self._check_contexts(contexts, n)
            n = len(s)
        else:
            if contexts is not None and np.size(contexts):
                raise ValueError("VersatileHiREPS has no contexts (context_dim=0): do not pass contexts")
            if not isinstance(n, int | np.integer) or isinstance(n, bool) or n < 1:
                raise ValueError(f"ask needs a number of samples n >= 1, got {n!r}")
            n = int(n)
            s = np.zeros((n, 0))
        d = self.action_dim
        self._release_pending(set())  # an ask that was never told
        if self.context_dim:
            return self._ask_contextual(s)
        stage = self._stage
        probe_idx = [] if stage is None else [stage.queue.pop(0) for _ in range(min(n, len(stage.queue)))]
        rows, owners = [], []
        if probe_idx:
            assert stage is not None
            rows.append(stage.points[probe_idx])
            owners.append(np.full(len(probe_idx), -1, dtype=np.intp))
        rest = n - len(probe_idx)
        n_explore = rest if not self._options else min(rest, self._explore_wanted())
        if n_explore:
            z = self.rng_.standard_normal((n_explore, d))
            rows.append(self.init_mean + z @ self._chol0.T)
            owners.append(np.full(n_explore, -1, dtype=np.intp))
            rest -= n_explore
        if rest and self.context_dim:
            rows.append(self._sample_options(s[n - rest :], owners))
        elif rest:
            if self._options:
                counts = np.bincount(
                    stratified_choice(np.tile(self._shares(), (rest, 1)), self.rng_),
                    minlength=len(self._options),
                )
                for o, c in zip(self._options, counts, strict=True):
                    if c:
                        rows.append(o.cma.sample(int(c), self.rng_))
                        owners.append(np.full(int(c), o.id, dtype=np.intp))
        actions = np.vstack(rows) if rows else np.zeros((0, d))
        owner = np.concatenate(owners)
        point = np.concatenate(
            [np.array(probe_idx, dtype=np.intp), np.full(n - len(probe_idx), -1, dtype=np.intp)]
        )
        self._asks += 1
        self._pending = (self._asks, actions, owner, point)
        self._pending_s = s
        position = {o.id: i for i, o in enumerate(self._options)}
        self.last_options_ = np.array([position.get(int(i), -1) for i in owner], dtype=np.intp)
        self.last_probes_ = point >= 0
        return actions.copy()

    def _ask_contextual(self, s: Array) -> Array:
        """`ask` with contexts: whole probe groups first, each on rows of neighbouring contexts (spread over
        the contexts' range), then draws of the initial distribution, then the options' draws per context.

        A group larger than the batch (e.g. one episode at a time) is asked in parts, in unrelated contexts:
        its test then mixes contexts and is only as good as the reward's dependence on the context allows.
        """
        n, d = len(s), self.action_dim
        actions = np.empty((n, d))
        owner = np.full(n, -1, dtype=np.intp)
        point = np.full(n, -1, dtype=np.intp)
        stage = self._stage
        taken: list[list[int]] = []
        if stage is not None:
            while stage.queue and sum(map(len, taken)) < n:
                g = stage.groups[stage.queue[0]] if stage.queue[0] < len(stage.groups) else -1
                members = [stage.queue[0]] if g < 0 else [q for q in stage.queue if stage.groups[q] == g]
                if taken and sum(map(len, taken)) + len(members) > n:
                    break
                members = members[: n - sum(map(len, taken))]
                taken.append(members)
                stage.queue = [q for q in stage.queue if q not in members]
        if taken:
            assert stage is not None
            order = np.argsort(s[:, 0], kind="stable")  # neighbouring contexts (along the first dimension)
            m, q = sum(map(len, taken)), len(taken)
            start = 0
            for i, members in enumerate(taken):
                at = start + (i * (n - m)) // q
                rows = order[at : at + len(members)]
                if "recipes" in stage.info:  # contextual merge probes: made from the means at their contexts
                    by_id = {o.id: o for o in self._options}
                    for row, member in zip(rows, members, strict=True):
                        ia, ib, tt = stage.info["recipes"][member]
                        ma = self._option_means(by_id[int(ia)], s[row : row + 1])[0]
                        mb = self._option_means(by_id[int(ib)], s[row : row + 1])[0]
                        stage.points[member] = ma + tt * (mb - ma)
                actions[rows] = stage.points[members]
                point[rows] = members
                start += len(members)
        free = np.flatnonzero(point < 0)
        n_explore = len(free) if not self._options else min(len(free), self._explore_wanted())
        if n_explore:
            z = self.rng_.standard_normal((n_explore, d))
            actions[free[:n_explore]] = self.init_mean + z @ self._chol0.T
        rows = free[n_explore:]
        if len(rows):
            owners: list[IntArray] = []
            actions[rows] = self._sample_options(s[rows], owners)
            owner[rows] = owners[0]
        self._asks += 1
        self._pending = (self._asks, actions, owner, point)
        self._pending_s = s
        position = {o.id: i for i, o in enumerate(self._options)}
        self.last_options_ = np.array([position.get(int(i), -1) for i in owner], dtype=np.intp)
        self.last_probes_ = point >= 0
        return actions.copy()

    def _sample_options(self, s: Array, owners: list[IntArray]) -> Array:
        """One draw per context of ``s`` from the option the per-context shares choose; appends the owners."""
        choice = stratified_choice(self._row_shares(s), self.rng_)
        x = np.empty((len(s), self.action_dim))
        owner = np.empty(len(s), dtype=np.intp)
        for j, o in enumerate(self._options):
            mine = np.flatnonzero(choice == j)
            if len(mine):
                x[mine] = o.cma.sample(len(mine), self.rng_) + (s[mine] - self._ctx_center) @ o.gains.T
                owner[mine] = o.id
        owners.append(owner)
        return x

    def _explore_wanted(self) -> int:
        """Draws of the initial distribution still needed by the exploration in progress."""
        return max(0, self._explore_target - len(self._explore_f))

    def _release_pending(self, told: set[int]) -> None:
        """Consume the last ask: its probes not among the ``told`` rows go back to the front of the queue."""
        if self._pending is None:
            return
        _, _, _, point = self._pending
        if self._stage is not None:
            untold = [int(p) for i, p in enumerate(point) if p >= 0 and i not in told]
            groups = self._stage.groups
            grouped = {groups[p] for p in untold if p < len(groups) and groups[p] >= 0}
            if grouped:  # a contextual group is asked again as a whole (its rewards belong together)
                asked = [int(p) for p in point if p >= 0]
                untold = [p for p in asked if p in untold or (p < len(groups) and groups[p] in grouped)]
            self._stage.queue[:0] = [p for p in untold if p not in self._stage.queue]
        self._pending = None

    def tell(
        self, actions: ArrayLike, rewards: ArrayLike, contexts: ArrayLike | None = None
    ) -> VersatileInfo:
        """Report the rewards (maximised) of rows of the last :meth:`ask` (any subset, any order); update."""
        if not self.context_dim and contexts is not None and np.size(contexts):
            raise ValueError("VersatileHiREPS has no contexts (context_dim=0): do not pass contexts")
        if self._pending is None:
            raise ValueError("tell without a pending ask: call ask first (each ask is told once)")
        _, asked, owner, point = self._pending
        _, r, rows = told_rows(asked, actions, rewards)
        s = self._pending_s[rows]
        if self.context_dim and contexts is not None:
            if not np.array_equal(self._check_contexts(contexts, len(rows)), s):
                raise ValueError("told contexts differ from the contexts the actions were asked for")
        self._release_pending(set(rows))
        if self.context_dim and len(self._ctx_sample) < _CONTEXT_SAMPLE:
            self._ctx_sample = np.vstack([self._ctx_sample, s[: _CONTEXT_SAMPLE - len(self._ctx_sample)]])

        by_id = {o.id: o for o in self._options}
        n_probes = 0
        for k, (row, reward) in enumerate(zip(rows, r, strict=True)):
            if point[row] >= 0:
                assert self._stage is not None
                self._stage.values[point[row]] = reward
                n_probes += 1
            elif owner[row] >= 0:
                opt = by_id.get(int(owner[row]))
                if opt is not None:
                    opt.pending_x.append(asked[row])
                    opt.pending_f.append(float(reward))
                    opt.pending_s.append(s[k])
                    self._since_merge += 1
                    self._since_discovery += 1
            elif self._explore_target:
                self._explore_x = np.vstack([self._explore_x, asked[row]])
                self._explore_f = np.append(self._explore_f, reward)
        self.n_evaluations_ += len(rows)
        self.n_probes_ += n_probes

        for o in self._options:
            while len(o.pending_f) >= self._lam:
                x = np.array(o.pending_x[: self._lam])
                f = np.array(o.pending_f[: self._lam])
                sc = np.array(o.pending_s[: self._lam]).reshape(self._lam, self.context_dim)
                del o.pending_x[: self._lam], o.pending_f[: self._lam], o.pending_s[: self._lam]
                if self.context_dim:
                    self._contextual_generation(o, x, sc, f)
                else:
                    generation(o.cma, x, f, self._cma, self._max_std, self._min_std)
                    o.value, o.spread = float(f.mean()), float(f.std())
                o.trace = [*o.trace, o.value][-(_TRACE + 1) :]

        deleted: list[tuple[int, str]] = []
        seeded = 0
        if self._stage is not None and self._stage.done():
            kind = self._stage.kind
            if kind in ("seed1", "seed2"):
                seeded = self._advance_seeding()
            elif kind == "merge":
                deleted = self._finish_merge()
            else:
                seeded = self._finish_reseed()
        if self._stage is None and self._explore_target and not self._explore_wanted():
            if self._phase == "explore":
                self._phase = "seed"
            self._start_seeding()
        if (
            self._phase == "search"
            and self._stage is None
            and not self._explore_target
            and self.discovery
            and self._since_discovery >= self.discovery * 2**self._discoveries * self._explore_n
            and all(o.spread <= 1e-6 * self._explore_spread for o in self._options)
        ):
            self._explore_target = self._explore_n  # a new exploration: basins missed so far
            self._discoveries += 1
            self._since_discovery = 0
        if (
            self._phase == "search"
            and self._stage is None
            and len(self._options) > 1
            and self._since_merge >= self.merge_every * self._lam * len(self._options)
        ):
            self._start_merge()
        self._update_gating()

        info = VersatileInfo(
            iteration=len(self.history_) + 1,
            phase=self._phase,
            n_options=len(self._options),
            n_told=len(rows),
            n_probes=n_probes,
            probes_total=self.n_probes_,
            mean_reward=float(np.mean(r)) if len(r) else float("nan"),
            noise=self.noise_,
            option_ids=tuple(int(o.id) for o in self._options),
            shares=tuple(float(x) for x in self.shares_()) if self._options else (),
            values=tuple(float(o.value) for o in self._options),
            sigmas=tuple(o.cma.max_std() for o in self._options),
            deleted=tuple(deleted),
            seeded=seeded,
        )
        self.history_.append(info)
        return info

    # ----------------------------------------------------------------------------------------------
    # Allocation and gating
    # ----------------------------------------------------------------------------------------------

    def _shares(self) -> Array:
        if not self._options:
            return np.ones(1)
        values = np.array([o.value for o in self._options])
        spreads = np.array([o.spread for o in self._options])
        # What an option may still gain: its recent improvement per generation over `horizon` more
        # generations, plus `optimism` reward spreads. Until its trace is full it is a contender.
        gain = np.array(
            [
                np.inf
                if len(o.trace) <= _TRACE
                else self.horizon * max(0.0, (o.trace[-1] - o.trace[0]) / _TRACE)
                for o in self._options
            ]
        )
        contender = values + gain + self._optimism * spreads >= values.max()
        w = np.where(contender, 1.0, self.low_share)
        return w / w.sum()

    def _row_shares(self, s: Array) -> Array:
        """Per-context shares, shape (n, k): at each context the options that could still be the best there
        (value, plus what they may still gain, reaches the best value at that context) get equal shares, the
        others ``low_share`` of one; so an option that is best in part of the context space keeps its
        contender's share there."""
        if not self._options:
            return np.ones((len(s), 1))
        values = self._values_at(s)
        spreads = np.array([o.spread for o in self._options])
        gain = np.array([self._gain(o) for o in self._options])
        contender = values + gain + self._optimism * spreads >= values.max(axis=1, keepdims=True)
        w = np.where(contender, 1.0, self.low_share)
        return np.asarray(w / w.sum(axis=1, keepdims=True))

    def _gain(self, o: _Option) -> float:
        """What an option may still gain: its recent improvement per generation over `horizon` more
        generations (inf until its trace is full)."""
        if len(o.trace) <= _TRACE:
            return float("inf")
        return self.horizon * max(0.0, (o.trace[-1] - o.trace[0]) / _TRACE)

    def _contextual_generation(self, o: _Option, x: Array, s: Array, f: Array) -> None:
        """One contextual CMA-ES generation of option ``o`` on its λ samples (x, s, f).

        The contextual form of active CMA-ES (after Abdolmaleki et al., IJCAI 2017): samples are ranked by
        their *advantage* f − V(s) over a value model V(s) = ψ(s)ᵀβ fitted to this generation by least
        squares (rewards of different contexts are not comparable), and the mean m(s) = m + K (s − c̄) is
        refitted by the positively weighted linear regression of the samples on the context. Everything
        else is the ordinary generation on the samples moved to the centre context, x − K (s − c̄): their
        deviations y = (x − m(s))/σ are what CMA-ES sees, and the regression's weighted mean shift equals
        CMA-ES's y_w exactly, so step-size control and the covariance update are unchanged.
        """
        u = s - self._ctx_center
        psi = self._features(s)
        beta = np.linalg.lstsq(psi, f, rcond=None)[0]
        advantage = f - psi @ beta
        p = self._cma
        order = np.argsort(-advantage, kind="stable")[: p.mu]
        w = p.weights[: p.mu]
        sigma = o.cma.sigma
        moved = x - u @ o.gains.T
        y = (moved[order] - o.cma.mean) / sigma
        uu = u[order]
        u_bar = w @ uu
        du, dy = uu - u_bar, y - w @ y
        var = float(np.trace(np.cov(self._ctx_sample.T).reshape(self.context_dim, -1)))
        gram = (du.T * w) @ du + _GAIN_RIDGE * max(var, 1e-12) / self.context_dim * np.eye(self.context_dim)
        delta = np.linalg.solve(gram, (du.T * w) @ dy).T  # (d, c): gain change, in σ units
        generation(o.cma, moved, advantage, p, self._max_std, self._min_std)
        o.cma.mean = o.cma.mean - sigma * delta @ u_bar
        o.gains = o.gains + sigma * delta
        o.beta = np.asarray(beta, dtype=np.float64)
        # A quadratic fitted on contexts where the option was sampled must not promise, elsewhere, more than
        # any of its samples got (an unclipped extrapolation once made a poor option "best" at s > 0.9).
        o.value_range = (float(f.min()), float(f.max()))
        o.value = float(np.mean(np.clip(self._features(self._ctx_sample) @ beta, *o.value_range)))
        o.spread = float(advantage.std())

    def _update_gating(self) -> None:
        """p'(o) ∝ p(o) exp(V_o / η) with the smallest η such that KL(p'‖p) ≤ ε_g (bisection on log η)."""
        if not self._options:
            self._priors = np.zeros(0)
            return
        k = len(self._options)
        if len(self._priors) != k:
            self._priors = np.full(k, 1.0 / k)
        values = np.array([o.value for o in self._options])
        log_p = np.log(np.maximum(self._priors, 1e-300))
        advantage = values - values.max()
        if np.all(advantage == 0):
            return

        def tilt(log_eta: float) -> tuple[Array, float]:
            logits = log_p + advantage / np.exp(log_eta)
            logits -= logits.max()
            new = np.exp(logits)
            new /= new.sum()
            kl = float(np.sum(new * (np.log(np.maximum(new, 1e-300)) - log_p)))
            return new, kl

        scale = float(np.abs(advantage).max())
        lo, hi = np.log(scale) - 30.0, np.log(scale) + 30.0
        new, kl = tilt(lo)
        if kl > self.epsilon_gating:
            for _ in range(60):
                mid = (lo + hi) / 2
                if tilt(mid)[1] > self.epsilon_gating:
                    lo = mid
                else:
                    hi = mid
            new, _ = tilt(hi)
        # A floor keeps every option's prior positive (a prior of zero would make it unselectable forever).
        new = np.maximum(new, 1e-12)
        self._priors = new / new.sum()

    # ----------------------------------------------------------------------------------------------
    # Discovery: hill-valley clustering of the exploration samples
    # ----------------------------------------------------------------------------------------------

    def _whiten(self, x: Array) -> Array:
        """Coordinates in which the initial covariance is the identity (Mahalanobis distances under Σ₀)."""
        from scipy.linalg import solve_triangular

        return solve_triangular(self._chol0, (x - self.init_mean).T, lower=True).T

    def _start_seeding(self) -> None:
        """Hill-valley tests of the best exploration samples against their nearest better ones.

        Points 0..k-1 of the stage are the live options' means (a later discovery: their basins are held
        already; counted as better than any candidate), then the candidates, best first.
        """
        if np.isnan(self._explore_spread):
            self._explore_spread = float(np.std(self._explore_f))
        order = np.argsort(-self._explore_f, kind="stable")
        n_cand = max(2, int(np.ceil(self.seed_fraction * len(order))))
        cand = order[:n_cand]
        k = len(self._options)
        held = np.array([o.cma.mean for o in self._options]).reshape(k, self.action_dim)
        stage = _Stage("seed1", held, np.full(k, np.nan), list(range(k)), [])
        stage.points = np.vstack([stage.points, self._explore_x[cand]])
        stage.values = np.concatenate([stage.values, self._explore_f[cand]])
        if np.isnan(self.noise_) and not self.context_dim:  # noise: re-evaluate the best few candidates once
            repeats = stage.add_points(stage.points[k : k + min(5, n_cand)])
            stage.noise_pairs = [[k + i, j] for i, j in enumerate(repeats)]
        elif np.isnan(self.noise_):  # contextual: twice each, in neighbouring contexts
            for i in range(k, k + min(5, n_cand)):
                stage.noise_pairs.append(stage.add_points(stage.points[[i, i]], stage.new_group()))
        z = self._whiten(stage.points[: k + n_cand])
        second: dict[str, int] = {}
        for j in range(k if k else 1, k + n_cand):
            dist = np.sum((z[:j] - z[j]) ** 2, axis=1)
            near = np.argsort(dist, kind="stable")[:2]
            stage.add_test(j, int(near[0]), fresh=bool(self.context_dim))
            if len(near) > 1:
                second[str(j)] = int(near[1])
        stage.info = {"n_held": k, "n_points": k + n_cand, "second": second, "edges": []}
        self._stage = stage
        self._explore_x, self._explore_f = np.zeros((0, self.action_dim)), np.zeros(0)
        self._explore_target = 0

    def _advance_seeding(self) -> int:
        stage = self._stage
        assert stage is not None
        if stage.kind == "seed1" and stage.noise_pairs:
            pairs = np.array(stage.noise_pairs, dtype=np.intp).reshape(-1, 2)
            diffs = stage.values[pairs[:, 0]] - stage.values[pairs[:, 1]]
            self.noise_ = float(np.sqrt(np.mean(diffs**2) / 2))
        edges: list[list[int]] = list(stage.info["edges"])
        valley: list[int] = []
        for test in stage.tests:
            if stage.one_basin(test, self.noise_):
                edges.append([test[0], test[1]])
            else:
                valley.append(test[0])
        second = stage.info["second"]
        retry = [j for j in valley if str(j) in second] if stage.kind == "seed1" else []
        if retry:
            n_points = stage.info["n_points"]
            nxt = _Stage("seed2", stage.points[:n_points].copy(), stage.values[:n_points].copy(), [], [])
            for j in retry:
                nxt.add_test(j, second[str(j)], fresh=bool(self.context_dim))
            nxt.info = {**stage.info, "second": {}, "edges": edges}
            self._stage = nxt
            return 0
        return self._seed_options(stage, edges)

    def _seed_options(self, stage: _Stage, edges: list[list[int]]) -> int:
        n_held, n_points = stage.info["n_held"], stage.info["n_points"]
        parent = list(range(n_points))

        def root(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for a, b in edges:
            ra, rb = root(a), root(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)  # held means first, then best first: the root is the best
        roots = sorted({root(i) for i in range(n_points)})
        seeds = [r for r in roots if r >= n_held][: max(0, self.n_options - n_held)]
        if self.context_dim and not n_held and len(self._ctx_sample):
            self._ctx_center = self._ctx_sample.mean(axis=0)
        z_all = self._whiten(stage.points[[*range(n_held), *seeds]])
        x, z = stage.points[seeds], z_all[n_held:]
        for k, s in enumerate(seeds):
            others = np.delete(z_all, n_held + k, axis=0)
            nearest = float(np.sqrt(np.min(np.sum((others - z[k]) ** 2, axis=1)))) if len(others) else np.inf
            step = self._sigma0 * min(self.seed_step, 0.5 * nearest / np.sqrt(self.action_dim))
            self._add_option(x[k], float(stage.values[s]), step)
        self._stage = None
        self._phase = "search"
        self._since_merge = 0
        self._extend_priors()
        return len(seeds)

    def _add_option(self, point: Array, value: float, step: float, reseeded: bool = False) -> None:
        cma = CMAState.start(point, step)
        cma.cov = self.init_cov / self._sigma0**2
        option = _Option(self._next_id, cma, value, seed_point=point.copy(), seed_value=value, seed_step=step)
        option.reseeded = reseeded
        c = self.context_dim
        option.gains = np.zeros((self.action_dim, c))
        option.beta = np.zeros(1 + c + c * (c + 1) // 2)
        option.beta[0] = value
        self._options.append(option)
        self._next_id += 1

    # ----------------------------------------------------------------------------------------------
    # Deletion: an option dominated by another in the same basin
    # ----------------------------------------------------------------------------------------------

    def _start_merge(self) -> None:
        self._merge_round += 1
        self._since_merge = 0
        opts = self._options
        order = np.argsort([o.value for o in opts], kind="stable")  # worst first
        means = np.array([o.cma.mean for o in opts])
        chosen: list[tuple[int, int]] = []
        seen: set[tuple[int, int]] = set()
        dists = np.array([self._mahalanobis2(o, means) for o in opts])  # (k, k): row under option i
        for i in order:
            dist = dists[i].copy()
            dist[i] = np.inf
            # Only the nearest option: a farther one is more likely behind other basins, where a
            # few interior points can miss the valleys.
            j = int(np.argmin(dist))
            if j == i or not np.isfinite(dist[j]):
                continue
            if min(dist[j], dists[j, i]) > _FAR**2:
                # Each option is far narrower than their separation: two converged searches in one basin
                # would have met (duplicates shrink towards the same optimum, at distances of a few σ).
                continue
            a, b = opts[i].id, opts[j].id
            key = (min(a, b), max(a, b))
            retest = self._backoff.get(key)
            if (retest is not None and retest[0] > self._merge_round) or key in seen:
                continue
            if key in self._valleys and not self._moved(
                key, means[i] if a < b else means[j], means[j] if a < b else means[i]
            ):
                continue  # neither mean moved much since a valley was found between them: same answer
            seen.add(key)
            chosen.append((int(i), j))
        if not chosen:
            return
        if self.context_dim:
            self._stage = self._contextual_merge_stage([(opts[i].id, opts[j].id) for i, j in chosen])
            return
        involved = sorted({k for pair in chosen for k in pair})
        stage = _Stage("merge", np.zeros((0, self.action_dim)), np.zeros(0), [], [])
        at = dict(zip(involved, stage.add_points(means[involved]), strict=True))
        for i, j in chosen:
            stage.add_test(at[i], at[j])
        stage.info = {"pairs": [[opts[i].id, opts[j].id] for i, j in chosen]}
        self._stage = stage

    def _contextual_merge_stage(self, pairs: list[tuple[int, int]]) -> _Stage:
        """Hill-valley tests of option pairs with contexts: each pair in `_MERGE_CONTEXTS` groups of five
        probes in neighbouring contexts — both means and the chord between them, made at ask time from the
        means *at each row's own context* (a mean that follows its context keeps its reward; a fixed action
        would not)."""
        d = self.action_dim
        stage = _Stage("merge", np.zeros((0, d)), np.zeros(0), [], [])
        recipes: list[list[float]] = []
        tested: list[list[int]] = []
        for a, b in pairs:
            for _ in range(_MERGE_CONTEXTS):
                ends = stage.add_points(np.zeros((2, d)), stage.new_group())
                ys = stage.add_points(np.zeros((3, d)), stage.groups[ends[0]])
                stage.tests.append([*ends, *ys, *ends])
                recipes += [[a, b, 0.0], [a, b, 1.0], *([a, b, t] for t in _CHORD)]
                tested.append([a, b])
        stage.info = {"pairs": tested, "recipes": recipes}
        return stage

    def _finish_merge(self) -> list[tuple[int, str]]:
        if self.context_dim:
            return self._finish_contextual_merge()
        stage = self._stage
        assert stage is not None
        self._stage = None
        by_id = {o.id: o for o in self._options}
        deleted: list[tuple[int, str]] = []
        gone: set[int] = set()
        reseed = _Stage("reseed", np.zeros((0, self.action_dim)), np.zeros(0), [], [])
        steps: list[float] = []
        for test, (ia, ib) in zip(stage.tests, stage.info["pairs"], strict=True):
            if ia in gone or ib in gone or ia not in by_id or ib not in by_id:
                continue
            key = (min(ia, ib), max(ia, ib))
            if stage.one_basin(test, self.noise_):
                a, b = by_id[ia], by_id[ib]
                loser, winner = (a, b) if a.value < b.value else (b, a)
                gone.add(loser.id)
                if not loser.reseeded and len(loser.seed_point):
                    # Did the loser drift out of the basin it was started in? Test its seed against the
                    # winner's mean; a valley means that basin has lost its option: it gets a new one.
                    w = test[0] if winner.id == ia else test[1]
                    points = np.array([loser.seed_point, stage.points[w]])
                    at = len(reseed.points)
                    reseed.points = np.vstack([reseed.points, points])
                    reseed.values = np.concatenate([reseed.values, [loser.seed_value, stage.values[w]]])
                    reseed.add_test(at, at + 1)
                    steps.append(loser.seed_step / 2)
                self._backoff.pop(key, None)
                deleted.append(
                    (
                        loser.id,
                        f"same basin as option {winner.id} (hill-valley test), "
                        f"value {loser.value:.6g} < {winner.value:.6g}",
                    )
                )
            else:
                self._back_off(key)
                xa, xb = stage.points[test[0]].copy(), stage.points[test[1]].copy()
                self._valleys[key] = (xa, xb) if ia < ib else (xb, xa)
        self._remove_options(gone)
        if reseed.tests:
            reseed.info = {"steps": steps}
            self._stage = reseed
        return deleted

    def _finish_contextual_merge(self) -> list[tuple[int, str]]:
        """Delete the worse of two options found in one basin at every tested context — unless at some
        context seen it is better than the other by more than their values' standard errors (an option best
        somewhere is never deleted). No basin memory: a deleted option's basin is the winner's everywhere."""
        stage = self._stage
        assert stage is not None
        self._stage = None
        by_id = {o.id: o for o in self._options}
        position = {o.id: k for k, o in enumerate(self._options)}
        verdicts: dict[tuple[int, int], bool] = {}
        for test, (ia, ib) in zip(stage.tests, stage.info["pairs"], strict=True):
            key = (int(ia), int(ib))
            verdicts[key] = verdicts.get(key, True) and stage.one_basin(test, self.noise_)
        values = self._values_at(self._ctx_sample)
        deleted: list[tuple[int, str]] = []
        gone: set[int] = set()
        for (ia, ib), one in verdicts.items():
            if ia in gone or ib in gone or ia not in by_id or ib not in by_id:
                continue
            key = (min(ia, ib), max(ia, ib))
            a, b = by_id[ia], by_id[ib]
            loser, winner = (a, b) if a.value < b.value else (b, a)
            tol = 2 * (a.spread + b.spread) / np.sqrt(self._lam)
            best_somewhere = bool(
                np.any(values[:, position[loser.id]] > values[:, position[winner.id]] + tol)
            )
            if one and not best_somewhere:
                gone.add(loser.id)
                self._backoff.pop(key, None)
                deleted.append(
                    (
                        loser.id,
                        f"same basin as option {winner.id} at {_MERGE_CONTEXTS} contexts (hill-valley), "
                        f"value {loser.value:.6g} < {winner.value:.6g}",
                    )
                )
            else:
                self._back_off(key)
                if not one:
                    ma, mb = by_id[key[0]].cma.mean.copy(), by_id[key[1]].cma.mean.copy()
                    self._valleys[key] = (ma, mb)
        self._remove_options(gone)
        return deleted

    def _remove_options(self, gone: set[int]) -> None:
        """Delete the options with these ids, with their priors, back-offs and recorded valleys."""
        if not gone:
            return
        keep = [k for k, o in enumerate(self._options) if o.id not in gone]
        self._options = [self._options[k] for k in keep]
        self._priors = self._priors[keep] / self._priors[keep].sum()
        self._backoff = {k: v for k, v in self._backoff.items() if not (set(k) & gone)}
        self._valleys = {k: v for k, v in self._valleys.items() if not (set(k) & gone)}

    def _back_off(self, key: tuple[int, int]) -> None:
        """A pair kept apart is tested again only after twice as many deletion rounds as last time."""
        wait = 2 * self._backoff.get(key, (0, 1))[1]
        self._backoff[key] = (self._merge_round + wait, wait)

    def _finish_reseed(self) -> int:
        stage = self._stage
        assert stage is not None
        self._stage = None
        new = 0
        for test, step in zip(stage.tests, stage.info["steps"], strict=True):
            if len(self._options) < self.n_options and not stage.one_basin(test, self.noise_):
                self._add_option(stage.points[test[0]].copy(), float(stage.values[test[0]]), step, True)
                new += 1
        self._extend_priors()
        return new

    def _extend_priors(self) -> None:
        """Options added since the priors were set start at the mean prior 1/k; the others share the rest."""
        k, new = len(self._options), len(self._options) - len(self._priors)
        if new:
            priors = np.concatenate([self._priors * (1 - new / k), np.full(new, 1 / k)])
            self._priors = priors / priors.sum()

    @staticmethod
    def _mahalanobis2(option: _Option, x: Array) -> Array:
        """Squared Mahalanobis distances of the rows of ``x`` from ``option`` under its σ²C."""
        b, dd = option.cma.eig()
        scale = option.cma.sigma * np.maximum(dd, 1e-7 * dd.max())  # C's condition is <= 1e14
        return np.asarray(np.sum(((x - option.cma.mean) @ b / scale) ** 2, axis=1))

    def _moved(self, key: tuple[int, int], ma: Array, mb: Array) -> bool:
        """Whether either mean moved by more than a tenth of their distance since the valley test."""
        xa, xb = self._valleys[key]
        za, zb, ya, yb = self._whiten(np.array([xa, xb, ma, mb]))
        return bool(max(np.linalg.norm(ya - za), np.linalg.norm(yb - zb)) > 0.1 * np.linalg.norm(zb - za))

    # ----------------------------------------------------------------------------------------------
    # State (the file format is hireps.io's)
    # ----------------------------------------------------------------------------------------------

    _PARAMS = (
        "n_options",
        "n_explore",
        "seed_fraction",
        "popsize",
        "alpha_cov",
        "seed_step",
        "low_share",
        "optimism",
        "merge_every",
        "horizon",
        "discovery",
        "epsilon_gating",
        "context_dim",
    )

    def get_params(self) -> dict[str, Any]:
        """The constructor's hyper-parameters (JSON-able)."""
        return {name: getattr(self, name) for name in self._PARAMS}

    def to_state(self) -> tuple[dict[str, Any], dict[str, Array]]:
        """(JSON-able metadata, named arrays): everything the optimiser's future depends on."""
        d, c = self.action_dim, self.context_dim
        opts = self._options
        p = 1 + c + c * (c + 1) // 2
        arrays: dict[str, Any] = {
            "options/gains": np.array([o.gains for o in opts], dtype=float).reshape(len(opts), d, c),
            "options/betas": np.array([o.beta for o in opts], dtype=float).reshape(len(opts), p),
            "options/value_ranges": np.array([o.value_range for o in opts], dtype=float).reshape(
                len(opts), 2
            ),
            "options/pending_s": np.array([x for o in opts for x in o.pending_s], dtype=float).reshape(
                sum(len(o.pending_s) for o in opts), c
            ),
            "contexts/sample": self._ctx_sample,
            "contexts/center": self._ctx_center,
            "init_mean": self.init_mean,
            "init_cov": self.init_cov,
            "options/ids": np.array([o.id for o in opts], dtype=np.int64),
            "options/means": np.array([o.cma.mean for o in opts]).reshape(len(opts), d),
            "options/sigmas": np.array([o.cma.sigma for o in opts], dtype=float),
            "options/covs": np.array([o.cma.cov for o in opts]).reshape(len(opts), d, d),
            "options/p_sigma": np.array([o.cma.p_sigma for o in opts]).reshape(len(opts), d),
            "options/p_c": np.array([o.cma.p_c for o in opts]).reshape(len(opts), d),
            "options/generations": np.array([o.cma.generations for o in opts], dtype=np.int64),
            "options/values": np.array([o.value for o in opts], dtype=float),
            "options/spreads": np.array([o.spread for o in opts], dtype=float),
            "options/priors": np.asarray(self._priors, dtype=float),
            "options/seed_points": np.array([o.seed_point for o in opts], dtype=float).reshape(len(opts), d),
            "options/seed_values": np.array([o.seed_value for o in opts], dtype=float),
            "options/seed_steps": np.array([o.seed_step for o in opts], dtype=float),
            "options/reseeded": np.array([o.reseeded for o in opts], dtype=bool),
            "options/traces": np.array(
                [o.trace + [np.nan] * (_TRACE + 1 - len(o.trace)) for o in opts], dtype=float
            ).reshape(len(opts), _TRACE + 1),
            "options/pending_owner": np.array([o.id for o in opts for _ in o.pending_f], dtype=np.int64),
            "options/pending_x": np.array([x for o in opts for x in o.pending_x]).reshape(-1, d),
            "options/pending_f": np.array([f for o in opts for f in o.pending_f], dtype=float),
            "explore/x": self._explore_x,
            "explore/f": self._explore_f,
            "last_options": self.last_options_.astype(np.int64),
            "last_probes": self.last_probes_.astype(bool),
            "valleys/pairs": np.array(list(self._valleys), dtype=np.int64).reshape(-1, 2),
            "valleys/means": np.array(list(self._valleys.values()), dtype=float).reshape(-1, 2, d),
        }
        stage = None
        if self._stage is not None:
            s = self._stage
            arrays["stage/points"], arrays["stage/values"] = s.points, s.values
            stage = {
                "kind": s.kind,
                "queue": s.queue,
                "tests": s.tests,
                "noise_pairs": s.noise_pairs,
                "groups": s.groups,
                "info": s.info,
            }
        pending = None
        if self._pending is not None:
            ask_id, actions, owner, point = self._pending
            arrays["pending/actions"] = actions
            arrays["pending/contexts"] = self._pending_s
            arrays["pending/owner"], arrays["pending/point"] = owner.astype(np.int64), point.astype(np.int64)
            pending = int(ask_id)
        history = [
            {**vars(h), "deleted": [list(x) for x in h.deleted]} for h in self.history_
        ]  # small records; NaN is written as JSON's NaN extension and read back by json
        bit_generator = self.rng_.bit_generator
        meta = {
            "action_dim": d,
            "params": self.get_params(),
            "rng": {"bit_generator": type(bit_generator).__name__, "state": bit_generator.state},
            "phase": self._phase,
            "noise": self.noise_,
            "n_evaluations": self.n_evaluations_,
            "n_probes": self.n_probes_,
            "next_id": self._next_id,
            "since_merge": self._since_merge,
            "explore_target": self._explore_target,
            "since_discovery": self._since_discovery,
            "discoveries": self._discoveries,
            "explore_spread": self._explore_spread,
            "merge_round": self._merge_round,
            "backoff": [[a, b, r, w] for (a, b), (r, w) in self._backoff.items()],
            "asks": self._asks,
            "pending": pending,
            "stage": stage,
        }
        arrays["history"] = np.array(json.dumps(history))
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, Array]) -> VersatileHiREPS:
        """Rebuild what `to_state` described (``ValueError`` / ``KeyError`` for anything inconsistent)."""
        params = dict(meta["params"])
        params.setdefault("context_dim", 0)  # files written before contexts existed
        if set(params) != set(cls._PARAMS):
            raise ValueError(f"parameters {sorted(params)} do not match VersatileHiREPS")
        opt = cls(
            int(meta["action_dim"]), init_mean=arrays["init_mean"], init_cov=arrays["init_cov"], **params
        )
        name = meta["rng"]["bit_generator"]
        if name not in ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64"):
            raise ValueError(f"unknown bit generator {name!r}")
        bit_generator = getattr(np.random, name)()
        bit_generator.state = meta["rng"]["state"]
        opt.rng_ = np.random.Generator(bit_generator)
        d, c = opt.action_dim, opt.context_dim
        ids = arrays["options/ids"]
        k = len(ids)
        n_features = 1 + c + c * (c + 1) // 2
        contextual = {
            "options/gains": np.zeros((k, d, 0)),
            "options/betas": arrays["options/values"].reshape(k, 1),
            "options/value_ranges": np.tile([-np.inf, np.inf], (k, 1)),
            "options/pending_s": np.zeros((len(arrays["options/pending_f"]), 0)),
            "contexts/sample": np.zeros((0, 0)),
            "contexts/center": np.zeros(0),
        }
        if c:
            missing = [key for key in contextual if key not in arrays]
            if missing:
                raise KeyError(f"a contextual optimiser's state needs {missing}")
        arrays = {**contextual, **arrays}  # files written before contexts existed have none
        shapes = {
            "options/gains": (k, d, c),
            "options/betas": (k, n_features),
            "options/value_ranges": (k, 2),
            "options/pending_s": (len(arrays["options/pending_f"]), c),
            "contexts/center": (c,),
            "options/means": (k, d),
            "options/sigmas": (k,),
            "options/covs": (k, d, d),
            "options/p_sigma": (k, d),
            "options/p_c": (k, d),
            "options/generations": (k,),
            "options/values": (k,),
            "options/spreads": (k,),
            "options/priors": (k,),
            "options/traces": (k, _TRACE + 1),
            "options/seed_points": (k, d),
            "options/seed_values": (k,),
            "options/seed_steps": (k,),
            "options/reseeded": (k,),
        }
        for key, shape in shapes.items():
            if arrays[key].shape != shape:
                raise ValueError(f"{key} has shape {arrays[key].shape}, expected {shape}")
        finite: tuple[str, ...] = (
            "means",
            "sigmas",
            "covs",
            "p_sigma",
            "p_c",
            "values",
            "priors",
            "seed_points",
            "pending_x",
        )
        finite = (*finite, "gains", "betas", "pending_s")
        for key in [f"options/{name}" for name in finite] + ["explore/x", "explore/f", "contexts/sample"]:
            if not np.all(np.isfinite(np.asarray(arrays[key], dtype=float))):
                raise ValueError(f"{key} contains NaN or inf")
        if np.any(np.isnan(arrays["options/spreads"])) or np.any(arrays["options/sigmas"] <= 0):
            raise ValueError("options/spreads contains NaN or options/sigmas is not positive")
        for i in range(k):
            cma = CMAState(
                arrays["options/means"][i].copy(),
                float(arrays["options/sigmas"][i]),
                arrays["options/covs"][i].copy(),
                arrays["options/p_sigma"][i].copy(),
                arrays["options/p_c"][i].copy(),
                int(arrays["options/generations"][i]),
            )
            o = _Option(
                int(ids[i]), cma, float(arrays["options/values"][i]), float(arrays["options/spreads"][i])
            )
            o.trace = [float(v) for v in arrays["options/traces"][i] if np.isfinite(v)]
            o.seed_point = arrays["options/seed_points"][i].copy()
            o.seed_value = float(arrays["options/seed_values"][i])
            o.seed_step = float(arrays["options/seed_steps"][i])
            o.reseeded = bool(arrays["options/reseeded"][i])
            mine = arrays["options/pending_owner"] == ids[i]
            o.pending_x = list(arrays["options/pending_x"][mine])
            o.pending_f = [float(f) for f in arrays["options/pending_f"][mine]]
            o.pending_s = list(np.asarray(arrays["options/pending_s"], dtype=float)[mine])
            o.gains = np.array(arrays["options/gains"][i], dtype=float)
            o.beta = np.array(arrays["options/betas"][i], dtype=float)
            low, high = (float(v) for v in arrays["options/value_ranges"][i])
            if np.isnan(low) or np.isnan(high) or low > high:
                raise ValueError("options/value_ranges must hold intervals low <= high")
            o.value_range = (low, high)
            opt._options.append(o)
        opt._priors = np.array(arrays["options/priors"], dtype=float)
        opt._ctx_sample = np.array(arrays["contexts/sample"], dtype=float)
        if opt._ctx_sample.ndim != 2 or opt._ctx_sample.shape[1] != c:
            opt._ctx_sample = opt._ctx_sample.reshape(0, c) if not opt._ctx_sample.size else opt._ctx_sample
            if opt._ctx_sample.shape[1:] != (c,):
                raise ValueError(f"contexts/sample has shape {opt._ctx_sample.shape}, expected (m, {c})")
        opt._ctx_center = np.array(arrays["contexts/center"], dtype=float)
        opt._explore_x = np.array(arrays["explore/x"], dtype=float).reshape(-1, d)
        opt._explore_f = np.array(arrays["explore/f"], dtype=float)
        opt.last_options_ = np.asarray(arrays["last_options"], dtype=np.intp)
        opt.last_probes_ = np.asarray(arrays["last_probes"], dtype=bool)
        if meta["phase"] not in _PHASES:
            raise ValueError(f"unknown phase {meta['phase']!r}")
        opt._phase = meta["phase"]
        opt.noise_ = float(meta["noise"])
        opt.n_evaluations_, opt.n_probes_ = int(meta["n_evaluations"]), int(meta["n_probes"])
        opt._next_id, opt._since_merge = int(meta["next_id"]), int(meta["since_merge"])
        opt._merge_round = int(meta["merge_round"])
        opt._explore_target = int(meta["explore_target"])
        opt._since_discovery, opt._discoveries = int(meta["since_discovery"]), int(meta["discoveries"])
        opt._explore_spread = float(meta["explore_spread"])
        opt._backoff = {(int(a), int(b)): (int(r), int(w)) for a, b, r, w in meta["backoff"]}
        pairs, pair_means = arrays["valleys/pairs"], arrays["valleys/means"]
        if pair_means.shape != (len(pairs), 2, d):
            raise ValueError(f"valleys/means has shape {pair_means.shape}, expected {(len(pairs), 2, d)}")
        opt._valleys = {
            (int(a), int(b)): (m[0].copy(), m[1].copy()) for (a, b), m in zip(pairs, pair_means, strict=True)
        }
        opt._asks = int(meta["asks"])
        if meta["stage"] is not None:
            s = meta["stage"]
            if s["kind"] not in ("seed1", "seed2", "merge", "reseed"):
                raise ValueError(f"unknown stage {s['kind']!r}")
            opt._stage = _Stage(
                s["kind"],
                np.array(arrays["stage/points"], dtype=float),
                np.array(arrays["stage/values"], dtype=float),
                [int(i) for i in s["queue"]],
                [[int(i) for i in t] for t in s["tests"]],
                [[int(i) for i in t] for t in s["noise_pairs"]],
                s["info"],
                [int(g) for g in s.get("groups", [])],
            )
        if meta["pending"] is not None:
            opt._pending = (
                int(meta["pending"]),
                np.array(arrays["pending/actions"], dtype=float),
                np.asarray(arrays["pending/owner"], dtype=np.intp),
                np.asarray(arrays["pending/point"], dtype=np.intp),
            )
            n_pending = len(opt._pending[1])
            opt._pending_s = np.array(arrays.get("pending/contexts", np.zeros((n_pending, 0))), dtype=float)
            if opt._pending_s.shape != (n_pending, c):
                raise ValueError(
                    f"pending/contexts has shape {opt._pending_s.shape}, expected {(n_pending, c)}"
                )
        records = json.loads(str(arrays["history"][()]))
        opt.history_ = [
            VersatileInfo(
                **{
                    **h,
                    "option_ids": tuple(h["option_ids"]),
                    "shares": tuple(h["shares"]),
                    "values": tuple(h["values"]),
                    "sigmas": tuple(h["sigmas"]),
                    "deleted": tuple((int(i), str(why)) for i, why in h["deleted"]),
                }
            )
            for h in records
        ]
        return opt
