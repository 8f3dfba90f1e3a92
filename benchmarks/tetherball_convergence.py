"""Convergence study of the tetherball simulation: integrator, step and model against a converged reference.

For a fixed set of actions (draws from the initial search distribution, half of them winding at the default
step, and optionally the option means of a learned run, ``--learned DIR``), every candidate configuration is
compared with a *converged* reference of the same model: the reference step is halved until two successive
references give the same wound/direction verdict in at least ``--converged`` (99%) of the episodes. Per
candidate: verdict agreement with a 95% Wilson interval, winding-angle and speed errors, episodes/s (same
run, ``--threads`` threads), and why the verdicts that flip flip (the first event before the ball paths
part by more than 1 cm: a paddle contact, a pole contact, the string going taut or slack, or free flight).

    python benchmarks/tetherball_convergence.py [--actions 300] [--seed 3] [--learned DIR]
    python benchmarks/tetherball_convergence.py --models default,unlimited   # which model variants

Model variants (``MODELS``) change the physics itself (contact softness, string damping, solver), so each
has its own reference; ``merged`` does not (the exact merge of `Scene.fuse_static` and the PD actuator),
nor ``lean`` (merged, and `Scene.explicit_weights`: only the weights that are not compensated computed).

**Own verdicts** (``--own-verdicts``): each candidate, ``model@integrator:ms``, is judged on its own set of
``--actions`` draws of the same pool, the first half that *it* winds and the first half that it does not, so
that a candidate's false windings are sampled as often as its true ones. One reference, the default
physics at the converged step, serves every candidate (and ``--learned`` means); per candidate: verdict
agreement with a 95% Wilson interval, its false and missed windings, the mean winding-speed error on the
episodes both wind with a 95% interval, agreement with today's model, and for learned option means the
share of those it winds that wind the same way at the reference. ``--cache DIR`` keeps every simulated
episode (an ``.npz`` per configuration, keyed by the action), so a second run simulates only what is new:

    python benchmarks/tetherball_convergence.py --own-verdicts --seed 23 --actions 300 --cache /tmp/tb \
        --candidates default@implicitfast:0.5,merged@implicitfast:0.5,merged@euler:0.5,merged@rk4:2
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

import hireps
from hireps.tasks.tetherball import Scene, Tetherball
from hireps.tasks.tetherball.task import REFERENCE_TIMESTEP, Episodes

Array = NDArray[np.float64]

# name -> (Scene changes, MjOption changes)
# the study that chose the contacts (docs/tetherball.md, "Convergence") ran with servos as strong as their
# gains: the default until 2026-12-18, now Scene(torque_limited=False)
_UNLIMITED = {"torque_limited": False}
MODELS: dict[str, tuple[dict[str, object], dict[str, float]]] = {
    "default": ({}, {}),  # contacts 30 ms, string 3000 N/m and 2 N s/m, servos within the WAM's TORQUE_LIMITS
    "merged": (
        {"fuse_static": True, "actuators": "pd"},
        {},
    ),  # the default's physics in fewer bodies and actuators
    "lean": (
        {"fuse_static": True, "actuators": "pd", "explicit_weights": True},
        {},
    ),  # merged, and only the weights that are not compensated computed
    "unlimited": (_UNLIMITED, {}),
    "contacts-10ms": ({"contact_timeconst": 0.01, **_UNLIMITED}, {}),  # the model before the study
    "contacts-20ms": ({"contact_timeconst": 0.02, **_UNLIMITED}, {}),
    "contacts-10ms+damped": ({"contact_timeconst": 0.01, "string_damping": 10.0, **_UNLIMITED}, {}),
    "contacts-20ms+damped": ({"contact_timeconst": 0.02, "string_damping": 10.0, **_UNLIMITED}, {}),
    "contacts-20ms+elastic": ({"contact_timeconst": 0.02, "string_stiffness": 1000.0, **_UNLIMITED}, {}),
    "contacts-10ms+solver": (
        {"contact_timeconst": 0.01, **_UNLIMITED},
        {"iterations": 200, "tolerance": 1e-12},
    ),
}
CANDIDATES = [
    *[("implicitfast", dt) for dt in (0.00025, 0.0005, 0.001, 0.002)],
    *[(i, dt) for i in ("rk4", "euler") for dt in (0.0005, 0.001, 0.002)],
]
OWN_CANDIDATES = (
    "default@implicitfast:0.5,merged@implicitfast:0.5,merged@euler:0.5,merged@rk4:2,merged@rk4:2.5"
)
SAME_PHYSICS = ("default", "merged", "lean")
"""The models whose episodes the default physics' reference judges (`--own-verdicts`)."""
_FIELDS = ("reward", "wound", "direction", "speed", "max_angle", "diverged", "penalty")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a proportion k / n."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def make_task(model: str, integrator: str, dt: float, demo: object, threads: int | None) -> Tetherball:
    scene_changes, option_changes = MODELS[model]
    scene = dataclasses.replace(Scene(), timestep=dt, integrator=integrator, **scene_changes)
    task = Tetherball(scene, demonstration=demo, threads=threads)  # type: ignore[arg-type]
    for name, value in option_changes.items():
        setattr(task.model.opt, name, value)
    return task


