"""Median time of one HiREPS / REPS update (one ``tell``), against a plain scipy REPS in the same process.

Run ``python benchmarks/update_speed.py [--repeats N]``. Each case runs the optimiser until its sample buffer
is full, then times ``repeats`` further updates on a noisy quadratic reward and prints the median. Options are
never deleted here (``prior_threshold=0``), so a case keeps its number of options throughout.

The baseline is REPS as MushroomRL writes it: the dual in η alone minimised by scipy's L-BFGS-B with an
analytic gradient, exponentiated advantages, then the weighted mean and covariance. It runs on exactly the
batches our REPS sees.
"""

from __future__ import annotations

import os

# One BLAS thread: the matrices of an update are small, and a multi-threaded BLAS spends more time waking its
# threads than computing (measured 10x slower on the 2-core machine with another process running).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from hireps import REPS, HiREPS  # noqa: E402


class ScipyREPS:
    """Plain episodic REPS, one Gaussian, η only (MushroomRL style)."""

    def __init__(self, mean: np.ndarray, cov: np.ndarray, epsilon: float) -> None:
        self.mean, self.cov, self.epsilon = mean.copy(), cov.copy(), epsilon

    def update(self, actions: np.ndarray, rewards: np.ndarray) -> None:
        r = rewards - rewards.max()
        n = len(r)

        def dual(x: np.ndarray) -> tuple[float, np.ndarray]:
            eta = x[0]
            e = np.exp(r / eta)
            s = e.sum()
            g = eta * self.epsilon + eta * np.log(s / n)
            grad = self.epsilon + np.log(s / n) - (e @ r) / (eta * s)
            return g, np.array([grad])

        eta = minimize(dual, np.ones(1), jac=True, method="L-BFGS-B", bounds=[(1e-12, None)]).x[0]
        w = np.exp(r / eta)
        w /= w.sum()
        self.mean = w @ actions
        diff = actions - self.mean
        self.cov = (w[:, None] * diff).T @ diff + 1e-10 * np.eye(len(self.mean))


def median_ms(times: list[float]) -> float:
    return 1e3 * float(np.median(times))


def time_updates(
    make: Callable[[], HiREPS], dim: int, n_new: int, warmup: int, repeats: int, seed: int = 0
) -> float:
    rng = np.random.default_rng(seed)
    target = rng.normal(size=dim)
    opt = make()
    times = []
    for k in range(warmup + repeats):
        a = opt.ask(n_new)
        r = -np.sum((a - target) ** 2, axis=1) + rng.normal(size=n_new)
        t0 = time.perf_counter()
        opt.tell(a, r)
        if k >= warmup:
            times.append(time.perf_counter() - t0)
    return median_ms(times)


def reps_against_scipy(dim: int, n: int, repeats: int) -> tuple[float, float]:
    rng = np.random.default_rng(1)
    target = rng.normal(size=dim)
    ours = REPS(dim, epsilon=1.0, init_cov=4.0, rng=2)
    base = ScipyREPS(np.zeros(dim), 4.0 * np.eye(dim), epsilon=1.0)
    t_ours, t_base = [], []
    for _ in range(repeats + 3):
        a = ours.ask(n)
        r = -np.sum((a - target) ** 2, axis=1) + rng.normal(size=n)
        t0 = time.perf_counter()
        base.update(a, r)
        t1 = time.perf_counter()
        ours.tell(a, r)
        t2 = time.perf_counter()
        t_base.append(t1 - t0)
        t_ours.append(t2 - t1)
    return median_ms(t_ours[3:]), median_ms(t_base[3:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # constraint warnings are not what is measured here
    rows: list[tuple[str, float, str]] = []

    ours, base = reps_against_scipy(10, 200, args.repeats)
    rows.append(("REPS, 200 samples x 10-D", ours, f"scipy REPS {base:.2f} ms -> ratio {base / ours:.2f}"))

    def hireps(dim: int, n_options: int, keep: int | None = None, **kw: object) -> Callable[[], HiREPS]:
        return lambda: HiREPS(
            dim, n_options=n_options, init_cov=4.0, keep_samples=keep, prior_threshold=0.0, rng=3, **kw
        )

    t = time_updates(hireps(10, 10), 10, 200, 3, args.repeats)
    rows.append(("HiREPS 10 options, 200 x 10-D", t, ""))
    t = time_updates(hireps(29, 30, keep=400, min_options=5), 29, 50, 9, args.repeats)
    rows.append(
        ("HiREPS 30 options, 400 kept (H=8), 29-D", t, f"goal <= 15 ms: {'met' if t <= 15 else 'NOT met'}")
    )
    bounded = time_updates(
        hireps(29, 30, keep=400, min_options=5, max_entropy_loss=0.03), 29, 50, 9, args.repeats
    )
    rows.append(("  same, max_entropy_loss=0.03", bounded, f"{bounded / t:.2f}x the unbounded update"))
    for n in (100, 1000, 10000):
        t = time_updates(hireps(10, 10), 10, n, 2, max(5, args.repeats // 3))
        rows.append((f"scaling: {n} samples, 10 options, 10-D", t, ""))
    for o in (1, 3, 10, 30, 100):
        t = time_updates(hireps(10, o), 10, 400, 2, max(5, args.repeats // 3))
        rows.append((f"scaling: {o} options, 400 samples, 10-D", t, ""))

    width = max(len(r[0]) for r in rows)
    print(f"{'case':<{width}}  median update (ms)  note")
    for name, ms, note in rows:
        print(f"{name:<{width}}  {ms:18.2f}  {note}")


if __name__ == "__main__":
    main()
