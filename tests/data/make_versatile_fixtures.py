"""Write versatile_v1/*.npz: `VersatileHiREPS` files of the single-module optimiser (main 7244ee5).

The versatile optimiser became a package (``hireps.versatile``) with an archive and restarts; its files
changed. ``tests/test_versatile_state.py`` checks that the files of the earlier code still load: their live
options, values, step sizes, priors and random generator become the new optimiser's, which then goes on
learning. These files were written once by the code of main 7244ee5 (``git checkout 7244ee5`` to run this
script again); today's code cannot write them.

    python tests/data/make_versatile_fixtures.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hireps import VersatileHiREPS

OUT = Path(__file__).with_name("versatile_v1")
PEAKS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])


def reward(a: np.ndarray, s: np.ndarray | None = None) -> np.ndarray:
    shift = 0.0 if s is None else 0.5 * s
    d2 = (
        np.sum((a[:, None, :] - PEAKS[None] - shift) ** 2, axis=2)
        if s is None
        else np.sum((a[:, None, :] - PEAKS[None] - shift[:, :, None].repeat(2, axis=2)) ** 2, axis=2)
    )
    return -100 * d2.min(axis=1)


def main() -> None:
    OUT.mkdir(exist_ok=True)
    opt = VersatileHiREPS(2, init_cov=2.0, rng=4)
    for _ in range(12):
        a = opt.ask(50)
        opt.tell(a, reward(a))
    opt.ask(50)  # a pending ask
    opt.save(OUT / "plain_pending.npz")
    np.save(OUT / "plain_pending_solutions.npy", opt.solutions_)

    ctx = VersatileHiREPS(2, init_cov=2.0, context_dim=1, rng=5)
    rng = np.random.default_rng(6)
    for _ in range(10):
        s = rng.uniform(-1, 1, (60, 1))
        a = ctx.ask(contexts=s)
        ctx.tell(a, reward(a, s), contexts=s)
    ctx.save(OUT / "contextual.npz")
    np.save(OUT / "contextual_solutions.npy", ctx.solutions_)


if __name__ == "__main__":
    main()
