"""Tetherball degeneration: block the side a learned policy winds, then choose another option or re-learn.

From the final optimisers of a tetherball run (``--learned DIR``: ``DIR/trials/{method}-{trial}.npz``), one
trial each: the side its best option winds is blocked (`Scene.blocked`), the option means are simulated
on the changed scene without learning, then learning goes on until one winds again (``samples_to_recover``:
0 when selection alone did it, None when the budget ran out). The protocol: docs/experiments-versatility.md.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .. import REPS, HiREPS, VersatileHiREPS, load
from ..sampling import SampleBuffer
from ..tasks.tetherball import Scene, Tetherball, load_demonstration
from .engine import Trial
from .methods import MethodConfig
from .results import Table, stat
from .spec import Experiment, at_least, by_method, option
from .tetherball import physics_record

__all__ = ["TetherballDegeneration"]

KINDS: dict[type, Any] = {REPS: "reps", HiREPS: "hireps", VersatileHiREPS: "versatile"}


class TetherballDegenerationTrial(Trial):
    """Steps 1–3 of the module docstring when built, step 4 one update per iteration."""

    saved = ("samples_to_recover",)

    def __init__(self, spec: TetherballDegeneration, opt: Any, threads: int | None):
        self.spec, self.opt, self.iterations = spec, opt, spec.iterations
        demo, means = load_demonstration(), np.array(opt.policy_.means_)
        before = Tetherball(demonstration=demo, threads=threads).simulate(means)
        best = int(np.argmax(before.reward))
        blocked = int(before.direction[best]) or 1  # nothing winds: block left, there is nothing to lose
        scene = dataclasses.replace(Scene(), blocked=blocked)
        self.changed = Tetherball(scene, demonstration=demo, threads=threads)
        after = self.changed.simulate(means)
        chosen = int(np.argmax(after.reward))
        self.row: dict[str, Any] = {"blocked": blocked, "options": len(means)}
        self.row["reward_before"] = float(before.reward[best])
        self.row.update(reward_after=float(after.reward[chosen]), wound_after=bool(after.wound[chosen]))
        self.row.update(direction_after=int(after.direction[chosen]), selection_episodes=len(means))
        self.samples_to_recover: int | None = 0 if after.wound.any() else None
        if self.samples_to_recover is None and isinstance(opt, HiREPS):
            opt.buffer_ = SampleBuffer(opt.keep_samples)  # reused rewards belong to the old scene

    @property
    def done(self) -> bool:  # type: ignore[override]
        return self.samples_to_recover is not None  # recovered: no more iterations

    def step(self, i: int) -> dict[str, float]:
        n = self.spec.samples_per_iteration
        actions = self.opt.ask(n)
        self.opt.tell(actions, self.changed.evaluate(actions))
        row = {"samples": (i + 1) * n, "winding_options": np.nan}
        if (i + 1) % self.spec.eval_every == 0 or i == self.iterations - 1:
            wound = self.changed.simulate(np.array(self.opt.policy_.means_)).wound
            row["winding_options"] = int(wound.sum())
            if wound.any():
                self.samples_to_recover = (i + 1) * n
        return row

    def finish(self) -> dict[str, Any]:
        return {**self.row, "samples_to_recover": self.samples_to_recover}


@dataclass(frozen=True)
class TetherballDegeneration(Experiment):
    """Block the side a learned tetherball policy winds: select another option, or re-learn.

    From the optimisers saved by hireps reproduce fig8 (--learned DIR): block the side each trial's best
    option winds, evaluate the option means on the changed scene without learning (picking the best), then
    learn on until an option winds again.
    """

    command: ClassVar = "reproduce tetherball-degeneration"
    runtime: ClassVar = "about 20 min after fig8"
    columns: ClassVar = {"samples": "int", "winding_options": "int"}
    action_dim: ClassVar = 29
    workers: ClassVar = 1

    learned: Path | None = option(None, "output directory of hireps reproduce fig8 (required)", metavar="DIR")
    iterations: int = option(40, "most recovery updates", at_least(1))
    samples_per_iteration: int = option(50, "new episodes per update", at_least(2))
    eval_every: int = option(5, "updates between simulations of every option mean", at_least(1))

    def check(self) -> None:
        if self.learned is None:
            raise ValueError("--learned DIR is required: the output directory of hireps reproduce fig8")
        object.__setattr__(self, "learned", Path(os.path.abspath(self.learned)))  # --resume from elsewhere
        if not self._saved():
            why = f"no saved optimisers in {self.learned}/trials (run hireps reproduce fig8 first)"
            raise ValueError(f"--learned {self.learned}: {why}")

    def _saved(self) -> list[Path]:
        assert self.learned is not None
        saved = (Path(self.learned) / "trials").glob("*.npz")
        return sorted(p for p in saved if not p.name.endswith(".ckpt.npz"))

    @property
    def n_trials(self) -> int:
        return 1 + max(int(p.stem.rpartition("-")[2]) for p in self._saved())

    def configs(self) -> list[MethodConfig]:
        methods = {}
        for path in self._saved():
            name, kind = path.stem.rpartition("-")[0], KINDS.get(type(load(path)))
            if kind is None:
                raise ValueError(f"{path}: not a saved HiREPS, REPS or VersatileHiREPS")
            methods[name] = MethodConfig(name, kind)
        return list(methods.values())

    def plan(self) -> list[MethodConfig]:
        return self.configs()  # the saved optimisers carry their hyper-parameters

    def inputs(self) -> dict[str, Path]:
        return {"--learned": Path(str(self.learned))}

    def provenance(self) -> dict[str, Any]:
        return {"physics": physics_record()}

    def trial(self, method: MethodConfig, k: int, seed: np.random.SeedSequence, threads: int | None) -> Trial:
        path = Path(str(self.learned)) / "trials" / f"{method.name}-{k}.npz"
        if not path.is_file():
            why = f"no {path.name} (its methods have different numbers of trials)"
            raise ValueError(f"--learned {self.learned}: {why}")
        return TetherballDegenerationTrial(self, load(path), threads)

    def summarise(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        summary = {}
        for method, ts in by_method(trials).items():
            before, after = (np.array([t[key] for t in ts]) for key in ("reward_before", "reward_after"))
            recovered = [t["samples_to_recover"] for t in ts if t["samples_to_recover"] is not None]
            s = {"trials": len(ts), "reward_before": stat(before), "reward_after": stat(after)}
            s.update(winding_after_without_learning=int(sum(t["wound_after"] for t in ts)))
            s.update(kept_95_percent=int(np.sum(after >= 0.95 * before)))
            s.update(selection_episodes=float(np.mean([t["selection_episodes"] for t in ts])))
            summary[method] = {**s, "recovered": len(recovered), "samples_to_recover": stat(recovered)}
        return summary

    def report(self, summary: dict[str, Any]) -> list[Any]:
        rows = []
        for m, s in ((m, s) for m, s in summary.items() if m != "trial_seconds"):
            before, after = (s["reward_before"], ".2f"), (s["reward_after"], ".2f")
            counts = [s["winding_after_without_learning"], s["kept_95_percent"], s["recovered"]]
            rows.append([m, s["trials"], before, after, *counts, (s["samples_to_recover"], ".0f")])
        note = (
            "rewards [m/s if it winds]: of the best option mean, mean ± std over trials and [95% bootstrap "
            "interval]; winding after, kept 95% (the reward after, without learning, at least 95% of the one "
            "before), recovered: trials; samples to recover: over the recovered trials."
        )
        columns = ["method", "trials", "reward\nbefore", "reward after,\nno learning", "winding\nafter"]
        columns += ["kept\n95%", "recovered", "samples to\nrecover"]
        return [Table(columns, rows, note)]

    def describe(self) -> str:
        return f"tetherball degeneration of {self.learned}: up to {self.iterations} recovery updates"
