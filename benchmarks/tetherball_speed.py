"""Tetherball throughput: full evaluation against raw ``mujoco.rollout`` of the same model (prints a table).

Full evaluation = `Tetherball.evaluate`: clipping, the chained hitting-DMP references, the simulation and
the winding reward. Raw = ``mujoco.rollout.rollout`` of precomputed controls of the same length on the
same model and threads — the floor the evaluation can reach. Both run here, interleaved, on batches of
one iteration's episodes (50), median over repeats. Then one real trial: HiREPS with 30 options and 50
episodes per iteration, 10,000 episodes (200 iterations) — or, with ``--quick``, 20 iterations
extrapolated to 200.

    python benchmarks/tetherball_speed.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # the HiREPS update on one thread; MuJoCo has its own

import numpy as np
from mujoco import rollout as mj_rollout

from hireps import HiREPS
from hireps.tasks.tetherball import Tetherball


def rates(task: Tetherball, actions: np.ndarray, repeats: int) -> tuple[float, float]:
    controls = task.controls(actions)
    initial = np.ascontiguousarray(
        np.broadcast_to(task.initial_state, (len(actions), task.initial_state.size))
    )
    full, raw = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        task.evaluate(actions)
        full.append(time.perf_counter() - start)
        start = time.perf_counter()
        mj_rollout.rollout(task.model, task._datas, initial, controls, persistent_pool=task.threads > 1)
        raw.append(time.perf_counter() - start)
    return len(actions) / float(np.median(full)), len(actions) / float(np.median(raw))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 iterations of the trial, extrapolated")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    print(f"{'threads':>7}{'full eval [ep/s]':>18}{'raw rollout [ep/s]':>20}{'full / raw':>12}")
    for threads in (1, 2):
        task = Tetherball(threads=threads)
        actions = rng.multivariate_normal(task.init_mean, task.init_cov, size=50)
        task.evaluate(actions)  # warm-up: thread pool, caches
        full, raw = rates(task, actions, args.repeats)
        print(f"{threads:>7}{full:>18.1f}{raw:>20.1f}{full / raw:>12.2f}")

    task = Tetherball()
    opt = HiREPS(
        29,
        n_options=30,
        min_options=5,
        init_mean=task.init_mean,
        init_cov=task.init_cov,
        keep_samples=400,
        rng=np.random.default_rng(1),
    )
    iterations = 20 if args.quick else 200
    start = time.perf_counter()
    sim = 0.0
    for _ in range(iterations):
        a = opt.ask(50)
        t0 = time.perf_counter()
        r = task.evaluate(a)
        sim += time.perf_counter() - t0
        opt.tell(a, r)
    total = time.perf_counter() - start
    scale = 200 / iterations
    label = "measured" if iterations == 200 else f"{iterations} iterations × {scale:.0f}"
    print(
        f"\none 10,000-episode HiREPS trial (30 options, 50 per iteration, {task.threads} threads), {label}:"
    )
    print(
        f"  total {total * scale:.1f} s  (simulation {sim * scale:.1f} s, "
        f"updates {(total - sim) * scale:.1f} s)"
    )


if __name__ == "__main__":
    main()
