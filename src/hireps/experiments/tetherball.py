"""Tetherball: ``hireps tetherball``, ``hireps reproduce fig8`` and ``hireps reproduce fig9``.

A trial is one optimiser run of ``--iterations`` updates on `hireps.tasks.tetherball.Tetherball` (results
do not depend on the simulation's thread count: bit-identical, see the task). Every ``--eval-every``
iterations, and after the last, each option *mean* is simulated once (the task is deterministic), which
tells which way the options wind (``options_left`` / ``options_right``; NaN elsewhere): bookkeeping, not
samples the optimiser sees. Reward noise (fig9): Gaussian noise on the rewards the optimiser is told, never
on the recorded outcomes; σ = 0.2 m/s stands in for the paper's Kinect (a 30 Hz camera locating the ball to
~1 cm gives ~√2 · 0.01 m · 30 Hz ≈ 0.4 m/s, smoothed over a few frames ≈ 0.2).

The exploit guard: at the end every final option mean is simulated again at the converged reference step
and against the fastest the ball could physically wind (`Tetherball.speed_bound`); `reference_check` says
how many winding solutions survive it. ``config.json`` records the physics (`physics_record`), which no flag
sets; ``--resume`` and tetherball-degeneration's ``--learned`` refuse a run of another model.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from ..tasks.tetherball import Scene, Tetherball, scene_xml
from ..tasks.tetherball import drawings as draw
from .engine import Trial
from .methods import REUSE, MethodConfig
from .plotting import band, figure, legend, nothing
from .results import Table, stat
from .spec import Trials, at_least, by_method, methods_among, names, non_negative, option, positive
from .viapoint import means_and_priors

__all__ = ["CONFIGS", "Fig8", "Fig9", "TetherballRun", "physics_record", "reference_check"]

CONFIGS: dict[str, MethodConfig] = {
    c.name: c
    for c in [
        MethodConfig(
            "hireps",
            "hireps",
            (("epsilon", 1.0), ("kappa", 1.0), ("min_options", 5), ("n_options", 30)),
            description="HiREPS as in the paper's Fig 8: 30 options, deleted down to >= 5, ε = 1, κ = 1",
        ),
        MethodConfig("reps", "reps", (("epsilon", 1.0),), description="REPS, ε = 1"),
        # The defaults; at most 8 options with generations of 12 wound more (64% against 54% at iteration
        # 100 of fig8's 10 trials) but lost one direction in 1 of 10 trials (docs/tetherball.md).
        MethodConfig("versatile", "versatile", description="VersatileHiREPS (defaults)"),
    ]
}
SPEED_TOLERANCE = 0.25
"""Relative difference of a winding speed at the reference step within which it counts as the same."""
HIREPS_ONLY = ("hireps",)


def physics_record() -> dict[str, Any]:
    """The model this hireps simulates: every field of the default `Scene`, the SHA-256 of its MJCF (the
    robot's masses, gains and limits are in it) and MuJoCo's version; JSON-normalised."""
    import mujoco

    scene = Scene()
    record = {
        "scene": asdict(scene),
        "mjcf_sha256": hashlib.sha256(scene_xml(scene).encode()).hexdigest(),
        "mujoco": mujoco.__version__,
    }
    return dict(json.loads(json.dumps(record)))


class TetherballTrial(Trial):
    def __init__(
        self, spec: TetherballRun, opt: Any, task: Tetherball, noise: np.random.Generator, name: str, k: int
    ):
        self.spec, self.opt, self.task, self.noise, self.name, self.k = spec, opt, task, noise, name, k
        self.iterations, self.diverged = spec.iterations, 0

    def step(self, i: int) -> dict[str, float]:
        s = self.spec
        actions = self.opt.ask(s.samples_per_iteration)
        ep = self.task.simulate(actions)
        told = (
            ep.reward + s.reward_noise * self.noise.standard_normal(ep.reward.size)
            if s.reward_noise > 0
            else ep.reward
        )
        self.opt.tell(actions, told)
        self.diverged += int(ep.diverged.sum())
        means = means_and_priors(self.opt)[0]
        row = {
            "samples": (i + 1) * s.samples_per_iteration,
            "mean_reward": ep.reward.mean(),
            "wound": ep.wound.sum(),
            "left": (ep.direction > 0).sum(),
            "right": (ep.direction < 0).sum(),
            "n_options": len(means),
            "options_left": np.nan,
            "options_right": np.nan,
        }
        if (i + 1) % s.eval_every == 0 or i == self.iterations - 1:
            directions = self.task.simulate(means).direction
            row["options_left"], row["options_right"] = (directions > 0).sum(), (directions < 0).sum()
        return row

    def describe(self, i: int, row: Any) -> str:
        winding = (
            f" (winding L/R {row['options_left']:.0f}/{row['options_right']:.0f})"
            if np.isfinite(row["options_left"])
            else ""
        )
        return (
            f"{self.name} trial {self.k}: iteration {i + 1}/{self.iterations}, reward {row['mean_reward']:.2f}, wound "
            f"{row['wound']:.0f}/{self.spec.samples_per_iteration} (left {row['left']:.0f}, right {row['right']:.0f}), "
            f"options {row['n_options']:.0f}{winding}"
        )

    def state(self) -> dict[str, Any]:
        return {"diverged": self.diverged, "noise": self.noise.bit_generator.state}

    def restore(self, state: dict[str, Any]) -> None:
        self.diverged, self.noise.bit_generator.state = int(state["diverged"]), state["noise"]

    def finish(self) -> dict[str, Any]:
        means, priors = means_and_priors(self.opt)
        final, at_reference = self.task.simulate(means), self.task.reference().simulate(means)
        return {
            "option_direction": final.direction.astype(np.intp),
            "option_speed": final.speed,
            "option_prior": priors,
            "option_means": means,
            "reference_direction": at_reference.direction.astype(np.intp),
            "reference_speed": at_reference.speed,
            "speed_bound": self.task.speed_bound(means),
            "diverged": self.diverged,
        }


def reference_check(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """The exploit guard over some trials: of the final option means that wind, how many wind the same way
    at the reference step and no faster than the ball physically can (``still_wind_at_reference``; faster:
    ``implausible_speed``, an integration artefact), of those how many keep their speed within
    `SPEED_TOLERANCE` (``speed_agrees``), and the trials that wind both ways with the survivors only."""
    winding = still = implausible = agrees = both = 0
    speeds, speeds_ref = [], []
    for t in trials:
        direction, speed, ref = t["option_direction"], t["option_speed"], t["reference_direction"]
        wind = direction != 0
        same, fast = wind & (ref == direction), wind & (speed > t["speed_bound"])
        survive = same & ~fast
        kept = direction[survive]
        both += int(bool((kept > 0).any() and (kept < 0).any()))
        winding, still, implausible = (
            winding + int(wind.sum()),
            still + int(survive.sum()),
            implausible + int(fast.sum()),
        )
        agrees += int((survive & (np.abs(t["reference_speed"] - speed) <= SPEED_TOLERANCE * speed)).sum())
        speeds += speed[wind].tolist()
        speeds_ref += t["reference_speed"][same].tolist()
    return {
        "winding_means": winding,
        "still_wind_at_reference": still,
        "fraction": still / winding if winding else None,
        "speed_agrees": agrees,
        "implausible_speed": implausible,
        "trials_checked": len(trials),
        "trials_both_directions_at_reference": both,
        "mean_speed": float(np.mean(speeds)) if speeds else None,
        "mean_speed_at_reference": float(np.mean(speeds_ref)) if speeds_ref else None,
    }


def best_options(trials: list[dict[str, Any]]) -> dict[int, Any]:
    """The fastest final option mean per direction over ``trials``, of those that wind that way at the
    reference step too."""
    out = {}
    for sign in (1, -1):
        found = [
            (t["option_speed"][j], t["option_means"][j])
            for t in trials
            for j in np.flatnonzero(t["option_direction"] == sign)
            if t["reference_direction"][j] == sign
        ]
        if found:
            out[sign] = max(found, key=lambda c: c[0])[1]
    return out


@dataclass(frozen=True)
class TetherballRun(Trials):
    """Robot tetherball (a simulated WAM in MuJoCo) with the versatile optimiser.

    Learns the 29 meta-parameters of the two chained hitting DMPs (--methods hireps: the paper's HiREPS, 30
    options, reusing the last 400). Prints per iteration the reward, the winding episodes and their
    directions; at the end a table (trials whose options wind, in both directions, best speeds) and the
    exploit guard (the solutions re-simulated at the converged reference step); writes the learning curves,
    a top view with the best left and right option's ball paths, their swings, a filmstrip and GIFs.
    """

    command: ClassVar = "tetherball"
    runtime: ClassVar = "about 6 min"
    out: ClassVar = "results/tetherball"
    columns: ClassVar = {
        "samples": "int",
        "mean_reward": "float",
        **dict.fromkeys(("wound", "left", "right", "n_options", "options_left", "options_right"), "int"),
    }
    catalogue: ClassVar = CONFIGS
    action_dim: ClassVar = 29
    workers: ClassVar = 1  # one trial at a time, each simulation batch on every core
    KEEP: ClassVar = 400
    episode_duration: ClassVar = 4.5

    trials: int = option(1, "trials per method", at_least(1))
    iterations: int = option(60, "updates per trial", at_least(1))
    samples_per_iteration: int = option(50, "new episodes per update", at_least(2))
    keep_samples: int | None = option(
        None, "episodes reused with importance sampling (default: 400)", non_negative, used_by=REUSE
    )
    options: int | None = option(
        None, "initial HiREPS options (default: 30)", at_least(1), used_by=HIREPS_ONLY, param="n_options"
    )
    min_options: int | None = option(
        None, "fewest HiREPS options (default: 5)", at_least(1), used_by=HIREPS_ONLY, param="min_options"
    )
    epsilon: float | None = option(None, "KL bound ε (default: 1)", positive, used_by=REUSE, param="epsilon")
    cov_shrinkage: float | None = option(
        None,
        "pseudo-samples of the previous covariance in each weighted-ML fit (default: 0, the paper's plain "
        "weighted ML)",
        non_negative,
        used_by=REUSE,
        param="cov_shrinkage",
    )
    max_entropy_loss: float | None = option(
        None,
        "bound each option fit's entropy loss to this many nats per dimension and update (not in the "
        "paper; default: no bound)",
        positive,
        used_by=REUSE,
        param="max_entropy_loss",
    )
    reward_noise: float = option(
        0.0, "std of the Gaussian noise on the rewards the optimiser is told [m/s]", non_negative
    )
    eval_every: int = option(
        10, "iterations between simulations of every option mean (their directions)", at_least(1)
    )
    methods: tuple[str, ...] = option(
        ("versatile",), "comma-separated, among hireps, reps, versatile", methods_among(CONFIGS), parse=names
    )

    def trial(self, method: MethodConfig, k: int, seed: np.random.SeedSequence, threads: int | None) -> Trial:
        from .engine import streams

        rng = streams(seed)
        task = Tetherball(episode_duration=self.episode_duration, threads=threads)
        opt = method.build(
            task.action_dim,
            task.init_mean,
            task.init_cov,
            self.samples_per_iteration,
            self.keep(method),
            rng.optimiser,
        )
        return TetherballTrial(self, opt, task, rng.noise, method.name, k)

    def provenance(self) -> dict[str, Any]:
        return {"physics": physics_record()}

    def summarise(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """Per method: the trials whose final option means wind (one way, both ways), the last iteration's
        reward and winding fraction, the exploit guard, and per trial its options and best speeds."""
        summary = {}
        for name, ts in by_method(trials).items():
            cols, n = records[name], self.samples_per_iteration
            direction = [t["option_direction"] for t in ts]

            def best(t: dict[str, Any], sign: int) -> float | None:
                sel = t["option_direction"] == sign
                return float(t["option_speed"][sel].max()) if sel.any() else None

            summary[name] = {
                "trials": len(ts),
                "reference_check": reference_check(ts),
                "final_mean_reward": float(np.mean(cols["mean_reward"][:, -1])),
                "final_wound_fraction": float(np.mean(cols["wound"][:, -1]) / n),
                "final_reward": stat(cols["mean_reward"][:, -1]),
                "final_wound": stat(cols["wound"][:, -1] / n),
                "trials_winding": int(sum(bool((d != 0).any()) for d in direction)),
                "trials_both_directions": int(sum(bool((d > 0).any() and (d < 0).any()) for d in direction)),
                "per_trial": [
                    {
                        "trial": t["trial"],
                        "options": len(t["option_direction"]),
                        "options_left": int((t["option_direction"] > 0).sum()),
                        "options_right": int((t["option_direction"] < 0).sum()),
                        "best_speed_left": best(t, 1),
                        "best_speed_right": best(t, -1),
                        "diverged_episodes": t["diverged"],
                        "seconds": round(t["seconds"], 1),
                    }
                    for t in ts
                ],
            }
        return summary

    def report(self, summary: dict[str, Any]) -> list[Any]:
        from ..tasks.tetherball.task import REFERENCE_TIMESTEP

        methods = {k: v for k, v in summary.items() if k != "trial_seconds"}
        rows, lines = [], []
        for name, s in methods.items():
            speeds = {
                side: [t[f"best_speed_{side}"] for t in s["per_trial"] if t[f"best_speed_{side}"] is not None]
                for side in ("left", "right")
            }
            rows.append(
                [
                    name,
                    s["trials"],
                    s["trials_winding"],
                    s["trials_both_directions"],
                    (s["final_reward"], ".2f"),
                    (s["final_wound"], ".2f"),
                    *(f"{max(v):.2f} m/s" if v else "-" for v in speeds.values()),
                ]
            )
            lines.append(
                f"{name}: final options winding left/right per trial: "
                + " ".join(f"{t['options_left']}/{t['options_right']}" for t in s["per_trial"])
            )
            c = s["reference_check"]
            if c["winding_means"]:
                ref = c["mean_speed_at_reference"]
                lines.append(
                    f"{name}: {c['still_wind_at_reference']} / {c['winding_means']} winding option means wind the same way at "
                    f"the {REFERENCE_TIMESTEP * 1e3:g} ms reference ({c['fraction']:.0%}), {c['speed_agrees']} of them within "
                    f"{SPEED_TOLERANCE:.0%} of their speed; speed {c['mean_speed']:.2f} -> {'-' if ref is None else f'{ref:.2f}'} "
                    f"m/s; {c['implausible_speed']} faster than physically possible; both directions at the reference in "
                    f"{c['trials_both_directions_at_reference']}/{c['trials_checked']} trials"
                )
        columns = [
            "method",
            "trials",
            "winding",
            "both\ndirs",
            "last iteration's\nmean reward",
            "episodes\nwinding",
            "best left",
            "best right",
        ]
        note = (
            "winding, both dirs: trials whose final option means wind (one way, both ways); the last iteration's "
            "episodes: mean ± std over trials, [95% bootstrap interval]; best: the fastest final option."
        )
        return [self.title(), Table(columns, rows, note), *lines]

    def title(self) -> str:
        noise = f", reward noise σ = {self.reward_noise:g} m/s" if self.reward_noise else ""
        figure_of = {"reproduce fig8": "Fig 8, ", "reproduce fig9": "Fig 9, "}.get(self.command, "")
        return (
            f"hireps {self.command} — {figure_of}tetherball (simulated WAM): {self.trials} trial{'s' * (self.trials > 1)} "
            f"per method, {self.iterations} iterations of {self.samples_per_iteration} episodes{noise}"
        )

    def figure(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """The learning curves (gids ``reward``, ``wound``, ``options``), the top view, the swings, the
        filmstrip and a GIF per direction of the fastest option means of the first mixture method."""
        from matplotlib.lines import Line2D

        fig = figure(self.title(), (14, 5.2))
        ax_r, ax_w, ax_o = fig.subplots(1, 3)
        for i, (name, cols) in enumerate(records.items()):
            colour, it = f"C{i % 10}", np.arange(1, cols["samples"].shape[1] + 1)
            band(ax_r, it, cols["mean_reward"], colour, name, linewidth=1.6)
            band(ax_w, it, cols["wound"] / self.samples_per_iteration, colour, name, linewidth=1.6)
            done = np.flatnonzero(np.isfinite(cols["options_left"]).all(axis=0))
            left, right = cols["options_left"][:, done] > 0, cols["options_right"][:, done] > 0
            # "at least one way" wide and pale under "both ways": equal fractions stay visible
            ax_o.plot(it[done], (left | right).mean(0), color=colour, lw=5, alpha=0.3, label=f"{name} any")
            ax_o.plot(it[done], (left & right).mean(0), color=colour, marker="o", ms=3, label=f"{name} both")
        ax_r.axhline(0.0, color="grey", linewidth=0.8, linestyle=":")
        ax_r.set(
            title="mean reward of the iteration's episodes",
            ylabel="episode reward [m/s if it winds, else rad short of π]",
        )
        ax_w.set(
            title="episodes that wind",
            ylabel="fraction of the iteration's episodes [0–1]",
            ylim=(-0.03, 1.03),
        )
        ax_o.set(
            title="trials whose option means wind", ylabel="fraction of trials [0–1]", ylim=(-0.03, 1.03)
        )
        for gid, ax in (("reward", ax_r), ("wound", ax_w), ("options", ax_o)):
            ax.set(xlabel="iteration [updates]", gid=gid)
            ax.title.set_fontsize("medium")
        legend(
            fig,
            {m: f"{len(c['samples'])} trials" for m, c in records.items()},
            [
                Line2D([], [], color="black", marker="o", ms=3, label="both directions (right)"),
                Line2D([], [], color="black", lw=5, alpha=0.3, label="at least one direction (right)"),
            ],
        )
        kinds = {m.name: m.kind for m in self.plan()}
        groups = by_method(trials)
        mixtures = [m for m in groups if kinds.get(m) in ("hireps", "versatile")]
        chosen = best_options(groups[mixtures[0]]) if mixtures else {}
        chosen = chosen or best_options(groups[list(groups)[-1]])
        task = Tetherball(episode_duration=self.episode_duration)
        out: dict[str, Any] = {
            "curves": fig,
            "topview": draw.topview(task, chosen),
            "swings": draw.swings(task, chosen),
        }
        labelled = {f"best {draw.NAMES[s]}": chosen[s] for s in (1, -1) if s in chosen}
        strip = draw.filmstrip(task, labelled) if labelled else "no option mean winds: no film"
        if isinstance(strip, str):
            strip_fig = figure("tetherball filmstrip", (6, 2.5))
            nothing(strip_fig.subplots(), strip)
            strip = strip_fig
        out["filmstrip"] = strip
        for sign, action in chosen.items():
            out[f"best_{draw.NAMES[sign]}.gif"] = lambda path, a=action: (
                draw.write_animation(task, a, path) or None
            )
        return out


@dataclass(frozen=True)
class Fig8(TetherballRun):
    """Fig 8: the versatile optimiser against REPS on tetherball (--methods hireps,reps: the paper's).

    The paper's HiREPS starts from 30 options, deleting down to no fewer than 5, reusing the last 400; 50 new
    episodes per iteration, 200 iterations; learning curves (median over trials, 25–75% band) and, per
    trial, which directions its options wind.
    """

    command: ClassVar = "reproduce fig8"
    runtime: ClassVar = "about 90 min"
    out: ClassVar = "results/fig8"

    trials: int = option(5, "trials per method", at_least(1))
    iterations: int = option(200, "updates per trial", at_least(1))
    methods: tuple[str, ...] = option(
        ("versatile", "reps"),
        "comma-separated, among hireps, reps, versatile",
        methods_among(CONFIGS),
        parse=names,
    )


FIG9_CONFIGS = {**CONFIGS, "hireps": CONFIGS["hireps"].with_params(n_options=15)}


@dataclass(frozen=True)
class Fig9(TetherballRun):
    """Fig 9 in simulation, the real-robot protocol: 15 episodes per iteration, a noisy reward.

    The versatile optimiser (--methods hireps: the paper's HiREPS with 15 options, reusing the last 120),
    reward noise of std 0.2 m/s (a Kinect-like speed estimate).
    """

    command: ClassVar = "reproduce fig9"
    runtime: ClassVar = "about 12 min"
    out: ClassVar = "results/fig9"
    catalogue: ClassVar = FIG9_CONFIGS
    KEEP: ClassVar = 120

    trials: int = option(5, "trials per method", at_least(1))
    iterations: int = option(100, "updates per trial", at_least(1))
    samples_per_iteration: int = option(15, "new episodes per update", at_least(2))
    keep_samples: int | None = option(
        None, "episodes reused with importance sampling (default: 120)", non_negative, used_by=REUSE
    )
    options: int | None = option(
        None, "initial HiREPS options (default: 15)", at_least(1), used_by=HIREPS_ONLY, param="n_options"
    )
    reward_noise: float = option(
        0.2, "std of the Gaussian noise on the rewards the optimiser is told [m/s]", non_negative
    )
