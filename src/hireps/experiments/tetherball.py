"""Tetherball experiments: ``hireps tetherball``, ``hireps reproduce fig8`` and ``hireps reproduce fig9``.

A trial is one optimiser run of a fixed number of iterations on `hireps.tasks.tetherball.Tetherball`.
Trial k draws from ``SeedSequence(seed).spawn(n_trials)[k]``: its first child seeds the optimiser, its
second the reward noise (fig9), so the results depend on the seed only — not on the thread count of the
simulation (bit-identical, see the task) nor on where or in which order the trials run.

Every ``eval_every`` iterations (and after the last) each option's *mean* is simulated once (the task is
deterministic), which tells the directions the options wind: the ``options_left`` / ``options_right``
columns. Those evaluations are bookkeeping, not samples the optimiser sees; they are not counted in
``samples``.

Reward noise (fig9, `FIG9_NOISE`): Gaussian noise added to the rewards the optimiser is told, never to the
recorded outcomes. Its size stands in for the Kinect of the paper's real robot: a 30 Hz camera locating a
ball to ~1 cm gives a finite-difference speed error of ~√2 · 0.01 m · 30 Hz ≈ 0.4 m/s; smoothed over a few
frames, σ ≈ 0.2 m/s. The reward is a speed in m/s, so σ = 0.2.

Files (``--out DIR``): ``curves.csv`` (one row per method, trial and iteration; each trial's rows are
appended and flushed as it runs, in ``DIR/trials/{method}-{trial}.csv``, so an interrupted run keeps what
it did), ``summary.json``, ``config.json``, the final optimiser of each trial (``DIR/trials/*.npz``,
`hireps.io` format), ``curves.png``, ``topview.png`` (Fig 7-like: ball paths of the best left and right
option), ``swings.png`` (Fig 6-like: the paddle paths of those two options in three projections).

Checkpoints: with ``--out``, every trial is checkpointed by `hireps.experiments.engine` in
``DIR/trials/{method}-{trial}.ckpt.npz`` (the optimiser in `hireps.io` format, the records so far, the
reward-noise generator's state) at most every `hireps.experiments.engine.CHECKPOINT_SECONDS`, after its
last iteration and when it is asked to stop (an interrupt). ``--resume DIR`` rebuilds the run from
``DIR/config.json`` and continues every trial from its checkpoint, running the iterations after it again;
the results are identical to an uninterrupted run's (``seconds`` aside). A DIR that holds a run is
refused unless ``--resume`` or ``--overwrite`` (`hireps.cli`).

Physics: ``config.json`` also records the model the trials were simulated with (`physics_record`: every
field of the default `Scene`, the SHA-256 of its MJCF and MuJoCo's version), which no flag sets.
``--resume`` refuses a run whose record differs from this hireps's model, or that has none (written before
it was recorded), and so does ``reproduce tetherball-degeneration --learned DIR`` (`check_physics`, called
by `hireps.cli` before anything is written): its trials would otherwise go on, or be judged, under other
physics without a word.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from ..hireps import HiREPS
from ..io import save
from ..tasks.tetherball import Scene, Tetherball, scene_xml
from ..versatile import VersatileHiREPS
from . import engine
from .engine import Job, write_json, write_records
from .methods import MethodConfig

__all__ = [
    "FIG9_NOISE",
    "TETHERBALL_CONFIGS",
    "TetherballResult",
    "TetherballSettings",
    "check_physics",
    "physics_record",
    "run_tetherball_trial",
]

Array = NDArray[np.float64]

FIG9_NOISE = 0.2

TETHERBALL_CONFIGS: dict[str, MethodConfig] = {
    c.name: c
    for c in [
        MethodConfig(
            "hireps",
            "hireps",
            (("epsilon", 1.0), ("kappa", 1.0), ("min_options", 5), ("n_options", 30)),
            description="HiREPS as in the paper's Fig 8: 30 options, deleted down to >= 5, ε = 1, κ = 1",
        ),
        MethodConfig("reps", "reps", (("epsilon", 1.0),), description="REPS, ε = 1"),
        # The defaults. At most 8 options with generations of 12 wind more (64% against 54% at iteration 100
        # of fig8's 10 trials) but lost one direction in 1 of 10 trials (docs/tetherball.md).
        MethodConfig(
            "versatile",
            "versatile",
            reuse=False,
            description="VersatileHiREPS (defaults): hill-valley discovery, per-option CMA-ES",
        ),
    ]
}


def physics_record() -> dict[str, Any]:
    """The tetherball model this hireps simulates, as ``config.json`` stores it under ``physics``: every
    field of the default `Scene` (step, integrator, contacts, string, torque limit, geometry), the SHA-256
    of its MJCF (which also holds the robot's masses, gains and limits), and MuJoCo's version;
    JSON-normalised (tuples as lists)."""
    import mujoco

    scene = Scene()
    record = {
        "scene": asdict(scene),
        "mjcf_sha256": hashlib.sha256(scene_xml(scene).encode()).hexdigest(),
        "mujoco": mujoco.__version__,
    }
    normalised: dict[str, Any] = json.loads(json.dumps(record))
    return normalised


def check_physics(directory: Path, use: str, remedy: str) -> None:
    """Raise ValueError unless ``directory/config.json`` records `physics_record` (this hireps's model).

    ``use`` says what the directory was given for (e.g. ``"--resume"``) and starts the message, ``remedy``
    ends it; the message names every field that differs, or says that the run recorded none."""
    config = engine.read_run_config(directory, use)
    saved = config.get("physics") if isinstance(config, dict) else None
    if not isinstance(saved, dict):
        raise ValueError(
            f"{use} {directory}: its config.json records no tetherball physics (written by a hireps from "
            "before it was recorded, whose model may differ: until 2026-12-18 the servos had no torque "
            f"limit), so its trials cannot be trusted to match this model; {remedy}"
        )
    current = physics_record()
    if saved != current:
        old_scene, new_scene = saved.get("scene") or {}, current["scene"]
        changed = [
            f"{k} {old_scene.get(k)!r} -> {new_scene.get(k)!r}"
            for k in sorted(set(old_scene) | set(new_scene))
            if old_scene.get(k) != new_scene.get(k)
        ]
        if saved.get("mujoco") != current["mujoco"]:
            changed.append(f"mujoco {saved.get('mujoco')!r} -> {current['mujoco']!r}")
        if not changed:  # the same Scene, but the robot or the scene's MJCF changed
            changed.append("the scene's MJCF (mjcf_sha256) changed")
        raise ValueError(
            f"{use} {directory}: its trials were simulated with other physics than this hireps's "
            f"({'; '.join(changed)}); {remedy}"
        )


@dataclass(frozen=True)
class TetherballSettings:
    """Budget of one tetherball experiment.

    Attributes
    ----------
    iterations, samples_per_iteration, keep_samples : int
        Updates per trial, new episodes per update, and the most recent episodes reused with importance
        weights.
    reward_noise : float
        Std of the Gaussian noise on the rewards the optimiser is told (0: none).
    eval_every : int
        Iterations between evaluations of every option mean (their winding directions).
    episode_duration : float
    """

    iterations: int = 100
    samples_per_iteration: int = 50
    keep_samples: int = 400
    reward_noise: float = 0.0
    eval_every: int = 10
    episode_duration: float = 4.5

    def start(
        self, method: MethodConfig, trial: int, seed: np.random.SeedSequence, threads: int | None = None
    ) -> _TetherballTrial:
        """Trial ``trial`` of ``method`` for the engine (`hireps.experiments.engine.run_trial`)."""
        return _TetherballTrial(self, method, trial, seed, threads)

    def __post_init__(self) -> None:
        for name, least in (
            ("iterations", 1),
            ("samples_per_iteration", 2),
            ("eval_every", 1),
            ("keep_samples", 0),
        ):
            if getattr(self, name) < least:
                raise ValueError(f"{name} must be >= {least}, got {getattr(self, name)}")
        if not (np.isfinite(self.reward_noise) and self.reward_noise >= 0):
            raise ValueError(f"reward_noise must be >= 0, got {self.reward_noise}")


@dataclass(frozen=True)
class TetherballResult:
    """Per-iteration records and final options of one trial.

    Per-iteration arrays (shape (iterations,)): ``samples`` (episodes so far), ``mean_reward`` (mean
    reward of the iteration's episodes, noise-free), ``wound`` / ``left`` / ``right`` (how many of them
    wound, and which way), ``n_options``, ``options_left`` / ``options_right`` (options whose mean winds
    that way, at the evaluated iterations; −1 elsewhere). Final options: ``option_direction`` (+1, −1,
    0), ``option_speed``, ``option_prior``, ``option_means``.
    """

    method: str
    trial: int
    samples: NDArray[np.intp]
    mean_reward: Array
    wound: NDArray[np.intp]
    left: NDArray[np.intp]
    right: NDArray[np.intp]
    n_options: NDArray[np.intp]
    options_left: NDArray[np.intp]
    options_right: NDArray[np.intp]
    option_direction: NDArray[np.intp]
    option_speed: Array
    option_prior: Array
    option_means: Array
    diverged: int
    constraint_warnings: int
    seconds: float = field(compare=False)
    # The exploit guard: the final option means simulated again at the converged reference step, and the
    # fastest each could physically wind (`Tetherball.speed_bound`).
    reference_direction: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    reference_speed: Array = field(default_factory=lambda: np.zeros(0))
    speed_bound: Array = field(default_factory=lambda: np.zeros(0))


def _option_means(opt: Any) -> tuple[Array, Array]:
    if isinstance(opt, HiREPS | VersatileHiREPS):  # REPS is HiREPS with one option
        return np.array(opt.policy_.means_), np.array(opt.policy_.priors_, dtype=float)
    raise TypeError(f"no options in a {type(opt).__name__}")


_COUNTS = ("wound", "left", "right", "n_options", "options_left", "options_right")


class _TetherballTrial:
    """One tetherball trial for the engine (see the module docstring): its records are the columns of
    ``curves.csv``; ``options_left`` / ``options_right`` are NaN where the option means were not simulated."""

    result_type: ClassVar[type] = TetherballResult
    columns: ClassVar[Mapping[str, str]] = {
        "samples": "int",
        "mean_reward": "float",
        **dict.fromkeys(_COUNTS, "int"),
    }

    def __init__(
        self,
        settings: TetherballSettings,
        method: MethodConfig,
        trial: int,
        seed: np.random.SeedSequence,
        threads: int | None,
    ):
        s = self.settings = settings
        self.method, self.trial, self.iterations = method, trial, s.iterations
        self.task = Tetherball(episode_duration=s.episode_duration, threads=threads)
        # Children derived without `seed.spawn`, which would change ``seed`` (a second call would differ).
        opt_seed, noise_seed = (
            np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, k), pool_size=seed.pool_size)
            for k in range(2)
        )
        self.noise_rng = np.random.default_rng(noise_seed)
        t = self.task
        opt = method.build(
            t.action_dim,
            t.init_mean,
            t.init_cov,
            s.samples_per_iteration,
            s.keep_samples,
            np.random.default_rng(opt_seed),
        )
        if not isinstance(opt, HiREPS | VersatileHiREPS):
            raise TypeError(f"tetherball trials run HiREPS, REPS or VersatileHiREPS, not {method.kind}")
        self.opt: HiREPS | VersatileHiREPS = opt
        self.diverged = 0

    def step(self, i: int) -> dict[str, float]:
        s = self.settings
        actions = self.opt.ask(s.samples_per_iteration)
        ep = self.task.simulate(actions)
        told = ep.reward
        if s.reward_noise > 0:
            told = told + s.reward_noise * self.noise_rng.standard_normal(told.size)
        self.opt.tell(actions, told)
        self.diverged += int(ep.diverged.sum())
        means, _ = _option_means(self.opt)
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

    def describe(self, i: int, row: Mapping[str, float]) -> str:
        """The progress line of iteration ``i``."""
        winding = ""
        if np.isfinite(row["options_left"]):
            winding = f" (winding L/R {row['options_left']:.0f}/{row['options_right']:.0f})"
        return (
            f"{self.method.name} trial {self.trial}: iteration {i + 1}/{self.iterations}, reward "
            f"{row['mean_reward']:.2f}, wound {row['wound']:.0f}/{self.settings.samples_per_iteration} "
            f"(left {row['left']:.0f}, right {row['right']:.0f}), options {row['n_options']:.0f}{winding}"
        )

    def state(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        return {"diverged": self.diverged, "noise_rng": self.noise_rng.bit_generator.state}, {}

    def restore(self, meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> None:
        self.diverged = int(meta["diverged"])
        self.noise_rng.bit_generator.state = meta["noise_rng"]

    def finish(
        self, records: dict[str, Array], warnings: int, seconds: float, directory: Path | None
    ) -> TetherballResult:
        means, priors = _option_means(self.opt)
        final = self.task.simulate(means)
        at_reference = self.task.reference().simulate(means)
        if directory is not None:  # the final optimiser, for `reproduce tetherball-degeneration`
            save(self.opt, directory / f"{self.method.name}-{self.trial}.npz")
        counts = {k: np.where(np.isnan(records[k]), -1, records[k]).astype(np.intp) for k in _COUNTS}
        return TetherballResult(
            self.method.name,
            self.trial,
            records["samples"].astype(np.intp),
            records["mean_reward"].copy(),
            counts["wound"],
            counts["left"],
            counts["right"],
            counts["n_options"],
            counts["options_left"],
            counts["options_right"],
            final.direction.astype(np.intp),
            final.speed,
            priors,
            means,
            self.diverged,
            warnings,
            seconds,
            reference_direction=at_reference.direction.astype(np.intp),
            reference_speed=at_reference.speed,
            speed_bound=self.task.speed_bound(means),
        )


def run_tetherball_trial(
    method: MethodConfig,
    settings: TetherballSettings,
    trial: int,
    seed: np.random.SeedSequence,
    out_dir: Path | None = None,
    threads: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> TetherballResult:
    """Run one trial (`engine.run_trial`); with ``out_dir`` it checkpoints in ``out_dir/trials``, continues
    from its own checkpoint there, and saves its final optimiser there."""
    job = Job(method, settings, trial, seed)
    directory = None if out_dir is None else out_dir / "trials"
    result: TetherballResult = engine.run_trial(job, directory, threads, progress)
    return result


# ---------------------------------------------------------------------------------------------- reports


def summarise_tetherball(results: Sequence[TetherballResult], settings: TetherballSettings) -> dict[str, Any]:
    """Per method: success of the final options, their speeds per direction, the curves' end points."""
    summary: dict[str, Any] = {}
    for name in dict.fromkeys(r.method for r in results):
        rs = [r for r in results if r.method == name]
        both = [bool((r.option_direction > 0).any() and (r.option_direction < 0).any()) for r in rs]
        any_wind = [bool((r.option_direction != 0).any()) for r in rs]

        def best(r: TetherballResult, sign: int) -> float | None:
            sel = r.option_direction == sign
            return float(r.option_speed[sel].max()) if sel.any() else None

        summary[name] = {
            "trials": len(rs),
            "reference_check": reference_check(rs),
            "final_mean_reward": float(np.mean([r.mean_reward[-1] for r in rs])),
            "final_wound_fraction": float(
                np.mean([r.wound[-1] for r in rs]) / settings.samples_per_iteration
            ),
            "trials_winding": int(sum(any_wind)),
            "trials_both_directions": int(sum(both)),
            "per_trial": [
                {
                    "trial": r.trial,
                    "options": len(r.option_direction),
                    "options_left": int((r.option_direction > 0).sum()),
                    "options_right": int((r.option_direction < 0).sum()),
                    "best_speed_left": best(r, 1),
                    "best_speed_right": best(r, -1),
                    "diverged_episodes": r.diverged,
                    "seconds": round(r.seconds, 1),
                }
                for r in rs
            ],
        }
    return summary


SPEED_TOLERANCE = 0.25
"""Relative difference of a winding speed at the reference step within which `reference_check` counts it
as the same."""


def reference_check(results: Sequence[TetherballResult]) -> dict[str, Any]:
    """The exploit guard over some trials: of the final option means that wind at the task's step, how many
    wind the same way at the converged reference step, their speeds at both, and how many wind faster than
    the ball physically can (`Tetherball.speed_bound`: an integration artefact, counted as diverged). Of those
    that still wind, ``speed_agrees`` counts the ones whose speed there is within `SPEED_TOLERANCE` of the
    task's: a verdict can survive while the speed, the reward, does not.

    ``trials_both_directions_at_reference`` recounts the table's "both dirs" with only the surviving option
    means (those that wind the same way at the reference): the trials whose result does not rest on an
    artefact. ``trials_checked`` is how many trials have the check."""
    winding = still = implausible = agrees = checked = both = 0
    speeds, speeds_ref = [], []
    for r in results:
        if not len(r.reference_direction):
            continue  # a result from before the check existed
        wind = r.option_direction != 0
        same = wind & (r.reference_direction == r.option_direction)
        fast = wind & (r.option_speed > r.speed_bound)
        close = np.abs(r.reference_speed - r.option_speed) <= SPEED_TOLERANCE * r.option_speed
        survive = same & ~fast
        checked += 1
        kept = r.option_direction[survive]
        both += int(bool((kept > 0).any() and (kept < 0).any()))
        winding += int(wind.sum())
        still += int(survive.sum())
        agrees += int((survive & close).sum())
        implausible += int(fast.sum())
        speeds += r.option_speed[wind].tolist()
        speeds_ref += r.reference_speed[same].tolist()
    return {
        "winding_means": winding,
        "still_wind_at_reference": still,
        "fraction": still / winding if winding else None,
        "speed_agrees": agrees,
        "implausible_speed": implausible,
        "trials_checked": checked,
        "trials_both_directions_at_reference": both,
        "mean_speed": float(np.mean(speeds)) if speeds else None,
        "mean_speed_at_reference": float(np.mean(speeds_ref)) if speeds_ref else None,
    }


def format_reference_check(summary: dict[str, Any]) -> str:
    """One line per method: how many final winding option means still wind at the reference step."""
    from ..tasks.tetherball.task import REFERENCE_TIMESTEP

    lines = []
    for name, s in summary.items():
        c = s.get("reference_check")
        if not c or not c["winding_means"]:
            continue
        speed, ref = c["mean_speed"], c["mean_speed_at_reference"]
        lines.append(
            f"{name:<10} {c['still_wind_at_reference']:>4} / {c['winding_means']:<4} winding option means "
            f"wind the same way at the {REFERENCE_TIMESTEP * 1e3:g} ms reference ({c['fraction']:.0%}), "
            + (
                f"{c['speed_agrees']} of them within {SPEED_TOLERANCE:.0%} of their speed; "
                if "speed_agrees" in c
                else ""
            )
            + f"speed {speed:.2f} -> {ref if ref is None else round(ref, 2)} m/s; "
            f"{c['implausible_speed']} faster than physically possible"
            + (
                f"; both directions at the reference in {c['trials_both_directions_at_reference']}"
                f"/{c['trials_checked']} trials"
                if "trials_checked" in c
                else ""
            )
        )
    return "\n".join(lines)


def format_tetherball_table(summary: dict[str, Any]) -> str:
    """Per method: trials whose final option means wind (one way, both ways), the fraction of the last
    iteration's episodes that wound, the fastest final option per direction over all trials; then, per
    method, the options winding left / right in each trial (a line of its own: it grows with the trials)."""
    lines = [
        f"{'method':<10}{'trials':>7}{'winding':>9}{'both dirs':>11}{'wound/iter':>12}"
        f"{'best left':>11}{'best right':>12}"
    ]
    per_trial = []
    for name, s in summary.items():
        lefts = [t["best_speed_left"] for t in s["per_trial"] if t["best_speed_left"] is not None]
        rights = [t["best_speed_right"] for t in s["per_trial"] if t["best_speed_right"] is not None]
        per = " ".join(f"{t['options_left']}/{t['options_right']}" for t in s["per_trial"])
        lines.append(
            f"{name:<10}{s['trials']:>7}{s['trials_winding']:>9}{s['trials_both_directions']:>11}"
            f"{s['final_wound_fraction']:>12.2f}"
            f"{(f'{max(lefts):.2f} m/s' if lefts else '-'):>11}"
            f"{(f'{max(rights):.2f} m/s' if rights else '-'):>12}"
        )
        per_trial.append(f"{name:<10} final options winding left/right per trial: {per}")
    return "\n".join(lines + per_trial)


def write_tetherball_curves(path: Path, results: Sequence[TetherballResult]) -> None:
    """Write ``curves.csv``: one row per method, trial and iteration (the columns of the trial's records)."""
    rows = []
    for r in results:
        records = {k: getattr(r, k).astype(float) for k in ("samples", "mean_reward", *_COUNTS)}
        for k in ("options_left", "options_right"):  # -1: not simulated at that iteration
            records[k][records[k] < 0] = np.nan
        rows.append((r.method, r.trial, records))
    write_records(path, _TetherballTrial.columns, rows)


def write_films(task: Tetherball, chosen: dict[int, Array], out: Path) -> str:
    """``filmstrip.png`` (a row per winding direction) and ``best_left.gif`` / ``best_right.gif`` of the
    chosen option means; returns "" or why they could not be rendered (no OpenGL backend)."""
    from .tetherball_film import write_animation, write_filmstrip

    if not chosen:
        return "no option winds"
    names = {1: "left", -1: "right"}
    labelled = {f"best {names[sign]}": chosen[sign] for sign in (1, -1) if sign in chosen}
    why = write_filmstrip(task, labelled, out / "filmstrip.png")
    if why:
        return why
    for sign, action in chosen.items():
        write_animation(task, action, out / f"best_{names[sign]}.gif")
    return ""


def best_options(results: Sequence[TetherballResult], method: str) -> dict[int, Array]:
    """The fastest-winding final option mean of ``method`` per direction, over all its trials (of those
    that also wind that way at the reference step, where that was checked)."""
    out: dict[int, Array] = {}
    for sign in (1, -1):
        candidates = [
            (r.option_speed[j], r.option_means[j])
            for r in results
            if r.method == method
            for j in np.flatnonzero(r.option_direction == sign)
            if not len(r.reference_direction) or r.reference_direction[j] == sign
        ]
        if candidates:
            out[sign] = max(candidates, key=lambda c: c[0])[1]
    return out


# ---------------------------------------------------------------------------------------------- command


def run_command(
    methods: Sequence[MethodConfig],
    settings: TetherballSettings,
    config: Any,
    args: argparse.Namespace,
    command: str,
    run_args: dict[str, Any] | None = None,
) -> None:
    """Run ``hireps tetherball`` / ``reproduce fig8`` / ``reproduce fig9``: ``methods`` and ``settings``
    from the checked ``config`` (`hireps.experiments.commands.TetherballConfig`: seed, trials), where and how
    from ``args`` (out, workers, quiet, executor, address, resume).

    ``run_args`` (the flags that define the results, JSON-normalised) go into ``config.json`` for
    ``--resume``. Without ``args.resume`` the checkpoints a previous run left in ``args.out`` are removed
    first; with it every trial continues from its own.
    """
    from .tetherball_plots import plot_swings, plot_tetherball_curves, plot_topview

    out: Path = args.out
    run_config = {
        "command": command,
        "seed": config.seed,
        "trials": config.trials,
        "settings": asdict(settings),
        "methods": [{"name": m.name, "kind": m.kind, "params": dict(m.params)} for m in methods],
        "physics": physics_record(),
    }
    if run_args is not None:
        run_config["args"] = run_args

    def progress(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    progress(
        "per iteration: the mean reward of its episodes, how many of them wound the ball round the pole "
        "(left, right), the live options, and where the option means were simulated (every "
        f"{settings.eval_every} iterations) how many of them wind left / right"
    )

    results, seconds = engine.run_experiment(
        methods, settings, config.trials, config.seed, args, run_config, args.workers or 1, False, progress
    )
    write_tetherball_curves(out / "curves.csv", results)
    summary = summarise_tetherball(results, settings)
    summary["seconds"] = round(seconds, 1)  # this invocation's wall time
    summary["trial_seconds"] = round(sum(r.seconds for r in results), 1)  # every session's, summed
    write_json(out / "summary.json", summary)
    plot_tetherball_curves(results, settings, out / "curves.png", title=command)
    task = Tetherball(episode_duration=settings.episode_duration)
    mixtures = [m for m in methods if m.kind in ("hireps", "versatile")]
    chosen = best_options(results, mixtures[0].name) if mixtures else {}
    if not chosen:
        chosen = best_options(results, methods[-1].name)
    plot_topview(task, chosen, out / "topview.png")
    plot_swings(task, chosen, out / "swings.png")
    films = write_films(task, chosen, out)
    print(format_tetherball_table({k: v for k, v in summary.items() if isinstance(v, dict)}))
    print(format_reference_check({k: v for k, v in summary.items() if isinstance(v, dict)}))
    if films:
        print(f"no filmstrip or animation: {films}")
    resumed = getattr(args, "resume", None) is not None
    spent = f"; the trials' own time, summed: {summary['trial_seconds']:.0f} s" if resumed else ""
    print(f"{seconds:.0f} s{' this invocation' if resumed else ''}{spent}; files in {out}")
