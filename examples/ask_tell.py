"""The ask/tell loop on your own multi-modal objective: Himmelblau's function, four equally good optima.

Run ``python examples/ask_tell.py`` (~2 s). HiREPS maximises, so the reward is minus the function. With
``rng=1`` HiREPS keeps an option at each of the four optima; it does not always: seeds 0, 1, 2 keep 3, 4, 4.
"""

import numpy as np

from hireps import HiREPS

OPTIMA = np.array([[3.0, 2.0], [-2.805118, 3.131312], [-3.779310, -3.283186], [3.584428, -1.848126]])


def reward(xy: np.ndarray) -> np.ndarray:
    """Minus Himmelblau's function, shape (n,) for points of shape (n, 2); 0 at each of the four optima."""
    x, y = xy[:, 0], xy[:, 1]
    return -((x**2 + y - 11) ** 2 + (x + y**2 - 7) ** 2)


opt = HiREPS(
    action_dim=2, n_options=20, epsilon=0.5, kappa=1.0, init_cov=9.0, min_samples_per_option=5, rng=1
)
for _ in range(60):
    actions = opt.ask(200)  # (200, 2); opt.last_options_ says which option drew each row
    opt.tell(actions, reward(actions))  # one update of the policy per ask/tell pair

means, priors = opt.policy_.means_, opt.policy_.priors_
print(
    f"{len(means)} options left, sampling-average reward of the last batch {opt.history_[-1].mean_reward:.2g}"
)
for optimum in OPTIMA:
    near = np.flatnonzero(np.linalg.norm(means - optimum, axis=1) < 0.05)
    if len(near) and priors[near].max() > 1e-3:
        o = near[np.argmax(priors[near])]
        print(f"optimum {optimum.round(3)}: option mean {means[o].round(3)}, prior {priors[o]:.2f}")
    else:
        print(f"optimum {optimum.round(3)}: no live option")
