r"""An option: one Gaussian search :math:`\mathcal N(m_o(s), \sigma_o^2 C_o)` with its own CMA-ES state, its
value model, its trace and the samples it is still collecting for its next generation.

An option learns only from its own samples: once it holds λ of them, one active CMA-ES generation runs on
all it holds (`hireps._cma.generation`; with contexts, `contextual_generation`). Its value V_o is the mean
reward of its last generation; its *best* is the best row it has evaluated (its seed included), which is what
it reports as its solution on a deterministic task.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._cma import CMAParams, CMAState, generation
from .contexts import Contexts

Array = NDArray[np.float64]

__all__ = ["TRACE", "Option", "contextual_generation"]

TRACE = 10
"""Generations over which an option's rate of improvement is measured."""

GAIN_RIDGE = 0.1
"""Ridge of the contextual gain regression, relative to the variance of the contexts."""


def log_density(mean: Array, cov: Array) -> Callable[[Array], Array]:
    """x ↦ log N(x | mean, cov) of the rows of x, up to the constant (−d/2) log 2π (cov decomposed once)."""
    values, vectors = np.linalg.eigh(cov)
    values = np.maximum(values, 1e-300)
    root, offset = np.sqrt(values), 0.5 * float(np.sum(np.log(values)))

    def density(x: Array) -> Array:
        z = (x - mean) @ vectors / root
        return np.asarray(-0.5 * np.sum(z * z, axis=1) - offset)

    return density


