"""The commands' settings: one frozen dataclass per command, whose fields *are* its command-line flags.

Each field's `option` carries its help text (and, where needed, how to parse it); `add_options` turns the
fields of a class into ``argparse`` flags (``samples_per_iteration`` → ``--samples-per-iteration``, the
default shown in ``--help``) and `from_args` builds the dataclass from parsed flags. Every check of a
command's settings lives in its class — `__post_init__` for each value, ``plan()`` for what needs the
methods and the task built — and raises ``ValueError`` naming the flag, before anything touches the disk.
``dataclasses.asdict`` of a config is what ``config.json`` stores under ``args`` and what ``--resume`` reads
back. `RunFlags` are the flags that never change a result (where, how parallel, how verbose).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import typing
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..tasks.viapoint import ViaPoint
from .contextual import CONTEXTUAL_CONFIGS, ContextualSettings
from .degeneration import DEFAULT_METHODS as DEGENERATION_METHODS
from .degeneration import DegenerationSettings
from .executors import EXECUTORS
from .figures import fig2_experiment, fig3_experiment, kappa_label
from .methods import CONFIGS, MethodConfig, check_methods, get_config
from .runner import RunSettings
from .tetherball import FIG9_NOISE, TETHERBALL_CONFIGS, TetherballSettings

__all__ = [
    "COMMANDS",
    "ContextualConfig",
    "DegenerationConfig",
    "Fig2Config",
    "Fig3Config",
    "Fig5Config",
    "RunFlags",
    "TetherballConfig",
    "TetherballDegenerationConfig",
    "ViaPointConfig",
    "add_options",
    "from_args",
    "option",
]


def option(default: Any, help: str, parse: Callable[[str], Any] | None = None, **argparse_kw: Any) -> Any:
    """A config field: its default, its ``--help`` text, and optionally its argparse ``type`` (``parse``)
    and other `argparse.ArgumentParser.add_argument` keywords (``nargs``, ``choices``, ``metavar``)."""
    meta = {"help": help, "parse": parse, "kw": argparse_kw}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


_PARSE = {"int": int, "float": float, "str": str, "Path": Path}


def _shown(value: Any) -> str:
    if isinstance(value, list):
        return " ".join("none" if v is None else str(v) for v in value)
    return str(value)


def add_options(
    parser: argparse.ArgumentParser,
    cls: type,
    defaults: dict[str, Any] | None = None,
    skip: tuple[str, ...] = (),
    help_texts: dict[str, str] | None = None,
) -> None:
    """Add a flag for every field of the dataclass ``cls`` (but ``skip``), with ``defaults`` and
    ``help_texts`` replacing some of the fields' defaults and help texts."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        meta = f.metadata
        default = (defaults or {}).get(
            f.name, f.default_factory() if callable(f.default_factory) else f.default
        )
        flag, help_text = "--" + f.name.replace("_", "-"), (help_texts or {}).get(f.name, meta["help"])
        if hints[f.name] is bool:
            parser.add_argument(flag, action="store_true", help=help_text)
            continue
        parse = meta["parse"] or _PARSE[_base_name(hints[f.name])]
        shown = "" if default is None or "(default" in help_text else f" (default: {_shown(default)})"
        parser.add_argument(flag, type=parse, default=default, help=help_text + shown, **meta["kw"])


def _base_name(hint: Any) -> str:
    """``int`` for ``int`` or ``int | None``, and so on."""
    args = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    return str(getattr(args[0], "__name__", args[0]))


def from_args(cls: type, args: argparse.Namespace) -> Any:
    """The ``cls`` of the parsed flags ``args`` (its fields' values; list flags as lists)."""
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})


