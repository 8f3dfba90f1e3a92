"""Convergence study of the tetherball simulation's time step and integrator (prints a table).

For a fixed set of actions — draws from the initial search distribution, enriched with the ones that
wind — each configuration's winding angle max|θ − θ0| and (where both wind) winding speed are compared
with a reference 4× finer than the default step (2 ms → 0.5 ms, implicitfast). Also shown: how often the
wound/not-wound verdict and the direction agree with the reference, and the simulation speed.

    python benchmarks/tetherball_timestep.py [--actions 60]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import mujoco
import numpy as np

from hireps.tasks.tetherball import Scene, Tetherball


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actions", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    base = Tetherball()
    rng = np.random.default_rng(args.seed)
    pool = rng.multivariate_normal(base.init_mean, base.init_cov, size=20 * args.actions)
    outcome = base.simulate(pool)
    # Half winding episodes (where they exist), half others: the interesting cases for the verdict.
    wound = np.flatnonzero(outcome.wound)[: args.actions // 2]
    rest = np.flatnonzero(~outcome.wound)[: args.actions - wound.size]
    actions = pool[np.concatenate([wound, rest])]
    duration = base.episode_duration

    configs = [("implicitfast", 0.0005)] + [
        (integrator, dt) for integrator in ("implicitfast", "euler", "rk4") for dt in (0.001, 0.002, 0.004)
    ]
    results = {}
    for integrator, dt in configs:
        task = Tetherball(
            dataclasses.replace(Scene(), timestep=dt), duration, demonstration=base.demonstration
        )
        task.model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
        start = time.perf_counter()
        ep = task.simulate(actions)
        results[integrator, dt] = (ep, actions.shape[0] / (time.perf_counter() - start))

    ref, _ = results[configs[0]]
    print(
        f"{actions.shape[0]} actions ({wound.size} winding at the default step); "
        "reference: implicitfast 0.5 ms"
    )
    print(
        f"{'integrator':<13}{'dt [ms]':>8}{'|Δangle| mean':>15}{'p90':>7}{'|Δspeed| mean':>15}"
        f"{'verdict agrees':>16}{'episodes/s':>12}"
    )
    for (integrator, dt), (ep, rate) in results.items():
        d_angle = np.abs(ep.max_angle - ref.max_angle)
        both = ep.wound & ref.wound
        d_speed = np.abs(ep.speed - ref.speed)[both]
        agree = np.mean((ep.wound == ref.wound) & (ep.direction == ref.direction))
        speed_text = f"{d_speed.mean():.3f}" if both.any() else "-"
        print(
            f"{integrator:<13}{dt * 1e3:>8.1f}{d_angle.mean():>15.3f}{np.quantile(d_angle, 0.9):>7.3f}"
            f"{speed_text:>15}{agree:>16.2f}{rate:>12.1f}"
        )


if __name__ == "__main__":
    main()