def verdict(ep: Episodes) -> NDArray[np.int_]:
    """0 not wound, ±1 the direction (a diverged episode counts as not wound)."""
    return np.where(ep.wound, ep.direction, 0)


def paddle_positions(task: Tetherball, actions: Array) -> Array:
    """Paddle centre per step (n, steps + 1, 3), by forward kinematics of the simulated arm."""
    state = task.rollout(task.controls(actions))
    data = mujoco.MjData(task.model)
    gid = task.model.geom("paddle").id
    out = np.empty((len(actions), state.shape[1] + 1, 3))
    nq = task.model.nq
    for i in range(len(actions)):
        data.qpos[:] = task.initial_state[1 : 1 + nq]
        mujoco.mj_kinematics(task.model, data)
        out[i, 0] = data.geom_xpos[gid]
        for k in range(state.shape[1]):
            data.qpos[:] = state[i, k, 1 : 1 + nq]
            mujoco.mj_kinematics(task.model, data)
            out[i, k + 1] = data.geom_xpos[gid]
    return out


def why(task: Tetherball, ep: Episodes, ref: Episodes, ref_dt: float, actions: Array) -> list[str]:
    """For each episode: the first event in the 30 ms before the candidate's and the reference's ball paths
    part by more than 1 cm ("paddle", "pole", "string" or "free flight")."""
    assert ep.ball_path is not None and ref.ball_path is not None
    stride = round(task.dt / ref_dt)
    fine = ref.ball_path[:, ::stride][:, : ep.ball_path.shape[1]]
    gap = np.linalg.norm(ep.ball_path - fine, axis=-1)
    paddles = paddle_positions(task, actions)
    s = task.scene
    window = max(1, round(0.03 / task.dt))
    labels = []
    for i in range(len(actions)):
        apart = np.flatnonzero(gap[i] > 0.01)
        if not len(apart):
            labels.append("never apart")
            continue
        k = int(apart[0])
        lo = max(0, k - window)
        path = ep.ball_path[i, lo : k + 1]
        to_paddle = np.linalg.norm(path - paddles[i, lo : k + 1], axis=-1)
        to_pole = np.linalg.norm(path[:, :2] - np.asarray(s.pole_xy), axis=-1)
        length = np.linalg.norm(path - np.asarray(s.pivot), axis=-1)
        taut = length > s.string_length
        if np.any(to_paddle < s.paddle_radius + s.ball_radius + 0.02):
            labels.append("paddle")
        elif np.any(to_pole < s.pole_radius + s.ball_radius + 0.01):
            labels.append("pole")
        elif taut.any() and not taut.all():
            labels.append("string")
        else:
            labels.append("free flight")
    return labels