def positive_int(text: str) -> int:
    """An argparse ``type``: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def method_names(text: str, known: Iterable[str]) -> list[str]:
    """The names of a comma-separated ``--methods`` value, in its order; ValueError unless each is one of
    ``known`` and none is empty or given twice."""
    known = list(known)
    names = [name.strip() for name in text.split(",")]
    if not text.strip():
        raise ValueError(f"no method given; choose among {', '.join(known)}")
    if "" in names:
        raise ValueError(f"{text!r} holds an empty method name")
    unknown = [name for name in names if name not in known]
    if unknown:
        raise ValueError(f"unknown method {unknown[0]!r}; known: {', '.join(known)}")
    twice = sorted({name for name in names if names.count(name) > 1})
    if twice:
        raise ValueError(f"method {twice[0]!r} given twice")
    return names


def method_list(known: Iterable[str]) -> Callable[[str], list[str]]:
    """An argparse ``type`` for ``--methods``: `method_names` against ``known``, its ValueError an argparse
    error (exit status 2, before anything runs)."""
    known = list(known)

    def parse(text: str) -> list[str]:
        try:
            return method_names(text, known)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


_ALIASES = {"learn_samples": "total_samples"}  # settings fields that a differently named flag sets


def flag_names(message: str, cls: type) -> str:
    """``message`` (of a ValueError of the settings a config builds) with the names of the fields of
    ``cls`` written as its flags: ``total_samples must be ...`` → ``--total-samples must be ...``."""
    names = {f.name for f in dataclasses.fields(cls)}
    for name in sorted(names | set(_ALIASES), key=len, reverse=True):
        flag = "--" + _ALIASES.get(name, name).replace("_", "-")
        if "_" in name:
            message = re.sub(rf"(?<![-\w]){name}\b", flag, message)
        elif message.startswith(f"{name} "):
            message = flag + message[len(name) :]
    return message


def _at_least(flag: str, value: int, least: int) -> None:
    if value < least:
        raise ValueError(f"{flag} must be >= {least}, got {value}")


def _positive(flag: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{flag} must be a positive number, got {value}")


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _kappa(text: str) -> float | None:
    return None if text.lower() in ("none", "inf") else float(text)


def _check_runs(methods: list[MethodConfig], settings: list[RunSettings]) -> None:
    """ValueError unless every method builds on its settings' task (one settings for all, or one each)."""
    _positive("--init-std", settings[0].init_std)
    check_methods(methods, settings[0].task(), settings[0].samples_per_iteration, settings[0].keep_samples)
    if len(settings) > 1:
        for m, s in zip(methods, settings, strict=True):
            check_methods([m], s.task(), s.samples_per_iteration, s.keep_samples)


# ---------------------------------------------------------------------------------------------- flags


@dataclass(frozen=True)
class RunFlags:
    """The flags of every command that runs trials; none of them changes a result."""

    out: Path = option(Path("results"), "output directory")
    workers: int | None = option(
        None,
        "worker processes (default: every core); 1 runs in this process. Results do not depend on it",
        positive_int,
    )
    quiet: bool = option(False, "no progress bar")
    executor: str = option(
        "local",
        "where trials run: 'local' process pool, or 'dask' (pip install 'hireps[dask]'): a local Dask "
        "cluster of --workers processes, or the cluster at --address",
        choices=EXECUTORS,
    )
    address: str | None = option(
        None,
        "scheduler of an existing Dask cluster, e.g. tcp://10.0.0.5:8786 (with --executor dask; unreachable: "
        "an error, never local work)",
        metavar="ADDR",
    )
    resume: Path | None = option(
        None,
        "continue the interrupted run in DIR from its checkpoints (its settings come from DIR/config.json; "
        "only --workers, --quiet, --executor and --address may be given besides)",
        metavar="DIR",
    )
    overwrite: bool = option(
        False,
        "replace the run that --out DIR already holds (its files are removed first); without it, such a DIR "
        "is refused: continue its run with --resume DIR instead",
    )


FREE_FLAGS = tuple(f.name for f in dataclasses.fields(RunFlags))
"""Flags that may differ between a run and its resumption (they change no result)."""


# ---------------------------------------------------------------------------------------------- via point

_SEED = "root seed of SeedSequence(seed).spawn(trials): trial k of every method uses child k"


