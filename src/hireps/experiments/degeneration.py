"""Degeneration of the solution space: learn the via-point task, remove a via point, see who copes.

A trial learns as ``hireps viapoint`` does, then at iteration ``n_learn`` removes the via point at 0.25 s on
one side (`blocked_via_points`), selects the best option mean on the changed task without learning
(`select_option`) and learns on; ``samples_to_recover`` counts the new samples until the selected mean is
within `FOUND_WITHIN` of the changed optimum. The protocol: docs/experiments-versatility.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .. import HiREPS
from ..sampling import SampleBuffer
from ..tasks.viapoint import PAPER_VIA_POINTS, ViaPoint
from .engine import Trial, streams
from .methods import CONFIGS, MethodConfig
from .plotting import BAND, GAP_FLOOR, band, figure, legend, median_band
from .results import Table, stat
from .spec import Budget, at_least, by_method, keep_option, methods_option, option, positive
from .viapoint import FOUND_WITHIN, means_and_priors

__all__ = ["Degeneration", "blocked_via_points", "select_option"]


def blocked_via_points(side: str) -> tuple[tuple[float, tuple[float, ...]], ...]:
    """The paper's via points without the candidate of ``side`` ("+" or "-") at 0.25 s: without +0.5 at
    0.25 s the modes "+-" and "++" are infeasible and "-+" is the optimum (and vice versa)."""
    if side not in ("+", "-"):
        raise ValueError(f"side must be '+' or '-', got {side!r}")
    (t, (plus, minus)), *rest = PAPER_VIA_POINTS
    return ((t, (minus,) if side == "+" else (plus,)), *rest)


def select_option(task: ViaPoint, means: np.ndarray) -> tuple[int, float, int]:
    """(index, reward, episodes) of the best option mean on a deterministic task, each evaluated once: the
    first of equally good ones; episodes = the number of means (0 for a single mean: no choice)."""
    rewards = task.evaluate(means)
    best = int(np.argmax(rewards))
    return best, float(rewards[best]), 0 if len(means) == 1 else len(means)


class DegenerationTrial(Trial):
    saved = ("change",)

    def __init__(self, spec: Degeneration, opt: Any, n: int, n_learn: int, n_recover: int):
        self.spec, self.opt, self.n, self.n_learn = spec, opt, n, n_learn
        self.iterations, self.original = n_learn + n_recover, ViaPoint(init_std=spec.init_std)
        self.task = self.original
        self.change: dict[str, Any] | None = None  # what the change found, once it happened

    def _blocked(self, side: str) -> None:
        self.task = ViaPoint(init_std=self.spec.init_std, via_points=blocked_via_points(side))

    def _change(self) -> None:
        means = means_and_priors(self.opt)[0]
        chosen, before, _ = select_option(self.original, means)
        before_mode = str(self.original.mode_of(means[chosen])[0])
        blocked = before_mode[0] if self.spec.blocked == "used" else self.spec.blocked
        self._blocked(blocked)
        chosen, after, episodes = select_option(self.task, means)
        optimum = self.task.optimum().reward
        self.change = {"blocked": blocked, "before": before, "after": after, "before_mode": before_mode}
        self.change.update(after_mode=str(self.task.mode_of(means[chosen])[0]), selection_episodes=episodes)
        self.change.update(
            optimum_after=optimum, samples_to_recover=0 if optimum - after <= FOUND_WITHIN else None
        )
        if isinstance(self.opt, HiREPS):
            self.opt.buffer_ = SampleBuffer(self.opt.keep_samples)  # reused rewards belong to the old task

    def step(self, i: int) -> dict[str, float]:
        if i == self.n_learn:
            self._change()
        actions = self.opt.ask(self.n)
        rewards = self.task.evaluate(actions)
        self.opt.tell(actions, rewards)
        means = means_and_priors(self.opt)[0]
        selected, change = select_option(self.task, means)[1], self.change
        if change is not None and change["samples_to_recover"] is None:
            if change["optimum_after"] - selected <= FOUND_WITHIN:
                change["samples_to_recover"] = (i + 1 - self.n_learn) * self.n
        return {"selected_reward": selected, "mean_reward": rewards.mean(), "n_options": len(means)}

    def restore(self, state: dict[str, Any]) -> None:
        super().restore(state)
        if self.change is not None:
            self._blocked(self.change["blocked"])

    def finish(self) -> dict[str, Any]:
        assert self.change is not None  # at least one recovery iteration
        return {**self.change, "optimum_before": self.original.optimum().reward}


@dataclass(frozen=True)
class Degeneration(Budget):
    """Remove a via point after learning: select among the options, then recover.

    Learns as hireps viapoint does, removes the via point at 0.25 s on one side, evaluates the learned
    policy on the changed task without learning (the best option mean, each evaluated once), then learns
    on and counts the samples until the selected mean is within 2.0 of the new optimum.
    """

    command: ClassVar = "reproduce degeneration"
    runtime: ClassVar = "about 20 s"
    columns: ClassVar = {"selected_reward": "float", "mean_reward": "float", "n_options": "int"}
    catalogue: ClassVar = CONFIGS
    pictures = ("degeneration",)

    init_std: float = option(500.0, "initial std of every DMP weight", positive)
    recover_samples: int = option(6200, "budget on the changed task", at_least(1))
    keep_samples: int | None = keep_option(200)
    blocked: str = option(
        "used", "side whose via point at 0.25 s is removed: the side of each method's selected solution "
        "('used') or a fixed side", choices=("used", "+", "-"),
    )  # fmt: skip
    methods: tuple[str, ...] = methods_option(("versatile", "hireps", "reps", "cmaes"), CONFIGS)

    def check(self) -> None:
        super().check()
        if self.recover_samples < self.samples_per_iteration:
            raise ValueError("--recover-samples must be at least --samples-per-iteration")

    def trial(self, method: MethodConfig, k: int, seed: np.random.SeedSequence, threads: int | None) -> Trial:
        n, learn = self.samples_per_iteration, self.iterations
        opt = self.build(method, ViaPoint(init_std=self.init_std), streams(seed).optimiser, learn)
        return DegenerationTrial(self, opt, n, learn, self.recover_samples // n)

    def summarise(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """Per method: before / after / samples to recover over trials; ``retained`` = before / after, the
        fraction of the reward kept (rewards are negative: 1 is no loss), ``retained_95`` the trials that
        kept 95%; ``feasible_after`` the trials whose selected mean after the change lies on the side that
        kept its via point; ``samples_to_recover`` over the ``recovered`` trials only."""
        n, k = self.samples_per_iteration, self.iterations
        out = {}
        for method, ts in by_method(trials).items():
            selected, retained = records[method]["selected_reward"], [t["before"] / t["after"] for t in ts]
            done = [float(t["samples_to_recover"]) for t in ts if t["samples_to_recover"] is not None]
            s = dict(trials=len(ts), before=stat(t["before"] for t in ts), after=stat(t["after"] for t in ts))
            s.update(retained=stat(retained), retained_95=int(sum(f >= 0.95 for f in retained)))
            s.update(feasible_after=int(sum(t["after_mode"][0] != t["blocked"] for t in ts)))
            s.update(selection_episodes=stat(t["selection_episodes"] for t in ts), recovered=len(done))
            s.update(samples_to_recover=stat(done), recover_budget=(selected.shape[1] - k) * n)
            s.update(sampling_average_before=stat(records[method]["mean_reward"][:, k - 1]))
            s.update(optimum_before=ts[0]["optimum_before"], optimum_after=ts[0]["optimum_after"])
            out[method] = {**s, "constraint_warnings": int(sum(t["constraint_warnings"] for t in ts))}
        return {"methods": out}

    def report(self, summary: dict[str, Any]) -> list[Any]:
        rows = []
        for m, s in summary["methods"].items():
            trials, choice = s["trials"], f"{s['selection_episodes']['mean']:.1f}"
            rows.append([m, (s["before"], ".1f"), (s["after"], ".1f"), f"{s['feasible_after']}/{trials}"])
            recovered = [f"{s['recovered']}/{trials}", (s["samples_to_recover"], ".0f")]
            rows[-1] += [(s["retained"], ".2f"), choice, *recovered]
        note = (
            "rewards: of the selected option mean (the best option mean, each evaluated once); feasible: "
            "selected mean on the side that kept its via point; retained = before / after; select: episodes "
            f"spent selecting (mean); recovered: within {FOUND_WITHIN} of the changed task's exact optimum "
            f"({next(iter(summary['methods'].values()))['optimum_after']:.2f}); samples to recover: over the "
            "recovered trials. [a, b]: 95% bootstrap interval."
        )
        columns = ["method", "reward\nbefore", "reward after,\nno learning", "feasible", "retained", "select"]
        return [Table([*columns, "recovered", "samples to\nrecover"], rows, note)]

    def describe(self) -> str:
        n = self.samples_per_iteration
        side = "the side each trial used" if self.blocked == "used" else f"the {self.blocked} side"
        what = f"the via point at 0.25 s on {side} removed after {self.iterations * n} samples"
        recovery = f"then up to {self.recover_samples // n * n} samples of recovery"
        return f"degeneration: {self.trials} trials per method; {what}, {recovery}"

    def figure(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """Left: the selected option mean's gap to the current task's exact optimum over samples (median,
        band, log axis), learning then recovery. Right: −reward of the selected mean before the change and
        right after it (median, 25–75% whiskers). Axes gids ``gap``, ``rewards``."""
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        n, k = self.samples_per_iteration, self.iterations
        fig = figure(self.title(), (12, 5))
        ax_gap, ax_pts = fig.subplots(1, 2, width_ratios=[2, 1])
        groups = by_method(trials)
        for i, (method, ts) in enumerate(groups.items()):
            colour, sel = f"C{i % 10}", records[method]["selected_reward"]
            before, after, opt_b, opt_a = (
                np.array([t[key] for t in ts])
                for key in ("before", "after", "optimum_before", "optimum_after")
            )
            gap = [opt_b[:, None] - sel[:, :k], opt_a[:, None] - after[:, None], opt_a[:, None] - sel[:, k:]]
            x = np.concatenate([np.arange(1, k + 1), [k], np.arange(k + 1, sel.shape[1] + 1)]) * float(n)
            width = 1.2 + 2.0 * (len(groups) - 1 - i) / max(len(groups) - 1, 1)  # equal medians stay visible
            floored = np.maximum(np.concatenate(gap, axis=1), GAP_FLOOR)
            band(ax_gap, x, floored, colour, method, linewidth=width)
            for offset, values, fill in ((-0.15, -before, "none"), (0.15, -after, colour)):
                lo, mid, hi = median_band(values)
                style = {"fmt": "o", "color": colour, "markerfacecolor": fill, "capsize": 3}
                ax_pts.errorbar([i + offset], [mid], yerr=[[mid - lo], [hi - mid]], **style)
        ax_gap.axvline(k * n, color="black", linewidth=0.8)
        ax_gap.axhline(FOUND_WITHIN, color="grey", linewidth=0.8, linestyle=":")
        ax_gap.set(
            yscale="log", xlabel="samples [episodes] (vertical line: the via point is removed)", gid="gap"
        )
        ax_gap.set(ylabel="exact optimum − selected option's reward [unitless, log]")
        ax_gap.set_title("the selected option mean's gap to the current task's optimum", fontsize="medium")
        ax_pts.set_xticks(range(len(groups)), list(groups))
        ax_pts.set(xlim=(-0.6, len(groups) - 0.4), yscale="log", gid="rewards")
        ax_pts.set(ylabel="−reward of the selected option mean [unitless, log]")
        ax_pts.set_title("before (open) and right after (filled) the change", fontsize="medium")
        found = Line2D([], [], color="grey", ls=":", lw=0.8, label=f"gap {FOUND_WITHIN:g}: recovered")
        whiskers = f"gaps below {GAP_FLOOR:g} drawn at it; whiskers: {BAND[0]:g}–{BAND[1]:g}%"
        floor = Patch(color="none", label=whiskers)
        legend(fig, {m: f"{len(ts)} trials" for m, ts in groups.items()}, [found, floor])
        return {"degeneration": fig}