def pick_actions(
    n: int, seed: int, learned: Path | None, threads: int | None, stratify: str = "default"
) -> tuple[Array, str]:
    base = Tetherball(threads=threads)
    rng = np.random.default_rng(seed)
    pool = rng.multivariate_normal(base.init_mean, base.init_cov, size=40 * n)
    if stratify != "default":  # the same draws, judged by that model at the default step
        base = make_task(stratify, base.scene.integrator, base.scene.timestep, base.demonstration, threads)
    # In pool order, in batches, until half of n wind at the default step: the first n // 2 draws that
    # wind and the first that do not (the same set as simulating the whole pool).
    wound_flags: list[NDArray[np.bool_]] = []
    while sum(int(w.sum()) for w in wound_flags) < n // 2 and 500 * len(wound_flags) < len(pool):
        wound_flags.append(base.simulate(pool[500 * len(wound_flags) : 500 * (len(wound_flags) + 1)]).wound)
    flags = np.concatenate(wound_flags)
    wound = np.flatnonzero(flags)[: n // 2]
    rest = np.flatnonzero(~flags)[: n - wound.size]
    actions = pool[np.concatenate([wound, rest])]
    what = (
        f"{len(actions)} draws of the initial distribution (seed {seed}; {wound.size} wind in {stratify!r})"
    )
    if learned is not None and len(learned_means(learned)):
        learned_actions = learned_means(learned)
        actions = np.vstack([actions, learned_actions])
        what += f" + {len(learned_actions)} option means learned in {learned}"
    return actions, what


def learned_means(directory: Path) -> Array:
    """The option means of every optimiser saved in a run directory's ``trials`` (n, 29); empty if none."""
    means = []
    for path in sorted((directory / "trials").glob("*.npz")):
        if path.name.endswith(".ckpt.npz"):
            continue
        means.append(np.asarray(hireps.load(path).policy_.means_))  # type: ignore[union-attr]
    return np.concatenate(means) if means else np.empty((0, 29))


class EpisodeCache:
    """Episodes of one configuration, keyed by the action's exact bytes: simulates only actions it has not
    seen, and with a ``path`` keeps them in an ``.npz`` (no pickle) for the next run."""

    def __init__(self, task: Tetherball, path: Path | None) -> None:
        self.task, self.path = task, path
        self.actions = np.empty((0, task.action_dim))
        self.fields: dict[str, np.ndarray] = {}
        if path is not None and path.exists():
            with np.load(path, allow_pickle=False) as f:
                self.actions = f["actions"].copy()
                self.fields = {name: f[name].copy() for name in _FIELDS}
        self._index = {row.tobytes(): i for i, row in enumerate(self.actions)}
        self.cpu_s = self.wall_s = 0.0  # spent simulating in this run
        self.simulated = 0

    def has(self, action: Array) -> bool:
        return action.tobytes() in self._index

    def simulate(self, actions: Array) -> Episodes:
        """`Tetherball.simulate` of ``actions`` (n, 29), without ball paths."""
        new = [i for i, row in enumerate(actions) if row.tobytes() not in self._index]
        fresh = np.unique(actions[new], axis=0) if new else actions[:0]
        if len(fresh):
            wall, cpu = time.perf_counter(), time.process_time()
            ep = self.task.simulate(fresh)
            self.wall_s += time.perf_counter() - wall
            self.cpu_s += time.process_time() - cpu
            self.simulated += len(fresh)
            for row in fresh:
                self._index[row.tobytes()] = len(self._index)
            self.actions = np.vstack([self.actions, fresh])
            for name in _FIELDS:
                value, old = getattr(ep, name), self.fields.get(name)
                self.fields[name] = value if old is None else np.concatenate([old, value])
            if self.path is not None:
                tmp = self.path.with_suffix(".tmp.npz")
                np.savez(tmp, actions=self.actions, **self.fields)
                tmp.replace(self.path)
        rows = np.array([self._index[row.tobytes()] for row in actions], dtype=int)
        return Episodes(*(self.fields[name][rows] for name in _FIELDS))  # type: ignore[arg-type]


def parse_candidate(text: str, default_model: str = "default") -> tuple[str, str, float]:
    """``[model@]integrator:ms`` -> (model, integrator, step [s])."""
    model, _, rest = text.rpartition("@")
    integrator, _, ms = rest.partition(":")
    model = model or default_model
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r} in {text!r}")
    return model, integrator, float(ms) / 1e3


def label(model: str, integrator: str, dt: float) -> str:
    return f"{model}@{integrator}:{dt * 1e3:g}"


