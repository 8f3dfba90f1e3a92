"""The CEC 2013 niching suite (F1–F20): VersatileHiREPS beside restarted CMA-ES (plain and IPOP) and NMMSO.

Every method gets the same one call on every function — the box and the competition's budget, nothing else:

* ``versatile``: ``VersatileHiREPS(d, bounds=box, budget=B, rng=…)`` with every other argument at its default
  (the initial distribution is then the box's centre with standard deviations of half its width, folded
  into the box), asked ``ask()`` — the rows it can use now — until the budget is spent.
* ``ipop``: pycma restarted from uniform random points in the box with the population doubling at every
  restart (IPOP; pycma's default stopping rules, its bound handling, σ₀ = a quarter of the width), every
  restart's best point a solution, until the budget is spent.
* ``restarts``: the same with pycma's default population at every restart (many small independent runs).
* ``nmmso``: `pynmmso` 1.0.1 (Fieldsend's NMMSO) with its defaults, every swarm's mode a solution. Its code
  draws from Python's and numpy's *global* generators; each run seeds them in its own worker process (the
  only global seeding in hireps, confined to this third-party baseline). Its 1.0.1 calls ``random.sample``
  on a set, which Python >= 3.11 refuses: `_nmmso_sample` hands it a list, nothing else changes. It may
  overrun the budget by the end of its last iteration; the table says by how much.

Measures (the competition's, on ``ioh``'s implementation of the suite): for each accuracy 1e-1 … 1e-5, the
**peak ratio** PR (global optima found over all runs / (runs × optima); "found" exactly as the competition's
``how_many_goptima``: the solutions, best first, each a new seed unless a seed lies within the niche radius,
a seed counted when within the accuracy of f*), the **success rate** SR (runs that found all), and the
**static F1** score (harmonic mean of the precision — found / solutions reported — and the recall PR, per
run). Every method reports for the F1 score the solutions within 1e-7 × (the function's reward scale: the
standard deviation of 1,000 uniform points, the same for all methods) of its best; PR counts every solution.

    pip install '.[benchmarks]'                          # ioh and pynmmso
    python benchmarks/niching.py                         # F1–F20, 10 runs each, the competition's budgets
    python benchmarks/niching.py --functions 1-5 --runs 3 --budget-scale 0.25   # a quick look
    python benchmarks/niching.py --seed 100 ...          # the tuning seeds (evaluation seeds: root 0)

Runs use ``SeedSequence(--seed).spawn(20 × runs)``: run r of function F draws from child (F − 1) × runs + r,
the same child for every method. ``--out FILE.json`` keeps every run's solutions; ``--tables FILE.json ...``
prints the tables of such files again, their runs pooled (e.g. of methods run one after the other).
``--check`` compares ioh's F1–F7 and F10 with `hireps.tasks.multimodal` first (values on 2,000 random
points of the common box, optima, radii, boxes).
"""

from __future__ import annotations

import argparse
import json
import random
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

ACCURACIES = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5)
BUDGETS = {**dict.fromkeys((1, 2, 3, 4, 5), 50_000), **dict.fromkeys((6, 7, 10, 11, 12, 13), 200_000)}
BUDGETS.update(dict.fromkeys((8, 9, 14, 15, 16, 17, 18, 19, 20), 400_000))
METHODS = ("versatile", "reuse", "ipop", "restarts", "nmmso")
"""Every method the script knows; ``reuse``: the versatile optimiser with ``reuse=True`` (opt-in)."""
DEFAULT_METHODS = ("versatile", "ipop", "restarts", "nmmso")
BASELINES = ("ipop", "restarts", "nmmso")
REPORT_TOL = 1e-7


def problem(f: int) -> Any:
    import ioh

    return ioh.problem.CEC2013.create(1100 + f, 1, 2)


def reward_scale(f: int) -> float:
    """Standard deviation of the function over 1,000 uniform points of its box (a fixed sample)."""
    p = problem(f)
    lb, ub = np.asarray(p.bounds.lb), np.asarray(p.bounds.ub)
    x = np.random.default_rng(12345).uniform(lb, ub, (1000, len(lb)))
    return float(np.std(p(x)))


# ------------------------------------------------------------------------------------------------------
# The methods: each returns its solutions (k, d) after spending about `budget` evaluations
# ------------------------------------------------------------------------------------------------------