@dataclass(frozen=True)
class ViaPointConfig:
    """``hireps viapoint``: the versatile optimiser, REPS and CMA-ES on the via-point task."""

    seed: int = option(0, _SEED)
    trials: int = option(10, "independent trials per method", positive_int)
    init_std: float = option(500.0, "initial std of every DMP weight")
    samples_per_iteration: int = option(30, "new samples N per iteration", positive_int)
    total_samples: int = option(6200, "budget of new samples", positive_int)
    keep_samples: int = option(
        200, "last samples reused with importance weights by HiREPS and REPS; 0 = none", _non_negative_int
    )
    methods: str = option(
        "versatile,reps,cmaes", f"comma-separated configurations among {', '.join(CONFIGS)}"
    )
    faithful: bool = option(False, "also run hireps (improved), hireps-faithful and reps-faithful")

    def plan(self) -> tuple[list[MethodConfig], list[RunSettings]]:
        names = [] if self.faithful and not self.methods.strip() else method_names(self.methods, CONFIGS)
        if self.faithful:
            names += [n for n in ("hireps", "hireps-faithful", "reps-faithful") if n not in names]
        methods = [get_config(n) for n in names]
        settings = RunSettings(
            self.samples_per_iteration, self.total_samples, self.keep_samples, self.init_std
        )
        _check_runs(methods, [settings])
        return methods, [settings]


@dataclass(frozen=True)
class Fig3Config:
    """``hireps reproduce fig3``: HiREPS with several entropy bounds κ against REPS."""

    seed: int = option(0, _SEED)
    trials: int = option(20, "independent trials per method", positive_int)
    init_std: float = option(500.0, "initial std of every DMP weight")
    samples_per_iteration: int = option(200, "new samples per iteration", positive_int)
    iterations: int = option(100, "updates per trial", positive_int)
    kappas: list[float | None] = option(
        [None, 0.5, 0.9, 1.0], "κ values, 'none' for no bound", _kappa, nargs="+"
    )
    method: str = option("hireps-faithful", "HiREPS configuration")
    baseline: str = option("reps-faithful", "REPS configuration")
    extra: str = option("versatile", "comma-separated configurations run beside the κ sweep ('' for none)")

    def plan(self) -> tuple[list[MethodConfig], list[RunSettings]]:
        labels = [kappa_label(k) for k in self.kappas]
        twice = sorted({k for k in labels if labels.count(k) > 1})
        if twice:
            raise ValueError(f"--kappas: {twice[0].removeprefix('kappa=')} given twice")
        extra = method_names(self.extra, CONFIGS) if self.extra.strip() else []
        methods = fig3_experiment(self.kappas, self.method, self.baseline, extra)
        total = self.iterations * self.samples_per_iteration
        settings = RunSettings(self.samples_per_iteration, total, 0, self.init_std)
        _check_runs(methods, [settings])
        return methods, [settings]


@dataclass(frozen=True)
class Fig2Config:
    """``hireps reproduce fig2``: samples per iteration, with and without importance sampling."""

    seed: int = option(0, _SEED)
    trials: int = option(10, "independent trials per method", positive_int)
    init_std: float = option(500.0, "initial std of every DMP weight")
    sizes: list[int] = option([30, 50, 100, 200], "values of N", positive_int, nargs="+")
    total_samples: int = option(6200, "budget of new samples", positive_int)
    keep_samples: int = option(200, "samples reused with IS", positive_int)
    method: str = option("hireps-faithful", "HiREPS configuration")

    def plan(self) -> tuple[list[MethodConfig], list[RunSettings]]:
        twice = sorted({n for n in self.sizes if self.sizes.count(n) > 1})
        if twice:
            raise ValueError(f"--sizes: {twice[0]} given twice")
        runs = fig2_experiment(self.sizes, self.keep_samples, self.total_samples, self.method, self.init_std)
        methods, settings = [m for m, _ in runs], [s for _, s in runs]
        _check_runs(methods, settings)
        return methods, settings


@dataclass(frozen=True)
class Fig5Config:
    """``hireps reproduce fig5``: the option trajectories of one trial."""

    seed: int = option(0, _SEED)
    trials: int = option(1, "independent trials", positive_int)
    init_std: float = option(500.0, "initial std of every DMP weight")
    samples_per_iteration: int = option(200, "new samples per iteration", positive_int)
    total_samples: int = option(20000, "budget of new samples", positive_int)
    keep_samples: int = option(0, "samples reused with IS", _non_negative_int)
    method: str = option("versatile", "configuration (the paper's: hireps-faithful)")

    def plan(self) -> tuple[list[MethodConfig], list[RunSettings]]:
        settings = RunSettings(
            self.samples_per_iteration, self.total_samples, self.keep_samples, self.init_std
        )
        methods = [get_config(self.method)]
        _check_runs(methods, [settings])
        return methods, [settings]


