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
import csv
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..hireps import HiREPS
from ..io import load
from ..sampling import SampleBuffer
from ..tasks.tetherball import Scene, Tetherball, load_demonstration
from ..versatile import VersatileHiREPS
from .results import write_json

__all__ = ["add_arguments", "run_from_args", "run_tetherball_degeneration"]

_FIELDS = [
    "method",
    "trial",
    "blocked",
    "options",
    "reward_before",
    "reward_after",
    "wound_after",
    "direction_after",
    "selection_episodes",
    "samples_to_recover",
]


def degenerate_trial(
    opt: HiREPS | VersatileHiREPS,
    method: str,
    trial: int,
    iterations: int,
    samples_per_iteration: int,
    eval_every: int,
) -> dict[str, Any]:
    """Steps 1–4 of the module docstring for one learned optimiser (changed in place)."""
    demo = load_demonstration()
    means = np.array(opt.policy_.means_)
    before = Tetherball(demonstration=demo).simulate(means)
    best = int(np.argmax(before.reward))
    blocked = int(before.direction[best]) or 1  # nothing winds: block left, there is nothing to lose
    changed = Tetherball(dataclasses.replace(Scene(), blocked=blocked), demonstration=demo)
    after = changed.simulate(means)
    chosen = int(np.argmax(after.reward))
    row: dict[str, Any] = {
        "method": method,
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
    if row["samples_to_recover"] == 0:
        return row
    if isinstance(opt, HiREPS):
        opt.buffer_ = SampleBuffer(opt.keep_samples)  # reused rewards belong to the old scene
    for i in range(iterations):
        actions = opt.ask(samples_per_iteration)
        opt.tell(actions, changed.evaluate(actions))
        if (i + 1) % eval_every == 0 or i == iterations - 1:
            if changed.simulate(np.array(opt.policy_.means_)).wound.any():
                row["samples_to_recover"] = (i + 1) * samples_per_iteration
                break
    return row


def run_tetherball_degeneration(
    learned: Path,
    out: Path,
    iterations: int,
    samples_per_iteration: int,
    eval_every: int,
    quiet: bool = False,
) -> list[dict[str, Any]]:
    """Every optimiser saved under ``learned/trials``; writes ``out/degeneration.csv`` and the summary."""
    files = sorted(p for p in (learned / "trials").glob("*.npz") if not p.name.endswith(".ckpt.npz"))
    if not files:
        raise ValueError(f"{learned}/trials holds no saved optimisers (run hireps reproduce fig8 first)")
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    start = time.perf_counter()
    with open(out / "degeneration.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, _FIELDS)
        writer.writeheader()
        for path in files:
            method, _, trial = path.stem.rpartition("-")
            opt = load(path)
            if not isinstance(opt, HiREPS | VersatileHiREPS):
                raise ValueError(f"{path}: not a saved optimiser")
            row = degenerate_trial(opt, method, int(trial), iterations, samples_per_iteration, eval_every)
            writer.writerow(row)
            f.flush()
            rows.append(row)
            if not quiet:
                print(f"{method} trial {trial}: {row}", file=sys.stderr, flush=True)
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


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--learned", type=Path, required=True, help="output directory of hireps reproduce fig8")
    p.add_argument("--out", type=Path, default=Path("results/tetherball-degeneration"))
    p.add_argument("--iterations", type=int, default=40, help="most recovery updates (default: 40)")
    p.add_argument("--samples-per-iteration", type=int, default=50, help="(default: 50)")
    p.add_argument("--eval-every", type=int, default=5, help="updates between evaluations (default: 5)")
    p.add_argument("--quiet", action="store_true")


def run_from_args(args: argparse.Namespace) -> None:
    run_tetherball_degeneration(
        args.learned, args.out, args.iterations, args.samples_per_iteration, args.eval_every, args.quiet
    )
    import json

    summary = json.loads((args.out / "summary.json").read_text())
    print(format_table(summary))
    print(TABLE_NOTE)
    print(f"files in {args.out}")
