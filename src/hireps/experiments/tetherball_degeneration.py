"""Tetherball degeneration (issue 8): block the side a learned policy winds, then choose or re-learn.

Starts from the optimisers a tetherball run saved (``DIR/trials/{method}-{trial}.npz`` of
``hireps reproduce fig8`` or ``hireps tetherball``). Per trial:

1. *before*: every option mean is simulated once on the paper's scene (the task is deterministic); the
   method's solution is its best option (REPS: its mean), and the side it winds is the one blocked;
2. the scene changes: a plate beside the pole (`Scene.blocked`) makes that winding direction
   impossible;
3. *after, no learning*: HiREPS simulates each option mean once on the changed scene and keeps the best
   (option selection: as many episodes as it has options, counted in ``selection_episodes``; the policy
   itself is unchanged); REPS has one solution and keeps it (1 episode);
4. *recovery*: learning continues on the changed scene (the reuse buffer is emptied: its rewards belong
   to the old scene), ``samples_per_iteration`` new episodes per update; every ``eval_every`` updates the
   option means are simulated again. A trial has recovered when an option mean (REPS: the mean) winds
   again; ``samples_to_recover`` counts the new episodes until then (0 when option selection alone
   did it), or is null when the budget ran out.

Files (``--out DIR``): ``degeneration.csv`` (one row per method and trial), ``summary.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ..hireps import HiREPS
from ..io import load
from ..reps import REPS
from ..sampling import SampleBuffer
from ..tasks.tetherball import Scene, Tetherball, load_demonstration
from ..versatile import VersatileHiREPS
from . import engine
from .engine import Job, start_run, write_json
from .methods import MethodConfig
from .tetherball import physics_record

__all__ = [
    "TetherballDegenerationResult",
    "TetherballDegenerationSettings",
    "run_from_args",
    "run_tetherball_degeneration",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TetherballDegenerationSettings:
    """One tetherball-degeneration run: where the learned optimisers are, and the recovery budget."""

    learned: str
    iterations: int = 40
    samples_per_iteration: int = 50
    eval_every: int = 5

    def optimiser_path(self, method: str, trial: int) -> Path:
        return Path(self.learned) / "trials" / f"{method}-{trial}.npz"

    def start(
        self, method: MethodConfig, trial: int, seed: np.random.SeedSequence, threads: int | None = None
    ) -> _Trial:
        """Trial ``trial`` of ``method`` for the engine, from its saved optimiser (``seed`` is unused)."""
        return _Trial(self, method, trial, threads)


@dataclass(frozen=True)
class TetherballDegenerationResult:
    """One trial, as a row of ``degeneration.csv`` (see the module docstring)."""

    method: str
    trial: int
    blocked: int
    options: int
    reward_before: float
    reward_after: float
    wound_after: bool
    direction_after: int
    selection_episodes: int
    samples_to_recover: int | None


_FIELDS = [f.name for f in dataclasses.fields(TetherballDegenerationResult)]


class _Trial:
    """Steps 1–3 of the module docstring when built, step 4 (recovery) one update per iteration."""

    result_type: ClassVar[type] = TetherballDegenerationResult
    columns: ClassVar[Mapping[str, str]] = {"samples": "int", "winding_options": "int"}

    def __init__(
        self, settings: TetherballDegenerationSettings, method: MethodConfig, trial: int, threads: int | None
    ):
        self.settings, self.method, self.trial = settings, method, trial
        self.iterations = settings.iterations
        opt = load(settings.optimiser_path(method.name, trial))
        if not isinstance(opt, HiREPS | VersatileHiREPS):
            raise ValueError(f"{settings.optimiser_path(method.name, trial)}: not a saved optimiser")
        self.opt: HiREPS | VersatileHiREPS = opt
        demo = load_demonstration()
        means = np.array(opt.policy_.means_)
        before = Tetherball(demonstration=demo, threads=threads).simulate(means)
        best = int(np.argmax(before.reward))
        blocked = int(before.direction[best]) or 1  # nothing winds: block left, there is nothing to lose
        scene = dataclasses.replace(Scene(), blocked=blocked)
        self.changed = Tetherball(scene, demonstration=demo, threads=threads)
        after = self.changed.simulate(means)
        chosen = int(np.argmax(after.reward))
        self.row: dict[str, Any] = {
            "method": method.name,
            "trial": trial,
            "blocked": blocked,
            "options": len(means),
            "reward_before": float(before.reward[best]),
            "reward_after": float(after.reward[chosen]),
            "wound_after": bool(after.wound[chosen]),
            "direction_after": int(after.direction[chosen]),
            "selection_episodes": len(means),
            "samples_to_recover": 0 if after.wound.any() else None,
        }
        if self.row["samples_to_recover"] is None and isinstance(opt, HiREPS):
            opt.buffer_ = SampleBuffer(opt.keep_samples)  # reused rewards belong to the old scene

    @property
    def done(self) -> bool:
        """Recovered (by selection alone, or by learning): no more iterations."""
        return self.row["samples_to_recover"] is not None

    def step(self, i: int) -> dict[str, float]:
        s = self.settings
        actions = self.opt.ask(s.samples_per_iteration)
        self.opt.tell(actions, self.changed.evaluate(actions))
        row = {"samples": (i + 1) * s.samples_per_iteration, "winding_options": np.nan}
        if (i + 1) % s.eval_every == 0 or i == s.iterations - 1:
            wound = self.changed.simulate(np.array(self.opt.policy_.means_)).wound
            row["winding_options"] = int(wound.sum())
            if wound.any():
                self.row["samples_to_recover"] = (i + 1) * s.samples_per_iteration
        return row

    def state(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        return {"samples_to_recover": self.row["samples_to_recover"]}, {}

    def restore(self, meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> None:
        self.row["samples_to_recover"] = meta["samples_to_recover"]

    def finish(
        self, records: dict[str, Array], warnings: int, seconds: float, directory: Path | None
    ) -> TetherballDegenerationResult:
        return TetherballDegenerationResult(**self.row)


_KINDS: dict[type, Any] = {REPS: "reps", HiREPS: "hireps", VersatileHiREPS: "versatile"}


def run_tetherball_degeneration(
    learned: Path,
    out: Path,
    iterations: int,
    samples_per_iteration: int,
    eval_every: int,
    quiet: bool = False,
    config: dict[str, Any] | None = None,
    resume: bool = False,
) -> list[dict[str, Any]]:
    """Every optimiser saved under ``learned/trials``, one engine trial each (checkpointed in
    ``out/trials``; ``resume`` continues them); writes ``out/config.json`` (``config``),
    ``out/degeneration.csv`` and ``out/summary.json``; returns the rows."""
    files = sorted(p for p in (learned / "trials").glob("*.npz") if not p.name.endswith(".ckpt.npz"))
    if not files:
        raise ValueError(f"{learned}/trials holds no saved optimisers (run hireps reproduce fig8 first)")
    settings = TetherballDegenerationSettings(
        os.path.abspath(learned), iterations, samples_per_iteration, eval_every
    )
    jobs = []
    for path in files:
        method, _, trial = path.stem.rpartition("-")
        kind = _KINDS.get(type(load(path)))
        if kind is None:
            raise ValueError(f"{path}: not a saved optimiser")
        jobs.append(Job(MethodConfig(method, kind), settings, int(trial), np.random.SeedSequence(0)))
    directory = start_run(out, config or {"command": "reproduce tetherball-degeneration"}, resume)
    start = time.perf_counter()
    func = partial(engine.run_trial, directory=directory)
    results = engine.run_jobs(func, jobs, workers=1, progress=not quiet)
    rows = [dataclasses.asdict(r) for r in results]
    lines = [",".join(_FIELDS)] + [",".join("" if r[k] is None else str(r[k]) for k in _FIELDS) for r in rows]
    (out / "degeneration.csv").write_text("\r\n".join(lines) + "\r\n")
    summary: dict[str, Any] = {"learned_from": str(learned), "seconds": round(time.perf_counter() - start, 1)}
    for method in dict.fromkeys(r["method"] for r in rows):
        rs = [r for r in rows if r["method"] == method]
        before = np.array([r["reward_before"] for r in rs])
        after = np.array([r["reward_after"] for r in rs])
        recovered = [r["samples_to_recover"] for r in rs if r["samples_to_recover"] is not None]
        summary[method] = {
            "trials": len(rs),
            "reward_before": {"mean": float(before.mean()), "std": float(before.std())},
            "reward_after": {"mean": float(after.mean()), "std": float(after.std())},
            "winding_after_without_learning": int(sum(r["wound_after"] for r in rs)),
            "kept_95_percent": int(np.sum(after >= 0.95 * before)),
            "selection_episodes": float(np.mean([r["selection_episodes"] for r in rs])),
            "recovered": len(recovered),
            "samples_to_recover": {
                "mean": float(np.mean(recovered)) if recovered else None,
                "std": float(np.std(recovered)) if recovered else None,
            },
        }
    write_json(out / "summary.json", summary)
    return rows


def format_table(summary: dict[str, Any]) -> str:
    """The text table (at most 100 columns): per method, the best option's reward before and right after
    the side is blocked (mean ± std over trials), trials still winding and keeping 95% of their reward
    without learning, trials recovered and samples to recover (mean ± std over the recovered trials)."""
    lines = [
        f"{'':<8}{'':>7}{'reward':>16}{'reward after,':>17}{'winding':>9}{'kept':>6}{'':>11}"
        f"{'samples to':>14}",
        f"{'method':<8}{'trials':>7}{'before':>16}{'no learning':>17}{'after':>9}{'95%':>6}{'recovered':>11}"
        f"{'recover':>14}",
    ]
    for m, s in summary.items():
        if not isinstance(s, dict) or "trials" not in s:
            continue
        rec = s["samples_to_recover"]
        rec_text = "-" if rec["mean"] is None else f"{rec['mean']:.0f} ± {rec['std']:.0f}"
        lines.append(
            f"{m:<8}{s['trials']:>7}"
            f"{s['reward_before']['mean']:>9.2f} ± {s['reward_before']['std']:<4.2f}"
            f"{s['reward_after']['mean']:>10.2f} ± {s['reward_after']['std']:<4.2f}"
            f"{s['winding_after_without_learning']:>9}{s['kept_95_percent']:>6}{s['recovered']:>11}{rec_text:>14}"
        )
    return "\n".join(lines)


TABLE_NOTE = (
    "rewards [m/s if it winds]: mean ± std over trials; winding after, kept 95%, recovered: trials (kept\n"
    "95%: the reward after, without learning, at least 95% of the one before); samples to recover: mean ±\n"
    "std over the recovered trials."
)
"""What the columns of `format_table` mean (printed under it)."""


def run_from_args(args: argparse.Namespace, run_args: dict[str, Any] | None = None) -> None:
    """Run ``hireps reproduce tetherball-degeneration`` from checked flags; ``run_args`` go into
    ``config.json`` (for ``--resume``)."""
    config = {"command": "reproduce tetherball-degeneration", "args": run_args, "physics": physics_record()}
    resume = getattr(args, "resume", None) is not None
    run_tetherball_degeneration(
        args.learned,
        args.out,
        args.iterations,
        args.samples_per_iteration,
        args.eval_every,
        args.quiet,
        config,
        resume,
    )
    import json

    summary = json.loads((args.out / "summary.json").read_text())
    print(format_table(summary))
    print(TABLE_NOTE)
    print(f"files in {args.out}")