@dataclass(frozen=True)
class DegenerationConfig:
    """``hireps reproduce degeneration``: remove a via point after learning; select, then recover."""

    seed: int = option(0, _SEED)
    trials: int = option(10, "trials per method", positive_int)
    init_std: float = option(500.0, "initial std of every DMP weight")
    samples_per_iteration: int = option(30, "new samples per iteration", positive_int)
    total_samples: int = option(6200, "learning budget", positive_int)
    recover_samples: int = option(6200, "budget on the changed task", positive_int)
    keep_samples: int = option(200, "samples reused with IS", int)
    blocked: str = option(
        "used",
        "side whose via point at 0.25 s is removed: the side of each method's selected solution ('used') or "
        "a fixed side",
        choices=("used", "+", "-"),
    )
    methods: str = option(",".join(DEGENERATION_METHODS), "comma-separated method configurations")

    def plan(self) -> tuple[list[MethodConfig], DegenerationSettings]:
        methods = [get_config(name) for name in method_names(self.methods, CONFIGS)]
        settings = DegenerationSettings(
            self.samples_per_iteration,
            self.total_samples,
            self.recover_samples,
            self.keep_samples,
            self.init_std,
            self.blocked,  # type: ignore[arg-type]
        )
        check_methods(
            methods, ViaPoint(init_std=settings.init_std), self.samples_per_iteration, self.keep_samples
        )
        return methods, settings


_CONTEXTUAL = ContextualSettings()


@dataclass(frozen=True)
class ContextualConfig:
    """``hireps reproduce contextual``: the best mode switches with the context."""

    seed: int = option(0, _SEED)
    trials: int = option(10, "trials per method", positive_int)
    samples_per_iteration: int = option(
        _CONTEXTUAL.samples_per_iteration, "episodes per iteration", positive_int
    )
    total_samples: int = option(_CONTEXTUAL.total_samples, "budget of episodes", positive_int)
    keep_samples: int = option(_CONTEXTUAL.keep_samples, "samples reused with IS", int)
    shift: float = option(_CONTEXTUAL.shift, "via-point shift per context")
    grid: int = option(_CONTEXTUAL.grid, "evaluation contexts", positive_int)
    methods: list[str] = option(
        ",".join(CONTEXTUAL_CONFIGS),
        f"comma-separated, among {', '.join(CONTEXTUAL_CONFIGS)} (default: all, in this order)",
        method_list(CONTEXTUAL_CONFIGS),
    )

    def plan(self) -> tuple[list[MethodConfig], ContextualSettings]:
        names = (
            self.methods if isinstance(self.methods, list) else method_names(self.methods, CONTEXTUAL_CONFIGS)
        )
        methods = [CONTEXTUAL_CONFIGS[n] for n in method_names(",".join(names), CONTEXTUAL_CONFIGS)]
        settings = ContextualSettings(
            self.samples_per_iteration, self.total_samples, self.keep_samples, self.shift, self.grid
        )
        check_methods(methods, settings.task(), settings.samples_per_iteration, settings.keep_samples)
        return methods, settings


# ---------------------------------------------------------------------------------------------- tetherball


