r"""`VersatileHiREPS`: the order of the phases, ``ask``/``tell`` and the read-outs; the parts own their state.

The parts (each its own module): `option` (one CMA-ES search, its value model and trace), `hillvalley` (the
test and its probes), `discovery` (restarts and their clustering into basins), `archive` (deletion within a
basin and its back-off), `allocation` (shares and gating), `box` (bounds), `contexts`.
"""

from __future__ import annotations

import inspect
import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular

from .. import _format
from .._arrays import as_rng, covariance, finite, told_rows
from .._cma import CMAParams
from ..distributions import GaussianGating, HierarchicalPolicy, LinearGaussian, stratified_choice
from . import allocation
from .archive import MERGE_CONTEXTS, Backoff, DuplicateStage
from .box import Box
from .contexts import Contexts
from .discovery import MAX_NEIGHBOURS, ClusterStage, Discovery, Seed
from .hillvalley import Edge, Probes, interior_points, one_basin
from .option import Option

__all__ = ["VersatileHiREPS", "VersatileInfo"]

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

STATE_VERSION = 2
"""Version of the optimiser's state (1: the single-module optimiser of main 7244ee5, read by `legacy`)."""

_FAR = 100.0  # live options more than this many σ apart, both ways, are not tested for one basin
_TOL_F = 1e-10  # converged: a generation's reward spread below this fraction of the task's reward scale
_TOL_X = 1e-13  # converged: the largest standard deviation below this fraction of the initial one
_FLOOR = 1e-14  # smallest standard deviation of an option, as a fraction of the initial one
_TOL_BEST = 1e-3  # an option this close to the best score (a fraction of the reward scale) is in contention
_CLUSTER_SHARE = 2  # a clustering's tests take at most 1/this of the evaluations a budget has left
_PATIENCE = 5  # generations an option may stay out of contention before it is archived as it is
_REFRESH = 0.2  # with reuse: the least fraction of a generation's samples that are new draws


