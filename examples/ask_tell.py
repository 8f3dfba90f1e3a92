"""The ask/tell loop on your own multi-modal objective: Himmelblau's function, four equally good optima.

Run ``python examples/ask_tell.py`` (well under a second). The optimisers maximise, so the reward is minus
the function. `VersatileHiREPS` (the recommended optimiser) finds all four optima on every seed we tried
(0–4); the paper's `HiREPS` below it keeps 3 or 4 of them, depending on the seed.
"""

import numpy as np

from hireps import HiREPS, VersatileHiREPS

OPTIMA = np.array([[3.0, 2.0], [-2.805118, 3.131312], [-3.779310, -3.283186], [3.584428, -1.848126]])


def reward(xy: np.ndarray) -> np.ndarray:
    """Minus Himmelblau's function, shape (n,) for points of shape (n, 2); 0 at each of the four optima."""
    x, y = xy[:, 0], xy[:, 1]
    return -((x**2 + y - 11) ** 2 + (x + y**2 - 7) ** 2)


def report(name: str, means: np.ndarray) -> None:
    found = [bool(np.min(np.linalg.norm(means - o, axis=1)) < 0.05) for o in OPTIMA]
    print(f"{name}: {sum(found)} of the 4 optima within 0.05 of a solution; {len(means)} solutions")


opt = VersatileHiREPS(action_dim=2, init_cov=9.0, budget=6000, rng=1)  # 60 asks of 100: the budget
for _ in range(60):
    actions = opt.ask(100)  # exactly 100 rows (some may be hill-valley probes: opt.last_probes_)
    opt.tell(actions, reward(actions))
report("VersatileHiREPS", opt.solutions_)  # one mean per basin found, best first (values: solution_values_)

paper = HiREPS(2, n_options=20, epsilon=0.5, kappa=1.0, init_cov=9.0, min_samples_per_option=5, rng=1)
for _ in range(60):
    actions = paper.ask(200)  # (200, 2); paper.last_options_ says which option drew each row
    paper.tell(actions, reward(actions))  # one iteration of the paper's Table I
report("HiREPS (the paper's)", paper.policy_.means_[paper.policy_.priors_ > 1e-3])
