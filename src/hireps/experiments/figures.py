"""The paper's figures: Fig 2, 3 and 5 (via-point runs) and Fig 8 and 9 (tetherball runs), each a variant
of its family's experiment (`hireps.experiments.viapoint`, `hireps.experiments.tetherball`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ..tasks.viapoint import ViaPoint
from .methods import CONFIGS, MethodConfig, get_config
from .plotting import MODE_COLOURS, figure
from .spec import Budget, at_least, defaults, distinct, keep_option, methods_among, names, one_of, option
from .tetherball import CONFIGS as TETHERBALL
from .tetherball import TetherballRun
from .viapoint import ViaPointBase, reuse

__all__ = ["Fig2", "Fig3", "Fig5", "Fig8", "Fig9"]


@dataclass(frozen=True)
class Fig2(ViaPointBase):
    """Fig 2: HiREPS with N new samples per iteration, with and without importance sampling.

    For each N, one run reusing the last --keep-samples samples by importance sampling (N30+IS, ...) and one
    without (N30, ...), until --total-samples are spent; learning curves against samples.
    """

    command: ClassVar = "reproduce fig2"
    runtime: ClassVar = "about 20 s"

    sizes: tuple[int, ...] = option((30, 50, 100, 200), "values of N", distinct(2), parse=int, nargs="+")
    total_samples: int = option(6200, "budget of new samples", at_least(1))
    keep_samples: int = option(200, "samples reused with importance sampling by the +IS runs", at_least(1))
    method: str = option("hireps-faithful", "HiREPS configuration", one_of(CONFIGS))

    def check(self) -> None:
        if self.total_samples < max(self.sizes):
            raise ValueError("--total-samples must be at least every one of --sizes")

    def _runs(self) -> dict[str, tuple[int, int]]:
        return {f"N{n}{'+IS' * bool(k)}": (n, k) for n in self.sizes for k in (self.keep_samples, 0)}

    def configs(self) -> list[MethodConfig]:
        return [get_config(self.method).with_params(name=name) for name in self._runs()]

    def batch(self, method: MethodConfig) -> int:
        return self._runs()[method.name][0]

    def keep(self, method: MethodConfig) -> int:
        return self._runs()[method.name][1]

    def n_iterations(self, method: MethodConfig) -> int:
        return self.total_samples // self.batch(method)

    def describe(self) -> str:
        with_is = f"with (+IS: reuse of the last {self.keep_samples}) and without reuse"
        return f"Fig 2, N new samples per iteration {with_is}: {self.trials} trials"


def kappa(text: str) -> float | None:
    return None if text.lower() in ("none", "inf") else float(text)


@dataclass(frozen=True)
@defaults(trials=20)
class Fig3(ViaPointBase):
    """Fig 3: HiREPS with several entropy bounds κ against REPS (and the versatile optimiser beside).

    κ × the current responsibility entropy bounds the entropy after each update ('none': no bound); 200
    samples per iteration, no importance sampling; learning curves: median over trials, 25–75% band.
    """

    command: ClassVar = "reproduce fig3"
    runtime: ClassVar = "about 25 s"

    samples_per_iteration: int = option(200, "new samples per iteration", at_least(2))
    iterations: int = option(100, "updates per trial", at_least(1))
    kappas: tuple[float | None, ...] = option(
        (None, 0.5, 0.9, 1.0), "κ values, 'none' for no bound", distinct(0), parse=kappa, nargs="+"
    )
    method: str = option("hireps-faithful", "HiREPS configuration", one_of(CONFIGS))
    baseline: str = option("reps-faithful", "REPS configuration", one_of(CONFIGS))
    extra: tuple[str, ...] = option(
        ("versatile",), "comma-separated configurations run beside ('' for none)",
        methods_among(CONFIGS, empty=True), parse=names,
    )  # fmt: skip

    def configs(self) -> list[MethodConfig]:
        base, named = get_config(self.method), {"none" if k is None else f"{k:g}": k for k in self.kappas}
        sweep = [base.with_params(name=f"kappa={name}", kappa=k) for name, k in named.items()]
        return [*sweep, get_config(self.baseline).with_params(name="reps"), *(CONFIGS[n] for n in self.extra)]

    def describe(self) -> str:
        n = self.samples_per_iteration
        return f"Fig 3, entropy bound κ against REPS: {self.trials} trials, N = {n}, no reuse"


@dataclass(frozen=True)
@defaults(trials=1, samples_per_iteration=200, total_samples=20000)
class Fig5(Budget, ViaPointBase):
    """Fig 5: the option means of one trial at the end, against the via points, coloured by mode.

    Each mode's exact optimal trajectory is dashed; one figure per trial, trajectories_trial{k}.png (the
    paper's setting: --method hireps-faithful).
    """

    command: ClassVar = "reproduce fig5"
    runtime: ClassVar = "about 3 s"
    pictures = ("curves", "trajectories_")

    keep_samples: int | None = keep_option(0)
    method: str = option("versatile", "configuration (the paper's: hireps-faithful)", one_of(CONFIGS))

    def configs(self) -> list[MethodConfig]:
        return [get_config(self.method)]

    def describe(self) -> str:
        n, keep = self.samples_per_iteration, self.keep(get_config(self.method))
        return f"Fig 5 run, {self.method}: {self.trials} trial(s), N = {n}, {reuse(keep)}"

    def summarise(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        task, options = ViaPoint(), []
        for t in trials:
            means, priors = t["final_means"], t["final_priors"].tolist()
            modes, rewards = task.mode_of(means).tolist(), task.evaluate(means).tolist()
            options.append({"trial": t["trial"], "modes": modes, "rewards": rewards, "priors": priors})
        return {**super().summarise(records, trials), "options": options}

    def report(self, summary: dict[str, Any]) -> list[Any]:
        lines = []
        for o in summary["options"]:
            each = zip(o["modes"], o["rewards"], o["priors"], strict=True)
            options = ", ".join(f"{m} (reward {r:.1f}, prior {p:.2f})" for m, r, p in each)
            lines.append(f"trial {o['trial']}: options {options}")
        return [*super().report({k: v for k, v in summary.items() if k != "options"}), *lines]

    def figure(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        out = super().figure(records, trials)
        for t in trials:
            title = f"hireps {self.command} — {t['method']}, trial {t['trial']}: the option means at the end"
            out[f"trajectories_trial{t['trial']}"] = trajectories(t["final_means"], t["final_priors"], title)
        return out


def trajectories(means: NDArray[np.float64], priors: NDArray[np.float64], title: str) -> Any:
    """The option means' trajectories (line width grows with the prior), coloured by mode, against the via
    points, with each mode's exact optimal trajectory dashed."""
    task = ViaPoint()
    fig = figure(title, (8, 4.2))
    ax = fig.subplots()
    for mode, opt in task.mode_optima().items():
        x, optimum = task.rollout(opt.weights)[0][0], f"optimum {mode} ({opt.reward:.2f})"
        ax.plot(task.times, x, color=MODE_COLOURS[mode], ls="--", lw=1, label=optimum)
    seen: set[str] = set()
    for x, mode, prior in zip(task.rollout(means)[0], task.mode_of(means), priors, strict=True):
        first = None if mode in seen else f"options in mode {mode}"
        seen.add(str(mode))
        ax.plot(task.times, x, color=MODE_COLOURS[str(mode)], linewidth=1 + 3 * float(prior), label=first)
    for k, (time, choices) in enumerate(zip(task.via_times, task.via_choices, strict=True)):
        values = sorted(set(choices))
        via = None if k else "via points"
        ax.plot([time] * len(values), values, "o", color="red", fillstyle="none", ms=9, label=via)
    ax.set(xlabel="time t [s]", ylabel="position x [unitless]", xlim=(task.times[0], task.times[-1]))
    key = "solid: option means (width ∝ prior)\ndashed: each mode's exact optimum"
    small: dict[str, Any] = {"fontsize": "small", "title_fontsize": "small"}
    fig.legend(*ax.get_legend_handles_labels(), title=key, loc="outside right center", **small)
    return fig