@dataclass
class Option:
    """The state of one option (mutable; the optimiser owns the list of options).

    ``status`` is ``"live"`` (it takes samples) or ``"archived"`` (it takes none: it converged, stalled, or
    was stopped as a local optimum that cannot become the best; it stays a solution and selectable).
    ``why`` says why it was archived.
    """

    id: int
    cma: CMAState
    lam: int
    value: float
    spread: float = float("inf")
    best_x: Array = field(default_factory=lambda: np.zeros(0))
    best_f: float = -np.inf
    last_x: Array = field(default_factory=lambda: np.zeros(0))  # the best row of its last generation
    last_f: float = -np.inf
    since_best: int = 0  # generations since `best_f` last improved by more than the tolerance
    std_at_best: float = float("inf")  # the largest standard deviation then
    trace: list[float] = field(default_factory=list)  # values of the last generations, oldest first
    pending_x: list[Array] = field(default_factory=list)
    pending_f: list[float] = field(default_factory=list)
    pending_s: list[Array] = field(default_factory=list)
    # Contextual options: m(s) = cma.mean + gains (s − c̄); V(s) = ψ(s − c̄)ᵀ beta, clipped to value_range.
    gains: Array = field(default_factory=lambda: np.zeros((0, 0)))
    beta: Array = field(default_factory=lambda: np.zeros(0))
    value_range: tuple[float, float] = (-np.inf, np.inf)
    seed_point: Array = field(default_factory=lambda: np.zeros(0))
    seed_value: float = float("nan")
    samples: int = 0  # rows told to this option
    behind: int = 0  # consecutive generations in which it could not have become the best
    status: str = "live"
    why: str = ""
    settled_at: int = -1  # `samples` when it first settled (-1: not yet)
    widest: float = 0.0  # the largest standard deviation its search has had after a generation
    # Reuse (`VersatileHiREPS(reuse=True)`): the first `reused` pending rows were carried over from the last
    # generation, whose search distribution N(prev_mean, prev_cov) new draws are thinned against.
    reused: int = 0
    prev_mean: Array = field(default_factory=lambda: np.zeros(0))
    prev_cov: Array = field(default_factory=lambda: np.zeros((0, 0)))

    @classmethod
    def start(
        cls, id: int, point: Array, value: float, step: float, shape: Array, lam: int, contexts: Contexts
    ) -> Option:
        """A live option at ``point`` (reward ``value``) with step ``step`` and covariance shape ``shape``."""
        cma = CMAState.start(point, step)
        cma.cov = np.array(shape, dtype=float)
        d, c = len(point), contexts.dim
        beta = np.zeros(contexts.n_features)
        beta[0] = value
        return cls(
            id,
            cma,
            int(lam),
            float(value),
            best_x=np.array(point, dtype=float),
            best_f=float(value),
            last_x=np.array(point, dtype=float),
            last_f=float(value),
            std_at_best=cma.max_std(),
            gains=np.zeros((d, c)),
            beta=beta,
            seed_point=np.array(point, dtype=float),
            seed_value=float(value),
        )

    @property
    def live(self) -> bool:
        return self.status == "live"

    def means(self, s: Array, contexts: Contexts) -> Array:
        """The option's mean per context (n, d); without contexts its mean on every row."""
        if not contexts.dim:
            return np.tile(self.cma.mean, (len(s), 1))
        return np.asarray(self.cma.mean + (s - contexts.center) @ self.gains.T)

    def sample(
        self, s: Array, contexts: Contexts, rng: np.random.Generator, refresh: float | None = None
    ) -> Array:
        """One draw per row of ``s`` (n, context_dim). With ``refresh`` (reuse, no contexts) after a
        generation that carried samples over, a draw is kept with probability max(refresh, 1 − p_prev/p) —
        importance mixing (Sun et al., GECCO 2009): with the carried-over samples, the generation is a sample
        of the current distribution, at fewer evaluations."""
        if refresh is None or contexts.dim or not len(self.prev_mean):
            x = self.cma.sample(len(s), rng)
            return x + (s - contexts.center) @ self.gains.T if contexts.dim else x
        kept: list[Array] = []
        previous, current = (
            log_density(self.prev_mean, self.prev_cov),
            log_density(self.cma.mean, self.cma.search_cov()),
        )
        while len(kept) < len(s):
            x = self.cma.sample(len(s), rng)
            ratio = np.exp(np.minimum(0.0, previous(x) - current(x)))
            kept.extend(x[rng.random(len(s)) < np.maximum(refresh, 1 - ratio)])
        return np.array(kept[: len(s)])

    def add(self, x: Array, f: float, s: Array) -> None:
        """Keep a told row for the next generation."""
        self.pending_x.append(np.array(x, dtype=float))
        self.pending_f.append(float(f))
        self.pending_s.append(np.array(s, dtype=float))
        self.samples += 1

    def settled(self) -> bool:
        """Whether it has stopped improving: over its last `TRACE` generations its value rose by less than
        a twentieth of its reward spread per generation (a converging search rises by about its spread or more
        per generation; noise or a value model that cannot fit keeps the spread and stops the rise)."""
        return len(self.trace) > TRACE and self.improvement() <= 0.05 * self.spread

    def narrowing(self) -> bool:
        """Whether its search has narrowed since its widest (after at least one generation): a seed's search
        starts with a small step and widens while it looks for its slope; until it narrows, its mean is no
        point of its basin yet."""
        return self.cma.max_std() < self.widest

    def strayed(self) -> bool:
        """Whether its best row lies far outside its search distribution (more than 10 standard deviations):
        the search converged somewhere else than the best point it once drew, which may be another basin."""
        b, dd = self.cma.eig()
        scale = self.cma.sigma * np.maximum(dd, 1e-7 * dd.max())
        return bool(np.sum(((self.best_x - self.cma.mean) @ b / scale) ** 2) > 100.0)

    def stalled(self, generations: int) -> bool:
        """No progress: the best reward has not improved for ``generations`` generations while the search
        kept its breadth (a search that is still narrowing is converging, not stalled)."""
        return self.since_best >= generations and self.cma.max_std() >= 0.5 * self.std_at_best

    def improvement(self, least: int = TRACE) -> float:
        """Mean improvement of the value per generation over the last `TRACE` generations, or as many as
        there are if at least ``least`` (inf before)."""
        if len(self.trace) <= least:
            return float("inf")
        return max(0.0, (self.trace[-1] - self.trace[0]) / (len(self.trace) - 1))

    def run_generations(
        self,
        params: Callable[[int], CMAParams],
        max_std: float,
        min_std: float,
        tol: float,
        contexts: Contexts,
        refresh: float | None = None,
        rng: np.random.Generator | None = None,
    ) -> int:
        """One generation on every pending sample once there are at least λ of them (returns 1; else 0).

        All pending samples were drawn from the current search distribution (a generation consumes them
        all), so a batch larger than λ is one generation of a larger population (``params(n)``: the CMA-ES
        parameters for n samples), never several generations of which all but the first would rank samples
        drawn from a distribution that is no longer the option's.

        ``tol``: an improvement of the best reward by at most this much does not reset `since_best`.

        ``refresh`` (reuse, no contexts; ``rng`` then draws): each sample of the generation is carried over
        to the next with probability (1 − refresh) min(1, p_new/p_old), at most λ − 1 of them; the new draws
        complete it (`sample`). The step size follows the fresh samples only (`hireps._cma.generation`).
        """
        n = len(self.pending_f)
        if n < self.lam:
            return 0
        x = np.array(self.pending_x)
        f = np.array(self.pending_f)
        s = np.array(self.pending_s).reshape(n, contexts.dim)
        self.pending_x, self.pending_f, self.pending_s = [], [], []
        if contexts.dim:
            contextual_generation(self, x, s, f, params(n), max_std, min_std, contexts)
        else:
            k = int(np.argmax(f))
            if f[k] > self.best_f + tol:
                self.since_best, self.std_at_best = -1, self.cma.max_std()
            if f[k] > self.best_f:
                self.best_x, self.best_f = x[k].copy(), float(f[k])
            self.last_x, self.last_f = x[k].copy(), float(f[k])
            if refresh is None or rng is None:
                generation(self.cma, x, f, params(n), max_std, min_std)
            else:
                old_mean, old_cov = self.cma.mean.copy(), self.cma.search_cov()
                generation(self.cma, x, f, params(n), max_std, min_std, np.arange(n) >= self.reused)
                new = log_density(self.cma.mean, self.cma.search_cov())(x)
                ratio = np.exp(np.minimum(0.0, new - log_density(old_mean, old_cov)(x)))
                carry = rng.random(n) < (1 - refresh) * ratio
                carry &= np.cumsum(carry) <= self.lam - 1
                self.pending_x = [row.copy() for row in x[carry]]
                self.pending_f = [float(v) for v in f[carry]]
                self.pending_s = [np.zeros(0) for _ in range(int(carry.sum()))]
                self.reused, self.prev_mean, self.prev_cov = int(carry.sum()), old_mean, old_cov
            self.value, self.spread = float(f.mean()), float(f.std())
        self.since_best += 1
        self.widest = max(self.widest, self.cma.max_std())
        self.trace = [*self.trace, self.value][-(TRACE + 1) :]
        if self.settled_at < 0 and self.settled():
            self.settled_at = self.samples
        return 1

    # ------------------------------------------------------------------------------------------------
    # State
    # ------------------------------------------------------------------------------------------------

    def to_state(self, prefix: str) -> tuple[dict[str, Any], dict[str, Array]]:
        meta = {
            "id": self.id,
            "lam": self.lam,
            "value": self.value,
            "spread": self.spread,
            "best_f": self.best_f,
            "last_f": self.last_f,
            "since_best": self.since_best,
            "std_at_best": self.std_at_best,
            "trace": self.trace,
            "value_range": list(self.value_range),
            "seed_value": self.seed_value,
            "samples": self.samples,
            "behind": self.behind,
            "status": self.status,
            "why": self.why,
            "settled_at": self.settled_at,
            "widest": self.widest,
            "reused": self.reused,
            "sigma": self.cma.sigma,
            "generations": self.cma.generations,
        }
        d = len(self.cma.mean)
        c = self.gains.shape[1] if self.gains.ndim == 2 else 0
        arrays = {
            "mean": self.cma.mean,
            "cov": self.cma.cov,
            "p_sigma": self.cma.p_sigma,
            "p_c": self.cma.p_c,
            "best_x": self.best_x,
            "last_x": self.last_x,
            "gains": self.gains,
            "beta": self.beta,
            "seed_point": self.seed_point,
            "pending_x": np.array(self.pending_x, dtype=float).reshape(len(self.pending_x), d),
            "pending_f": np.array(self.pending_f, dtype=float),
            "pending_s": np.array(self.pending_s, dtype=float).reshape(len(self.pending_s), c),
            "prev_mean": self.prev_mean,
            "prev_cov": self.prev_cov,
        }
        return meta, {prefix + k: v for k, v in arrays.items()}

    @classmethod
    def from_state(
        cls, meta: dict[str, Any], arrays: dict[str, Array], prefix: str, d: int, c: int
    ) -> Option:
        def arr(key: str, shape: tuple[int, ...]) -> Array:
            a = np.array(arrays[prefix + key], dtype=float)
            if a.shape != shape:
                raise ValueError(f"{prefix}{key} has shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{prefix}{key} contains NaN or inf")
            return a

        n_pending = len(np.asarray(arrays[prefix + "pending_f"]))
        previous = np.size(arrays.get(prefix + "prev_mean", ())) > 0  # reuse's last distribution, if any
        status = str(meta["status"])
        if status not in ("live", "archived"):
            raise ValueError(f"unknown option status {status!r}")
        sigma = float(meta["sigma"])
        if not (np.isfinite(sigma) and sigma > 0):
            raise ValueError(f"{prefix}sigma must be positive, got {sigma!r}")
        cma = CMAState(
            arr("mean", (d,)),
            sigma,
            arr("cov", (d, d)),
            arr("p_sigma", (d,)),
            arr("p_c", (d,)),
            int(meta["generations"]),
        )
        low, high = (float(v) for v in meta["value_range"])
        if np.isnan(low) or np.isnan(high) or low > high:
            raise ValueError("an option's value_range must be an interval low <= high")
        n_features = 1 + c + c * (c + 1) // 2
        spread = float(meta["spread"])
        if np.isnan(spread):
            raise ValueError(f"{prefix}spread is NaN")
        return cls(
            int(meta["id"]),
            cma,
            int(meta["lam"]),
            float(meta["value"]),
            spread,
            arr("best_x", (d,)),
            float(meta["best_f"]),
            arr("last_x", (d,)),
            float(meta["last_f"]),
            int(meta["since_best"]),
            float(meta["std_at_best"]),
            [float(v) for v in meta["trace"]],
            list(arr("pending_x", (n_pending, d))),
            [float(v) for v in arr("pending_f", (n_pending,))],
            list(arr("pending_s", (n_pending, c))),
            arr("gains", (d, c)),
            arr("beta", (n_features,)),
            (low, high),
            arr("seed_point", (d,)),
            float(meta["seed_value"]),
            int(meta["samples"]),
            int(meta["behind"]),
            status,
            str(meta["why"]),
            int(meta.get("settled_at", -1)),
            float(meta.get("widest", np.inf)),  # files before it: every search counts as narrowing
            int(meta.get("reused", 0)),  # files before reuse: nothing carried over
            *(
                (arr("prev_mean", (d,)), arr("prev_cov", (d, d)))
                if previous
                else (np.zeros(0), np.zeros((0, 0)))
            ),
        )


