"""Versatility benchmark: does an optimiser find and hold every mode precisely, and at what cost?

Prints four tables, every method side by side in one run:

1. The via-point task (N = 30 per iteration) at 6,180 / 12,390 / 24,780 samples: the sampling-average
   reward (mean of the last batch, probes included for `versatile`), in how many trials *both* optimal modes
   ("+-", "-+") hold an option mean within 2.0 of the mode's exact optimum, per mode how many trials found
   it, and the median gaps. Methods: `versatile` (VersatileHiREPS, defaults), improved HiREPS, improved
   REPS, CMA-ES (pycma, popsize 30) and two independent CMA-ES runs on half the budget each. Trials use
   ``SeedSequence(--seed).spawn(trials)``; the default root 0 are the evaluation seeds (VersatileHiREPS
   was tuned on root 100).
2. Equal peaks ``-100 min_p ||a - p||^2``: 4 peaks in 2-D (init N(0, 2I), 60 updates of 100), with and
   without reward noise, and 8 peaks in 5-D (init N(0, I), 150 updates of 100): peaks held within the
   tolerance.
3. The peak ratio on the CEC 2013 niching functions (`hireps.tasks.multimodal`) at their usual budgets,
   against restarted CMA-ES (pycma from uniform random starts, every restart's best point a solution).
4. Update cost: median `tell` time on a 29-D problem with batches of 50, VersatileHiREPS against HiREPS.

    python benchmarks/versatility.py                 # everything (about 10 minutes on 2 cores)
    python benchmarks/versatility.py --trials 5 --runs 2   # quicker
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import cma
import numpy as np

from hireps import VersatileHiREPS
from hireps.experiments import get_config
from hireps.tasks.multimodal import SUITE, MultimodalFunction, peak_ratio
from hireps.tasks.viapoint import MODES, ViaPoint

N = 30
BUDGETS = (6180, 12390, 24780)
WITHIN = 2.0
ACCURACIES = (1e-1, 1e-2, 1e-3, 1e-4)


# ------------------------------------------------------------------------------------------------------
# 1. Via-point
# ------------------------------------------------------------------------------------------------------


def _gaps(task: ViaPoint, means: np.ndarray) -> dict[str, float]:
    optima = task.mode_optima()
    rewards, modes = task.evaluate(means), task.mode_of(means)
    return {
        m: float(optima[m].reward - rewards[modes == m].max()) if np.any(modes == m) else np.inf
        for m in MODES
    }


def _viapoint_trial(job: tuple[str, np.random.SeedSequence]) -> dict[int, tuple[float, dict[str, float]]]:
    """{budget: (sampling-average, gap per mode)} of one trial."""
    method, seed = job
    task = ViaPoint()
    out: dict[int, tuple[float, dict[str, float]]] = {}
    if method == "2 x cmaes/2":
        runs = [
            get_config("cmaes").build(10, task.init_mean, task.init_cov, N, 0, np.random.default_rng(s))
            for s in seed.spawn(2)
        ]
        marks = {b // 2 // N * N: b for b in BUDGETS}
        used, last = 0, [0.0, 0.0]
        while used < max(marks):
            for k, opt in enumerate(runs):
                a = opt.ask(N)
                r = task.evaluate(a)
                opt.tell(a, r)
                last[k] = float(r.mean())
            used += N
            if used in marks:
                means = np.vstack([np.asarray(opt.means_) for opt in runs])
                out[marks[used]] = (float(np.mean(last)), _gaps(task, means))
        return out
    opt = get_config(method).build(10, task.init_mean, task.init_cov, N, 200, np.random.default_rng(seed))
    used = 0
    while used < BUDGETS[-1]:
        a = opt.ask(N)
        r = task.evaluate(a)
        opt.tell(a, r)
        used += N
        if used in BUDGETS:
            means = opt.policy_.means_ if hasattr(opt, "policy_") else np.asarray(opt.means_)
            out[used] = (float(r.mean()), _gaps(task, means))
    return out


def viapoint_table(trials: int, seed: int, workers: int) -> None:
    methods = ["versatile", "hireps", "reps", "cmaes", "2 x cmaes/2"]
    seeds = np.random.SeedSequence(seed).spawn(trials)
    jobs = [(m, s) for m in methods for s in seeds]
    start = time.perf_counter()
    with ProcessPoolExecutor(workers) as pool:
        results = list(pool.map(_viapoint_trial, jobs))
    print(
        f"\n1. via-point task, {trials} trials (SeedSequence({seed})), N = {N}, "
        f"'found' = an option mean within {WITHIN} of the mode's exact optimum "
        f"({time.perf_counter() - start:.0f} s)"
    )
    print(
        f"{'method':<13}{'samples':>8}{'sampling-avg':>14}{'both optimal':>14}   found +- / -+ / ++ / --"
        f"   median gap +- / -+"
    )
    for i, m in enumerate(methods):
        rows = results[i * trials : (i + 1) * trials]
        for b in BUDGETS:
            avg = np.mean([r[b][0] for r in rows])
            both = sum(r[b][1]["+-"] < WITHIN and r[b][1]["-+"] < WITHIN for r in rows)
            found = " / ".join(str(sum(r[b][1][mode] < WITHIN for r in rows)) for mode in MODES)
            med = " / ".join(f"{np.median([r[b][1][mode] for r in rows]):.3g}" for mode in ("+-", "-+"))
            print(f"{m:<13}{b:>8}{avg:>14.1f}{f'{both}/{trials}':>14}   {found:<22}   {med}")


# ------------------------------------------------------------------------------------------------------
# 2. Equal peaks
# ------------------------------------------------------------------------------------------------------

SQUARE = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
EIGHT = np.array(
    [[1, 1, 1, 0, 0], [1, -1, -1, 0, 0], [-1, 1, -1, 0, 0], [-1, -1, 1, 0, 0],
     [0, 0, 0, 1, 1], [0, 0, 0, -1, -1], [0, 0, 0, 1, -1], [0, 0, 0, -1, 1]],
    dtype=float,
)  # fmt: skip


def _held(peaks: np.ndarray, init_cov: float, updates: int, seed: int, noise: float, tol: float) -> int:
    opt = VersatileHiREPS(peaks.shape[1], init_cov=init_cov, rng=seed)
    noise_rng = np.random.default_rng(1000 + seed)
    for _ in range(updates):
        a = opt.ask(100)
        r = -100 * np.min(np.sum((a[:, None] - peaks[None]) ** 2, axis=2), axis=1)
        opt.tell(a, r + noise * noise_rng.standard_normal(len(r)))
    dist = np.sqrt(np.sum((opt.solutions_[:, None] - peaks[None]) ** 2, axis=2)).min(axis=0)
    return int(np.sum(dist < tol))


def peaks_table(seeds: int) -> None:
    print(f"\n2. equal peaks -100 min_p ||a - p||^2, VersatileHiREPS defaults, seeds 0..{seeds - 1}")
    print(f"{'case':<52}{'all held':>10}{'mean held':>11}")
    cases = [
        ("4 peaks, 2-D, 60 x 100, within 0.01", SQUARE, 2.0, 60, 0.0, 0.01),
        ("4 peaks, 2-D, 60 x 100, noise std 0.1, within 0.05", SQUARE, 2.0, 60, 0.1, 0.05),
        ("4 peaks, 2-D, 60 x 100, noise std 1.0, within 0.05", SQUARE, 2.0, 60, 1.0, 0.05),
        ("8 peaks, 5-D, 150 x 100, within 0.01", EIGHT, 1.0, 150, 0.0, 0.01),
    ]
    for label, peaks, cov, updates, noise, tol in cases:
        held = [_held(peaks, cov, updates, s, noise, tol) for s in range(seeds)]
        every = sum(h == len(peaks) for h in held)
        print(f"{label:<52}{f'{every}/{seeds}':>10}{np.mean(held):>11.2f}")


# ------------------------------------------------------------------------------------------------------
# 3. Peak ratio
# ------------------------------------------------------------------------------------------------------


def _versatile_solutions(fn: MultimodalFunction, seed: int, discovery: float | None = None) -> np.ndarray:
    # The cap on live options must allow one per optimum; a broader exploration (1/50 of the budget) for
    # suites with many optima. Everything else is the default, or with rediscovery.
    opt = VersatileHiREPS(
        fn.dim,
        fn.init_mean(),
        fn.init_cov(),
        n_options=max(12, 2 * fn.n_optima),
        n_explore=fn.budget // 50,
        discovery=discovery,
        rng=seed,
    )
    used = 0
    while used + 100 <= fn.budget:
        a = opt.ask(100)
        opt.tell(a, fn.evaluate(a))
        used += 100
    return opt.solutions_


def _rediscovering_solutions(fn: MultimodalFunction, seed: int) -> np.ndarray:
    return _versatile_solutions(fn, seed, discovery=10.0)


def _restart_cmaes_solutions(fn: MultimodalFunction, seed: int) -> np.ndarray:
    """pycma restarted from uniform random points until the budget is spent; each restart's best point."""
    rng = np.random.default_rng(seed)
    width = fn.upper - fn.lower
    pad = 1 if fn.dim == 1 else 0  # pycma needs two dimensions: a dummy coordinate, penalised towards 0
    solutions, used = [], 0
    while used < fn.budget:
        x0 = np.concatenate([fn.lower + rng.random(fn.dim) * width, np.zeros(pad)])
        options = {"seed": int(rng.integers(1, 2**31)), "verbose": -9, "tolfun": 1e-12, "tolx": 1e-12}
        es = cma.CMAEvolutionStrategy(x0, 0.1 * float(width.mean()), options)
        while not es.stop() and used < fn.budget:
            x = np.array(es.ask())
            used += len(x)
            es.tell(list(x), list(-fn.evaluate(x[:, : fn.dim]) + np.sum(x[:, fn.dim :] ** 2, axis=1)))
        solutions.append(np.asarray(es.result.xbest)[: fn.dim])
    return np.array(solutions)