@dataclass(frozen=True)
@defaults(trials=5, iterations=200, methods=("versatile", "reps"))
class Fig8(TetherballRun):
    """Fig 8: the versatile optimiser against REPS on tetherball (--methods hireps,reps: the paper's).

    The paper's HiREPS starts from 30 options, deleting down to no fewer than 5, reusing the last 400; 50 new
    episodes per iteration, 200 iterations; learning curves (median over trials, 25–75% band) and, per
    trial, which directions its options wind.
    """

    command: ClassVar = "reproduce fig8"
    runtime: ClassVar = "about 90 min"


@dataclass(frozen=True)
@defaults(trials=5, iterations=100, samples_per_iteration=15, reward_noise=0.2)
class Fig9(TetherballRun):
    """Fig 9 in simulation, the real-robot protocol: 15 episodes per iteration, a noisy reward.

    The versatile optimiser (--methods hireps: the paper's HiREPS with 15 options, reusing the last 120),
    reward noise of std 0.2 m/s (a Kinect-like speed estimate).
    """

    command: ClassVar = "reproduce fig9"
    runtime: ClassVar = "about 5 min"
    catalogue: ClassVar = {**TETHERBALL, "hireps": TETHERBALL["hireps"].with_params(n_options=15)}

    keep_samples: int | None = keep_option(120, "episodes")
