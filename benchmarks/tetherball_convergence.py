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
has its own reference.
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
from hireps.tasks.tetherball.task import Episodes

Array = NDArray[np.float64]

# name -> (Scene changes, MjOption changes)
# the study that chose the contacts (docs/tetherball.md, "Convergence") ran with servos as strong as their
# gains: the default until 2026-12-18, now Scene(torque_limited=False)
_UNLIMITED = {"torque_limited": False}
MODELS: dict[str, tuple[dict[str, float], dict[str, float]]] = {
    "default": ({}, {}),  # contacts 30 ms, string 3000 N/m and 2 N s/m, servos within the WAM's TORQUE_LIMITS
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
    if learned is not None:
        means = []
        for path in sorted((learned / "trials").glob("*.npz")):
            if path.name.endswith(".ckpt.npz"):
                continue
            means.append(np.asarray(hireps.load(path).policy_.means_))  # type: ignore[union-attr]
        if means:
            learned_means = np.concatenate(means)
            actions = np.vstack([actions, learned_means])
            what += f" + {len(learned_means)} option means learned in {learned}"
    return actions, what


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actions", type=int, default=300)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--learned", type=Path, default=None, help="also the option means of this run")
    parser.add_argument("--models", default="default", help=f"comma-separated, of {', '.join(MODELS)}")
    parser.add_argument("--reference", default="implicitfast", help="integrator of the references")
    parser.add_argument("--converged", type=float, default=0.99)
    parser.add_argument(
        "--reference-from",
        type=float,
        default=None,
        help="first reference step [ms] (default: half the finest candidate's)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--stratify",
        default="default",
        help="the model whose verdict at the default step picks the half that winds (default: default)",
    )
    parser.add_argument("--why", action="store_true", help="classify the flipped verdicts (slower)")
    parser.add_argument(
        "--candidates",
        default=None,
        help="integrator:ms pairs, e.g. implicitfast:0.5,rk4:1 (default: all for 'default', "
        "implicitfast:0.5 and implicitfast:1 for the other models)",
    )
    args = parser.parse_args()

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
