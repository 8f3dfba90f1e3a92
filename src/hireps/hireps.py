"""Hierarchical Relative Entropy Policy Search (Daniel, Neumann & Peters, IROS 2012) as an ask/tell optimiser.

One call of :meth:`HiREPS.tell` is one iteration of Table I of the paper; ``docs/algorithm.md`` maps each line
of the table to the code below.
"""

from __future__ import annotations

import inspect
import os
import warnings
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _format
from ._arrays import as_rng as _as_rng
from ._arrays import covariance as _covariance
from ._arrays import finite as _finite
from ._arrays import told_rows
from ._dual import Diagnostics, diagnostics, expected_entropy, solve_dual
from ._numerics import exp_nonpositive
from .distributions import (
    GaussianGating,
    HierarchicalPolicy,
    LinearGaussian,
    fit_gating,
    fit_linear_gaussian,
)
from .sampling import SampleBuffer, SamplingDistribution

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

Features = Literal["linear", "quadratic"]


class ConstraintWarning(UserWarning):
    """An update's sample weights violate a bound of the dual beyond its tolerance."""


@dataclass(frozen=True)
class UpdateInfo:
    """Diagnostics of one update (one iteration of Table I).

    Attributes
    ----------
    iteration : int
        Number of updates so far, this one included.
    eta, xi : float
        Lagrange multipliers of the relative-entropy and responsibility-entropy bounds.
    kl : float
        Sample KL of the new weights against the sampling distribution, the quantity bounded by ε (Eq. 3).
    kl_marginal : float
        KL of the marginal sample weights against the sampling distribution (≤ ``kl``).
    entropy : float
        Expected responsibility entropy under the new weights (Eq. 5).
    kappa : float
        The entropy bound the weights meet: ``kappa`` × the responsibility entropy before the update, or,
        where that is unattainable within ε, the smallest attainable bound (the KL bound comes first; a
        `ConstraintWarning` says so); nan if unbounded.
    feature_error : float
        Largest violation of the context-feature constraint (Eq. 1), in feature standard deviations.
    ess : float
        Effective sample size of the new weights.
    n_options : int
        Options left after deletion.
    n_samples : int
        Samples used (new + reused).
    mean_reward : float
        Mean reward of the newest batch (the sampling-average reward).
    dual_success : bool
        Whether the dual solver converged and its weights meet the KL bound and ``kappa`` (within
        ``kl_tolerance``); False: a fallback was used or a bound is broken, see the warning.
    deleted : int
        Options deleted in this update.
    """

    iteration: int
    eta: float
    xi: float
    kl: float
    kl_marginal: float
    entropy: float
    kappa: float
    feature_error: float
    ess: float
    n_options: int
    n_samples: int
    mean_reward: float
    dual_success: bool
    deleted: int


_HISTORY_FIELDS = tuple(f.name for f in fields(UpdateInfo))
_HISTORY_TYPES = tuple({"int": int, "bool": bool}.get(str(f.type), float) for f in fields(UpdateInfo))


def context_features(contexts: Array, kind: Features) -> Array:
    """φ(s) of Eq. (1) without the constant: ``linear`` s, ``quadratic`` s and every sᵢsⱼ (i ≤ j)."""
    if kind == "linear" or contexts.shape[1] == 0:
        return contexts
    i, j = np.triu_indices(contexts.shape[1])
    return np.hstack([contexts, contexts[:, i] * contexts[:, j]])