def run_versatile(
    f: int, seed: np.random.SeedSequence, budget: int, reuse: bool = False
) -> tuple[np.ndarray, int]:
    from hireps import VersatileHiREPS

    p = problem(f)
    lb, ub = np.asarray(p.bounds.lb, dtype=float), np.asarray(p.bounds.ub, dtype=float)
    rng = np.random.default_rng(seed)
    opt = VersatileHiREPS(len(lb), bounds=(lb, ub), budget=budget, reuse=reuse, rng=rng)
    while opt.n_evaluations_ < budget:
        a = opt.ask()
        opt.tell(a, p(a))
    return opt.solutions_, opt.n_evaluations_


def run_ipop(f: int, seed: np.random.SeedSequence, budget: int, growth: int = 2) -> tuple[np.ndarray, int]:
    """Restarted CMA-ES from random points; the population is multiplied by ``growth`` at every restart."""
    import cma

    p = problem(f)
    lb, ub = np.asarray(p.bounds.lb, dtype=float), np.asarray(p.bounds.ub, dtype=float)
    rng = np.random.default_rng(seed)
    d = len(lb)
    used, popsize, solutions = 0, 4 + int(3 * np.log(d)), []
    while used < budget:
        x0 = rng.uniform(lb, ub)
        es = cma.CMAEvolutionStrategy(
            x0,
            0.25 * float(np.mean(ub - lb)),
            {
                "bounds": [lb.tolist(), ub.tolist()],
                "popsize": popsize,
                "maxfevals": budget - used,
                "verbose": -9,
                "seed": np.nan,  # no global reseeding: every draw comes from `rng`
                "randn": lambda *shape: rng.standard_normal(shape),
                # pycma 4.6 fails in 1-D when it limits the standard deviation to a third of the box
                # ("not yet initialized (dimension needed)"): no limit there
                **({"maxstd": np.inf} if d == 1 else {}),
            },
        )
        while not es.stop():
            xs = es.ask()
            es.tell(xs, list(-p(np.array(xs))))
        used += es.countevals
        if es.result.xbest is not None:
            solutions.append(np.asarray(es.result.xbest, dtype=float))
        popsize *= growth
    return np.array(solutions).reshape(-1, d), used


def run_restarts(f: int, seed: np.random.SeedSequence, budget: int) -> tuple[np.ndarray, int]:
    return run_ipop(f, seed, budget, growth=1)


def _nmmso_sample(population: Any, k: int) -> list[Any]:
    """``random.sample`` for pynmmso, which passes a set (refused by Python >= 3.11): a list, in a fixed
    order."""
    items = population
    if isinstance(population, set | frozenset):
        items = sorted(population, key=lambda s: tuple(np.atleast_1d(s.mode_location)))
    return random.sample(list(items), k)


def run_nmmso(f: int, seed: np.random.SeedSequence, budget: int) -> tuple[np.ndarray, int]:
    import pynmmso.pynmmso as nmmso_module

    p = problem(f)
    lb, ub = np.asarray(p.bounds.lb, dtype=float), np.asarray(p.bounds.ub, dtype=float)

    class Problem:
        def get_bounds(self) -> tuple[np.ndarray, np.ndarray]:
            return lb, ub

        def fitness(self, x: np.ndarray) -> float:
            return float(p(np.asarray(x, dtype=float)))

    state = seed.generate_state(2)
    random.seed(int(state[0]))
    np.random.seed(int(state[1]) % 2**32)  # noqa: NPY002 (pynmmso draws from numpy's global generator)
    nmmso_module.random = _RandomShim()
    opt = nmmso_module.Nmmso(Problem())
    result = opt.run(budget)
    return np.array([np.atleast_1d(m.location) for m in result], dtype=float).reshape(
        -1, len(lb)
    ), opt.evaluations


class _RandomShim:
    """Python's `random` module as pynmmso sees it, with `sample` taking sets (see `_nmmso_sample`)."""

    def __getattr__(self, name: str) -> Any:
        return _nmmso_sample if name == "sample" else getattr(random, name)


RUNNERS: dict[str, Callable[[int, np.random.SeedSequence, int], tuple[np.ndarray, int]]] = {
    "versatile": run_versatile,
    "reuse": partial(run_versatile, reuse=True),
    "ipop": run_ipop,
    "restarts": run_restarts,
    "nmmso": run_nmmso,
}