def own_set(cache: EpisodeCache, pool: Array, n: int, batch: int = 500) -> NDArray[np.int_]:
    """Indices into ``pool`` of the first n // 2 draws this configuration winds and the first n − n // 2 it
    does not, in pool order (screened in batches, stopping once enough wind)."""
    verdicts: list[NDArray[np.bool_]] = []
    while sum(int(w.sum()) for w in verdicts) < n // 2 and batch * len(verdicts) < len(pool):
        k = batch * len(verdicts)
        verdicts.append(cache.simulate(pool[k : k + batch]).wound)
    wound = np.concatenate(verdicts)
    chosen = np.concatenate([np.flatnonzero(wound)[: n // 2], np.flatnonzero(~wound)[: n - n // 2]])
    if np.sum(wound) < n // 2:
        raise SystemExit(f"{cache.task.scene}: only {int(np.sum(wound))} of {len(pool)} draws wind")
    return np.sort(chosen)


def share(k: int, n: int) -> str:
    """``k/n = p% [lo, hi]`` with the 95% Wilson interval."""
    if n == 0:
        return "–"
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {k / n:.1%} [{lo:.1%}, {hi:.1%}]"


def mean_interval(x: Array) -> str:
    """Mean with a normal 95% interval (x, shape (n,))."""
    if len(x) < 2:
        return "–"
    half = 1.96 * float(np.std(x, ddof=1)) / np.sqrt(len(x))
    return f"{np.mean(x):.3f} [{np.mean(x) - half:.3f}, {np.mean(x) + half:.3f}] (n={len(x)})"


def own_verdicts(args: argparse.Namespace) -> None:
    """The ``--own-verdicts`` study (module docstring)."""
    wall0, cpu0 = time.perf_counter(), time.process_time()
    chosen = [parse_candidate(c) for c in (args.candidates or OWN_CANDIDATES).split(",")]
    if any(model not in SAME_PHYSICS for model, _, _ in chosen):
        raise SystemExit(f"--own-verdicts compares models of the default physics only: {SAME_PHYSICS}")
    demo = Tetherball().demonstration
    base = Tetherball(threads=args.threads, demonstration=demo)
    rng = np.random.default_rng(args.seed)
    pool = rng.multivariate_normal(base.init_mean, base.init_cov, size=40 * args.actions)
    if args.cache is not None:
        args.cache.mkdir(parents=True, exist_ok=True)

    def cache(model: str, integrator: str, dt: float) -> EpisodeCache:
        path = (
            None if args.cache is None else args.cache / f"seed{args.seed}-{label(model, integrator, dt)}.npz"
        )
        return EpisodeCache(make_task(model, integrator, dt, demo, args.threads), path)

    runs = {c: cache(*c) for c in chosen}
    today_key = ("default", "implicitfast", Tetherball().dt)
    today = runs.get(today_key) or cache(*today_key)
    sets = {c: own_set(runs[c], pool, args.actions) for c in chosen}
    union = np.unique(np.concatenate(list(sets.values())))
    learned = learned_means(args.learned) if args.learned is not None else np.empty((0, 29))
    judged = np.vstack([pool[union], learned])
    half = args.actions // 2
    print(
        f"seed {args.seed}: a pool of {len(pool)} draws of the initial distribution; each candidate's own "
        f"set: the first {half} it winds and the first {args.actions - half} it does not; {len(union)} "
        "distinct draws in all"
        + (f"; + {len(learned)} option means of {args.learned}" if len(learned) else "")
    )
    # Reference: the default physics from --reference-from, halved until two successive steps agree on
    # >= --converged of the verdicts on every judged action.
    dt = (args.reference_from or 2 * REFERENCE_TIMESTEP * 1e3) / 1e3
    previous: Episodes | None = None
    references: list[tuple[float, EpisodeCache]] = []
    while True:
        ref_cache = cache("default", args.reference, dt)
        references.append((dt, ref_cache))
        ref = ref_cache.simulate(judged)
        if previous is not None:
            same = verdict(ref) == verdict(previous)
            agree = share(int(same.sum()), len(same))
            print(f"reference {args.reference} {dt * 2e3:g} ms vs {dt * 1e3:g} ms: {agree}")
            if same.mean() >= args.converged or dt < 3e-5:
                break
        previous, dt = ref, dt / 2
    ref_dt = dt
    at = {row.tobytes(): i for i, row in enumerate(judged)}

    def reference_of(actions: Array) -> Episodes:
        rows = np.array([at[row.tobytes()] for row in actions])
        return Episodes(*(getattr(ref, name)[rows] for name in _FIELDS))  # type: ignore[arg-type]

    print(f"reference: {args.reference} {ref_dt * 1e3:g} ms (default model)\n")
    header = [
        "candidate",
        "verdict agrees with the reference",
        "false / missed windings",
        "|Δspeed| [m/s], both wind",
        "Δspeed",
        "agrees with today",
        "learned: same way at the reference",
    ]
    rows_out = []
    for c in chosen:
        actions = pool[sets[c]]
        ep, r = runs[c].simulate(actions), reference_of(actions)
        same = verdict(ep) == verdict(r)
        false_wind = int(np.sum(ep.wound & (verdict(ep) != verdict(r))))
        missed = int(np.sum(~ep.wound & r.wound))
        both = ep.wound & r.wound & (ep.direction == r.direction)
        d_speed = ep.speed[both] - r.speed[both]
        with_today = verdict(today.simulate(actions)) == verdict(ep)
        learned_text = "–"
        if len(learned):
            el, rl = runs[c].simulate(learned), reference_of(learned)
            winds = el.wound
            kept = int(np.sum(winds & (verdict(el) == verdict(rl))))
            learned_text = share(kept, int(winds.sum()))
        rows_out.append(
            [
                label(*c),
                share(int(same.sum()), len(same)),
                f"{false_wind} / {missed}",
                mean_interval(np.abs(d_speed)),
                f"{np.mean(d_speed):+.3f}" if len(d_speed) else "–",
                share(int(with_today.sum()), len(with_today)),
                learned_text,
            ]
        )
    for row in [header, *rows_out]:
        print(" | ".join(row))
    for model, integrator, cdt in chosen:
        if model in ("merged", "lean") and ("default", integrator, cdt) in runs:
            exact_line(
                runs[(model, integrator, cdt)], runs[("default", integrator, cdt)], model, integrator, cdt
            )
    print("\nsimulated in this run (not found in the cache):")
    for name, run in [
        *((label(*c), runs[c]) for c in chosen),
        *((f"reference {d * 1e3:g} ms", r) for d, r in references),
    ]:
        print(f"  {name}: {run.simulated} episodes, CPU {run.cpu_s:.0f} s, wall {run.wall_s:.0f} s")
    if args.why:
        for c in chosen:
            actions = pool[sets[c]]
            flipped = actions[verdict(runs[c].simulate(actions)) != verdict(reference_of(actions))]
            reasons = Counter(flip_reasons(runs[c].task, ref_cache.task, flipped))
            print(f"{label(*c)} flips: " + ", ".join(f"{k} {v}" for k, v in reasons.most_common()))
    print(f"whole run: wall {time.perf_counter() - wall0:.0f} s, CPU {time.process_time() - cpu0:.0f} s")


def exact_line(merged: EpisodeCache, today: EpisodeCache, model: str, integrator: str, dt: float) -> None:
    """An exact reformulation (``merged``, ``lean``) against today's model on every action both simulated
    (their screened pools)."""
    common = [row for row in merged.actions if today.has(row)]
    a, b = merged.simulate(np.array(common)), today.simulate(np.array(common))
    gap = max(float(np.max(np.abs(getattr(a, name) - getattr(b, name)))) for name in ("reward", "speed"))
    same = int(np.sum(verdict(a) == verdict(b)))
    print(
        f"\n{model} ({integrator} {dt * 1e3:g} ms) against today's model on the {len(common)} draws both "
        f"simulated: verdicts {same}/{len(common)} the same, max |Δreward|, |Δspeed| = {gap:.1e}"
    )


def flip_reasons(task: Tetherball, ref_task: Tetherball, actions: Array, group: int = 8) -> list[str]:
    """`why` of each action, simulated again with ball paths, a few at a time (the reference's are long)."""
    labels: list[str] = []
    for k in range(0, len(actions), group):
        part = actions[k : k + group]
        ep, ref = task.simulate(part, keep_paths=True), ref_task.simulate(part, keep_paths=True)
        labels += why(task, ep, ref, ref_task.dt, part)
    return labels


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actions", type=int, default=300)
    parser.add_argument("--seed", type=int, default=3, help="of the pool of draws")
    parser.add_argument("--learned", type=Path, default=None, help="also the option means of this run")
    parser.add_argument("--models", default="default", help=f"comma-separated, of {', '.join(MODELS)}")
    parser.add_argument("--reference", default="implicitfast", help="integrator of the references")
    parser.add_argument("--converged", type=float, default=0.99)
    parser.add_argument(
        "--reference-from",
        type=float,
        default=None,
        help="first reference step [ms] (default: half the finest candidate's; with --own-verdicts twice "
        f"Tetherball.reference()'s, {2 * REFERENCE_TIMESTEP * 1e3:g} ms)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--stratify",
        default="default",
        help="the model whose verdict at the default step picks the half that winds (default: default)",
    )
    parser.add_argument("--why", action="store_true", help="classify the flipped verdicts (slower)")
    parser.add_argument(
        "--own-verdicts",
        action="store_true",
        help="judge each candidate (model@integrator:ms) on a set stratified by its own verdicts",
    )
    parser.add_argument("--cache", type=Path, default=None, help="with --own-verdicts: keep episodes here")
    parser.add_argument(
        "--candidates",
        default=None,
        help="integrator:ms pairs, e.g. implicitfast:0.5,rk4:1 (default: all for 'default', "
        "implicitfast:0.5 and implicitfast:1 for the other models)",
    )
    args = parser.parse_args()

    if args.own_verdicts:
        own_verdicts(args)
        return
    if args.stratify not in MODELS:
        parser.error(f"--stratify: unknown model {args.stratify!r}")
    actions, what = pick_actions(args.actions, args.seed, args.learned, args.threads, args.stratify)
    demo = Tetherball().demonstration
    n = len(actions)
    print(f"{what}: {n} actions")
    for model in args.models.split(","):
        if args.candidates:
            chosen = [(c.split(":")[0], float(c.split(":")[1]) / 1e3) for c in args.candidates.split(",")]
        elif model == "default":
            chosen = CANDIDATES
        else:
            chosen = [("implicitfast", 0.0005), ("implicitfast", 0.001)]
        # Reference: from half the finest candidate's step, halve it until two successive references agree
        # on >= `converged` of the verdicts (so no candidate is its own reference).
        first = args.reference_from / 1e3 if args.reference_from else min(c for _, c in chosen) / 2
        dt, prev, ref_dt = first, None, None
        ref: Episodes | None = None
        while True:
            task = make_task(model, args.reference, dt, demo, args.threads)
            ep = task.simulate(actions, keep_paths=args.why)
            if prev is not None:
                agree = float(np.mean(verdict(ep) == verdict(prev)))
                print(f"[{model}] reference {args.reference} {dt * 2e3:g} ms vs {dt * 1e3:g} ms: {agree:.1%}")
                if agree >= args.converged or dt < 3e-5:
                    ref, ref_dt = ep, dt
                    break
            prev, dt = ep, dt / 2
        assert ref is not None and ref_dt is not None
        print(
            f"model {model!r} {MODELS[model]}: reference {args.reference} {ref_dt * 1e3:g} ms "
            f"({np.mean(ref.wound):.0%} wind)"
        )
        print(
            f"{'integrator':<13}{'dt [ms]':>8}{'verdict agrees':>16}{'95% interval':>16}{'|Δangle|':>10}"
            f"{'|Δspeed|':>10}{'eps/s':>8}   flips: why"
        )
        for integrator, cdt in chosen:
            task = make_task(model, integrator, cdt, demo, args.threads)
            start = time.perf_counter()
            ep = task.simulate(actions, keep_paths=args.why)
            rate = n / (time.perf_counter() - start)
            same = verdict(ep) == verdict(ref)
            lo, hi = wilson(int(same.sum()), n)
            both = ep.wound & ref.wound
            d_angle = float(np.mean(np.abs(ep.max_angle - ref.max_angle)))
            d_speed = float(np.mean(np.abs(ep.speed - ref.speed)[both])) if both.any() else float("nan")
            reasons = ""
            if args.why and (~same).any():
                flipped = np.flatnonzero(~same)
                sub = dataclasses.replace(ep, ball_path=ep.ball_path[flipped])  # type: ignore[index]
                sub_ref = dataclasses.replace(ref, ball_path=ref.ball_path[flipped])  # type: ignore[index]
                counts = Counter(why(task, sub, sub_ref, ref_dt, actions[flipped]))
                reasons = ", ".join(f"{k} {v}" for k, v in counts.most_common())
            print(
                f"{integrator:<13}{cdt * 1e3:>8g}{same.mean():>16.1%}{f'[{lo:.1%}, {hi:.1%}]':>16}"
                f"{d_angle:>10.3f}{d_speed:>10.3f}{rate:>8.0f}   {int((~same).sum())}: {reasons}"
            )


if __name__ == "__main__":
    main()
