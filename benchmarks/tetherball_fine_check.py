"""Do a tetherball run's learned solutions survive a finer integration?

Run ``python benchmarks/tetherball_fine_check.py DIR [--timestep 0.0005]`` on the output directory of
``hireps tetherball`` / ``hireps reproduce fig8|fig9`` (the runs do this check themselves now, at the
converged reference step; this script repeats it for older runs or other steps). Every saved optimiser's
option means (``DIR/trials/{method}-{trial}.npz``) are simulated once at the scene's time step (what the
optimiser was told) and once at ``--timestep``; the table says how many winding option means still wind
the same way, and each trial's best option reward at both steps. A solution that winds only at 2 ms
exploits the integration error rather than the physics.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

import hireps
from hireps.tasks.tetherball import Tetherball
from hireps.tasks.tetherball.model import Scene
from hireps.tasks.tetherball.task import REFERENCE_TIMESTEP


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", type=Path, help="output directory of a tetherball run")
    parser.add_argument(
        "--timestep",
        type=float,
        default=REFERENCE_TIMESTEP,
        help=f"finer time step (default: the converged reference, {REFERENCE_TIMESTEP * 1e3:g} ms)",
    )
    args = parser.parse_args()
    coarse = Tetherball()
    fine = Tetherball(scene=dataclasses.replace(Scene(), timestep=args.timestep))
    files = sorted(p for p in (args.dir / "trials").glob("*.npz") if not p.name.endswith(".ckpt.npz"))
    if not files:
        raise SystemExit(f"{args.dir}/trials holds no saved optimisers")
    by_method: dict[str, list[tuple[int, int, float, float]]] = {}
    for path in files:
        method = path.stem.rpartition("-")[0]
        opt = hireps.load(path)
        if not isinstance(opt, hireps.HiREPS | hireps.VersatileHiREPS):
            raise SystemExit(f"{path}: not a saved optimiser")
        means = opt.policy_.means_
        a, b = coarse.simulate(means), fine.simulate(means)
        same = int(np.sum(a.wound & b.wound & (a.direction == b.direction)))
        best = int(np.argmax(a.reward))
        by_method.setdefault(method, []).append((same, int(a.wound.sum()), a.reward[best], b.reward[best]))
    dt = coarse.model.opt.timestep
    print(
        f"method   winding means that still wind the same way at {args.timestep * 1e3:g} ms   "
        f"best option reward per trial, {dt * 1e3:g} ms -> {args.timestep * 1e3:g} ms"
    )
    for method, rows in by_method.items():
        same, total = sum(r[0] for r in rows), sum(r[1] for r in rows)
        pairs = " ".join(f"{r[2]:.2f}->{r[3]:.2f}" for r in rows)
        print(f"{method:<8} {same:>5} / {total:<5}{'':<44}{pairs}")


if __name__ == "__main__":
    main()
