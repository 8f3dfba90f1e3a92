"""HiREPS keeps every solution, REPS keeps one: a 2-D bandit with three equally good peaks.

Run ``python examples/three_peaks.py``. The reward is minus the squared distance to the closest of three
points on a circle of radius 3 (all three optima have reward 0). Both optimisers start from the same broad
search distribution; the script prints, per peak, the option at it with the largest prior (or the closest
option), its distance and its prior.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hireps import REPS, HiREPS

PEAKS = 3.0 * np.array([[np.cos(t), np.sin(t)] for t in 2 * np.pi * np.arange(3) / 3])


def reward(actions: np.ndarray) -> np.ndarray:
    return -((actions[:, None, :] - PEAKS[None]) ** 2).sum(-1).min(axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--samples", type=int, default=200, help="samples per iteration")
    args = parser.parse_args()

    optimisers = {
        "HiREPS (20 options)": HiREPS(
            2, n_options=20, epsilon=0.3, kappa=1.0, init_cov=16.0, min_samples_per_option=5, rng=args.seed
        ),
        "REPS": REPS(2, epsilon=0.3, init_cov=16.0, rng=args.seed),
    }
    for name, opt in optimisers.items():
        start = time.perf_counter()
        for _ in range(args.iterations):
            actions = opt.ask(args.samples)
            opt.tell(actions, reward(actions))
        seconds = time.perf_counter() - start
        last = opt.history_[-1]
        print(
            f"\n{name}: {last.n_options} option(s) left, sampling-average reward {last.mean_reward:.2e}, ",
            end="",
        )
        print(f"{seconds:.1f} s for {args.iterations} updates")
        means, priors = opt.policy_.means_, opt.policy_.priors_
        print("  peak              option mean           distance   prior")
        for peak in PEAKS:
            dists = np.linalg.norm(means - peak, axis=1)
            near = np.flatnonzero(dists < 0.05)
            # the live option at the peak if there is one, else the closest option
            o = int(near[np.argmax(priors[near])]) if len(near) else int(np.argmin(dists))
            dist = dists[o]
            found = "found" if dist < 0.05 and priors[o] > 1e-3 else "missed"
            print(
                f"  ({peak[0]:+.2f}, {peak[1]:+.2f})    ({means[o][0]:+.3f}, {means[o][1]:+.3f})"
                f"        {dist:.1e}    {priors[o]:.3f}  {found}"
            )


if __name__ == "__main__":
    main()