class HiREPS:
    """Hierarchical REPS: a Gaussian gating over linear-Gaussian options, learned by ask/tell.

    One ``ask(n)`` / ``tell`` pair is one iteration of Table I: ask for the whole iteration's batch at once
    (the minimum samples per option and the update are per batch), run its episodes one at a time, then tell
    their rewards together (or the subset that ran).

    Parameters
    ----------
    action_dim : int
        Dimension of an action (e.g. the DMP parameters).
    context_dim : int
        Dimension of the context s; 0 for a non-contextual task.
    n_options : int
        Initial number of options (Table I: "n Gaussians with random mean").
    epsilon : float
        Bound ε on the relative entropy (Eq. 3), > 0.
    kappa : float or None
        The entropy bound is κ = ``kappa`` × the current expected entropy of the responsibilities
        (Section III-B); ``None`` removes the bound (ξ = 0).
    init_mean : array, shape (action_dim,)
        Centre of the initial option means (default zeros).
    init_cov : array, shape (action_dim, action_dim), (action_dim,) or scalar
        Initial covariance of every option and spread of their random means (default identity). With a
        single option its mean is ``init_mean`` itself.
    keep_samples : int or None
        Most recent samples reused with importance weights (Section II-D); ``None`` or 0: only the newest
        batch (no reuse).
    min_options : int
        Options are never deleted below this number (the paper keeps at least four; five for tetherball).
    min_samples_per_option : int
        Each ``ask`` batch gives every option at least this many samples (guaranteed without contexts, in
        expectation with contexts) by mixing the gating with a uniform distribution; the mixture is the
        sampling distribution q used by the update (Section II-D, last paragraph).
    prior_threshold : float
        An option whose prior p(o) falls below this after an update is deleted (lowest first).
    features : {"linear", "quadratic"}
        Context features φ(s) of the constraint (Eq. 1), besides the constant, which is the normalisation.
    ridge : float
        Ridge on the gains of the option regressions, relative to the contexts' second moment.
    cov_shrinkage : float
        Pseudo-samples of the previous covariance mixed into each weighted-ML covariance; 0 (default) is
        the paper's plain weighted ML.
    max_entropy_loss : float or None
        Most entropy each option's covariance may lose per update, in nats per action dimension (its
        geometric-mean standard deviation shrinks by at most a factor ``exp(-max_entropy_loss)``); a
        weighted-ML covariance that loses more is moved towards the previous one just enough. Counters the
        premature collapse of weighted ML from few effective samples. None (default): the paper's plain
        weighted ML.
    kl_tolerance : float
        Relative tolerance before a violated bound is reported with a :class:`ConstraintWarning`.
    rng : int, SeedSequence or Generator
        Source of all randomness.
    """

    def __init__(
        self,
        action_dim: int,
        context_dim: int = 0,
        n_options: int = 10,
        epsilon: float = 1.0,
        kappa: float | None = 1.0,
        init_mean: ArrayLike | None = None,
        init_cov: ArrayLike | None = None,
        keep_samples: int | None = None,
        min_options: int = 4,
        min_samples_per_option: int = 2,
        prior_threshold: float = 1e-4,
        features: Features = "linear",
        ridge: float = 1e-6,
        cov_shrinkage: float = 0.0,
        max_entropy_loss: float | None = None,
        kl_tolerance: float = 0.1,
        rng: int | np.random.Generator | np.random.SeedSequence | None = 0,
    ) -> None:
        for name, value, low in [
            ("action_dim", action_dim, 1),
            ("context_dim", context_dim, 0),
            ("n_options", n_options, 1),
            ("min_options", min_options, 1),
            ("min_samples_per_option", min_samples_per_option, 0),
        ]:
            if not isinstance(value, int | np.integer) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if not (np.isfinite(epsilon) and epsilon > 0):
            raise ValueError(f"epsilon must be a finite number > 0, got {epsilon!r}")
        if kappa is not None and not (np.isfinite(kappa) and kappa >= 0):
            raise ValueError(f"kappa must be None or a finite number >= 0, got {kappa!r}")
        if max_entropy_loss is not None and not (np.isfinite(max_entropy_loss) and max_entropy_loss >= 0):
            raise ValueError(f"max_entropy_loss must be None or a finite number >= 0, got {max_entropy_loss}")
        if keep_samples is not None and (not isinstance(keep_samples, int) or keep_samples < 0):
            raise ValueError(f"keep_samples must be None or an integer >= 0, got {keep_samples!r}")
        if features not in ("linear", "quadratic"):
            raise ValueError(f"features must be 'linear' or 'quadratic', got {features!r}")
        for name, val in [
            ("prior_threshold", prior_threshold),
            ("ridge", ridge),
            ("cov_shrinkage", cov_shrinkage),
            ("kl_tolerance", kl_tolerance),
        ]:
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {val!r}")

        self.action_dim = int(action_dim)
        self.context_dim = int(context_dim)
        self.n_options = int(n_options)
        self.epsilon = float(epsilon)
        self.kappa = None if kappa is None else float(kappa)
        self.init_mean = (
            np.zeros(action_dim) if init_mean is None else _finite("init_mean", init_mean, (action_dim,))
        )
        self.init_cov = _covariance(init_cov, action_dim)
        self.keep_samples = keep_samples or None
        self.min_options = int(min_options)
        self.min_samples_per_option = int(min_samples_per_option)
        self.prior_threshold = float(prior_threshold)
        self.features = features
        self.ridge = float(ridge)
        self.cov_shrinkage = float(cov_shrinkage)
        self.max_entropy_loss = None if max_entropy_loss is None else float(max_entropy_loss)
        self.kl_tolerance = float(kl_tolerance)

        self.rng_ = _as_rng(rng)
        self.policy_ = self._initial_policy()
        self.buffer_ = SampleBuffer(self.keep_samples)
        self.history_: list[UpdateInfo] = []
        self.eta_: float | None = None
        self.xi_: float | None = None
        self.theta_: Array | None = None
        self.last_options_: IntArray = np.zeros(0, dtype=np.intp)
        self._asks = 0
        self._dual_start: tuple[float, float] | None = None  # the last (η, ξ), normalised: a warm start
        self._pending: tuple[int, Array, Array, IntArray, SamplingDistribution] | None = None
        # Variance floor of the option covariances: far below any spread the search can resolve.
        self._cov_floor = 1e-12 * float(np.trace(self.init_cov)) / action_dim

    def _initial_policy(self) -> HierarchicalPolicy:
        o, d, c = self.n_options, self.action_dim, self.context_dim
        if o == 1:
            means = self.init_mean[None].copy()
        else:
            noise = self.rng_.standard_normal((o, d))
            means = self.init_mean + noise @ np.linalg.cholesky(self.init_cov).T
        options = LinearGaussian(np.zeros((o, d, c)), means, np.repeat(self.init_cov[None], o, 0))
        # Identical context Gaussians: the gating starts at the uniform prior for every context.
        gating = GaussianGating(np.full(o, 1.0 / o), np.zeros((o, c)), np.repeat(np.eye(c)[None], o, 0))
        return HierarchicalPolicy(gating, options)

    # ----------------------------------------------------------------------------------------------
    # Parameters and state (the file format is hireps._format's; hireps.io dispatches by kind)
    # ----------------------------------------------------------------------------------------------

    _KIND: ClassVar[str] = "HiREPS"  # the ``kind`` of its files
    _NOT_IN_STATE_PARAMS: ClassVar[tuple[str, ...]] = ("action_dim", "init_mean", "init_cov")

    @classmethod
    def _param_names(cls) -> list[str]:
        """The constructor's parameters but ``rng`` (the source of randomness, not a hyper-parameter)."""
        signature = inspect.signature(cls.__init__)
        return [
            name
            for name, p in signature.parameters.items()
            if name not in ("self", "rng") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]

    def get_params(self) -> dict[str, Any]:
        """The constructor's arguments as this optimiser holds them (JSON-able: arrays as lists), every one
        but ``rng``, as scikit-learn's ``get_params`` reads them from the signature:
        ``type(opt)(**opt.get_params(), rng=...)`` builds an optimiser of the same configuration."""
        params = {name: getattr(self, name) for name in self._param_names()}
        return {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in params.items()}

    def to_state(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        """(JSON-able metadata, named arrays): everything the optimiser's future depends on — parameters,
        policy (``policy/``), sample buffer (``buffer/``), pending ask (``pending/``), history, warm start,
        dual variables and the generator's state. `from_state` rebuilds an optimiser that continues exactly
        as this one would (``docs/formats.md`` lists the keys)."""
        arrays: dict[str, NDArray[Any]] = {}
        # The history as one float matrix (every UpdateInfo field is a number; ints and bools are exact in
        # float64): JSON records of a long history made each checkpoint O(history) in slow Python.
        history = np.array([[float(getattr(h, name)) for name in _HISTORY_FIELDS] for h in self.history_])
        arrays["history"] = history.reshape(len(self.history_), len(_HISTORY_FIELDS))
        arrays["init_mean"], arrays["init_cov"] = self.init_mean, self.init_cov
        arrays.update(_format.prefixed("policy/", self.policy_.to_state()[1]))
        arrays["last_options"] = np.asarray(self.last_options_, dtype=np.int64)
        arrays["theta"] = np.zeros(0) if self.theta_ is None else np.asarray(self.theta_, dtype=np.float64)
        buffer_meta, buffer_arrays = self.buffer_.to_state()
        arrays.update(_format.prefixed("buffer/", buffer_arrays))
        pending = None
        if self._pending is not None:
            batch_id, actions, contexts, options, q = self._pending
            arrays["pending/actions"], arrays["pending/contexts"] = actions, contexts
            arrays["pending/options"] = np.asarray(options, dtype=np.int64)
            pending = {"id": int(batch_id), "floor": q.floor}
        params = self.get_params()
        meta = {
            "action_dim": params.pop("action_dim"),
            "params": {k: v for k, v in params.items() if k not in self._NOT_IN_STATE_PARAMS},
            "rng": _format.generator_state(self.rng_),
            "history_fields": list(_HISTORY_FIELDS),
            "eta": self.eta_,
            "xi": self.xi_,
            "asks": self._asks,
            "dual_start": self._dual_start,
            "pending": pending,
            "buffer": buffer_meta,
        }
        return meta, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> HiREPS:
        """Rebuild what `to_state` described; ``ValueError`` (or ``KeyError``, ``TypeError``) for anything
        inconsistent. ``arrays`` is not modified."""
        params = dict(meta["params"])
        params.setdefault("max_entropy_loss", None)  # files written before the parameter existed: no bound
        allowed = [name for name in cls._param_names() if name not in cls._NOT_IN_STATE_PARAMS]
        if set(params) != set(allowed):
            raise ValueError(f"parameters {sorted(params)} do not match {cls.__name__}")
        rng = _format.restore_generator(meta["rng"])
        opt = cls(
            int(meta["action_dim"]),
            init_mean=_format.float_array(arrays, "init_mean", 1),
            init_cov=_format.float_array(arrays, "init_cov", 2),
            **params,
        )
        opt.rng_ = rng  # after construction, which draws the initial means
        with _format.within("policy"):
            opt.policy_ = HierarchicalPolicy.from_state({}, _format.sub(arrays, "policy/"))
        if (opt.policy_.action_dim, opt.policy_.context_dim) != (opt.action_dim, opt.context_dim):
            raise ValueError("policy does not match action_dim and context_dim")
        opt.last_options_ = np.asarray(arrays["last_options"], dtype=np.intp)
        theta = _format.float_array(arrays, "theta", 1)
        opt.theta_ = theta if meta["eta"] is not None else None
        opt.eta_ = None if meta["eta"] is None else float(meta["eta"])
        opt.xi_ = None if meta["xi"] is None else float(meta["xi"])
        opt._asks = int(meta["asks"])
        start = meta["dual_start"]
        opt._dual_start = None if start is None else (float(start[0]), float(start[1]))
        if list(meta["history_fields"]) != list(_HISTORY_FIELDS):
            raise ValueError(f"history fields {meta['history_fields']} do not match {list(_HISTORY_FIELDS)}")
        history = arrays["history"]
        if history.dtype != np.float64 or history.ndim != 2 or history.shape[1] != len(_HISTORY_FIELDS):
            want = f"(n, {len(_HISTORY_FIELDS)})"
            raise ValueError(f"history must be a float64 array {want}, got {history.dtype} {history.shape}")
        opt.history_ = [
            UpdateInfo(*(kind(value) for kind, value in zip(_HISTORY_TYPES, row, strict=True)))
            for row in history
        ]
        with _format.within("buffer"):
            opt.buffer_ = SampleBuffer.from_state(meta["buffer"], _format.sub(arrays, "buffer/"))
        if len(opt.buffer_) and (opt.buffer_.actions.shape[1], opt.buffer_.contexts.shape[1]) != (
            opt.action_dim,
            opt.context_dim,
        ):
            raise ValueError("sample buffer arrays have inconsistent shapes")
        pending = meta["pending"]
        if pending is not None:
            actions = _format.float_array(arrays, "pending/actions", 2)
            contexts = _format.float_array(arrays, "pending/contexts", 2)
            options = np.asarray(arrays["pending/options"], dtype=np.intp)
            if actions.shape[1] != opt.action_dim or not (len(contexts) == len(actions) == len(options)):
                raise ValueError("pending ask has inconsistent shapes")
            q = SamplingDistribution(opt.policy_, float(pending["floor"]))
            opt._pending = (int(pending["id"]), actions, contexts, options, q)
        return opt

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the whole optimiser state to an ``.npz`` file (no pickle); :func:`hireps.load` reads it."""
        _format.save(path, self._KIND, self.to_state())

    # ----------------------------------------------------------------------------------------------
    # ask / tell
    # ----------------------------------------------------------------------------------------------

    def ask(self, n: int | None = None, contexts: ArrayLike | None = None) -> Array:
        """Sample actions from the sampling policy q(a|s) (Table I, "Sample").

        Parameters
        ----------
        n : int
            Number of actions (non-contextual tasks).
        contexts : array, shape (n, context_dim)
            One action per context (contextual tasks).

        Returns
        -------
        actions : array, shape (n, action_dim)
            Which option drew each row is in ``last_options_``.
        """
        if self.context_dim:
            if contexts is None:
                raise ValueError(f"ask needs contexts of shape (n, {self.context_dim})")
            s = np.array(contexts, dtype=float)
            if s.ndim != 2 or s.shape[1] != self.context_dim or len(s) == 0:
                raise ValueError(f"contexts must have shape (n, {self.context_dim}), got {s.shape}")
            if not np.all(np.isfinite(s)):
                raise ValueError("contexts contain NaN or inf")
            if n is not None and n != len(s):
                raise ValueError(f"n={n} does not match {len(s)} contexts")
            n = len(s)
        else:
            if contexts is not None and np.size(contexts):
                raise ValueError("this optimiser has context_dim=0: do not pass contexts")
            if not isinstance(n, int | np.integer) or n < 1:
                raise ValueError(f"ask needs a number of samples n >= 1, got {n!r}")
            n = int(n)
            s = np.zeros((n, 0))
        o = self.policy_.n_options
        floor = 0.0 if o == 1 else min(1.0, o * self.min_samples_per_option / n)
        actions, options = self.policy_.sample(s, self.rng_, floor=floor)
        self._asks += 1
        self._pending = (self._asks, actions, s, options, SamplingDistribution(self.policy_, floor))
        self.last_options_ = options.copy()
        return actions.copy()

    def tell(self, actions: ArrayLike, rewards: ArrayLike, contexts: ArrayLike | None = None) -> UpdateInfo:
        """Report the rewards (maximised) of asked actions and update the policy (one iteration of Table I).

        ``actions`` must be rows returned by the last :meth:`ask` (any subset, any order).
        """
        a, s, r, batch_id, q_k = self._check_told(actions, rewards, contexts)
        self.buffer_.add(a, s, r, batch_id, q_k)
        self._pending = None
        info = self._update(float(np.mean(r)))
        self.history_.append(info)
        return info

    def _check_told(
        self, actions: ArrayLike, rewards: ArrayLike, contexts: ArrayLike | None
    ) -> tuple[Array, Array, Array, int, SamplingDistribution]:
        if self._pending is None:
            raise ValueError("tell without a pending ask: call ask first (each ask is told once)")
        batch_id, asked, asked_s, _, q_k = self._pending
        a, r, rows = told_rows(asked, actions, rewards)
        s = asked_s[rows]
        if self.context_dim:
            told_s = _finite("contexts", contexts, s.shape) if contexts is not None else s
            if not np.array_equal(told_s, s):
                raise ValueError("told contexts differ from the contexts the actions were asked for")
        return a, s, r, batch_id, q_k

    # ----------------------------------------------------------------------------------------------
    # The update: one iteration of Table I
    # ----------------------------------------------------------------------------------------------

    def _update(self, mean_reward: float) -> UpdateInfo:
        buf, old = self.buffer_, self.policy_
        a, s, r = buf.actions, buf.contexts, buf.rewards
        phi = context_features(s, self.features)

        # Importance weights v_i^k = q_k / Σ_h q_h (Section II-D).
        log_v = buf.log_importance_weights()
        # Proposal distribution p̃(o|s_i,a_i) = p_old(o|s_i,a_i) (E-step, Eq. 4).
        log_resp = old.log_responsibilities(a, s, buf.newest_log_options)  # the newest q is built on `old`
        # κ proportional to the current expected entropy of the responsibilities (Section III-B).
        current_entropy = expected_entropy(log_resp, log_v)
        kappa = None if self.kappa is None or old.n_options == 1 else self.kappa * current_entropy

        # Minimise the dual g(θ, η, ξ) (appendix A); p(s_i, a_i, o) of Eq. (6) comes with it.
        sol = solve_dual(r, phi, log_resp, log_v, self.epsilon, kappa, start=self._dual_start)
        self._dual_start = sol.start
        weights = exp_nonpositive(sol.log_p).T  # (n_options, n_samples), sums to one
        diag = diagnostics(sol.log_p, log_resp, log_v, phi)

        # Weighted maximum-likelihood estimates of π(o|s) and π(a|s,o) (Eq. 7).
        options = fit_linear_gaussian(
            a,
            s,
            weights,
            old.options,
            ridge=self.ridge,
            cov_floor=np.full(old.n_options, self._cov_floor),
            cov_shrinkage=self.cov_shrinkage,
            max_entropy_loss=self.max_entropy_loss,
        )
        context_var = float(np.mean(np.var(s, axis=0))) if self.context_dim else 0.0
        gating = fit_gating(s, weights, old.gating, cov_floor=1e-9 * context_var + 1e-300)
        new = HierarchicalPolicy(gating, options)

        # Delete options whose prior p(o) is tiny, never below min_options (Section II-D).
        keep = self._options_to_keep(gating.priors)
        deleted = new.n_options - len(keep)
        self.policy_ = new.select(keep) if deleted else new

        self.eta_, self.xi_, self.theta_ = sol.eta, sol.xi, sol.theta
        kappa = sol.kappa if kappa is not None else None  # the bound met: relaxed where unattainable
        problems = self._problems(sol.success, sol.message, diag, kappa)
        if problems or sol.relaxed:
            warnings.warn(
                "; ".join([*problems, *[sol.message] * sol.relaxed]), ConstraintWarning, stacklevel=3
            )
        return UpdateInfo(
            iteration=len(self.history_) + 1,
            eta=sol.eta,
            xi=sol.xi,
            kl=diag.kl,
            kl_marginal=diag.kl_marginal,
            entropy=diag.entropy,
            kappa=float("nan") if kappa is None else kappa,
            feature_error=diag.feature_error,
            ess=diag.ess,
            n_options=self.policy_.n_options,
            n_samples=len(r),
            mean_reward=mean_reward,
            dual_success=sol.success and not problems,
            deleted=deleted,
        )

    def _options_to_keep(self, priors: Array) -> IntArray:
        order = np.argsort(priors, kind="stable")  # lowest prior first
        n_deletable = max(0, len(priors) - self.min_options)
        doomed = [o for o in order[:n_deletable] if priors[o] < self.prior_threshold]
        return np.setdiff1d(np.arange(len(priors)), doomed).astype(np.intp)

    def _problems(self, success: bool, message: str, diag: Diagnostics, kappa: float | None) -> list[str]:
        """What is wrong with an update: a dual solver that did not converge, a broken bound."""
        tol = self.kl_tolerance
        problems = []
        if not success:
            problems.append(f"dual solver: {message}")
        if diag.kl > self.epsilon * (1 + tol):
            problems.append(f"KL {diag.kl:.4g} exceeds epsilon {self.epsilon:.4g}")
        if kappa is not None and diag.entropy > kappa * (1 + tol) + 1e-6:
            problems.append(f"responsibility entropy {diag.entropy:.4g} exceeds kappa {kappa:.4g}")
        if diag.feature_error > 1e-3:
            problems.append(f"context features mismatch by {diag.feature_error:.3g} std")
        return problems