@dataclass(frozen=True)
class TetherballConfig:
    """``hireps tetherball``, ``reproduce fig8`` and ``reproduce fig9`` (their defaults in `COMMANDS`)."""

    seed: int = option(0, "root seed")
    trials: int = option(1, "trials per method")
    iterations: int = option(60, "updates per trial")
    samples_per_iteration: int = option(50, "new episodes per update")
    keep_samples: int = option(400, "episodes reused with IS")
    options: int = option(30, "initial HiREPS options")
    min_options: int = option(5, "fewest HiREPS options")
    epsilon: float = option(1.0, "KL bound ε")
    cov_shrinkage: float = option(
        0.0,
        "pseudo-samples of the previous covariance in each weighted-ML fit, 0 = the paper's plain weighted "
        "ML",
    )
    max_entropy_loss: float | None = option(
        None,
        "bound each option fit's entropy loss to this many nats per dimension and update (not in the paper; "
        "default: no bound)",
    )
    reward_noise: float = option(0.0, "std of the reward noise")
    methods: str = option("versatile", "comma-separated: hireps, reps, versatile")

    def plan(self) -> tuple[list[MethodConfig], TetherballSettings]:
        names = method_names(self.methods, TETHERBALL_CONFIGS)
        settings = TetherballSettings(
            iterations=self.iterations,
            samples_per_iteration=self.samples_per_iteration,
            keep_samples=self.keep_samples,
            reward_noise=self.reward_noise,
        )
        for flag, value in (
            ("--trials", self.trials),
            ("--options", self.options),
            ("--min-options", self.min_options),
        ):
            _at_least(flag, value, 1)
        _positive("--epsilon", self.epsilon)
        if not (math.isfinite(self.cov_shrinkage) and self.cov_shrinkage >= 0):
            raise ValueError(f"--cov-shrinkage must be >= 0, got {self.cov_shrinkage}")
        if self.max_entropy_loss is not None:
            _positive("--max-entropy-loss", self.max_entropy_loss)
        methods = []
        for name in names:
            config = TETHERBALL_CONFIGS[name]
            if config.kind != "versatile":  # the versatile optimiser has its own defaults
                config = config.with_params(epsilon=self.epsilon)
                if self.cov_shrinkage:
                    config = config.with_params(cov_shrinkage=self.cov_shrinkage)
                if self.max_entropy_loss is not None:
                    config = config.with_params(max_entropy_loss=self.max_entropy_loss)
                if config.kind == "hireps":
                    config = config.with_params(
                        n_options=self.options, min_options=min(self.min_options, self.options)
                    )
            methods.append(config)
        return methods, settings


@dataclass(frozen=True)
class TetherballDegenerationConfig:
    """``hireps reproduce tetherball-degeneration``: block the side a learned policy winds."""

    learned: Path | None = option(None, "output directory of hireps reproduce fig8 (required)", metavar="DIR")
    iterations: int = option(40, "most recovery updates")
    samples_per_iteration: int = option(50, "new episodes per update")
    eval_every: int = option(5, "updates between evaluations")

    def plan(self, out: Path) -> Path:
        """The absolute ``--learned`` directory, checked against ``out``."""
        if self.learned is None:
            raise ValueError("--learned DIR is required: the output directory of hireps reproduce fig8")
        learned = Path(os.path.abspath(self.learned))
        if learned == out:
            raise ValueError(f"--out {out} is the --learned directory: give another --out")
        if not [p for p in (learned / "trials").glob("*.npz") if not p.name.endswith(".ckpt.npz")]:
            raise ValueError(
                f"{self.learned}/trials holds no saved optimisers (run hireps reproduce fig8 first)"
            )
        _at_least("--iterations", self.iterations, 1)
        _at_least("--samples-per-iteration", self.samples_per_iteration, 2)
        _at_least("--eval-every", self.eval_every, 1)
        return learned


# ---------------------------------------------------------------------------------------------- the table


@dataclass(frozen=True)
class Command:
    """One command: its name, config class, default ``--out``, help texts and changed field defaults."""

    name: str
    config: type
    out: str
    help: str
    description: str
    defaults: dict[str, Any] = field(default_factory=dict)
    flags: tuple[str, ...] = FREE_FLAGS
    flag_help: dict[str, str] = field(default_factory=dict)


_TETHERBALL_FLAGS = {
    "workers": "run trials in N processes, each simulating on one thread (default: one by one in this "
    "process, each simulation batch on every core). Results do not depend on it",
    "quiet": "no progress lines",
}
_FIG9 = {"trials": 5, "iterations": 100, "samples_per_iteration": 15, "keep_samples": 120, "options": 15}

