"""Saving and loading optimisers and policies: one ``.npz`` file, arrays only, plus JSON metadata.

No pickle anywhere: files are read with ``numpy.load(allow_pickle=False)`` and the metadata with ``json``, so
a file can hold numbers and text but never code. Loading validates the format name and version, the kind of
object and every array's shape, and raises ``ValueError`` for anything else (truncated, corrupted, foreign
or hostile files).

An optimiser's file holds everything its future depends on — hyper-parameters, policy, sample buffer with its
sampling distributions and cached densities, pending ask, history, warm start and the random generator's
state — so that a loaded optimiser continues exactly as the saved one would have (tested bit for bit).

Layout: the key ``meta`` is a 0-d unicode array with the JSON document; every other key is an array named by
its place (``policy/options/covs``, ``buffer/dist3/gating/priors``, ...).
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .distributions import GaussianGating, HierarchicalPolicy, LinearGaussian
from .hireps import HiREPS, UpdateInfo
from .reps import REPS
from .sampling import SampleBuffer, SamplingDistribution
from .versatile import VersatileHiREPS

FORMAT = "hireps"
FORMAT_VERSION = 1
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")

Array = NDArray[Any]


Saveable = HiREPS | VersatileHiREPS | HierarchicalPolicy


def to_arrays(obj: Saveable) -> dict[str, Array]:
    """The content of :func:`save`'s file without the file: named arrays, the JSON metadata under ``meta``.

    Use it to put an optimiser into a larger ``.npz`` of your own (e.g. under a key prefix); `from_arrays`
    turns the same dictionary back into the object.
    """
    arrays: dict[str, Array] = {}
    if isinstance(obj, HierarchicalPolicy):
        meta: dict[str, Any] = {"kind": "HierarchicalPolicy"}
        _put_policy(arrays, "policy", obj)
    elif isinstance(obj, HiREPS):
        meta = _optimiser_meta(obj, arrays)
    elif isinstance(obj, VersatileHiREPS):
        meta, state = obj.to_state()
        meta = {"kind": "VersatileHiREPS", **meta}
        arrays.update({f"state/{k}": np.asarray(v) for k, v in state.items()})
    else:
        raise TypeError(
            f"cannot save a {type(obj).__name__}: "
            "expected HiREPS, REPS, VersatileHiREPS or HierarchicalPolicy"
        )
    meta.update(format=FORMAT, version=FORMAT_VERSION)
    arrays["meta"] = np.array(json.dumps(meta))
    return arrays


def from_arrays(arrays: dict[str, Array]) -> Saveable:
    """Rebuild what `to_arrays` described; raises ``ValueError`` for anything it did not write.

    ``arrays`` is not modified.
    """
    arrays = dict(arrays)
    try:
        meta = json.loads(str(arrays.pop("meta")[()]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"no valid hireps metadata ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError("not a hireps file")
    if meta.get("version") != FORMAT_VERSION:
        raise ValueError(f"format version {meta.get('version')!r}, this hireps reads {FORMAT_VERSION}")
    try:
        if meta.get("kind") == "HierarchicalPolicy":
            return _get_policy(arrays, "policy")
        if meta.get("kind") in ("HiREPS", "REPS"):
            return _restore_optimiser(meta, arrays)
        if meta.get("kind") == "VersatileHiREPS":
            state = {k[6:]: v for k, v in arrays.items() if k.startswith("state/")}
            return VersatileHiREPS.from_state(meta, state)
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"inconsistent hireps file ({exc})") from exc
    raise ValueError(f"unknown kind {meta.get('kind')!r}")


def write_npz_atomic(path: str | os.PathLike[str], arrays: dict[str, Array]) -> None:
    """Write ``arrays`` to ``path`` as an ``.npz`` (no pickle) atomically: temp file, fsync, rename.

    ``path`` holds either its previous content or the complete new file, never a partial one.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, allow_pickle=False, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_npz(path: str | os.PathLike[str]) -> dict[str, Array]:
    """Every array of an ``.npz`` file, read with ``allow_pickle=False``; ``ValueError`` if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ValueError(f"{path}: not a readable hireps file ({exc})") from exc


def save(obj: Saveable, path: str | os.PathLike[str]) -> None:
    """Write an optimiser (`HiREPS`, `REPS`, `VersatileHiREPS`) or a `HierarchicalPolicy` to ``path``
    (an ``.npz`` file).

    The file is written to a temporary name and renamed, so ``path`` never holds a partial file.
    """
    write_npz_atomic(path, to_arrays(obj))


def load(path: str | os.PathLike[str]) -> Saveable:
    """Read what :func:`save` wrote; raises ``ValueError`` for any file it did not write."""
    arrays = read_npz(path)
    try:
        return from_arrays(arrays)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


# ------------------------------------------------------------------------------------------------
# Policies
# ------------------------------------------------------------------------------------------------


def _put_policy(arrays: dict[str, Array], prefix: str, policy: HierarchicalPolicy) -> None:
    g, o = policy.gating, policy.options
    for name, value in (
        ("gating/priors", g.priors),
        ("gating/context_means", g.context_means),
        ("gating/context_covs", g.context_covs),
        ("options/gains", o.gains),
        ("options/offsets", o.offsets),
        ("options/covs", o.covs),
    ):
        arrays[f"{prefix}/{name}"] = np.asarray(value, dtype=np.float64)


def _float_array(arrays: dict[str, Array], key: str, ndim: int) -> NDArray[np.float64]:
    value = arrays[key]
    if value.dtype != np.float64 or value.ndim != ndim:
        raise ValueError(f"{key} must be a {ndim}-d float64 array, got {value.dtype} {value.shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{key} contains NaN or inf")
    return value


def _get_policy(arrays: dict[str, Array], prefix: str) -> HierarchicalPolicy:
    def get(name: str, ndim: int) -> NDArray[np.float64]:
        return _float_array(arrays, f"{prefix}/{name}", ndim)

    priors = get("gating/priors", 1)
    gains, offsets, covs = get("options/gains", 3), get("options/offsets", 2), get("options/covs", 3)
    means, ccovs = get("gating/context_means", 2), get("gating/context_covs", 3)
    o, d, c = gains.shape
    expected = {
        "priors": ((o,), priors.shape),
        "offsets": ((o, d), offsets.shape),
        "covs": ((o, d, d), covs.shape),
        "context_means": ((o, c), means.shape),
        "context_covs": ((o, c, c), ccovs.shape),
    }
    for name, (want, got) in expected.items():
        if want != got:
            raise ValueError(f"{prefix}: {name} has shape {got}, expected {want}")
    if np.any(priors < 0) or not np.isclose(priors.sum(), 1.0):
        raise ValueError(f"{prefix}: priors must be non-negative and sum to one")
    return HierarchicalPolicy(GaussianGating(priors, means, ccovs), LinearGaussian(gains, offsets, covs))


# ------------------------------------------------------------------------------------------------
# Optimisers
# ------------------------------------------------------------------------------------------------

_HIREPS_PARAMS = (
    "context_dim",
    "n_options",
    "epsilon",
    "kappa",
    "keep_samples",
    "min_options",
    "min_samples_per_option",
    "prior_threshold",
    "features",
    "ridge",
    "cov_shrinkage",
    "max_entropy_loss",
    "kl_tolerance",
)
_REPS_PARAMS = (
    "context_dim",
    "epsilon",
    "keep_samples",
    "features",
    "ridge",
    "cov_shrinkage",
    "max_entropy_loss",
    "kl_tolerance",
)


_HISTORY_FIELDS = tuple(f.name for f in fields(UpdateInfo))


def _optimiser_meta(opt: HiREPS, arrays: dict[str, Array]) -> dict[str, Any]:
    kind = "REPS" if isinstance(opt, REPS) else "HiREPS"
    names = _REPS_PARAMS if kind == "REPS" else _HIREPS_PARAMS
    # The history as one float matrix (every UpdateInfo field is a number; ints and bools are exact in
    # float64): JSON records of a long history made each checkpoint O(history) in slow Python.
    history = np.array([[float(getattr(h, name)) for name in _HISTORY_FIELDS] for h in opt.history_])
    arrays["history"] = history.reshape(len(opt.history_), len(_HISTORY_FIELDS))
    arrays["init_mean"], arrays["init_cov"] = opt.init_mean, opt.init_cov
    _put_policy(arrays, "policy", opt.policy_)
    arrays["last_options"] = np.asarray(opt.last_options_, dtype=np.int64)
    arrays["theta"] = np.zeros(0) if opt.theta_ is None else np.asarray(opt.theta_, dtype=np.float64)

    buf = opt.buffer_
    for name in ("actions", "contexts", "rewards", "_log_q", "newest_log_options"):
        arrays[f"buffer/{name}"] = np.asarray(getattr(buf, name), dtype=np.float64)
    arrays["buffer/batch"] = np.asarray(buf.batch, dtype=np.int64)
    distributions = []
    for h, q in buf.distributions.items():
        _put_policy(arrays, f"buffer/dist{h}", q.policy)
        distributions.append({"id": int(h), "floor": q.floor})

    pending = None
    if opt._pending is not None:
        batch_id, actions, contexts, options, q = opt._pending
        arrays["pending/actions"], arrays["pending/contexts"] = actions, contexts
        arrays["pending/options"] = np.asarray(options, dtype=np.int64)
        pending = {"id": int(batch_id), "floor": q.floor}

    bit_generator = opt.rng_.bit_generator
    return {
        "kind": kind,
        "action_dim": opt.action_dim,
        "params": {name: getattr(opt, name) for name in names},
        "rng": {"bit_generator": type(bit_generator).__name__, "state": bit_generator.state},
        "history_fields": list(_HISTORY_FIELDS),
        "eta": opt.eta_,
        "xi": opt.xi_,
        "asks": opt._asks,
        "dual_start": opt._dual_start,
        "pending": pending,
        "buffer": {"capacity": buf.capacity, "distributions": distributions},
    }


def _restore_optimiser(meta: dict[str, Any], arrays: dict[str, Array]) -> HiREPS:
    params = dict(meta["params"])
    params.setdefault("max_entropy_loss", None)  # files written before the parameter existed: no bound
    allowed = _REPS_PARAMS if meta["kind"] == "REPS" else _HIREPS_PARAMS
    if set(params) != set(allowed):
        raise ValueError(f"parameters {sorted(params)} do not match {meta['kind']}")
    name = meta["rng"]["bit_generator"]
    if name not in _BIT_GENERATORS:
        raise ValueError(f"unknown bit generator {name!r}")
    bit_generator = getattr(np.random, name)()
    bit_generator.state = meta["rng"]["state"]
    cls = REPS if meta["kind"] == "REPS" else HiREPS
    opt = cls(
        int(meta["action_dim"]),
        init_mean=_float_array(arrays, "init_mean", 1),
        init_cov=_float_array(arrays, "init_cov", 2),
        **params,
    )
    opt.rng_ = np.random.Generator(bit_generator)  # after construction, which draws the initial means
    opt.policy_ = _get_policy(arrays, "policy")
    opt.last_options_ = np.asarray(arrays["last_options"], dtype=np.intp)
    theta = _float_array(arrays, "theta", 1)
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
        raise ValueError(f"history must be a float64 array (n, {len(_HISTORY_FIELDS)}), got {history.shape}")
    kinds = [{"int": int, "bool": bool}.get(str(f.type), float) for f in fields(UpdateInfo)]
    opt.history_ = [
        UpdateInfo(*(kind(value) for kind, value in zip(kinds, row, strict=True))) for row in history
    ]
    opt.buffer_ = _restore_buffer(meta["buffer"], arrays, opt.action_dim, opt.context_dim)
    pending = meta["pending"]
    if pending is not None:
        actions = _float_array(arrays, "pending/actions", 2)
        contexts = _float_array(arrays, "pending/contexts", 2)
        options = np.asarray(arrays["pending/options"], dtype=np.intp)
        if actions.shape[1] != opt.action_dim or not (len(contexts) == len(actions) == len(options)):
            raise ValueError("pending ask has inconsistent shapes")
        q = SamplingDistribution(opt.policy_, float(pending["floor"]))
        opt._pending = (int(pending["id"]), actions, contexts, options, q)
    return opt


def _restore_buffer(meta: dict[str, Any], arrays: dict[str, Array], d: int, c: int) -> SampleBuffer:
    buf = SampleBuffer(meta["capacity"])
    get = {name: _float_array(arrays, f"buffer/{name}", 2) for name in ("actions", "contexts", "_log_q")}
    rewards = _float_array(arrays, "buffer/rewards", 1)
    batch = np.asarray(arrays["buffer/batch"], dtype=np.intp)
    log_options = arrays["buffer/newest_log_options"]
    n = len(rewards)
    if n and (get["actions"].shape != (n, d) or get["contexts"].shape != (n, c) or batch.shape != (n,)):
        raise ValueError("sample buffer arrays have inconsistent shapes")
    distributions = {
        int(item["id"]): SamplingDistribution(
            _get_policy(arrays, f"buffer/dist{item['id']}"), float(item["floor"])
        )
        for item in meta["distributions"]
    }
    if get["_log_q"].shape != (n, len(distributions)) or set(batch.tolist()) != set(distributions):
        raise ValueError("sample buffer does not match its distributions")
    buf.actions, buf.contexts, buf.rewards, buf.batch = get["actions"], get["contexts"], rewards, batch
    buf._log_q = get["_log_q"]
    buf.newest_log_options = np.asarray(log_options, dtype=np.float64)
    buf.distributions = distributions
    return buf