@dataclass(frozen=True)
class VersatileInfo:
    """What happened in one `VersatileHiREPS.tell`.

    Attributes
    ----------
    iteration : int
        Number of ``tell`` calls so far, this one included.
    phase : {"explore", "seed", "search"}
        Phase after the update: sampling the initial distribution, clustering it into basins, or searching.
    n_options : int
        Live options (taking samples) after the update.
    n_told, n_probes, probes_total : int
        Rows told (probes included), probes among them, probes told since the start.
    mean_reward : float
        Mean reward of every told row, probes included (what the robot experienced).
    noise : float
        Estimated reward noise σ̂ (0 for a deterministic task; NaN before it is estimated).
    option_ids, shares, values, sigmas : tuple
        The live options' stable identifiers, their shares of the next batch, their values V_o (mean reward
        of their last generation) and their largest standard deviations σ_o √λ_max(C_o).
    deleted : tuple of (int, str)
        Options or archived solutions deleted in this update and why.
    seeded : int
        Options started in this update.
    archived : tuple of (int, str)
        Options archived in this update and why (converged, stalled, or out of contention).
    n_archived : int
        Archived solutions after the update.
    restarts : int
        Explorations started so far.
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
    archived: tuple[tuple[int, str], ...] = ()
    n_archived: int = 0
    restarts: int = 0


def _integer(least: int, optional: bool = False) -> Callable[[Any], bool]:
    def check(v: Any) -> bool:
        if v is None:
            return optional
        return bool(isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= least)

    return check


def _number(
    low: float, high: float = np.inf, optional: bool = False, closed: bool = False
) -> Callable[[Any], bool]:
    def check(v: Any) -> bool:
        if v is None:
            return optional
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            return False
        return bool(np.isfinite(v) and (low <= v if closed else low < v) and v <= high)

    return check


# name -> (check, what the check asks for): the one table of the constructor's scalar parameters.
_PARAMETERS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "n_options": (_integer(1), "an integer >= 1"),
    "n_explore": (_integer(2, optional=True), "None or an integer >= 2"),
    "seed_fraction": (_number(0.0, 1.0), "a number in (0, 1]"),
    "popsize": (_integer(4, optional=True), "None or an integer >= 4"),
    "alpha_cov": (_number(0.0), "a finite number > 0"),
    "seed_step": (_number(0.0), "a finite number > 0"),
    "low_share": (_number(0.0, 1.0), "a number in (0, 1]"),
    "optimism": (_number(0.0, optional=True, closed=True), "None or a finite number >= 0"),
    "merge_every": (_number(0.0), "a finite number > 0"),
    "horizon": (_number(0.0, closed=True), "a finite number >= 0"),
    "epsilon_gating": (_number(0.0), "a finite number > 0"),
    "context_dim": (_integer(0), "an integer >= 0"),
    "budget": (_integer(1, optional=True), "None or an integer >= 1"),
    "reuse": (lambda v: isinstance(v, bool), "True or False"),
}


class VersatileHiREPS:
    """A versatile mixture search: it keeps finding basins, converges one option precisely in each, and keeps
    every basin's best point as a solution.

    Ask/tell like `hireps.HiREPS`; rewards are maximised. ``docs/algorithm.md`` ("The versatile optimiser")
    describes the method; in short:

    1. **Discovery that goes on** (`discovery`): explorations of the initial distribution — restarts, each
       twice as large as the last when that one found nothing as good as the best — are clustered into basins
       by hill-valley tests against everything held already; a basin not held gets an option.
    2. **Per-option search** (`option`): each option is an active CMA-ES on its own samples.
    3. **An archive**: an option that has converged (or stalled) stops taking samples and becomes an archived
       solution: kept with its value, selectable by the gating, never explored again.
    4. **Deletion only within a basin** (`archive`): of two options or solutions that a hill-valley test puts
       in one basin, the worse goes. Options in different basins are never deleted.
    5. **Shares and gating** (`allocation`): contenders for the best share each batch equally, the others get
       ``low_share``; the gating priors follow the paper's KL-bounded update.

    Every evaluation the method needs for its tests (a *probe*) is one of the rows ``ask(n)`` returns — marked
    in ``last_probes_`` — so every evaluation is a real episode and counts.

    Parameters
    ----------
    action_dim : int
        Dimension of an action.
    init_mean : array, shape (action_dim,)
        Centre of the initial search distribution (default zeros; the box's centre if ``bounds`` are given).
    init_cov : array, shape (action_dim, action_dim), (action_dim,) or scalar
        Covariance of the initial search distribution; it should cover the region where solutions may lie
        (default identity; with ``bounds``, (width / 2)² per coordinate: folded into the box, that is close to
        uniform).
    n_options : int
        Most live options at once (archived solutions do not count; basins found beyond it wait their turn).
    n_explore : int or None
        Samples of the first exploration; None: ``max(150, 15 d)``.
    seed_fraction : float
        Fraction of the best exploration samples clustered into basins.
    popsize : int or None
        Samples per CMA-ES generation of each option (λ); None: 24, or 24 + 8 × ``context_dim`` with contexts.
    alpha_cov : float
        Hansen's α_cov, the factor of CMA-ES's covariance learning rates c₁ and c_μ (his default: 2); c₁ + c_μ
        is capped at 0.4.
    seed_step : float
        Initial step size of an option as a fraction of the initial standard deviation σ₀ = √(tr Σ₀ / d),
        reduced where the nearest other basin's seed is closer (at most half that distance per coordinate).
    low_share : float
        Share, relative to a contender's, of an option that can no longer become the best.
    optimism : float or None
        Reward standard deviations an option may still gain; None: ``2 + √(d/2)``.
    merge_every : float
        A deletion round among live options starts after every ``merge_every`` × λ × (live options) samples.
    horizon : float
        Generations over which an option's recent rate of improvement is extrapolated (with a budget, at
        most the generations each live option can still have at an equal share of what is left).
    epsilon_gating : float
        Bound on KL(p'‖p) of each gating update.
    context_dim : int
        Dimension of the context s (0: none). With contexts each option's mean is linear in s,
        m_o(s) = m_o + K_o (s − c̄), learnt by a contextual CMA-ES generation; each option has a value model
        V_o(s) (quadratic in s); shares are per context; the greedy choice is argmax_o V_o(s) (`solutions`).
    bounds : (lower, upper) or None
        A box (scalars or arrays of length d; infinite entries allowed): every asked row lies inside it; a
        sample that would leave it is reflected back in (`hireps.versatile.box.Box`).
    budget : int or None
        Evaluations the caller will spend, when known: no restart starts that could not use at least as many
        evaluations again for its options. None: anytime (restarts go on while the options converge).
    reuse : bool
        Carry samples over from one generation of an option to the next by importance mixing (without
        contexts; `Option.run_generations`): a generation then costs fewer new evaluations (with bounds a
        reflected row counts at the Gaussian's density there, an approximation near the box's faces). Off by
        default (measured in ``docs/algorithm.md``: it holds the via-point task's optimal modes at 6,180
        samples far more often, and is mixed on the CEC suite).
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
        epsilon_gating: float = 0.1,
        context_dim: int = 0,
        bounds: ArrayLike | None = None,
        budget: int | None = None,
        reuse: bool = False,
        rng: int | np.random.Generator | np.random.SeedSequence | None = 0,
    ) -> None:
        if not _integer(1)(action_dim):
            raise ValueError(f"action_dim must be an integer >= 1, got {action_dim!r}")
        d = int(action_dim)
        given = locals()
        for name, (check, wanted) in _PARAMETERS.items():
            if not check(given[name]):
                raise ValueError(f"{name} must be {wanted}, got {given[name]!r}")
        c = int(context_dim)
        self.action_dim = d
        self.context_dim = c
        n_features = 1 + c + c * (c + 1) // 2
        if c and popsize is not None and popsize < n_features + 2:
            raise ValueError(
                f"popsize must be at least {n_features + 2} with {c} context dimensions (the value model of "
                f"each generation has {n_features} coefficients), got {popsize!r}"
            )
        self._box = Box.of(bounds, d)
        self.bounds = None if self._box is None else [self._box.lower.tolist(), self._box.upper.tolist()]
        box = self._box
        if init_mean is not None:
            self.init_mean = finite("init_mean", init_mean, (d,))
        elif box is not None and np.all(np.isfinite(box.width())):
            self.init_mean = (box.lower + box.upper) / 2
        else:
            self.init_mean = np.zeros(d)
        if init_cov is None and box is not None and np.all(np.isfinite(box.width())):
            self.init_cov = np.diag((box.width() / 2) ** 2)
        else:
            self.init_cov = covariance(init_cov, d)
        if box is not None and not np.all(box.contains(self.init_mean[None])):
            raise ValueError("init_mean must lie inside bounds")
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
        self.epsilon_gating = float(epsilon_gating)
        self.budget = None if budget is None else int(budget)
        self.reuse = reuse

        self._lam = self.popsize or max(24 + 8 * c, 2 * n_features)
        self._optimism = self.optimism if self.optimism is not None else 2 + np.sqrt(d / 2)
        self._chol0 = np.linalg.cholesky(self.init_cov)
        self._sigma0 = float(np.sqrt(np.trace(self.init_cov) / d))
        self._max_std = 2 * float(np.sqrt(np.linalg.eigvalsh(self.init_cov)[-1]))
        self._min_std = _FLOOR * self._sigma0
        self._params: dict[int, CMAParams] = {}
        self._stall = 10 + int(np.ceil(30 * d / self._lam))  # generations without progress: stalled

        self.rng_ = as_rng(rng)
        self.history_: list[VersatileInfo] = []
        self.noise_ = float("nan")
        self.last_options_: IntArray = np.zeros(0, dtype=np.intp)
        self.last_probes_: NDArray[np.bool_] = np.zeros(0, dtype=bool)
        self.n_evaluations_ = 0
        self.n_probes_ = 0
        self._options: list[Option] = []
        self._priors = np.zeros(0)
        self._next_id = 0
        self._contexts = Contexts(c)
        self._discovery = Discovery(self.n_explore or max(150, 15 * d), x=np.zeros((0, d)))
        self._discovery.start(self._discovery.size)
        self._stage: ClusterStage | DuplicateStage | None = None
        self._backoff = Backoff()
        self._unchecked: list[int] = []  # archived solutions not yet tested against their nearest
        self._since_merge = 0
        self._edge = float("nan")  # typical distance between neighbouring candidates (whitened), last restart
        self._asks = 0
        # the last ask: (id, actions, owner option id per row (-1: a draw of the initial distribution, -2:
        # nothing), probe per row (-1: none), contexts)
        self._pending: tuple[int, Array, IntArray, IntArray, Array] | None = None

    def __repr__(self) -> str:
        defaults = {
            k: p.default for k, p in inspect.signature(type(self)).parameters.items() if k != "action_dim"
        }
        shown = [f"{self.action_dim}"]
        for name, value in self.get_params().items():
            if name == "action_dim":
                continue
            default = defaults.get(name, inspect.Parameter.empty)
            if name in ("init_mean", "init_cov") or value != default:
                shown.append(f"{name}={value!r}")
        return f"VersatileHiREPS({', '.join(shown)})"

    # ----------------------------------------------------------------------------------------------
    # What a user reads
    # ----------------------------------------------------------------------------------------------

    @property
    def phase_(self) -> str:
        """ "explore" (sampling the initial distribution), "seed" (clustering) or "search"."""
        if self._discovery.target:
            return "explore"
        if isinstance(self._stage, ClusterStage):
            return "seed"
        return "search"

    def _score(self, o: Option) -> float:
        """What an option's solution is worth: its best evaluated reward on a deterministic task, its value
        (mean reward of its last generation) otherwise."""
        if self.noise_ == 0 and not self.context_dim:
            return o.best_f
        return o.value

    def _point(self, o: Option) -> Array:
        """An option's solution: its best evaluated row on a deterministic task, its mean otherwise."""
        if self.noise_ == 0 and not self.context_dim:
            return o.best_x
        return o.cma.mean

    def _order(self) -> IntArray:
        return np.argsort([-self._score(o) for o in self._options], kind="stable").astype(np.intp)

    @property
    def solutions_(self) -> Array:
        """Every solution held — live options and archived ones, one per basin found — best first, shape
        (k, action_dim): on a deterministic task each one's best evaluated row, otherwise its mean (with
        contexts: at the centre c̄ of the contexts seen; `solutions` gives them per context). Local optima are
        kept (a backup when the best basin becomes unavailable): `solution_values_` tells them apart. Before
        the search: the initial mean."""
        if not self._options:
            return self.init_mean[None].copy()
        return np.array([self._point(self._options[i]) for i in self._order()])

    @property
    def solution_values_(self) -> Array:
        """Values of `solutions_`: the reward of each best row on a deterministic task, otherwise the mean
        reward of the option's last generation; shape (k,)."""
        if not self._options:
            return np.full(1, np.nan)
        return np.array([self._score(self._options[i]) for i in self._order()])

    @property
    def solution_status_(self) -> tuple[str, ...]:
        """For each of `solutions_`: "live" (still searching) or why it was archived ("converged",
        "stalled")."""
        return tuple("live" if self._options[i].live else self._options[i].why for i in self._order())

    @property
    def option_ids_(self) -> IntArray:
        """Stable identifiers of every option, live and archived (in `policy_` order)."""
        return np.array([o.id for o in self._options], dtype=np.intp)

    @property
    def archived_(self) -> NDArray[np.bool_]:
        """Whether each option (in `policy_` order) is archived."""
        return np.array([not o.live for o in self._options], dtype=bool)

    @property
    def policy_(self) -> HierarchicalPolicy:
        """The mixture of every option, live and archived: gating and options N(K_o s + k_o, σ_o² C_o) (one
        option N(μ₀, Σ₀) before the search starts).

        Without contexts the gating is the priors p(o). With contexts the gating that chooses is
        `gating_probs` (from each option's value model); ``policy_.gating`` is its Gaussian summary
        p(o) N(s | μ_o, Σ_o), moment-matched on the contexts seen, for the paper's form of the policy.
        """
        d, c = self.action_dim, self.context_dim
        if not self._options:
            gains, means, covs = np.zeros((1, d, c)), self.init_mean[None], self.init_cov[None]
        else:
            gains = np.array([o.gains for o in self._options]).reshape(len(self._options), d, c)
            means = np.array([o.cma.mean for o in self._options]) - gains @ self._contexts.center
            floor = (self._min_std**2) * np.eye(d)
            covs = np.array([o.cma.search_cov() + floor for o in self._options])
        k = len(means)
        if not c:
            priors = self._priors if self._options else np.ones(1)
            gating = GaussianGating(priors.copy(), np.zeros((k, 0)), np.zeros((k, 0, 0)))
        else:
            gating = self._gaussian_gating()
        return HierarchicalPolicy(gating, LinearGaussian(gains, means.copy(), covs.copy()))

    def shares_(self, contexts: ArrayLike | None = None) -> Array:
        """Each live option's share of the next batch (in `policy_` order among the live ones); with
        contexts, per context (shape (n, k_live); averaged over the contexts seen when ``contexts`` is
        None)."""
        live = [o for o in self._options if o.live]
        if not self.context_dim:
            return self._shares(live, np.zeros((1, 0)))[0] if live else np.ones(1)
        s = self._contexts.sample if contexts is None else self._contexts.check(contexts)
        if not live:
            return np.ones(1) if contexts is None else np.ones((len(s), 1))
        shares = self._shares(live, s)
        return shares if contexts is not None else shares.mean(axis=0)

    def values(self, contexts: ArrayLike) -> Array:
        """Value of every option per context, shape (n, k) (`policy_` order): the mean reward its last
        generation's value model predicts at s (contextual), or its score for every row."""
        s = self._contexts.check(contexts)
        if not self._options:
            return np.full((len(s), 1), np.nan)
        return self._values_at(self._options, s)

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
        s = self._contexts.check(contexts)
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
            means[:, j] = o.means(s, self._contexts) if self.context_dim else self._point(o)
        rows = np.arange(len(s))[:, None]
        return means[rows, order], values[rows, order], order

    def gating_probs(self, contexts: ArrayLike) -> Array:
        """π(o|s), shape (n, k): without contexts the priors p(o); with contexts
        ∝ exp((V_o(s) − max V(s)) / η), η the median reward spread of the options' last generations."""
        s = self._contexts.check(contexts)
        if not self._options:
            return np.ones((len(s), 1))
        if not self.context_dim:
            return np.tile(self._priors, (len(s), 1))
        spreads = np.array([o.spread for o in self._options])
        return allocation.contextual_gating(self._values_at(self._options, s), spreads)

    def _gaussian_gating(self) -> GaussianGating:
        c, s = self.context_dim, self._contexts.sample
        if not self._options or not len(s):
            k = max(1, len(self._options))
            cov = np.cov(s.T).reshape(c, c) if len(s) > 1 else np.eye(c)
            return GaussianGating(
                np.full(k, 1 / k), np.tile(self._contexts.center, (k, 1)), np.tile(cov, (k, 1, 1))
            )
        return allocation.gaussian_summary(self.gating_probs(s), s)

    def _values_at(self, options: list[Option], s: Array) -> Array:
        """V_o(s) of the given options, shape (n, k): their scores without contexts."""
        if not self.context_dim:
            return np.tile([self._score(o) for o in options], (len(s), 1))
        betas = np.array([o.beta for o in options])
        low, high = np.array([o.value_range for o in options]).T
        return np.asarray(np.clip(self._contexts.features(s) @ betas.T, low, high))

    def _shares(self, live: list[Option], s: Array) -> Array:
        """Shares of the live options per context, (n, k_live)."""
        values = self._values_at(live, s) if self.context_dim else np.array([[o.value for o in live]])
        spreads = np.array([o.spread for o in live])
        horizon = self._horizon()
        gains = np.array([horizon * o.improvement() for o in live])
        gains = np.where(np.isnan(gains), np.inf, gains)  # horizon 0 times an unknown (inf) rate
        return allocation.shares(values, spreads, gains, self._optimism, self.low_share)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the whole optimiser state to an ``.npz`` file (no pickle); :func:`hireps.load` reads it."""
        _format.save(path, "VersatileHiREPS", self.to_state(), prefix="state/")

    # ----------------------------------------------------------------------------------------------
    # ask / tell
    # ----------------------------------------------------------------------------------------------

    def ask(self, n: int | None = None, contexts: ArrayLike | None = None) -> Array:
        """``n`` actions to evaluate, probes first (``last_probes_``), then draws of the initial distribution
        while an exploration runs, then samples of the live options (of the archived solutions when no
        option is live and nothing is explored).

        ``n`` None: what the optimiser can use now — its queued probes, the exploration's remaining draws,
        and what completes every live option's next generation. ``last_options_`` gives the option index (in
        `policy_` order) that drew each row; -1 for probes and draws of the initial distribution. With
        contexts pass ``contexts`` of shape (n, context_dim) instead of ``n``: row i is the action for
        context i. With ``bounds`` every row lies in the box.
        """
        if self.context_dim:
            s = self._contexts.check(contexts, n)
            n = len(s)
        else:
            if contexts is not None and np.size(contexts):
                raise ValueError("VersatileHiREPS has no contexts (context_dim=0): do not pass contexts")
            if n is None:
                n = self._natural_batch()
            if not isinstance(n, int | np.integer) or isinstance(n, bool) or n < 1:
                raise ValueError(f"ask needs a number of samples n >= 1, got {n!r}")
            n = int(n)
            s = np.zeros((n, 0))
        self._release_pending(set())  # an ask that was never told
        d = self.action_dim
        actions = np.empty((n, d))
        owner = np.full(n, -1, dtype=np.intp)
        point = np.full(n, -1, dtype=np.intp)
        if self._stage is not None:
            self._place_probes(self._stage.probes, s, actions, point)
        owner[point >= 0] = -2
        free = np.flatnonzero(point < 0)
        n_explore = min(len(free), self._discovery.wanted())
        if n_explore:
            z = self.rng_.standard_normal((n_explore, d))
            actions[free[:n_explore]] = self._inside(self.init_mean + z @ self._chol0.T)
        rows = free[n_explore:]
        if len(rows) and self._options:
            live = [o for o in self._options if o.live]
            drawing = live or self._options
            if live:
                probs = self._shares(live, s[rows])
                if not self.context_dim:
                    probs = np.tile(probs, (len(rows), 1))
            else:  # nothing to learn: exploit the archive
                probs = (
                    self.gating_probs(s[rows]) if self.context_dim else np.tile(self._priors, (len(rows), 1))
                )
            choice = stratified_choice(probs, self.rng_)
            for j, o in enumerate(drawing):
                mine = rows[choice == j]
                if len(mine):
                    actions[mine] = self._inside(o.sample(s[mine], self._contexts, self.rng_, self._refresh))
                    owner[mine] = o.id
        elif len(rows):  # no option yet and the exploration is complete: draws for the next exploration
            z = self.rng_.standard_normal((len(rows), d))
            actions[rows] = self._inside(self.init_mean + z @ self._chol0.T)
        self._asks += 1
        self._pending = (self._asks, actions, owner, point, s)
        position = {o.id: i for i, o in enumerate(self._options)}
        self.last_options_ = np.array([position.get(int(i), -1) for i in owner], dtype=np.intp)
        self.last_probes_ = point >= 0
        return actions.copy()

    def _natural_batch(self) -> int:
        probes = len(self._stage.probes.queue) if self._stage is not None else 0
        generations = sum(max(0, o.lam - len(o.pending_f)) for o in self._options if o.live)
        return max(1, probes + self._discovery.wanted() + generations)

    def _inside(self, x: Array) -> Array:
        return x if self._box is None else self._box.reflect(x)

    def _place_probes(self, probes: Probes, s: Array, actions: Array, point: IntArray) -> None:
        """Queued probes into the rows of ``actions``: without contexts the first rows; with contexts each
        group on rows of neighbouring contexts (spread over the contexts' range), recipes made there."""
        n = len(actions)
        taken = probes.take(n)
        if not taken:
            return
        if not self.context_dim:
            flat = [p for group in taken for p in group]
            actions[: len(flat)] = probes.points[flat]
            point[: len(flat)] = flat
            return
        order = np.argsort(s[:, 0], kind="stable")  # neighbouring contexts (along the first dimension)
        m, q = sum(map(len, taken)), len(taken)
        by_id = {o.id: o for o in self._options}
        start = 0
        for i, members in enumerate(taken):
            at = start + (i * (n - m)) // q
            rows = order[at : at + len(members)]
            for row, p in zip(rows, members, strict=True):
                recipe = probes.recipes[p]
                if recipe is None:
                    actions[row] = probes.points[p]
                else:
                    ends = []
                    for ref in recipe[:2]:
                        if ref < 0:
                            ends.append(probes.anchors[-ref - 1])
                        elif ref in by_id:
                            ends.append(by_id[ref].means(s[row : row + 1], self._contexts)[0])
                        else:  # the option is gone: the point as it was made
                            ends.append(probes.points[p])
                    actions[row] = self._inside(ends[0] + recipe[2] * (ends[1] - ends[0]))
                point[row] = p
            start += len(members)

    def _release_pending(self, told: set[int]) -> None:
        """Consume the last ask: its probes not among the ``told`` rows go back to the front of the queue."""
        if self._pending is None:
            return
        point = self._pending[3]
        if self._stage is not None:
            untold = [int(p) for i, p in enumerate(point) if p >= 0 and i not in told]
            if untold:
                self._stage.probes.give_back(untold)
        self._pending = None

    def tell(
        self, actions: ArrayLike, rewards: ArrayLike, contexts: ArrayLike | None = None
    ) -> VersatileInfo:
        """Report the rewards (maximised) of rows of the last :meth:`ask` (any subset, any order); update."""
        if not self.context_dim and contexts is not None and np.size(contexts):
            raise ValueError("VersatileHiREPS has no contexts (context_dim=0): do not pass contexts")
        if self._pending is None:
            raise ValueError("tell without a pending ask: call ask first (each ask is told once)")
        _, asked, owner, point, asked_s = self._pending
        _, r, rows = told_rows(asked, actions, rewards)
        s = asked_s[rows]
        if self.context_dim and contexts is not None:
            if not np.array_equal(self._contexts.check(contexts, len(rows)), s):
                raise ValueError("told contexts differ from the contexts the actions were asked for")
        self._release_pending(set(rows))
        self._contexts.remember(s)

        by_id = {o.id: o for o in self._options}
        n_probes = 0
        for k, (row, reward) in enumerate(zip(rows, r, strict=True)):
            if point[row] >= 0:
                assert self._stage is not None
                self._stage.probes.values[point[row]] = reward
                n_probes += 1
            elif owner[row] >= 0:
                o = by_id.get(int(owner[row]))
                if o is not None and o.live:
                    o.add(asked[row], float(reward), s[k])
                    self._since_merge += 1
            elif owner[row] == -1:  # a draw of the initial distribution: the next exploration's
                self._discovery.add(asked[row], float(reward))
        self.n_evaluations_ += len(rows)
        self.n_probes_ += n_probes

        archived = self._run_generations()
        deleted: list[tuple[int, str]] = []
        seeded = 0
        if self._stage is not None and self._stage.probes.done():
            if isinstance(self._stage, ClusterStage):
                seeded = self._advance_clustering()
            else:
                deleted = self._finish_duplicates()
                seeded = self._start_seeds()
        if self._stage is None and self._discovery.target and not self._discovery.wanted():
            self._start_clustering()
        if self._stage is None and not self._discovery.target:
            self._maybe_restart()
        if self._stage is None and not self._discovery.target:
            self._maybe_merge()
        self._update_gating()

        live = [o for o in self._options if o.live]
        info = VersatileInfo(
            iteration=len(self.history_) + 1,
            phase=self.phase_,
            n_options=len(live),
            n_told=len(rows),
            n_probes=n_probes,
            probes_total=self.n_probes_,
            mean_reward=float(np.mean(r)) if len(r) else float("nan"),
            noise=self.noise_,
            option_ids=tuple(int(o.id) for o in live),
            shares=tuple(float(x) for x in self.shares_()) if live else (),
            values=tuple(float(o.value) for o in live),
            sigmas=tuple(o.cma.max_std() for o in live),
            deleted=tuple(deleted),
            seeded=seeded,
            archived=tuple(archived),
            n_archived=len(self._options) - len(live),
            restarts=self._discovery.restarts,
        )
        self.history_.append(info)
        return info

    # ----------------------------------------------------------------------------------------------
    # The options' generations and when an option is done
    # ----------------------------------------------------------------------------------------------

    def _cma_params(self, lam: int) -> CMAParams:
        if lam not in self._params:
            self._params[lam] = CMAParams.default(self.action_dim, lam, self.alpha_cov, max_rate=0.4)
        return self._params[lam]

    def _reward_scale(self) -> float:
        spread = self._discovery.spread
        return spread if np.isfinite(spread) and spread > 0 else 1.0

    def _run_generations(self) -> list[tuple[int, str]]:
        """Every generation the told samples complete; an option that is done is archived (and a waiting
        basin's option takes its place)."""
        tol = _TOL_F * self._reward_scale()
        archived = []
        for o in self._options:
            if not o.live:
                continue
            if not o.run_generations(
                self._cma_params, self._max_std, self._min_std, tol, self._contexts, self._refresh, self.rng_
            ):
                continue
            o.behind = o.behind + 1 if self._behind(o) else 0
            why = self._done(o, tol)
            if why:
                self._archive(o, why)
                archived.append((o.id, why))
        if archived:
            self._start_seeds()
        return archived

    def _horizon(self) -> float:
        """Generations over which an option's recent improvement is extrapolated: ``horizon``, and with a
        budget no more than the generations each live option can still have at an equal share of what is
        left (an option cannot gain what the budget will not pay for)."""
        if self.budget is None:
            return self.horizon
        live = [o for o in self._options if o.live]
        cost = float(self._lam)  # new samples per generation: λ, fewer with reuse
        if self._refresh is not None and live:
            cost = float(np.clip(np.mean([o.samples / max(o.cma.generations, 1) for o in live]), 1, cost))
        left = max(0, self.budget - self.n_evaluations_) / (cost * max(1, len(live)))
        return min(self.horizon, left)

    @property
    def _refresh(self) -> float | None:
        """Reuse's least fraction of new draws per generation (None: no reuse; with contexts never)."""
        return _REFRESH if self.reuse and not self.context_dim else None

    def _behind(self, o: Option) -> bool:
        """Whether the option cannot become the best: its score, plus what it may still gain (its recent
        improvement over ``horizon`` generations and ``optimism`` reward spreads), stays below the best
        score held (less a tolerance: equally good optima differ in their last digits).

        On a deterministic task the score is the option's best reward so far, not its generation's mean: in a
        rugged basin a broad search's mean is poor long before it has found the peak its best points are on.
        """
        if self.context_dim:
            return False
        best = max(self._score(x) for x in self._options)
        reach = self._score(o) + self._horizon() * o.improvement() + self._optimism * o.spread
        return bool(reach < best - _TOL_BEST * self._reward_scale())

    def _done(self, o: Option, tol: float) -> str:
        """Why the option should stop taking samples ("" if it should not)."""
        if o.behind >= _PATIENCE:
            return "out of contention"
        if o.cma.max_std() <= _TOL_X * self._sigma0:
            return "converged"
        if o.spread <= tol:  # noise keeps a generation's spread above it (with contexts: its advantages')
            return "converged"
        if self.noise_ != 0:  # a noisy (or not yet assessed) reward: only the step size says converged
            return ""
        if not self.context_dim and o.stalled(self._stall):
            return "stalled"
        return ""

    def _archive(self, o: Option, why: str) -> None:
        """Archive an option. If its best row strayed from where it converged, that row may lie in another
        basin: it waits as a seed of its own, and the option keeps the best row of its last generation. If it
        stalled above the row it started from, its best row is refined likewise, by a search of its own."""
        step = None
        if not self.context_dim and o.best_f > o.last_f:
            if o.strayed():
                z = self._whiten(np.array([o.best_x, o.cma.mean]))
                gap = float(np.linalg.norm(z[0] - z[1]))
                step = min(self.seed_step, 0.5 * gap / np.sqrt(self.action_dim))
            elif why == "stalled" and o.best_f > o.seed_value + _TOL_F * self._reward_scale():
                # A stalled search kept its breadth without beating its best row: that row, once a lucky
                # draw, is refined by a search of its own, with a step no larger than the stalled search's
                # when it found it nor than half the way to the nearest other solution (per coordinate). It
                # starts at once (in the place this option frees); one that never beats its start is not
                # re-seeded.
                others = [self._point(x) for x in self._options if x is not o]
                z = self._whiten(np.array([o.best_x, *others]))
                nearest = float(np.min(np.linalg.norm(z[1:] - z[0], axis=1))) if others else np.inf
                step = min(
                    self.seed_step, o.std_at_best / self._sigma0, 0.5 * nearest / np.sqrt(self.action_dim)
                )
        if step is not None:
            self._discovery.seeds.insert(0, Seed(o.best_x.copy(), o.best_f, step, refine=True))
            o.best_x, o.best_f = o.last_x.copy(), o.last_f
        o.status, o.why = "archived", why
        o.pending_x, o.pending_f, o.pending_s = [], [], []
        self._unchecked.append(o.id)
        best = max(self._score(x) for x in self._options)
        if self._score(o) >= best - _TOL_F * self._reward_scale() * 1e4:
            self._discovery.found += 1

    def _finish_samples(self) -> float | None:
        """The samples an option has needed to finish or settle (the median over the options that have;
        what a settled option drew since it settled does not count), None before any has."""
        needed = [
            o.settled_at if o.settled_at >= 0 else o.samples
            for o in self._options
            if not o.live or o.settled()
        ]
        return float(np.median(needed)) if needed else None

    def _start_seeds(self) -> int:
        """Start options on waiting basins while fewer than ``n_options`` are live — with a budget, only while
        what is left pays for every unsettled live option and the new one to need as many samples as an
        option has needed to finish (`_finish_samples`): a late restart's seeds beyond that wait, and its
        options converge instead of sharing the last batches unconverged. An archived option's best row
        (`Seed.refine`) is not held back: it is no longer that option's solution."""
        started = 0
        live = sum(o.live for o in self._options)
        most = self.n_options
        finish = None if self.budget is None else self._finish_samples()
        if self.budget is not None and finish is not None:
            unsettled = sum(o.live and not o.settled() for o in self._options)
            affordable = int((self.budget - self.n_evaluations_) // max(finish, 1.0)) - unsettled
            most = min(most, live + max(0, affordable))
        shape = self.init_cov / self._sigma0**2
        while self._discovery.seeds and live < self.n_options:
            if live >= most and not self._discovery.seeds[0].refine:
                break
            seed = self._discovery.seeds.pop(0)
            o = Option.start(
                self._next_id,
                seed.point,
                seed.value,
                self._sigma0 * seed.step,
                shape,
                self._lam,
                self._contexts,
            )
            self._options.append(o)
            self._next_id += 1
            live += 1
            started += 1
        if started:
            self._extend_priors()
        return started

    def _maybe_restart(self) -> None:
        """A new exploration once every option of the last one has finished or settled (noise, or contexts
        whose value an option's model cannot fit, can keep a search live that no longer improves) — with a
        budget, only if what is left pays for its draws, as many evaluations again for clustering them and
        starting options, and the samples an option has needed so far (the median) to finish or settle:
        options of a late restart that cannot converge would draw the last batches. (What a settled option
        drew since it settled, e.g. one straddling two contextual modes, does not count.)"""
        if self._discovery.seeds or any(o.live and not o.settled() for o in self._options):
            return
        size = self._discovery.next_size()
        if self.budget is not None:
            finish = self._finish_samples() or 0.0  # every live option has settled: all count
            if 2 * size + finish > self.budget - self.n_evaluations_:
                return
        self._discovery.start(size)

    # ----------------------------------------------------------------------------------------------
    # Discovery
    # ----------------------------------------------------------------------------------------------

    def _whiten(self, x: Array) -> Array:
        """Coordinates in which the initial covariance is the identity (Mahalanobis distances under Σ₀)."""
        return np.asarray(solve_triangular(self._chol0, (x - self.init_mean).T, lower=True).T)

    def _edge_length(self, n: int) -> float:
        """Typical distance between n neighbouring points of the initial distribution, whitened: the side of
        a cube of 1/n of the region sampled (the box, or ±2 standard deviations, whichever is smaller)."""
        d = self.action_dim
        log_volume = d * np.log(4.0)
        if self._box is not None:  # the box's volume in whitened coordinates: divided by det L₀
            log_box = float(np.sum(np.log(np.minimum(self._box.width(), 1e300)))) - float(
                np.sum(np.log(np.diag(self._chol0)))
            )
            log_volume = min(log_volume, log_box)
        return float(np.exp((log_volume - np.log(max(n, 1))) / d))

    def _start_clustering(self) -> None:
        """Cluster the best exploration draws against the held solutions (`discovery.ClusterStage`): every
        live or archived option."""
        x, f = self._discovery.finish()
        n_cand = min(len(f), max(2, int(np.ceil(self.seed_fraction * len(f)))))
        held = self._options
        d = self.action_dim
        held_x = np.array([self._point(o) for o in held]).reshape(len(held), d)
        held_f = np.array([self._score(o) for o in held])
        z = self._whiten(np.vstack([held_x, x[:n_cand]]))
        self._edge = self._edge_length(n_cand)
        self._stage = ClusterStage.build(
            held_x,
            held_f,
            [o.id for o in held],
            x[:n_cand],
            f[:n_cand],
            z,
            self._edge,
            fresh=bool(self.context_dim),
            estimate_noise=bool(np.isnan(self.noise_)),
            neighbours=min(self.action_dim + 1, MAX_NEIGHBOURS),
            max_probes=None
            if self.budget is None
            else max(0, self.budget - self.n_evaluations_) // _CLUSTER_SHARE,
        )
        if self._stage.probes.done():  # nothing to test (e.g. every candidate joined without a test)
            self._advance_clustering()

    def _advance_clustering(self) -> int:
        stage = self._stage
        assert isinstance(stage, ClusterStage)
        if np.isnan(self.noise_) and stage.noise_pairs:
            self.noise_ = stage.noise()
        if not stage.advance(self.noise_ if np.isfinite(self.noise_) else 0.0):
            return 0
        self._discovery.seeds.extend(stage.seeds(self.seed_step, self.action_dim))
        if not any(True for _ in self._options):
            self._contexts.fix_center()
        self._stage = None
        return self._start_seeds()

    # ----------------------------------------------------------------------------------------------
    # Deletion within a basin
    # ----------------------------------------------------------------------------------------------

    def _maybe_merge(self) -> None:
        """A round of duplicate tests: every newly archived solution, and — every ``merge_every``
        generations' worth of samples — every live option, against its nearest other option. None when the
        budget ends within two generations of every live option or two batches of the size told last: a
        merge then saves nothing, and its probes (chord points between basins, often far worse than either)
        would be among the last evaluations; solutions archived then stay unchecked until a later round."""
        live = [o for o in self._options if o.live]
        if self.budget is not None:
            batch = self.history_[-1].n_told if self.history_ else 0
            if self.budget - self.n_evaluations_ < 2 * max(self._lam * len(live), batch):
                return
        due = bool(live) and self._since_merge >= self.merge_every * self._lam * len(live)
        if len(self._options) < 2 or not (due or self._unchecked):
            self._unchecked = []
            return
        self._backoff.round += 1
        opts = self._options
        unchecked = set(self._unchecked)
        self._unchecked = []
        if due:
            self._since_merge = 0
        points = np.array([self._point(o) for o in opts])
        z = self._whiten(points)
        chosen: list[tuple[int, int]] = []
        seen: set[tuple[int, int]] = set()
        for i in np.argsort([self._score(o) for o in opts], kind="stable"):  # worst first
            o = opts[i]
            if not ((o.live and due) or o.id in unchecked):
                continue
            if o.live:
                dist = self._mahalanobis2(o, points)
            else:
                dist = np.sum((z - z[i]) ** 2, axis=1)
            dist[i] = np.inf
            j = int(np.argmin(dist))
            if not np.isfinite(dist[j]):
                continue
            other = opts[j]
            if self.context_dim and any(x.live and not x.narrowing() for x in (o, other)):
                # With contexts a widening search's linear mean may straddle the modes of its contexts
                # (`Option.narrowing`): a test between its means would not be about its basin.
                continue
            if (
                o.live
                and other.live
                and min(dist[j], self._mahalanobis2(other, points[i : i + 1])[0]) > _FAR**2
            ):
                # Each option is far narrower than their separation: two converged searches in one basin
                # would have met (duplicates shrink towards the same optimum, at distances of a few σ).
                continue
            key = Backoff.key(o.id, other.id)
            if key in seen or self._backoff.waiting(key):
                continue
            za, zb = (z[i], z[j]) if o.id < other.id else (z[j], z[i])
            if not self._backoff.moved(key, za, zb, self._whiten):
                continue
            seen.add(key)
            chosen.append((int(i), j))
        if not chosen:
            return
        stage = DuplicateStage(Probes.empty(self.action_dim))
        edge = self._edge if np.isfinite(self._edge) else 0.0
        if self.context_dim:
            for i, j in chosen:  # the ends are the means at each row's own context, evaluated afresh
                a, b = opts[i].id, opts[j].id
                m = interior_points(float(np.linalg.norm(z[i] - z[j])), edge)
                for _ in range(MERGE_CONTEXTS):
                    ends = stage.probes.known(points[[i, j]], np.zeros(2))  # placeholders, never compared
                    stage.edges.append(
                        Edge.between(stage.probes, ends[0], ends[1], m, fresh=True, refs=(a, b))
                    )
                    stage.pairs.append((a, b))
        else:
            involved = sorted({k for pair in chosen for k in pair})
            if self.noise_ == 0:
                at = dict(
                    zip(
                        involved,
                        stage.probes.known(points[involved], np.array([opts[k].best_f for k in involved])),
                        strict=True,
                    )
                )
            else:
                at = dict(zip(involved, stage.probes.add(points[involved]), strict=True))
            for i, j in chosen:
                m = interior_points(float(np.linalg.norm(z[i] - z[j])), edge)
                stage.edges.append(Edge.between(stage.probes, at[i], at[j], m))
                stage.pairs.append((opts[i].id, opts[j].id))
        self._stage = stage
        if stage.probes.done():
            self._finish_duplicates()

    def _finish_duplicates(self) -> list[tuple[int, str]]:
        """Apply a duplicate round's verdicts: of a pair in one basin the lower score goes."""
        stage = self._stage
        assert isinstance(stage, DuplicateStage)
        self._stage = None
        noise = self.noise_ if np.isfinite(self.noise_) else 0.0
        verdicts: dict[tuple[int, int], bool] = {}
        for (a, b), e in zip(stage.pairs, stage.edges, strict=True):
            verdicts[(a, b)] = verdicts.get((a, b), True) and one_basin(stage.probes, e, noise)
        by_id = {o.id: o for o in self._options}
        values = self._values_at(self._options, self._contexts.sample) if self.context_dim else None
        position = {o.id: k for k, o in enumerate(self._options)}
        deleted: list[tuple[int, str]] = []
        gone: set[int] = set()
        for (ia, ib), one in verdicts.items():
            if ia in gone or ib in gone or ia not in by_id or ib not in by_id:
                continue
            first, second = by_id[ia], by_id[ib]
            key = Backoff.key(ia, ib)
            loser, winner = self._worse(first, second)
            if one and values is not None:  # with contexts: never delete an option that is best somewhere
                tol = 2 * (first.spread + second.spread) / np.sqrt(self._lam)
                one = not bool(np.any(values[:, position[loser.id]] > values[:, position[winner.id]] + tol))
            if one:
                gone.add(loser.id)
                self._backoff.joined(key)
                kind = "option" if loser.live else "archived solution"
                deleted.append(
                    (
                        loser.id,
                        f"{kind} in the same basin as option {winner.id} (hill-valley test), "
                        f"score {self._score(loser):.6g} < {self._score(winner):.6g}",
                    )
                )
            else:
                lo, hi = by_id[key[0]], by_id[key[1]]
                self._backoff.apart(key, lo.cma.mean, hi.cma.mean)
        if gone:
            keep = [k for k, o in enumerate(self._options) if o.id not in gone]
            self._options = [self._options[k] for k in keep]
            self._priors = self._priors[keep] / self._priors[keep].sum()
            self._backoff.forget(gone)
            self._unchecked = [i for i in self._unchecked if i not in gone]
        return deleted

    def _worse(self, a: Option, b: Option) -> tuple[Option, Option]:
        """(worse, better) of two options in one basin: the lower score — unless the scores differ by less
        than twice the noise of a generation's mean reward, when the option with fewer samples is the worse
        (it is the less converged; with noisy rewards the younger duplicate's mean is often the higher by
        chance, and deleting the older one cost a 2-D peak its precision)."""
        if self.noise_ > 0 and abs(self._score(a) - self._score(b)) < 2 * self.noise_ / np.sqrt(self._lam):
            return (a, b) if a.samples < b.samples else (b, a)
        return (a, b) if self._score(a) < self._score(b) else (b, a)

    @staticmethod
    def _mahalanobis2(option: Option, x: Array) -> Array:
        """Squared Mahalanobis distances of the rows of ``x`` from ``option`` under its σ²C."""
        b, dd = option.cma.eig()
        scale = option.cma.sigma * np.maximum(dd, 1e-7 * dd.max())  # C's condition is <= 1e14
        return np.asarray(np.sum(((x - option.cma.mean) @ b / scale) ** 2, axis=1))

    # ----------------------------------------------------------------------------------------------
    # Gating
    # ----------------------------------------------------------------------------------------------

    def _update_gating(self) -> None:
        if not self._options:
            self._priors = np.zeros(0)
            return
        if len(self._priors) != len(self._options):
            self._priors = np.full(len(self._options), 1.0 / len(self._options))
        values = np.array([self._score(o) for o in self._options])
        self._priors = allocation.kl_bounded_priors(self._priors, values, self.epsilon_gating)

    def _extend_priors(self) -> None:
        """Options added since the priors were set start at the mean prior 1/k; the others share the rest."""
        k, new = len(self._options), len(self._options) - len(self._priors)
        if new:
            priors = np.concatenate([self._priors * (1 - new / k), np.full(new, 1 / k)])
            self._priors = priors / priors.sum()

    # ----------------------------------------------------------------------------------------------
    # State (the file format is hireps.io's)
    # ----------------------------------------------------------------------------------------------

    def get_params(self) -> dict[str, Any]:
        """The constructor's arguments (JSON-able; ``rng`` aside): ``type(opt)(**opt.get_params())`` builds
        the same optimiser."""
        names = [p for p in inspect.signature(type(self)).parameters if p != "rng"]
        params: dict[str, Any] = {}
        for name in names:
            value = getattr(self, name)
            params[name] = value.tolist() if isinstance(value, np.ndarray) else value
        return params

    def to_state(self) -> tuple[dict[str, Any], dict[str, Array]]:
        """(JSON-able metadata, named arrays): everything the optimiser's future depends on."""
        arrays: dict[str, Any] = {}
        options = []
        for k, o in enumerate(self._options):
            meta, arr = o.to_state(f"options/{k}/")
            options.append(meta)
            arrays.update(arr)
        discovery, arr = self._discovery.to_state("discovery/")
        arrays.update(arr)
        backoff, arr = self._backoff.to_state("backoff/", self.action_dim)
        arrays.update(arr)
        arrays.update(self._contexts.to_state())
        stage = None
        if self._stage is not None:
            kind = "cluster" if isinstance(self._stage, ClusterStage) else "duplicates"
            meta, arr = self._stage.to_state("stage/")
            stage = {"kind": kind, **meta}
            arrays.update(arr)
        pending = None
        if self._pending is not None:
            ask_id, actions, owner, point, s = self._pending
            arrays["pending/actions"], arrays["pending/contexts"] = actions, s
            arrays["pending/owner"], arrays["pending/point"] = owner.astype(np.int64), point.astype(np.int64)
            pending = int(ask_id)
        arrays["priors"] = np.asarray(self._priors, dtype=float)
        arrays["last_options"] = self.last_options_.astype(np.int64)
        arrays["last_probes"] = self.last_probes_.astype(bool)
        history = [{**asdict(h)} for h in self.history_]
        arrays["history"] = np.array(json.dumps(history))
        meta = {
            "state_version": STATE_VERSION,
            "params": self.get_params(),
            "rng": _format.generator_state(self.rng_),
            "noise": self.noise_,
            "n_evaluations": self.n_evaluations_,
            "n_probes": self.n_probes_,
            "next_id": self._next_id,
            "since_merge": self._since_merge,
            "edge": self._edge,
            "unchecked": self._unchecked,
            "asks": self._asks,
            "options": options,
            "discovery": discovery,
            "backoff": backoff,
            "stage": stage,
            "pending": pending,
        }
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, Array]) -> VersatileHiREPS:
        """Rebuild what `to_state` described (``ValueError`` / ``KeyError`` for anything inconsistent); the
        state of the single-module optimiser (no ``state_version``) is upgraded first
        (`hireps.versatile.legacy`)."""
        if "state_version" not in meta:
            from .legacy import upgrade

            meta, arrays = upgrade(meta, arrays, STATE_VERSION)
        if meta["state_version"] != STATE_VERSION:
            raise ValueError(f"unknown VersatileHiREPS state version {meta['state_version']!r}")
        params = {"reuse": False, **meta["params"]}  # files before reuse: none
        expected = [p for p in inspect.signature(cls).parameters if p != "rng"]
        if sorted(params) != sorted(expected):
            raise ValueError(f"parameters {sorted(params)} do not match VersatileHiREPS")
        opt = cls(**params)
        opt.rng_ = _format.restore_generator(meta["rng"])
        d, c = opt.action_dim, opt.context_dim
        opt._options = [
            Option.from_state(m, arrays, f"options/{k}/", d, c) for k, m in enumerate(meta["options"])
        ]
        ids = [o.id for o in opt._options]
        if len(set(ids)) != len(ids):
            raise ValueError("two options have the same id")
        opt._priors = np.array(arrays["priors"], dtype=float)
        if opt._priors.shape != (len(ids),) or not np.all(np.isfinite(opt._priors)):
            raise ValueError(f"priors must be {len(ids)} finite numbers")
        opt._discovery = Discovery.from_state(meta["discovery"], arrays, "discovery/", d)
        opt._backoff = Backoff.from_state(meta["backoff"], arrays, "backoff/", d)
        opt._contexts = Contexts.from_state(c, arrays)
        opt.noise_ = float(meta["noise"])
        opt.n_evaluations_, opt.n_probes_ = int(meta["n_evaluations"]), int(meta["n_probes"])
        opt._next_id, opt._since_merge = int(meta["next_id"]), int(meta["since_merge"])
        opt._edge = float(meta["edge"])
        opt._unchecked = [int(i) for i in meta["unchecked"]]
        opt._asks = int(meta["asks"])
        opt.last_options_ = np.asarray(arrays["last_options"], dtype=np.intp)
        opt.last_probes_ = np.asarray(arrays["last_probes"], dtype=bool)
        stage = meta["stage"]
        if stage is not None:
            if stage["kind"] == "cluster":
                opt._stage = ClusterStage.from_state(stage, arrays, "stage/", d)
            elif stage["kind"] == "duplicates":
                opt._stage = DuplicateStage.from_state(stage, arrays, "stage/", d)
            else:
                raise ValueError(f"unknown stage {stage['kind']!r}")
        if meta["pending"] is not None:
            actions = np.array(arrays["pending/actions"], dtype=float)
            s = np.array(arrays["pending/contexts"], dtype=float).reshape(len(actions), c)
            owner = np.asarray(arrays["pending/owner"], dtype=np.intp)
            point = np.asarray(arrays["pending/point"], dtype=np.intp)
            if actions.shape != (len(owner), d) or point.shape != owner.shape:
                raise ValueError("inconsistent pending ask")
            opt._pending = (int(meta["pending"]), actions, owner, point, s)
        records = json.loads(str(arrays["history"][()]))
        opt.history_ = [_info(h) for h in records]
        return opt


def _info(h: dict[str, Any]) -> VersatileInfo:
    """A history record from its JSON form (fields of later versions default when absent)."""
    pairs = ("deleted", "archived")
    return VersatileInfo(
        **{
            **h,
            **{k: tuple(h[k]) for k in ("option_ids", "shares", "values", "sigmas")},
            **{k: tuple((int(i), str(why)) for i, why in h.get(k, ())) for k in pairs},
        }
    )