def peak_ratio_table(runs: int) -> None:
    print(
        f"\n3. peak ratio (CEC 2013 niching functions, usual budgets), mean over {runs} runs, "
        f"accuracy {' / '.join(f'{a:g}' for a in ACCURACIES)}"
    )
    print(
        f"{'function':<32}{'optima':>7}{'budget':>9}   {'versatile':<28}{'versatile, discovery=10':<28}"
        f"{'restarted CMA-ES':<28}"
    )
    for fn in SUITE:
        row = []
        for solver in (_versatile_solutions, _rediscovering_solutions, _restart_cmaes_solutions):
            ratios = np.array(
                [[peak_ratio(fn, solver(fn, s), acc) for acc in ACCURACIES] for s in range(runs)]
            )
            row.append(" / ".join(f"{v:.2f}" for v in ratios.mean(axis=0)))
        print(f"{fn.name:<32}{fn.n_optima:>7}{fn.budget:>9}   {row[0]:<28}{row[1]:<28}{row[2]:<28}")


# ------------------------------------------------------------------------------------------------------
# 4. Update cost
# ------------------------------------------------------------------------------------------------------


def update_cost() -> None:
    d, n = 29, 50
    centres = np.random.default_rng(0).normal(size=(6, d))

    def f(a: np.ndarray) -> np.ndarray:
        return -np.min(np.sum((a[:, None] - centres[None]) ** 2, axis=2), axis=1)

    print(
        f"\n4. update cost: median tell on a {d}-D problem (6 peaks), batches of {n}, 300 updates, "
        "one process"
    )
    for name, opt in [
        ("versatile", VersatileHiREPS(d, init_cov=4.0, rng=0)),
        (
            "hireps (improved, reuse 400)",
            get_config("hireps").build(d, np.zeros(d), 4.0 * np.eye(d), n, 400, np.random.default_rng(0)),
        ),
    ]:  # fmt: skip
        times = []
        for _ in range(300):
            a = opt.ask(n)
            r = f(a)
            t = time.perf_counter()
            opt.tell(a, r)
            times.append(time.perf_counter() - t)
        print(
            f"{name:<30} median {1e3 * np.median(times):6.2f} ms   "
            f"90% {1e3 * np.quantile(times, 0.9):6.2f} ms"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=20, help="via-point trials per method (default 20)")
    p.add_argument("--seed", type=int, default=0, help="root seed of the via-point trials (default 0)")
    p.add_argument("--peak-seeds", type=int, default=10, help="seeds of the equal-peaks table (default 10)")
    p.add_argument(
        "--runs", type=int, default=5, help="runs per function of the peak-ratio table (default 5)"
    )
    p.add_argument("--workers", type=int, default=2, help="processes for the via-point trials (default 2)")
    p.add_argument("--only", choices=["viapoint", "peaks", "ratio", "cost"], default=None)
    args = p.parse_args()
    if args.only in (None, "viapoint"):
        viapoint_table(args.trials, args.seed, args.workers)
    if args.only in (None, "peaks"):
        peaks_table(args.peak_seeds)
    if args.only in (None, "ratio"):
        peak_ratio_table(args.runs)
    if args.only in (None, "cost"):
        update_cost()


if __name__ == "__main__":
    main()