# ------------------------------------------------------------------------------------------------------
# Measures
# ------------------------------------------------------------------------------------------------------


def found(f: int, x: np.ndarray, accuracy: float) -> int:
    """Global optima found by the solutions ``x`` at ``accuracy`` (the competition's ``how_many_goptima``)."""
    p = problem(f)
    if not len(x):
        return 0
    values = np.asarray(p(x), dtype=float)
    order = np.argsort(-values, kind="stable")
    seeds: list[int] = []
    for i in order:
        if all(np.linalg.norm(x[i] - x[j]) > p.rho for j in seeds):
            seeds.append(int(i))
    count = 0
    for i in seeds:
        if abs(values[i] - p.optimum.y) <= accuracy:
            count += 1
            if count == p.n_optima:
                break
    return count


def reported(f: int, x: np.ndarray, scale: float) -> np.ndarray:
    """The solutions a method reports for the F1 score: within `REPORT_TOL` × scale of its best."""
    if not len(x):
        return x
    values = np.asarray(problem(f)(x), dtype=float)
    return x[values >= values.max() - REPORT_TOL * scale]


@dataclass
class Run:
    method: str
    f: int
    run: int
    solutions: list[list[float]]
    evaluations: int
    seconds: float


def job(args: tuple[str, int, int, np.random.SeedSequence, int]) -> Run:
    method, f, r, seed, budget = args
    start = time.process_time()
    x, used = RUNNERS[method](f, seed, budget)
    return Run(method, f, r, np.asarray(x).tolist(), int(used), time.process_time() - start)


def tables(runs: list[Run]) -> float:
    """Print one table per function and the means; returns versatile's mean PR."""
    by: dict[tuple[str, int], list[Run]] = {}
    for run in runs:
        by.setdefault((run.method, run.f), []).append(run)
    functions = sorted({run.f for run in runs})
    methods = [m for m in METHODS if any(run.method == m for run in runs)]
    means: dict[str, list[float]] = {m: [] for m in methods}
    f1s: dict[str, list[float]] = {m: [] for m in methods}
    per_f: dict[tuple[str, int], float] = {}
    header = "  ".join(f"PR {a:.0e}" for a in ACCURACIES)
    for f in functions:
        p = problem(f)
        scale = reward_scale(f)
        print(
            f"\nF{f} ({p.meta_data.name}, d = {p.meta_data.n_variables}, {p.n_optima} optima, "
            f"budget {BUDGETS[f]:,})"
        )
        print(f"{'method':<10} runs  {header}  SR 1e-4  F1     evals    CPU s")
        for m in methods:
            rs = by.get((m, f), [])
            if not rs:
                continue
            prs, srs, f1 = [], 0, []
            for a in ACCURACIES:
                counts = [found(f, np.array(r.solutions).reshape(-1, p.meta_data.n_variables), a) for r in rs]
                prs.append(sum(counts) / (len(rs) * p.n_optima))
                if a == 1e-4:
                    srs = sum(c == p.n_optima for c in counts)
                for r in rs:
                    rep = reported(f, np.array(r.solutions).reshape(-1, p.meta_data.n_variables), scale)
                    c = found(f, rep, a)
                    precision = c / len(rep) if len(rep) else 0.0
                    recall = c / p.n_optima
                    f1.append(2 * precision * recall / (precision + recall) if c else 0.0)
            means[m].extend(prs)
            f1s[m].extend(f1)
            per_f[(m, f)] = float(np.mean(prs))
            evals = np.mean([r.evaluations for r in rs])
            cpu = np.mean([r.seconds for r in rs])
            cells = "  ".join(f"{v:8.3f}" for v in prs)
            print(
                f"{m:<10} {len(rs):>4}  {cells}  {srs:>3}/{len(rs):<3}  {np.mean(f1):.3f}  "
                f"{evals:>8.0f} {cpu:>8.1f}"
            )
    print("\nMeans over the functions above and the accuracies 1e-1 … 1e-5")
    baselines = [b for b in BASELINES if b in methods]
    print(
        f"{'method':<10} {'mean PR':>8} {'mean F1':>8}  functions at least the best of {', '.join(baselines)}"
    )
    for m in methods:
        level = ""
        if m == "versatile" and baselines:
            ok = [
                f
                for f in functions
                if per_f.get((m, f), -1) >= max(per_f.get((b, f), -1) for b in baselines) - 1e-12
            ]
            behind = ", ".join(f"F{f}" for f in functions if f not in ok) or "none"
            level = f"{len(ok)} of {len(functions)} (behind on: {behind})"
        print(f"{m:<10} {np.mean(means[m]):8.3f} {np.mean(f1s[m]):8.3f}  {level}")
    return float(np.mean(means.get("versatile", [np.nan])))