def contextual_generation(
    o: Option,
    x: Array,
    s: Array,
    f: Array,
    p: CMAParams,
    max_std: float,
    min_std: float,
    contexts: Contexts,
) -> None:
    """One contextual CMA-ES generation of option ``o`` on its samples (x, s, f), at least λ.

    The contextual form of active CMA-ES (after Abdolmaleki et al., IJCAI 2017): samples are ranked by their
    *advantage* f − V(s) over a value model V(s) = ψ(s)ᵀβ fitted to this generation by least squares
    (rewards of different contexts are not comparable), and the mean m(s) = m + K (s − c̄) is refitted by the
    positively weighted linear regression of the samples on the context. Everything else is the ordinary
    generation on the samples moved to the centre context, x − K (s − c̄): their deviations y = (x − m(s))/σ
    are what CMA-ES sees, and the regression's weighted mean shift equals CMA-ES's y_w exactly, so step-size
    control and the covariance update are unchanged.
    """
    u = s - contexts.center
    psi = contexts.features(s)
    beta = np.linalg.lstsq(psi, f, rcond=None)[0]
    advantage = f - psi @ beta
    order = np.argsort(-advantage, kind="stable")[: p.mu]
    w = p.weights[: p.mu]
    sigma = o.cma.sigma
    moved = x - u @ o.gains.T
    y = (moved[order] - o.cma.mean) / sigma
    uu = u[order]
    u_bar = w @ uu
    du, dy = uu - u_bar, y - w @ y
    ridge = GAIN_RIDGE * max(contexts.variance(), 1e-12) / contexts.dim
    gram = (du.T * w) @ du + ridge * np.eye(contexts.dim)
    delta = np.linalg.solve(gram, (du.T * w) @ dy).T  # (d, c): gain change, in σ units
    generation(o.cma, moved, advantage, p, max_std, min_std)
    o.cma.mean = o.cma.mean - sigma * delta @ u_bar
    o.gains = o.gains + sigma * delta
    o.beta = np.asarray(beta, dtype=np.float64)
    # A quadratic fitted on contexts where the option was sampled must not promise, elsewhere, more than any
    # of its samples got (an unclipped extrapolation once made a poor option "best" at s > 0.9).
    o.value_range = (float(f.min()), float(f.max()))
    o.value = float(np.mean(np.clip(contexts.features(contexts.sample) @ beta, *o.value_range)))
    o.spread = float(advantage.std())
