"""Reading the files of the single-module `VersatileHiREPS` (main 7244ee5: a state without ``state_version``).

`upgrade` turns such a state into today's. That optimiser had no archive and no restarts: its live options —
CMA-ES states, values, spreads, traces, pending samples, value models and gains — its gating priors, noise
estimate, counters, random generator and history become the new optimiser's, which goes on from there with
today's rules (the old method is gone, so this is not the old run continued bit for bit). An exploration in
progress continues; a clustering in progress starts again from its candidates (their rewards are known); a
deletion round in progress is dropped (the next one tests again). Rows of a pending ask that were probes of
the old stage are accepted when told, and not used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._cma import CMAState
from .archive import Backoff
from .discovery import Discovery
from .option import TRACE, Option

Array = NDArray[np.float64]

__all__ = ["upgrade"]

_V1_PARAMS = (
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
    "epsilon_gating",
    "context_dim",
)


def upgrade(
    meta: dict[str, Any], arrays: dict[str, Array], version: int
) -> tuple[dict[str, Any], dict[str, Array]]:
    """The version-``version`` state of what a version-1 state describes (``ValueError`` / ``KeyError`` if it
    is inconsistent)."""
    params = dict(meta["params"])
    params.setdefault("context_dim", 0)
    params.pop("discovery", None)  # rediscovery is what restarts do now
    if set(params) != set(_V1_PARAMS):
        raise ValueError(f"parameters {sorted(params)} do not match a version-1 VersatileHiREPS")
    d, c = int(meta["action_dim"]), int(params["context_dim"])
    if params["n_explore"] is None:  # the old default exploration size
        params["n_explore"] = max(150, 15 * d)
    lam = params["popsize"] or max(24 + 8 * c, 2 * (1 + c + c * (c + 1) // 2))
    init_mean = np.array(arrays["init_mean"], dtype=float)
    init_cov = np.array(arrays["init_cov"], dtype=float)
    params = {
        "action_dim": d,
        "init_mean": init_mean.tolist(),
        "init_cov": init_cov.tolist(),
        **params,
        "bounds": None,
        "budget": None,
    }
    ids = np.asarray(arrays["options/ids"])
    k = len(ids)
    n_features = 1 + c + c * (c + 1) // 2

    def arr(key: str, shape: tuple[int, ...], default: Any = None) -> Array:
        a = np.array(arrays[key] if key in arrays or default is None else default, dtype=float)
        if a.shape != shape:
            raise ValueError(f"{key} has shape {a.shape}, expected {shape}")
        return a

    values = arr("options/values", (k,))
    owner = np.asarray(arrays["options/pending_owner"])
    pending_x = np.array(arrays["options/pending_x"], dtype=float).reshape(-1, d)
    pending_f = np.array(arrays["options/pending_f"], dtype=float)
    pending_s = np.array(arrays.get("options/pending_s", np.zeros((len(pending_f), c))), dtype=float)
    pending_s = pending_s.reshape(len(pending_f), c)
    seeds, seed_values = arr("options/seed_points", (k, d)), arr("options/seed_values", (k,))
    cmas = [
        CMAState(
            arr("options/means", (k, d))[i],
            float(arr("options/sigmas", (k,))[i]),
            arr("options/covs", (k, d, d))[i],
            arr("options/p_sigma", (k, d))[i],
            arr("options/p_c", (k, d))[i],
            int(np.asarray(arrays["options/generations"])[i]),
        )
        for i in range(k)
    ]
    gains = arr("options/gains", (k, d, c), np.zeros((k, d, c)))
    betas = arr("options/betas", (k, n_features), values.reshape(k, 1))
    ranges = arr("options/value_ranges", (k, 2), np.tile([-np.inf, np.inf], (k, 1)))
    traces = arr("options/traces", (k, TRACE + 1))
    out: dict[str, NDArray[Any]] = {}
    option_meta = []
    for i in range(k):
        mine = owner == ids[i]
        o = Option(
            int(ids[i]),
            cmas[i],
            int(lam),
            float(values[i]),
            float(arr("options/spreads", (k,))[i]),
            best_x=seeds[i].copy(),
            best_f=float(seed_values[i]),
            last_x=seeds[i].copy(),
            last_f=float(seed_values[i]),
            std_at_best=cmas[i].max_std(),
            trace=[float(v) for v in traces[i] if np.isfinite(v)],
            pending_x=list(pending_x[mine]),
            pending_f=[float(f) for f in pending_f[mine]],
            pending_s=list(pending_s[mine]),
            gains=gains[i].copy(),
            beta=betas[i].copy(),
            value_range=(float(ranges[i, 0]), float(ranges[i, 1])),
            seed_point=seeds[i].copy(),
            seed_value=float(seed_values[i]),
            widest=np.inf,  # as for every file before the widest std was kept: every search is narrowing
        )
        m, a = o.to_state(f"options/{i}/")
        option_meta.append(m)
        out.update(a)
    discovery = Discovery(
        int(params["n_explore"]), x=np.array(arrays["explore/x"], dtype=float).reshape(-1, d)
    )
    discovery.f = np.array(arrays["explore/f"], dtype=float)
    discovery.restarts = 1 + int(meta.get("discoveries", 0))
    discovery.target = int(meta["explore_target"])
    discovery.spread = float(meta["explore_spread"])
    stage = meta["stage"]
    if stage is not None and stage["kind"] in ("seed1", "seed2"):  # cluster its candidates again
        n_held, n_points = int(stage["info"]["n_held"]), int(stage["info"]["n_points"])
        discovery.x = np.array(arrays["stage/points"], dtype=float)[n_held:n_points]
        discovery.f = np.array(arrays["stage/values"], dtype=float)[n_held:n_points]
        discovery.target = len(discovery.f)
    discovery_meta, a = discovery.to_state("discovery/")
    out.update(a)
    backoff_meta, a = Backoff(int(meta["merge_round"])).to_state("backoff/", d)
    out.update(a)
    pending = meta["pending"]
    if pending is not None:
        actions = np.array(arrays["pending/actions"], dtype=float)
        n = len(actions)
        owner_rows = np.asarray(arrays["pending/owner"], dtype=np.int64).copy()
        owner_rows[np.asarray(arrays["pending/point"]) >= 0] = -2  # the old stage's probes: not used
        out["pending/actions"] = actions
        out["pending/contexts"] = np.array(arrays.get("pending/contexts", np.zeros((n, c))), dtype=float)
        out["pending/owner"] = owner_rows
        out["pending/point"] = np.full(n, -1, dtype=np.int64)
    out["priors"] = arr("options/priors", (k,))
    out["contexts/sample"] = np.array(arrays.get("contexts/sample", np.zeros((0, c))), dtype=float)
    out["contexts/center"] = np.array(arrays.get("contexts/center", np.zeros(c)), dtype=float)
    out["last_options"] = np.asarray(arrays["last_options"], dtype=np.int64)
    out["last_probes"] = np.asarray(arrays["last_probes"], dtype=bool)
    out["history"] = np.asarray(arrays["history"])
    new_meta = {
        "state_version": version,
        "params": params,
        "rng": meta["rng"],
        "noise": float(meta["noise"]),
        "n_evaluations": int(meta["n_evaluations"]),
        "n_probes": int(meta["n_probes"]),
        "next_id": int(meta["next_id"]),
        "since_merge": int(meta["since_merge"]),
        "edge": float("nan"),
        "unchecked": [],
        "asks": int(meta["asks"]),
        "options": option_meta,
        "discovery": discovery_meta,
        "backoff": backoff_meta,
        "stage": None,
        "pending": pending,
    }
    return new_meta, out
