"""Roll-out speed of hireps.dmp for the paper's two tasks, against movement_primitives if installed.

Run with ``PYTHONPATH=src python benchmarks/dmp_speed.py``. Prints a table of median times over
repeats (time.perf_counter), single-threaded BLAS. Cases:

- tetherball: 200 parameter vectors × 7 joints × the two chained hitting DMPs (swing-in 1.0 s,
  hit 0.8 s) at a 2 ms step over a 4 s episode (`ChainedHittingMovement.reference`);
- via-point: 200 × 10-basis classic DMPs, 1 dimension, duration 1.25 s, dt 0.01 s.

With movement_primitives installed, the same work is timed as a per-sample loop over its
`DMPWithFinalVelocity` (two 7-joint rollouts per sample; it computes no waiting or braking
segments) and its classic `DMP`, on a few samples, and the per-sample speed ratio is printed.
"""

from __future__ import annotations

import os

# Single-threaded BLAS, set before numpy loads, so that both sides are timed on one core.
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from hireps.dmp import DMP, ChainedHittingMovement  # noqa: E402

N_SAMPLES = 200
N_JOINTS = 7
CONTROL_DT = 0.002
EPISODE = 4.0
SWING, HIT = 1.0, 0.8


def median_seconds(run: Callable[[], object], repeats: int) -> float:
    run()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--baseline-samples", type=int, default=10)
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    chain = ChainedHittingMovement(
        start=rng.normal(scale=0.3, size=N_JOINTS),
        swing_weights=rng.normal(scale=50.0, size=(N_JOINTS, 10)),
        hit_weights=rng.normal(scale=50.0, size=(N_JOINTS, 10)),
        swing_duration=SWING,
        hit_duration=HIT,
    )
    params = rng.normal(scale=0.5, size=(N_SAMPLES, chain.n_params))
    params[:, -1] = rng.uniform(0.0, 0.8, N_SAMPLES)
    via_point = DMP(1, n_basis=10, duration=1.25, dt=0.01)
    via_weights = rng.normal(scale=2000.0, size=(N_SAMPLES, 1, 10))
    via_zeros = np.zeros((N_SAMPLES, 1))

    ours = {
        "tetherball": median_seconds(lambda: chain.reference(params, CONTROL_DT, EPISODE), args.repeats),
        "via-point": median_seconds(
            lambda: via_point.rollout(via_weights, via_zeros, via_zeros), args.repeats
        ),
    }

    theirs: dict[str, float] = {}
    try:
        from movement_primitives.dmp import DMP as MPDMP
        from movement_primitives.dmp import DMPWithFinalVelocity
    except ImportError:
        print("movement_primitives is not installed: only hireps numbers are shown.\n")
    else:
        swing = DMPWithFinalVelocity(N_JOINTS, execution_time=SWING, dt=CONTROL_DT)
        hit = DMPWithFinalVelocity(N_JOINTS, execution_time=HIT, dt=CONTROL_DT)
        classic = MPDMP(1, execution_time=1.25, dt=0.01, n_weights_per_dim=10)
        n = args.baseline_samples

        def tetherball_loop() -> None:
            for i in range(n):
                q1, qd1, q2, qd2 = np.split(params[i, :-1], 4)
                swing.configure(start_y=chain.start, goal_y=q1, goal_yd=qd1)
                _, y = swing.open_loop()
                hit.configure(start_y=y[-1], goal_y=q2, goal_yd=qd2)
                hit.open_loop()

        def via_point_loop() -> None:
            for i in range(n):
                classic.set_weights(via_weights[i].ravel())
                classic.configure(start_y=np.zeros(1), goal_y=np.zeros(1))
                classic.open_loop()

        theirs["tetherball"] = median_seconds(tetherball_loop, 5) / n
        theirs["via-point"] = median_seconds(via_point_loop, 5) / n

    header = f"{'case':<12}{'hireps, 200 samples':>22}{'per sample':>14}"
    if theirs:
        header += f"{'movement_primitives':>22}{'ratio':>9}"
    print(header)
    for case, total in ours.items():
        row = f"{case:<12}{total * 1e3:>19.2f} ms{total / N_SAMPLES * 1e6:>11.1f} µs"
        if theirs:
            row += f"{theirs[case] * 1e3:>16.2f} ms/sa{theirs[case] / (total / N_SAMPLES):>8.0f}×"
        print(row)


if __name__ == "__main__":
    main()