def check_against_multimodal() -> None:
    """Print how ioh's F1–F7 and F10 compare with `hireps.tasks.multimodal` (the suite's own definitions)."""
    from hireps.tasks.multimodal import get_function

    rng = np.random.default_rng(0)
    print("ioh against hireps.tasks.multimodal (2,000 uniform points of the common box):")
    for f in (1, 2, 3, 4, 5, 6, 7, 10):
        fn, p = get_function(f"F{f}"), problem(f)
        lo, hi = np.maximum(fn.lower, p.bounds.lb), np.minimum(fn.upper, p.bounds.ub)
        x = rng.uniform(lo, hi, (2000, fn.dim))
        diff = float(np.max(np.abs(fn.raw(x) - p(x))))
        notes = []
        lb, ub = np.asarray(p.bounds.lb).tolist(), np.asarray(p.bounds.ub).tolist()
        if not (np.array_equal(fn.lower, lb) and np.array_equal(fn.upper, ub)):
            notes.append(f"box {fn.lower.tolist()}..{fn.upper.tolist()} vs ioh's {lb}..{ub}")
        if fn.radius != p.rho:
            notes.append(f"niche radius {fn.radius} vs ioh's {p.rho}")
        if abs(fn.optimum_value - p.optimum.y) > 1e-12:
            notes.append(f"f* {fn.optimum_value:.12g} vs ioh's {p.optimum.y:.12g}")
        print(
            f"  F{f}: max |difference| {diff:.1e}, optima {fn.n_optima} / {p.n_optima}; "
            + ("; ".join(notes) or "same box, radius and f*")
        )


def _functions(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    if any(not 1 <= f <= 20 for f in out):
        raise argparse.ArgumentTypeError("functions are 1 … 20")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--functions", type=_functions, default=list(range(1, 21)), help="e.g. 1-5,11")
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--methods", default=",".join(DEFAULT_METHODS), help="among: " + ", ".join(METHODS))
    parser.add_argument(
        "--budget-scale", type=float, default=1.0, help="fraction of the competition's budgets"
    )
    parser.add_argument("--seed", type=int, default=0, help="root seed (0: evaluation seeds; 100: tuning)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", help="write every run's solutions to this JSON file")
    parser.add_argument(
        "--tables", nargs="+", help="print the tables of JSON files written by --out (runs pooled), and stop"
    )
    parser.add_argument("--check", action="store_true", help="compare ioh with hireps.tasks.multimodal first")
    args = parser.parse_args()
    if args.check:
        check_against_multimodal()
    if args.tables:
        pooled = []
        for name in args.tables:
            with open(name) as fh:
                pooled += [Run(**r) for r in json.load(fh)["runs"]]
        tables(pooled)
        return
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if unknown := set(methods) - set(METHODS):
        parser.error(f"unknown methods {sorted(unknown)}; choose among {', '.join(METHODS)}")
    children = np.random.SeedSequence(args.seed).spawn(20 * args.runs)
    jobs = [
        (m, f, r, children[(f - 1) * args.runs + r], max(1, int(BUDGETS[f] * args.budget_scale)))
        for f in args.functions
        for r in range(args.runs)
        for m in methods
    ]
    jobs.sort(
        key=lambda j: (
            -BUDGETS[j[1]]
            * (problem(j[1]).meta_data.n_variables if j[0] not in ("versatile", "reuse") else 1)
        )
    )
    start = time.perf_counter()
    runs: list[Run] = []
    with ProcessPoolExecutor(args.workers) as pool:
        for k, run in enumerate(pool.map(job, jobs), 1):
            runs.append(run)
            print(f"\r{k}/{len(jobs)} runs ({time.perf_counter() - start:.0f} s)", end="", flush=True)
    print(f"\n{len(jobs)} runs in {time.perf_counter() - start:.0f} s wall on {args.workers} workers")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"args": {k: v for k, v in vars(args).items()}, "runs": [vars(r) for r in runs]}, fh)
    tables(runs)


if __name__ == "__main__":
    main()
