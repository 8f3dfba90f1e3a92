"""Tetherball: ``hireps tetherball``, ``hireps reproduce fig8`` and ``hireps reproduce fig9``.

A trial is ``--iterations`` updates of one optimiser on `hireps.tasks.tetherball.Tetherball` (bit-identical
whatever the simulation's thread count). Every ``--eval-every`` iterations, and after the last, each option
*mean* is simulated once (the task is deterministic): which way the options wind (``options_left`` /
``options_right``, NaN elsewhere), bookkeeping the optimiser does not see. Reward noise (fig9) is added to
the rewards the optimiser is told, never to the records; σ = 0.2 m/s stands in for the paper's Kinect (a
30 Hz camera locating the ball to ~1 cm: ~√2 · 0.01 m · 30 Hz ≈ 0.4 m/s, smoothed over a few frames 0.2).

The exploit guard (`reference_check`): the final option means simulated again at the converged reference
step and against the fastest the ball can physically wind. ``config.json`` records the physics."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..tasks.tetherball import Tetherball, physics_record
from ..tasks.tetherball import drawings as draw
from .engine import Trial, streams
from .methods import REUSE, MethodConfig, catalogue
from .plotting import figure, nothing, tetherball_curves
from .results import Table, stat
from .spec import Trials, at_least, by_method, keep_option, methods_option, non_negative, option, positive
from .viapoint import means_and_priors

__all__ = ["CONFIGS", "TetherballRun", "reference_check"]

CONFIGS = catalogue(
    MethodConfig(
        "hireps", "hireps", (("epsilon", 1.0), ("kappa", 1.0), ("min_options", 5), ("n_options", 30)),
        description="the paper's HiREPS of Fig 8: 30 options, deleted down to >= 5, ε = 1, κ = 1",
    ),
    MethodConfig("reps", "reps", (("epsilon", 1.0),), description="REPS, ε = 1"),
    MethodConfig("versatile", "versatile", description="VersatileHiREPS, its defaults"),
    MethodConfig(
        "versatile-reuse", "versatile", (("reuse", True),),
        description="VersatileHiREPS(reuse=True): samples carried over between an option's generations",
    ),
)  # fmt: skip
SPEED_TOLERANCE = 0.25
"""Relative difference of a winding speed at the reference step within which it counts as the same."""
COUNTS = ("wound", "left", "right", "n_options", "options_left", "options_right")
HIREPS_ONLY = ("hireps",)


class TetherballTrial(Trial):
    saved = ("diverged", "noise")

    def __init__(self, spec: TetherballRun, method: MethodConfig, k: int, seed: Any, threads: int | None):
        rng, self.task = streams(seed), Tetherball(episode_duration=spec.episode_duration, threads=threads)
        self.opt = spec.build(method, self.task, rng.optimiser, spec.iterations)
        self.spec, self.noise, self.name, self.k = spec, rng.noise, method.name, k
        self.iterations, self.diverged = spec.iterations, 0

    def step(self, i: int) -> dict[str, float]:
        s = self.spec
        actions = self.opt.ask(s.samples_per_iteration)
        ep = self.task.simulate(actions)
        noise = s.reward_noise * self.noise.standard_normal(ep.reward.size) if s.reward_noise > 0 else 0.0
        self.opt.tell(actions, ep.reward + noise)
        self.diverged += int(ep.diverged.sum())
        means, left, right = means_and_priors(self.opt)[0], (ep.direction > 0).sum(), (ep.direction < 0).sum()
        counts = (ep.wound.sum(), left, right, len(means), np.nan, np.nan)
        if (i + 1) % s.eval_every == 0 or i == self.iterations - 1:
            directions = self.task.simulate(means).direction
            counts = (*counts[:4], (directions > 0).sum(), (directions < 0).sum())
        row = {"samples": (i + 1) * s.samples_per_iteration, "mean_reward": ep.reward.mean()}
        return {**row, **dict(zip(COUNTS, counts, strict=True))}

    def describe(self, i: int, row: Any) -> str:
        r, n = {k: f"{v:.0f}" for k, v in row.items()}, self.spec.samples_per_iteration
        lr = f" (winding L/R {r['options_left']}/{r['options_right']})" if r["options_left"] != "nan" else ""
        head = f"{self.name} trial {self.k}: iteration {i + 1}/{self.iterations}"
        wound = f"wound {r['wound']}/{n} (left {r['left']}, right {r['right']})"
        return f"{head}, reward {row['mean_reward']:.2f}, {wound}, options {r['n_options']}{lr}"

    def finish(self) -> dict[str, Any]:
        means, priors = means_and_priors(self.opt)
        final, ref = self.task.simulate(means), self.task.reference().simulate(means)
        out: dict[str, Any] = {"option_direction": final.direction.astype(np.intp)}
        out["option_speed"] = final.speed
        out.update(option_prior=priors, option_means=means, reference_direction=ref.direction.astype(np.intp))
        out.update(reference_speed=ref.speed, speed_bound=self.task.speed_bound(means))
        out["diverged"] = self.diverged
        return out


def reference_check(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """The exploit guard over some trials: of the final option means that wind, how many wind the same way
    at the reference step and no faster than the ball physically can (``still_wind_at_reference``; faster:
    ``implausible_speed``, an integration artefact), of those how many keep their speed within
    `SPEED_TOLERANCE` (``speed_agrees``), and the trials that still wind both ways with the survivors."""
    keys = ("winding_means", "still_wind_at_reference", "speed_agrees", "implausible_speed")
    c: dict[str, Any] = dict.fromkeys(keys, 0)
    both, speeds, speeds_ref = 0, list[float](), list[float]()
    for t in trials:
        direction, speed, ref_speed = t["option_direction"], t["option_speed"], t["reference_speed"]
        wind = direction != 0
        same, fast = wind & (t["reference_direction"] == direction), wind & (speed > t["speed_bound"])
        kept = direction[same & ~fast]
        both += int(bool((kept > 0).any() and (kept < 0).any()))
        close = np.abs(ref_speed - speed) <= SPEED_TOLERANCE * speed
        for key, n in zip(c, (wind, same & ~fast, same & ~fast & close, fast), strict=True):
            c[key] += int(n.sum())
        speeds, speeds_ref = speeds + speed[wind].tolist(), speeds_ref + ref_speed[same].tolist()
    winding = c["winding_means"]
    c.update(fraction=c["still_wind_at_reference"] / winding if winding else None, trials_checked=len(trials))
    c.update(trials_both_directions_at_reference=both, mean_speed=float(np.mean(speeds)) if speeds else None)
    return {**c, "mean_speed_at_reference": float(np.mean(speeds_ref)) if speeds_ref else None}


def best_options(trials: list[dict[str, Any]]) -> dict[int, Any]:
    """The fastest final option mean per direction, of those that wind that way at the reference too."""
    out: dict[int, Any] = {}
    for t in trials:
        for j, sign in enumerate(t["option_direction"]):
            fast = sign and t["reference_direction"][j] == sign
            if fast and (sign not in out or t["option_speed"][j] > out[sign][0]):
                out[sign] = (t["option_speed"][j], t["option_means"][j])
    return {sign: out[sign][1] for sign in (1, -1) if sign in out}


@dataclass(frozen=True)
class TetherballRun(Trials):
    """Robot tetherball (a simulated WAM in MuJoCo) with the versatile optimiser.

    Learns the 29 meta-parameters of the two chained hitting DMPs (--methods hireps: the paper's HiREPS, 30
    options, reusing the last 400). Prints per iteration the reward, the winding episodes and their
    directions; at the end a table (trials whose options wind, in both directions, best speeds) and the
    exploit guard (the solutions re-simulated at the converged reference step); draws the learning curves,
    a top view with the best left and right option's ball paths, their swings, a filmstrip and GIFs.
    """

    command: ClassVar = "tetherball"
    runtime: ClassVar = "about 5 min"
    columns: ClassVar = {"samples": "int", "mean_reward": "float", **dict.fromkeys(COUNTS, "int")}
    catalogue: ClassVar = CONFIGS
    pictures = ("curves", "topview", "swings", "filmstrip", "best_")
    action_dim: ClassVar = 29
    workers: ClassVar = 1  # one trial at a time, each simulation batch on every core
    progress_lines: ClassVar = True
    keep_optimisers, episode_duration = True, 4.5  # for tetherball-degeneration; seconds

    trials: int = option(1, "trials per method", at_least(1))
    iterations: int = option(60, "updates per trial", at_least(1))
    samples_per_iteration: int = option(50, "new episodes per update", at_least(2))
    keep_samples: int | None = keep_option(400, "episodes")
    options: int | None = option(
        None, "initial HiREPS options", at_least(1), used_by=HIREPS_ONLY, param="n_options"
    )
    min_options: int | None = option(
        None, "fewest HiREPS options", at_least(1), used_by=HIREPS_ONLY, param="min_options"
    )
    epsilon: float | None = option(None, "KL bound ε", positive, used_by=REUSE, param="epsilon")
    cov_shrinkage: float | None = option(
        None, "pseudo-samples of the previous covariance in each weighted-ML fit (default: 0, the paper's)",
        non_negative, used_by=REUSE, param="cov_shrinkage",
    )  # fmt: skip
    max_entropy_loss: float | None = option(
        None, "most entropy an option fit may lose, nats per dimension and update (not in the paper; "
        "default: no bound)", positive, used_by=REUSE, param="max_entropy_loss",
    )  # fmt: skip
    reward_noise: float = option(
        0.0, "std of the noise on the rewards the optimiser is told [m/s]", non_negative
    )
    eval_every: int = option(10, "iterations between simulations of every option mean", at_least(1))
    methods: tuple[str, ...] = methods_option(("versatile",), CONFIGS)

    def trial(self, method: MethodConfig, k: int, seed: np.random.SeedSequence, threads: int | None) -> Trial:
        return TetherballTrial(self, method, k, seed, threads)

    def provenance(self) -> dict[str, Any]:
        return {"physics": physics_record()}

    def summarise(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """Per method: the trials whose final option means wind (one way, both ways), the last iteration's
        reward and winding fraction, the exploit guard, and per trial its options and best speeds."""
        summary, n = {}, self.samples_per_iteration
        for name, ts in by_method(trials).items():
            reward, wound = records[name]["mean_reward"][:, -1], records[name]["wound"][:, -1]
            d = [t["option_direction"] for t in ts]
            s = dict(trials=len(ts), reference_check=reference_check(ts), final_mean_reward=reward.mean())
            s.update(final_wound_fraction=wound.mean() / n, final_reward=stat(reward))
            s.update(final_wound=stat(wound / n), trials_winding=sum(bool(x.any()) for x in d))
            s["per_trial"] = [self._trial(t) for t in ts]
            both = sum(bool((x > 0).any() and (x < 0).any()) for x in d)
            summary[name] = {**s, "trials_both_directions": both}
        return summary

    @staticmethod
    def _trial(t: dict[str, Any]) -> dict[str, Any]:
        d, speed = t["option_direction"], t["option_speed"]
        out = {"trial": t["trial"], "options": len(d), "options_left": int((d > 0).sum())}
        out["options_right"] = int((d < 0).sum())
        for side, sign in (("left", 1), ("right", -1)):
            out[f"best_speed_{side}"] = float(speed[d == sign].max()) if (d == sign).any() else None
        return {**out, "diverged_episodes": t["diverged"], "seconds": round(t["seconds"], 1)}

    def report(self, summary: dict[str, Any]) -> list[Any]:
        rows, lines = [], []
        for name, s in summary.items():
            if name == "trial_seconds":
                continue
            speeds = [[t[f"best_speed_{side}"] for t in s["per_trial"]] for side in ("left", "right")]
            best = [max((x for x in b if x is not None), default=None) for b in speeds]
            best = ["-" if v is None else f"{v:.2f} m/s" for v in best]
            counts = [s["trials"], s["trials_winding"], s["trials_both_directions"]]
            rows.append([name, *counts, (s["final_reward"], ".2f"), (s["final_wound"], ".2f"), *best])
            each = " ".join(f"{t['options_left']}/{t['options_right']}" for t in s["per_trial"])
            lines.append(f"{name}: final options winding left/right per trial: {each}")
            c = s["reference_check"]
            if c["winding_means"]:
                ref = "-" if c["mean_speed_at_reference"] is None else f"{c['mean_speed_at_reference']:.2f}"
                survive = f"{c['still_wind_at_reference']} / {c['winding_means']} winding option means"
                same = f"the same way at the reference step ({c['fraction']:.0%})"
                speed = f"{c['speed_agrees']} of them within {SPEED_TOLERANCE:.0%} of their speed"
                both = f"{c['trials_both_directions_at_reference']}/{c['trials_checked']} trials"
                lines.append(
                    f"{name}: {survive} wind {same}, {speed}; speed {c['mean_speed']:.2f} -> {ref} m/s; "
                    f"{c['implausible_speed']} faster than physically possible; both directions at the "
                    f"reference in {both}"
                )
        columns = ["method", "trials", "winding", "both\ndirs", "last iteration:\nmean reward"]
        note = (
            "winding, both dirs: trials whose final option means wind (one way, both ways); the last "
            "iteration's episodes: mean ± std over trials, [95% bootstrap interval]; best: the fastest final "
            "option mean."
        )
        table = Table([*columns, "episodes\nwinding", "best left", "best right"], rows, note)
        return [table, *lines]

    def describe(self) -> str:
        noise = f", reward noise σ = {self.reward_noise:g} m/s" if self.reward_noise else ""
        of = {"reproduce fig8": "Fig 8, ", "reproduce fig9": "Fig 9, "}.get(self.command, "")
        budget = f"{self.iterations} iterations of {self.samples_per_iteration} episodes{noise}"
        return f"{of}tetherball (simulated WAM): {self.trials} trial(s) per method, {budget}"

    def figure(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """The learning curves (gids ``reward``, ``wound``, ``options``); the top view, the swings, the
        filmstrip and a GIF per direction of the fastest option means of the first mixture method."""
        groups, kinds = by_method(trials), {m.name: m.kind for m in self.plan()}
        mixtures = [m for m in groups if kinds.get(m) in ("hireps", "versatile")] + [list(groups)[-1]]
        chosen = best_options(groups[mixtures[0]]) or best_options(groups[mixtures[-1]])
        task = Tetherball(episode_duration=self.episode_duration)
        curves = tetherball_curves(records, self.samples_per_iteration, self.title())
        out: dict[str, Any] = {"curves": curves, "topview": draw.topview(task, chosen)}
        out["swings"] = draw.swings(task, chosen)
        labelled = {f"best {draw.NAMES[s]}": chosen[s] for s in (1, -1) if s in chosen}
        strip = draw.filmstrip(task, labelled) if labelled else "no option mean winds: no film"
        if isinstance(strip, str):  # no OpenGL, or nothing to film: the picture says so
            why, strip = strip, figure("tetherball filmstrip", (6, 2.5))
            nothing(strip.subplots(), why)
        out["filmstrip"] = strip
        for sign, action in chosen.items():
            out[f"best_{draw.NAMES[sign]}.gif"] = lambda path, a=action: draw.write_animation(task, a, path)
        return out