COMMANDS: dict[str, Command] = {
    c.name: c
    for c in [
        Command(
            "viapoint",
            ViaPointConfig,
            "results/viapoint",
            "HiREPS vs REPS vs CMA-ES on the via-point task (the main job, < 1 min)",
            "Run the versatile optimiser, REPS and CMA-ES on the via-point task for a few independent trials "
            "and print, per method, the final sampling-average reward and, for each of the four modes, the "
            "best option mean's reward, its gap to the mode's exact optimum and in how many trials it came "
            "within 2.0. Writes DIR/curves.csv, DIR/summary.json, DIR/config.json and DIR/curves.png. "
            "Methods: " + "; ".join(f"{c.name}: {c.description}" for c in CONFIGS.values()),
        ),
        Command(
            "tetherball",
            TetherballConfig,
            "results/tetherball",
            "learn robot tetherball (MuJoCo WAM) with the versatile optimiser (about a minute)",
            "Learn the 29 meta-parameters of the two chained hitting DMPs with the versatile optimiser "
            "(--methods hireps: the paper's HiREPS, 30 options, reusing the last 400), 50 episodes per "
            "iteration; prints per iteration the reward, the winding episodes and their directions, at the "
            "end a table (trials whose options wind, in both directions, best speeds) and writes CSV, JSON, "
            "the learning curves, a top view with the best left and right option's ball paths and their "
            "swings.",
            flag_help=_TETHERBALL_FLAGS,
        ),
        Command(
            "reproduce fig3",
            Fig3Config,
            "results/fig3",
            "entropy bounds κ against REPS",
            "Fig 3: HiREPS with several entropy bounds κ (κ × current responsibility entropy; 'none' = no "
            "bound) against REPS; 200 samples per iteration, no importance sampling; learning curves: median "
            "over trials and 25–75% band.",
        ),
        Command(
            "reproduce fig2",
            Fig2Config,
            "results/fig2",
            "samples per iteration, with and without importance sampling",
            "Fig 2: HiREPS with N new samples per iteration, each with reuse of the last KEEP samples by "
            "importance sampling and without reuse, until the sample budget is spent.",
        ),
        Command(
            "reproduce fig5",
            Fig5Config,
            "results/fig5",
            "option trajectories of one trial",
            "Fig 5: the mean trajectories of the options of one HiREPS trial against the via points, "
            "coloured by mode, with each mode's exact optimal trajectory dashed.",
        ),
        Command(
            "reproduce degeneration",
            DegenerationConfig,
            "results/degeneration",
            "remove a via point after learning: select among options, then recover",
            "Learn as hireps viapoint does, remove the via point at 0.25 s on one side, evaluate the learned "
            "policy on the changed task without learning (HiREPS: best option mean, each evaluated once), "
            "then learn on and count the samples to get within 2.0 of the new optimum.",
        ),
        Command(
            "reproduce contextual",
            ContextualConfig,
            "results/contextual",
            "the contextual versatile optimiser vs contextual HiREPS and REPS where the best mode switches "
            "with the context",
            "Learn ContextualViaPoint with the contextual versatile optimiser, contextual HiREPS and "
            "contextual REPS and compare the greedy policies' expected reward over the contexts with the "
            "exact per-context optimum.",
        ),
        Command(
            "reproduce fig8",
            TetherballConfig,
            "results/fig8",
            "tetherball: the versatile optimiser against REPS (--methods hireps,reps: the paper's)",
            "Fig 8: the versatile optimiser (--methods hireps,reps: the paper's HiREPS from 30 options, "
            "deleting down to no fewer than 5, reusing the last 400) against REPS, 50 new episodes per "
            "iteration, 200 iterations; learning curves (median over trials, 25–75% band) and, per trial, "
            "which directions its options wind.",
            {"trials": 5, "iterations": 200, "methods": "versatile,reps"},
            flag_help=_TETHERBALL_FLAGS,
        ),
        Command(
            "reproduce tetherball-degeneration",
            TetherballDegenerationConfig,
            "results/tetherball-degeneration",
            "block the side a learned tetherball policy winds: select another option, or re-learn",
            "From the optimisers saved by hireps reproduce fig8 (--learned DIR): block the side each trial's "
            "best option winds, evaluate the option means on the changed scene without learning (HiREPS "
            "picks its best option), then learn on until an option winds again.",
            flags=("out", "quiet", "resume", "overwrite"),
            flag_help={
                "resume": "continue the interrupted run in DIR, keeping its finished trials (its settings "
                "come from DIR/config.json; only --quiet may be given besides)"
            },
        ),
        Command(
            "reproduce fig9",
            TetherballConfig,
            "results/fig9",
            "tetherball, the real-robot protocol: 15 episodes per iteration, noisy reward",
            "Fig 9 in simulation with the versatile optimiser (--methods hireps: the paper's HiREPS with 15 "
            f"options), 15 episodes per iteration, reward noise of std {FIG9_NOISE} m/s (a Kinect-like "
            "speed estimate).",
            {**_FIG9, "reward_noise": FIG9_NOISE},
            flag_help=_TETHERBALL_FLAGS,
        ),
    ]
}
"""Every command that writes a results directory, in the order of ``hireps --help``."""
