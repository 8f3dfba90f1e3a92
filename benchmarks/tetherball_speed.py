"""Tetherball throughput and the cost of a learning trial: today's model and candidate models, side by side.

Candidates are ``model@integrator:ms`` as in ``benchmarks/tetherball_convergence.py`` (``default``: today's
model; ``merged``: the same physics in fewer bodies and actuators, `Scene.fuse_static` and the PD actuator;
``lean``: merged, and `Scene.explicit_weights`); the first is the baseline every ratio divides by.
Everything runs in one process, interleaved, so that the load of the machine falls on every candidate
alike; CPU time (``time.process_time``, all of MuJoCo's threads) is the steadier measure on a shared
machine, wall time is what a user waits.

1. Throughput: `Tetherball.evaluate` (clipping, the chained hitting-DMP references, the simulation, the
   winding reward) and raw ``mujoco.rollout`` of the same controls, on batches of one iteration's episodes
   (50), median over repeats; with each candidate's verdicts and rewards against the baseline's on them.
2. One HiREPS trial per candidate (30 options, 50 episodes per iteration, the same seed), one iteration of
   each in turn: 10,000 episodes (200 iterations), or ``--iterations`` extrapolated to 200.

    python benchmarks/tetherball_speed.py [--iterations 40] \\
        [--candidates default@implicitfast:0.5,merged@implicitfast:0.5,merged@rk4:2] [--save DIR]

``--save DIR`` writes each candidate's optimiser at the end of its trial to ``DIR/<candidate>/trials/``, a
run directory's layout, so that ``benchmarks/tetherball_convergence.py --own-verdicts --learned
DIR/<candidate>`` judges the solutions it learned at the converged reference.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the HiREPS update on one thread; MuJoCo has its own

import numpy as np
from mujoco import rollout as mj_rollout
from numpy.typing import NDArray

import hireps
from hireps import HiREPS
from hireps.tasks.tetherball import Tetherball
from hireps.tasks.tetherball.model import actuator_controls
from tetherball_convergence import label, make_task, parse_candidate, verdict

Array = NDArray[np.float64]
CANDIDATES = "default@implicitfast:0.5,merged@implicitfast:0.5,lean@implicitfast:0.5,lean@rk4:2,lean@rk4:2.5"
EPISODES = 10_000
PER_ITERATION = 50


class Clock:
    """Wall and CPU seconds summed over the ``with`` blocks it timed."""

    def __init__(self) -> None:
        self.wall = self.cpu = 0.0

    def __enter__(self) -> Clock:
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *_: object) -> None:
        self.wall += time.perf_counter() - self._wall
        self.cpu += time.process_time() - self._cpu


def throughput(tasks: dict[str, Tetherball], actions: Array, repeats: int) -> dict[str, tuple[float, ...]]:
    """Per task: median (wall, CPU) seconds per episode of the full evaluation and of raw rollout."""
    samples: dict[str, list[tuple[float, float, float, float]]] = {name: [] for name in tasks}
    prepared = {}
    for name, task in tasks.items():
        ctrl = np.ascontiguousarray(actuator_controls(task.scene, task.controls(actions)))
        initial = np.ascontiguousarray(
            np.broadcast_to(task.initial_state, (len(actions), task.initial_state.size))
        )
        prepared[name] = ctrl, initial
        task.evaluate(actions)  # warm-up: thread pool, caches
    for _ in range(repeats):
        for name, task in tasks.items():
            with Clock() as full:
                task.evaluate(actions)
            ctrl, initial = prepared[name]
            with Clock() as raw:
                mj_rollout.rollout(task.model, task._datas, initial, ctrl, persistent_pool=task.threads > 1)
            samples[name].append((full.wall, full.cpu, raw.wall, raw.cpu))
    return {name: tuple(np.median(np.array(s), axis=0) / len(actions)) for name, s in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", default=CANDIDATES, help="model@integrator:ms, the baseline first")
    parser.add_argument("--iterations", type=int, default=200, help="of the trial (200: 10,000 episodes)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0, help="of the throughput batch")
    parser.add_argument("--trial-seed", type=int, default=1, help="of the HiREPS trials")
    parser.add_argument("--save", type=Path, default=None, help="write each trial's optimiser under DIR")
    args = parser.parse_args()

    wall0, cpu0 = time.perf_counter(), time.process_time()
    demo = Tetherball().demonstration
    chosen = [parse_candidate(c) for c in args.candidates.split(",")]
    tasks = {label(*c): make_task(*c, demo, args.threads) for c in chosen}
    baseline = next(iter(tasks))
    base = tasks[baseline]

    rng = np.random.default_rng(args.seed)
    actions = rng.multivariate_normal(base.init_mean, base.init_cov, size=PER_ITERATION)
    per_episode = throughput(tasks, actions, args.repeats)
    episodes = {name: task.simulate(actions) for name, task in tasks.items()}
    print(
        f"throughput, {PER_ITERATION} draws of the initial distribution (seed {args.seed}), {args.threads} "
        f"threads, median of {args.repeats}; cost = CPU per episode of the full evaluation / the baseline's"
    )
    print(
        f"{'candidate':<26}{'full [ep/s]':>12}{'raw [ep/s]':>12}{'CPU/ep [ms]':>13}{'cost':>7}"
        f"{'verdicts = baseline':>21}{'max |Δreward|':>15}"
    )
    b = per_episode[baseline]
    for name, (full_wall, full_cpu, raw_wall, _) in per_episode.items():
        same = int(np.sum(verdict(episodes[name]) == verdict(episodes[baseline])))
        gap = float(np.max(np.abs(episodes[name].reward - episodes[baseline].reward)))
        print(
            f"{name:<26}{1 / full_wall:>12.1f}{1 / raw_wall:>12.1f}{full_cpu * 1e3:>13.1f}"
            f"{full_cpu / b[1]:>7.2f}{f'{same}/{PER_ITERATION}':>21}{gap:>15.1e}"
        )

    optimisers = {
        name: HiREPS(
            29,
            n_options=30,
            min_options=5,
            init_mean=task.init_mean,
            init_cov=task.init_cov,
            keep_samples=400,
            rng=np.random.default_rng(args.trial_seed),
        )
        for name, task in tasks.items()
    }
    simulation = {name: Clock() for name in tasks}
    update = {name: Clock() for name in tasks}
    rewards: dict[str, list[Array]] = {name: [] for name in tasks}
    wound: dict[str, list[float]] = {name: [] for name in tasks}
    for _ in range(args.iterations):
        for name, task in tasks.items():
            opt = optimisers[name]
            with update[name]:
                a = opt.ask(PER_ITERATION)
            with simulation[name]:
                ep = task.simulate(a)
            with update[name]:
                opt.tell(a, ep.reward)
            rewards[name].append(ep.reward)
            wound[name].append(float(np.mean(ep.wound)))
    if args.save is not None:
        for name, opt in optimisers.items():
            (args.save / name / "trials").mkdir(parents=True, exist_ok=True)
            hireps.save(opt, args.save / name / "trials" / "trial0.npz")
    scale = EPISODES / (PER_ITERATION * args.iterations)
    how = "measured" if scale == 1 else f"{args.iterations} iterations × {scale:g}"
    print(
        f"\none {EPISODES:,}-episode HiREPS trial per candidate (30 options, {PER_ITERATION} per iteration, "
        f"seed {args.trial_seed}, {args.threads} threads, one iteration of each in turn), {how}:"
    )
    print(
        f"{'candidate':<26}{'wall [s]':>10}{'CPU [s]':>10}{'sim CPU [s]':>13}{'update CPU':>12}"
        f"{'CPU ratio':>11}{'wall ratio':>12}{'last 10 it. winding':>21}"
    )
    b_sim, b_upd = simulation[baseline], update[baseline]
    for name in tasks:
        s, u = simulation[name], update[name]
        wall, cpu = (s.wall + u.wall) * scale, (s.cpu + u.cpu) * scale
        print(
            f"{name:<26}{wall:>10.0f}{cpu:>10.0f}{s.cpu * scale:>13.0f}"
            f"{u.cpu * scale:>12.1f}{(s.cpu + u.cpu) / (b_sim.cpu + b_upd.cpu):>11.2f}"
            f"{(s.wall + u.wall) / (b_sim.wall + b_upd.wall):>12.2f}{np.mean(wound[name][-10:]):>21.1%}"
        )
    # A model of the same physics learns the same trial: how long its rewards stay the baseline's.
    base_rewards = np.array(rewards[baseline])
    for c, name in zip(chosen, tasks, strict=True):
        if name == baseline or c[1:] != chosen[0][1:]:
            continue
        gap = np.max(np.abs(np.array(rewards[name]) - base_rewards), axis=1)
        apart = np.flatnonzero(gap > 1e-6)
        first = f"apart (> 1e-6) from iteration {apart[0]}" if len(apart) else "never apart by > 1e-6"
        print(f"  {name}: rewards against the baseline's trial, max |Δ| {gap.max():.1e}, {first}")
    print(f"whole run: wall {time.perf_counter() - wall0:.0f} s, CPU {time.process_time() - cpu0:.0f} s")


if __name__ == "__main__":
    main()
