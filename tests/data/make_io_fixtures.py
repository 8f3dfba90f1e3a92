"""Regenerate io_v1/*.npz: files of ``hireps.save`` and a via-point runner checkpoint (format version 1).

They were first written by the code *before* the optimisers owned their state (``hireps.io`` wrote their
private attributes then); ``tests/test_io.py`` checks that today's code loads them to an object identical to
the one this script builds, and writes them back key for key. Deterministic (fixed seeds, tiny sizes). Run
from the repository root, only when the format changes on purpose:

    python tests/data/make_io_fixtures.py
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

import hireps
from hireps import REPS, HiREPS

OUT = Path(__file__).with_name("io_v1")


def reward(actions: np.ndarray, contexts: np.ndarray | None = None) -> np.ndarray:
    shift = 0.0 if contexts is None else contexts[:, :1]
    return -np.sum((actions - 1.0 - shift) ** 2, axis=1)


def run(opt: HiREPS, iterations: int, n: int, pending: bool) -> HiREPS:
    """``iterations`` ask/tell steps on `reward` (contexts from a fixed generator), then maybe one ask."""
    rng = np.random.default_rng(7)
    for _ in range(iterations):
        s = rng.uniform(-1, 1, size=(n, opt.context_dim)) if opt.context_dim else None
        a = opt.ask(n, contexts=s)
        opt.tell(a, reward(a, s), contexts=s)
    if pending:
        s = rng.uniform(-1, 1, size=(n, opt.context_dim)) if opt.context_dim else None
        opt.ask(n, contexts=s)
    return opt


def optimisers() -> dict[str, HiREPS]:
    """The optimisers of the fixtures, by file stem (the tests rebuild them with this function)."""
    return {
        "hireps_reuse_pending": run(
            HiREPS(3, n_options=4, keep_samples=40, init_cov=2.0, rng=1), iterations=3, n=15, pending=True
        ),
        "hireps_contexts": run(
            HiREPS(
                2,
                context_dim=2,
                n_options=3,
                kappa=None,
                features="quadratic",
                max_entropy_loss=0.1,
                rng=2,
            ),
            iterations=3,
            n=15,
            pending=False,
        ),
        "reps": run(REPS(3, keep_samples=30, cov_shrinkage=2.0, rng=3), iterations=3, n=12, pending=False),
        "hireps_fresh": HiREPS(2, n_options=2, rng=4),
    }


def checkpoint_job():  # type: ignore[no-untyped-def]
    """The via-point trial of the checkpoint fixture: HiREPS, 3 iterations of 10 samples."""
    from hireps.experiments import Job
    from hireps.experiments.methods import MethodConfig
    from hireps.experiments.viapoint import ViaPointRun

    method = MethodConfig("hireps", "hireps", (("n_options", 3),))
    spec = ViaPointRun(samples_per_iteration=10, total_samples=30, keep_samples=15)
    return Job(spec, method, 0, np.random.SeedSequence(0).spawn(1)[0])


class _Interrupted(Exception):
    pass


def write_checkpoint(directory: Path) -> Path:
    """The runner checkpoint (`hireps.experiments.runner`) of `checkpoint_job` interrupted after 2 of its 3
    iterations."""
    from hireps.experiments import runner

    write = runner._Checkpoint.write

    def write_then_stop(self, i, *args):  # type: ignore[no-untyped-def]
        write(self, i, *args)
        if i == 1:
            raise _Interrupted

    runner._Checkpoint.write = write_then_stop  # type: ignore[method-assign]
    try:
        runner.run_trial(checkpoint_job(), checkpoint_dir=directory)
    except _Interrupted:
        pass
    finally:
        runner._Checkpoint.write = write  # type: ignore[method-assign]
    return runner.checkpoint_paths(directory, "hireps", 0)[0]


if __name__ == "__main__":
    warnings.simplefilter("ignore")
    OUT.mkdir(exist_ok=True)
    opts = optimisers()
    for stem, opt in opts.items():
        hireps.save(opt, OUT / f"{stem}.npz")
    hireps.save(opts["hireps_contexts"].policy_, OUT / "policy.npz")
    ckpt = write_checkpoint(OUT / "checkpoints")
    for extra in ckpt.parent.iterdir():
        if extra != ckpt:
            extra.unlink()
    print("\n".join(f"{p.relative_to(OUT)} {p.stat().st_size} B" for p in sorted(OUT.rglob("*.npz"))))
