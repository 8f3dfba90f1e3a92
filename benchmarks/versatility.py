"""Versatility benchmark: does an optimiser find and hold every mode precisely, and at what cost?

Prints four tables, every method side by side in one run (the CEC 2013 niching suite has its own
benchmark, ``benchmarks/niching.py``):

1. The via-point task (N = 30 per iteration) at 6,180 / 12,390 / 24,780 samples: the sampling-average
   reward (mean of the last batch, probes included for `versatile`), in how many trials *both* optimal modes
   ("+-", "-+") hold a solution within 2.0 of the mode's exact optimum, per mode how many trials found it,
   and the median gaps. Methods: ``versatile`` (VersatileHiREPS, defaults, told the budget: one run per
   budget), ``versatile, no budget`` (one anytime run, read at the three budgets), improved HiREPS, improved
   REPS, CMA-ES (pycma, popsize 30) and two independent CMA-ES runs on half the budget each. Trials use
   ``SeedSequence(--seed).spawn(trials)``; the default root 0 are the evaluation seeds (tuning: root 100).
2. Equal peaks ``-100 min_p ||a - p||^2``: 4 peaks in 2-D (init N(0, 2I), 60 updates of 100), with and
   without reward noise; the test's 8 peaks in 5-D; and peaks at positions drawn from each seed — 8 in 5-D
   (at least 1.0 apart in [-1.5, 1.5]^5, 30,000 evaluations) and 16 in 10-D (at least 1.5 apart, 100,000),
   both from N(0, 2I), told the budget and asked ``ask()``: peaks held within the tolerance.
3. Contexts off the via-point task: 10-D two-mode contextual quadratics (hidden offsets and gains drawn from
   each seed; the better mode switches at s = 0.2), 100 iterations of 200 episodes: the fraction of contexts
   where the greedy action is within 0.05 of the per-context optimum.
4. Update cost: median `tell` time on a 29-D problem with batches of 50, VersatileHiREPS against HiREPS.

    python benchmarks/versatility.py                 # everything
    python benchmarks/versatility.py --only peaks --peak-seeds 5   # one table
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from hireps import VersatileHiREPS
from hireps.experiments import get_config
from hireps.tasks.viapoint import MODES, ViaPoint

N = 30
BUDGETS = (6180, 12390, 24780)
WITHIN = 2.0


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
    if method in ("versatile", "versatile, reuse"):  # one call per budget: it is told the budget it gets
        for b in BUDGETS:
            opt = VersatileHiREPS(
                10,
                task.init_mean,
                task.init_cov,
                budget=b,
                reuse=method == "versatile, reuse",
                rng=np.random.default_rng(seed),
            )
            for _ in range(b // N):
                a = opt.ask(N)
                r = task.evaluate(a)
                opt.tell(a, r)
            out[b] = (float(r.mean()), _gaps(task, opt.solutions_))
        return out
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
    kind = "versatile" if method == "versatile, no budget" else method
    opt = get_config(kind).build(10, task.init_mean, task.init_cov, N, 200, np.random.default_rng(seed))
    used = 0
    while used < BUDGETS[-1]:
        a = opt.ask(N)
        r = task.evaluate(a)
        opt.tell(a, r)
        used += N
        if used in BUDGETS:
            means = (
                opt.solutions_
                if isinstance(opt, VersatileHiREPS)
                else (opt.policy_.means_ if hasattr(opt, "policy_") else np.asarray(opt.means_))
            )
            out[used] = (float(r.mean()), _gaps(task, means))
    return out


VIAPOINT_METHODS = (
    "versatile",
    "versatile, reuse",
    "versatile, no budget",
    "hireps",
    "reps",
    "cmaes",
    "2 x cmaes/2",
)


def viapoint_table(trials: int, seed: int, workers: int, methods: tuple[str, ...] = VIAPOINT_METHODS) -> None:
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
        f"{'method':<22}{'samples':>8}{'sampling-avg':>14}{'both optimal':>14}   found +- / -+ / ++ / --"
        f"   median gap +- / -+"
    )
    for i, m in enumerate(methods):
        rows = results[i * trials : (i + 1) * trials]
        for b in BUDGETS:
            avg = np.mean([r[b][0] for r in rows])
            both = sum(r[b][1]["+-"] < WITHIN and r[b][1]["-+"] < WITHIN for r in rows)
            found = " / ".join(str(sum(r[b][1][mode] < WITHIN for r in rows)) for mode in MODES)
            med = " / ".join(f"{np.median([r[b][1][mode] for r in rows]):.3g}" for mode in ("+-", "-+"))
            print(f"{m:<22}{b:>8}{avg:>14.1f}{f'{both}/{trials}':>14}   {found:<22}   {med}")


# ------------------------------------------------------------------------------------------------------
# 2. Equal peaks
# ------------------------------------------------------------------------------------------------------

SQUARE = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
EIGHT = np.array(
    [[1, 1, 1, 0, 0], [1, -1, -1, 0, 0], [-1, 1, -1, 0, 0], [-1, -1, 1, 0, 0],
     [0, 0, 0, 1, 1], [0, 0, 0, -1, -1], [0, 0, 0, 1, -1], [0, 0, 0, -1, 1]],
    dtype=float,
)  # fmt: skip


def _drawn_peaks(rng: np.random.Generator, k: int, d: int, apart: float) -> np.ndarray:
    """k peak positions uniform in [-1.5, 1.5]^d, pairwise at least ``apart`` apart (rejection)."""
    while True:
        p = rng.uniform(-1.5, 1.5, (k, d))
        dist = np.sqrt(np.sum((p[:, None] - p[None]) ** 2, axis=2)) + np.eye(k) * 1e9
        if dist.min() >= apart:
            return p


def _held(job: tuple) -> int:
    """Peaks held within ``tol`` by one run: ``updates`` asks of 100, or with a budget the optimiser's own
    batches until it is spent."""
    peaks, init_cov, updates, seed, noise, tol, budget = job
    if isinstance(peaks, tuple):  # (k, d, apart): positions drawn from the seed
        peaks = _drawn_peaks(np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1]), *peaks)
    opt = VersatileHiREPS(peaks.shape[1], init_cov=init_cov, budget=budget, rng=seed)
    noise_rng = np.random.default_rng(1000 + seed)

    def f(a: np.ndarray) -> np.ndarray:
        r = -100 * np.min(np.sum((a[:, None] - peaks[None]) ** 2, axis=2), axis=1)
        return r + noise * noise_rng.standard_normal(len(r))

    if budget is None:
        for _ in range(updates):
            a = opt.ask(100)
            opt.tell(a, f(a))
    else:
        while opt.n_evaluations_ < budget:
            a = opt.ask()
            opt.tell(a, f(a))
    dist = np.sqrt(np.sum((opt.solutions_[:, None] - peaks[None]) ** 2, axis=2)).min(axis=0)
    return int(np.sum(dist < tol))


def peaks_table(seeds: int, root: int, workers: int) -> None:
    print(
        f"\n2. equal peaks -100 min_p ||a - p||^2, VersatileHiREPS defaults; seeds {root}..{root + seeds - 1}"
        " (drawn positions: from each seed's second child)"
    )
    print(f"{'case':<72}{'all held':>10}{'mean held':>11}")
    cases = [
        ("4 peaks, 2-D, 60 x 100, within 0.01", SQUARE, 2.0, 60, 0.0, 0.01, None),
        ("4 peaks, 2-D, 60 x 100, noise std 0.1, within 0.05", SQUARE, 2.0, 60, 0.1, 0.05, None),
        ("4 peaks, 2-D, 60 x 100, noise std 1.0, within 0.05", SQUARE, 2.0, 60, 1.0, 0.05, None),
        ("8 peaks, 5-D (the test's), 150 x 100, within 0.01", EIGHT, 1.0, 150, 0.0, 0.01, None),
        ("8 peaks, 5-D, drawn >= 1.0 apart in [-1.5, 1.5]^5, N(0, 2I), 30,000, within 0.05",
         (8, 5, 1.0), 2.0, 0, 0.0, 0.05, 30_000),
        ("16 peaks, 10-D, drawn >= 1.5 apart in [-1.5, 1.5]^10, N(0, 2I), 100,000, within 0.05",
         (16, 10, 1.5), 2.0, 0, 0.0, 0.05, 100_000),
    ]  # fmt: skip
    with ProcessPoolExecutor(workers) as pool:
        for label, peaks, cov, updates, noise, tol, budget in cases:
            jobs = [(peaks, cov, updates, root + s, noise, tol, budget) for s in range(seeds)]
            held = list(pool.map(_held, jobs))
            k = peaks[0] if isinstance(peaks, tuple) else len(peaks)
            every = sum(h == k for h in held)
            print(f"{label:<72}{f'{every}/{seeds}':>10}{np.mean(held):>11.2f}")


# ------------------------------------------------------------------------------------------------------
# 3. Contexts off the via-point task
# ------------------------------------------------------------------------------------------------------

CTX_D, CTX_SWITCH = 10, 0.2


def _contextual_task(rng: np.random.Generator) -> tuple:
    """A 10-D two-mode contextual quadratic: mode m's optimum o_m + g_m s moves linearly with s in [-1, 1]
    (offsets o_m ~ U[-2, 2]^10 drawn at least 2.5 apart, gains g_m ~ N(0, 0.5² I)); mode A is better below
    s = 0.2, mode B above: R(x; s) = max_m (h_m(s) − ‖x − o_m − g_m s‖²), h_A = 2 (0.2 − s), h_B = −h_A."""
    while True:
        offsets = rng.uniform(-2, 2, (2, CTX_D))
        if np.linalg.norm(offsets[0] - offsets[1]) >= 2.5:
            break
    gains = 0.5 * rng.standard_normal((2, CTX_D))

    def reward(x: np.ndarray, s: np.ndarray) -> np.ndarray:
        u = s[:, 0]
        heights = np.stack([2 * (CTX_SWITCH - u), 2 * (u - CTX_SWITCH)], axis=1)
        optima = offsets[None] + gains[None] * u[:, None, None]  # (n, 2, d)
        return np.max(heights - np.sum((x[:, None] - optima) ** 2, axis=2), axis=1)

    def optimum(s: np.ndarray) -> np.ndarray:
        u = s[:, 0]
        m = (u >= CTX_SWITCH).astype(int)
        return offsets[m] + gains[m] * u[:, None]

    return reward, optimum


def _contextual_trial(seed: np.random.SeedSequence) -> float:
    task_seed, context_seed, opt_seed = seed.spawn(3)
    reward, optimum = _contextual_task(np.random.default_rng(task_seed))
    contexts = np.random.default_rng(context_seed)
    opt = VersatileHiREPS(
        CTX_D, init_cov=4.0, context_dim=1, budget=20_000, rng=np.random.default_rng(opt_seed)
    )
    for _ in range(100):
        s = contexts.uniform(-1, 1, (200, 1))
        a = opt.ask(contexts=s)
        opt.tell(a, reward(a, s), contexts=s)
    grid = np.linspace(-1, 1, 401)[:, None]
    greedy = opt.solutions(grid)[0][:, 0]
    return float(np.mean(np.linalg.norm(greedy - optimum(grid), axis=1) <= 0.05))


def contexts_table(seeds: int, root: int) -> None:
    print(
        f"\n3. contexts: 10-D two-mode contextual quadratics (modes switch at s = {CTX_SWITCH}), 100 x 200 "
        f"episodes, SeedSequence({root}) children 0..{seeds - 1}: fraction of 401 contexts where the greedy "
        "action is within 0.05 of the optimum"
    )
    with ProcessPoolExecutor(2) as pool:
        fractions = list(pool.map(_contextual_trial, np.random.SeedSequence(root).spawn(seeds)))
    print(
        "  ".join(f"{f:.3f}" for f in fractions),
        f"  seeds with >= 95%: {sum(f >= 0.95 for f in fractions)}/{seeds}",
    )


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
    p.add_argument("--peak-root", type=int, default=0, help="first seed of the equal-peaks table (default 0)")
    p.add_argument("--context-seeds", type=int, default=5, help="seeds of the contexts table (default 5)")
    p.add_argument("--workers", type=int, default=2, help="processes for the via-point trials (default 2)")
    p.add_argument("--only", choices=["viapoint", "peaks", "contexts", "cost"], default=None)
    p.add_argument(
        "--methods",
        nargs="+",
        choices=VIAPOINT_METHODS,
        default=VIAPOINT_METHODS,
        help="methods of the via-point table (default: all)",
    )
    args = p.parse_args()
    if args.only in (None, "viapoint"):
        viapoint_table(args.trials, args.seed, args.workers, tuple(args.methods))
    if args.only in (None, "peaks"):
        peaks_table(args.peak_seeds, args.peak_root, args.workers)
    if args.only in (None, "contexts"):
        contexts_table(args.context_seeds, args.seed)
    if args.only in (None, "cost"):
        update_cost()


if __name__ == "__main__":
    main()
