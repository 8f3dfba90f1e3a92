"""Command line: ``hireps viapoint`` (the main job), ``hireps tetherball``, ``hireps reproduce FIGURE`` and
``hireps plot``.

Tetherball commands (``tetherball``, ``reproduce fig8|fig9|tetherball-degeneration``) are described in
`hireps.experiments.tetherball`; ``reproduce degeneration|contextual`` in their modules. What follows holds
for the via-point commands.

Every command writes into ``--out DIR``: ``curves.csv`` (one row per method, trial and iteration),
``summary.json`` (per method: final sampling-average reward and, per mode, the exact optimum, the best
option's reward and the fraction of trials that found the mode), ``config.json`` (the settings) and PNG
figures.

Runs are resumable: every trial checkpoints itself after each iteration in ``DIR/checkpoints/`` (and appends
its learning-curve row to ``DIR/checkpoints/{method}-{trial}.csv``); ``config.json`` is written when the run
starts, and ``--resume DIR`` rebuilds the run from it and continues every trial from its checkpoint. The
final files are bit-identical to those of an uninterrupted run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .experiments import (
    CONFIGS,
    RunSettings,
    TrialResult,
    curves_from_results,
    get_config,
    read_curves,
    run_trials,
    summarise,
    tetherball_degeneration,
)
from .experiments import contextual as contextual_experiment
from .experiments import degeneration as degeneration_experiment
from .experiments import tetherball as tetherball_experiment
from .experiments.executors import add_executor_arguments, executor_from_args, positive_int
from .experiments.figures import fig2_experiment, fig3_experiment, kappa_label
from .experiments.methods import MethodConfig
from .experiments.results import format_table, write_curves, write_json
from .tasks.viapoint import ViaPoint

__all__ = ["main"]

_DEFAULT_METHODS = ("versatile", "reps", "cmaes")


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _kappa(text: str) -> float | None:
    return None if text.lower() in ("none", "inf") else float(text)


def _common(p: argparse.ArgumentParser, out: str, trials: int) -> None:
    p.add_argument("--out", type=Path, default=Path(out), help=f"output directory (default: {out})")
    p.add_argument(
        "--seed", type=int, default=0, help="root seed of SeedSequence(seed).spawn(trials) (default: 0)"
    )
    p.add_argument(
        "--trials",
        type=positive_int,
        default=trials,
        help=f"independent trials per method (default: {trials})",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="worker processes (default: every core); 1 runs in this process. Results do not depend on it",
    )
    p.add_argument(
        "--init-std", type=float, default=500.0, help="initial std of every DMP weight (default: 500)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_executor_arguments(p)
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="DIR",
        help="continue the interrupted run in DIR (its settings come from DIR/config.json; "
        "only --workers, --quiet, --executor and --address may be given besides)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hireps",
        description="HiREPS (Daniel, Neumann & Peters, IROS 2012): via-point and tetherball experiments and "
        "figures.",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"hireps {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    vp = sub.add_parser(
        "viapoint",
        help="HiREPS vs REPS vs CMA-ES on the via-point task (the main job, < 1 min)",
        description=(
            "Run HiREPS, REPS and CMA-ES on the via-point task for a few independent trials and print, "
            "per method, the final sampling-average reward and, for each of the four modes, the best option "
            "mean's reward, its gap to the mode's exact optimum and in how many trials it came within 2.0. "
            "Writes DIR/curves.csv, DIR/summary.json, DIR/config.json and DIR/curves.png. Methods: "
            + "; ".join(f"{c.name}: {c.description}" for c in CONFIGS.values())
        ),
    )
    _common(vp, "results/viapoint", 10)
    vp.add_argument(
        "--samples-per-iteration",
        type=positive_int,
        default=30,
        help="new samples N per iteration (default: 30)",
    )
    vp.add_argument(
        "--total-samples", type=positive_int, default=6200, help="budget of new samples (default: 6200)"
    )
    vp.add_argument(
        "--keep-samples",
        type=_non_negative_int,
        default=200,
        help="last samples reused with importance weights by HiREPS and REPS; 0 = none (default: 200)",
    )
    vp.add_argument(
        "--methods",
        default=",".join(_DEFAULT_METHODS),
        help=f"comma-separated configurations among {', '.join(CONFIGS)} "
        f"(default: {','.join(_DEFAULT_METHODS)})",
    )
    vp.add_argument(
        "--faithful",
        action="store_true",
        help="also run hireps (improved), hireps-faithful and reps-faithful",
    )

    tetherball_experiment.add_arguments(
        sub.add_parser(
            "tetherball",
            help="learn robot tetherball (MuJoCo WAM) with the versatile optimiser (about a minute)",
            description="Learn the 29 meta-parameters of the two chained hitting DMPs with the versatile "
            "optimiser (--methods hireps: the paper's HiREPS, 30 options, reusing the last 400), 50 episodes "
            "per iteration; prints per iteration the "
            "reward, the winding episodes and their directions, at the end a table (trials whose "
            "options wind, in both directions, best speeds) and writes CSV, JSON, the learning curves, "
            "a top view with the best left and right option's ball paths and their swings.",
        ),
        "results/tetherball",
        trials=1,
        iterations=60,
        methods="versatile",
    )

    rep = sub.add_parser(
        "reproduce",
        help="the paper's figures and the versatility experiments (long: minutes)",
        description="Reproduce Fig 2, 3, 5 (via-point), 8, 9 (tetherball) of the paper, or run the "
        "degeneration and contextual experiments.",
    )
    figs = rep.add_subparsers(dest="figure", required=True, metavar="FIGURE")

    f3 = figs.add_parser(
        "fig3",
        help="entropy bounds κ against REPS",
        description="Fig 3: HiREPS with several entropy bounds κ (κ × current responsibility entropy; "
        "'none' = no bound) against REPS; 200 samples per iteration, no importance sampling; "
        "learning curves mean ± std.",
    )
    _common(f3, "results/fig3", 20)
    f3.add_argument("--samples-per-iteration", type=positive_int, default=200, help="(default: 200)")
    f3.add_argument("--iterations", type=positive_int, default=100, help="updates per trial (default: 100)")
    f3.add_argument(
        "--kappas",
        type=_kappa,
        nargs="+",
        default=[None, 0.5, 0.9, 1.0],
        help="κ values, 'none' for no bound (default: none 0.5 0.9 1.0)",
    )
    f3.add_argument(
        "--method", default="hireps-faithful", help="HiREPS configuration (default: hireps-faithful)"
    )
    f3.add_argument("--baseline", default="reps-faithful", help="REPS configuration (default: reps-faithful)")
    f3.add_argument(
        "--extra",
        default="versatile",
        help="comma-separated configurations run beside the κ sweep ('' for none; default: versatile)",
    )

    f2 = figs.add_parser(
        "fig2",
        help="samples per iteration, with and without importance sampling",
        description="Fig 2: HiREPS with N new samples per iteration, each with reuse of the last KEEP "
        "samples by importance sampling and without reuse, until the sample budget is spent.",
    )
    _common(f2, "results/fig2", 10)
    f2.add_argument(
        "--sizes",
        type=positive_int,
        nargs="+",
        default=[30, 50, 100, 200],
        help="values of N (default: 30 50 100 200)",
    )
    f2.add_argument("--total-samples", type=positive_int, default=6200, help="(default: 6200)")
    f2.add_argument(
        "--keep-samples", type=positive_int, default=200, help="samples reused with IS (default: 200)"
    )
    f2.add_argument(
        "--method", default="hireps-faithful", help="HiREPS configuration (default: hireps-faithful)"
    )

    f5 = figs.add_parser(
        "fig5",
        help="option trajectories of one trial",
        description="Fig 5: the mean trajectories of the options of one HiREPS trial against the via points, "
        "coloured by mode, with each mode's exact optimal trajectory dashed.",
    )
    _common(f5, "results/fig5", 1)
    f5.add_argument("--samples-per-iteration", type=positive_int, default=200, help="(default: 200)")
    f5.add_argument("--total-samples", type=positive_int, default=20000, help="(default: 20000)")
    f5.add_argument("--keep-samples", type=_non_negative_int, default=0, help="(default: 0)")
    f5.add_argument(
        "--method",
        default="versatile",
        help="configuration (default: versatile; the paper's: hireps-faithful)",
    )

    degeneration_experiment.add_arguments(
        figs.add_parser(
            "degeneration",
            help="remove a via point after learning: select among options, then recover",
            description="Learn as hireps viapoint does, remove the via point at 0.25 s on one side, evaluate "
            "the learned policy on the changed task without learning (HiREPS: best option mean, each "
            "evaluated once), then learn on and count the samples to get within 2.0 of the new optimum.",
        )
    )
    contextual_experiment.add_arguments(
        figs.add_parser(
            "contextual",
            help="contextual HiREPS vs contextual REPS where the best mode switches with the context",
            description="Learn ContextualViaPoint with contextual HiREPS and REPS and compare the greedy "
            "policies' expected reward over the contexts with the exact per-context optimum.",
        )
    )

    tetherball_experiment.add_arguments(
        figs.add_parser(
            "fig8",
            help="tetherball: the versatile optimiser against REPS (--methods hireps,reps: the paper's)",
            description="Fig 8: the versatile optimiser (--methods hireps,reps: the paper's HiREPS from 30 "
            "options, deleting down to no fewer than 5, reusing the last 400) against REPS, 50 new "
            "episodes per iteration, 200 iterations; learning curves mean ± std and, per trial, which "
            "directions its options wind.",
        ),
        "results/fig8",
        trials=5,
        iterations=200,
        methods="versatile,reps",
    )
    tetherball_degeneration.add_arguments(
        figs.add_parser(
            "tetherball-degeneration",
            help="block the side a learned tetherball policy winds: select another option, or re-learn",
            description="From the optimisers saved by hireps reproduce fig8 (--learned DIR): block the side "
            "each trial's best option winds, evaluate the option means on the changed scene without "
            "learning (HiREPS picks its best option), then learn on until an option winds again.",
        )
    )
    tetherball_experiment.add_arguments(
        figs.add_parser(
            "fig9",
            help="tetherball, the real-robot protocol: 15 episodes per iteration, noisy reward",
            description="Fig 9 in simulation with the versatile optimiser (--methods hireps: the paper's "
            "HiREPS with 15 options), 15 episodes per iteration, reward noise of std "
            f"{tetherball_experiment.FIG9_NOISE} m/s (a Kinect-like speed estimate).",
        ),
        "results/fig9",
        trials=5,
        iterations=100,
        samples=15,
        keep=120,
        options=15,
        noise=tetherball_experiment.FIG9_NOISE,
        methods="versatile",
    )

    pl = sub.add_parser(
        "plot",
        help="redraw DIR/curves.png from DIR/curves.csv",
        description="Redraw the learning curves of a results directory.",
    )
    pl.add_argument("dir", type=Path, help="directory holding curves.csv")
    pl.add_argument("--init-std", type=float, default=500.0, help=argparse.SUPPRESS)
    return parser


def _write(
    out: Path, results: Sequence[TrialResult], task: ViaPoint, config: dict[str, Any], title: str
) -> dict[str, Any]:
    from .experiments.plotting import plot_curves

    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(results, task)
    write_curves(out / "curves.csv", results)
    write_json(out / "summary.json", summary)
    _write_config(out, config)
    optima = {m: o.reward for m, o in task.mode_optima().items()}
    plot_curves(curves_from_results(results), optima, out / "curves.png", title)
    return summary


def _seconds(results: Sequence[TrialResult]) -> dict[str, float]:
    seconds: dict[str, float] = {}
    for r in results:
        seconds[r.method] = seconds.get(r.method, 0.0) + r.seconds
    return seconds


def _run(
    args: argparse.Namespace,
    config: dict[str, Any],
    methods: Sequence[MethodConfig],
    settings: RunSettings | Sequence[RunSettings],
) -> list[TrialResult]:
    """Start (or resume) the run in ``args.out`` and run every trial, checkpointing each iteration."""
    with executor_from_args(args) as executor:
        checkpoints = _start(args, config)
        return run_trials(
            methods,
            settings,
            args.trials,
            args.seed,
            args.workers,
            executor=executor,
            progress=not args.quiet,
            checkpoint_dir=checkpoints,
        )


def _viapoint(args: argparse.Namespace) -> None:
    names = [n for n in args.methods.split(",") if n]
    if args.faithful:
        names += [n for n in ("hireps", "hireps-faithful", "reps-faithful") if n not in names]
    methods = [get_config(n) for n in names]
    settings = RunSettings(args.samples_per_iteration, args.total_samples, args.keep_samples, args.init_std)
    config = {
        "command": "viapoint",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "methods": names,
    }
    start = time.perf_counter()
    results = _run(args, config, methods, settings)
    wall = time.perf_counter() - start
    summary = _write(args.out, results, settings.task(), config, "via-point task")
    used = settings.iterations * settings.samples_per_iteration
    print(
        f"via-point task: {args.trials} trials, {settings.iterations} iterations of N = "
        f"{settings.samples_per_iteration} ({used} samples), reuse of the last {settings.keep_samples}"
    )
    print(format_table(summary, args.trials, _seconds(results)))
    print("'found': an option mean within 2.0 of the mode's exact optimum; time: CPU s summed over trials.")
    print(f"{wall:.1f} s wall clock; results in {args.out}/")


def _fig3(args: argparse.Namespace) -> None:
    extra = [n for n in args.extra.split(",") if n]
    methods = fig3_experiment(args.kappas, args.method, args.baseline, extra)
    total = args.iterations * args.samples_per_iteration
    settings = RunSettings(args.samples_per_iteration, total, 0, args.init_std)
    config = {
        "command": "reproduce fig3",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "kappas": [kappa_label(k) for k in args.kappas],
        "method": args.method,
        "baseline": args.baseline,
        "extra": extra,
    }
    results = _run(args, config, methods, settings)
    summary = _write(args.out, results, settings.task(), config, "Fig 3: entropy bound κ, N = 200, no IS")
    print(format_table(summary, args.trials, _seconds(results)))
    print(f"results in {args.out}/")


def _fig2(args: argparse.Namespace) -> None:
    runs = fig2_experiment(args.sizes, args.keep_samples, args.total_samples, args.method, args.init_std)
    methods, settings = [m for m, _ in runs], [s for _, s in runs]
    config = {
        "command": "reproduce fig2",
        "seed": args.seed,
        "trials": args.trials,
        "sizes": args.sizes,
        "keep_samples": args.keep_samples,
        "total_samples": args.total_samples,
        "method": args.method,
        "init_std": args.init_std,
    }
    results = _run(args, config, methods, settings)
    summary = _write(args.out, results, settings[0].task(), config, "Fig 2: samples per iteration, ± IS")
    print(format_table(summary, args.trials, _seconds(results)))
    print(f"results in {args.out}/")


def _fig5(args: argparse.Namespace) -> None:
    from .experiments.plotting import plot_trajectories

    settings = RunSettings(args.samples_per_iteration, args.total_samples, args.keep_samples, args.init_std)
    method: MethodConfig = get_config(args.method)
    task = settings.task()
    config = {
        "command": "reproduce fig5",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "method": args.method,
    }
    results = _run(args, config, [method], settings)
    summary = _write(args.out, results, task, config, "Fig 5 run")
    for r in results:
        path = args.out / f"trajectories_trial{r.trial}.png"
        plot_trajectories(task, r.final_means, r.final_priors, path, f"{method.name}, trial {r.trial}")
        modes = ", ".join(
            f"{m} (reward {task.evaluate(w)[0]:.1f}, prior {p:.2f})"
            for m, w, p in zip(task.mode_of(r.final_means), r.final_means, r.final_priors, strict=True)
        )
        print(f"trial {r.trial}: options {modes} -> {path}")
    print(format_table(summary, args.trials))


_PLOTTABLE = ("viapoint", "reproduce fig2", "reproduce fig3", "reproduce fig5")


def _plot(args: argparse.Namespace) -> None:
    from .experiments.plotting import plot_curves

    config_path = args.dir / "config.json"
    if config_path.is_file():
        command = json.loads(config_path.read_text()).get("command")
        if command not in _PLOTTABLE:
            raise ValueError(
                f"{args.dir} holds a `hireps {command}` run: `hireps plot` redraws the via-point curves of "
                f"{', '.join(f'`hireps {c}`' for c in _PLOTTABLE)}; that run wrote its own figures"
            )
    task = ViaPoint(init_std=args.init_std)
    optima = {m: o.reward for m, o in task.mode_optima().items()}
    plot_curves(read_curves(args.dir / "curves.csv"), optima, args.dir / "curves.png", str(args.dir))
    print(f"wrote {args.dir / 'curves.png'}")


# Arguments that do not change any result: they may differ between a run and its resumption.
_FREE_ARGS = ("command", "figure", "out", "resume", "workers", "quiet", "executor", "address")


def _json(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _run_args(args: argparse.Namespace) -> dict[str, Any]:
    """The arguments that define a run's results, JSON-normalised (stored in config.json)."""
    return {k: _json(v) for k, v in sorted(vars(args).items()) if k not in _FREE_ARGS}


def _write_config(out: Path, config: dict[str, Any]) -> None:
    """Write ``out/config.json`` atomically: a run killed at any moment leaves a readable one to resume."""
    tmp = out / "config.json.tmp"
    write_json(tmp, config)
    os.replace(tmp, out / "config.json")


def _start(args: argparse.Namespace, config: dict[str, Any]) -> Path:
    """Write ``OUT/config.json`` now (not at the end) and return the checkpoint directory.

    A fresh run (no ``--resume``) first removes the checkpoints a previous run may have left in OUT.
    """
    config["args"] = _run_args(args)
    _write_config(args.out, config)
    checkpoints = args.out / "checkpoints"
    if args.resume is None and checkpoints.is_dir():
        for path in checkpoints.iterdir():
            if path.suffix in (".npz", ".csv", ".tmp") and path.is_file():
                path.unlink()
    return checkpoints


def _explicit_args(argv: Sequence[str]) -> dict[str, Any]:
    """The options actually given on the command line (parsed again with every default suppressed)."""
    parser = _parser()
    stack = [parser]
    while stack:
        p = stack.pop()
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
            elif action.dest != "help":
                action.default = argparse.SUPPRESS
    return vars(parser.parse_args(argv))


def _apply_resume(args: argparse.Namespace, argv: Sequence[str]) -> None:
    """Replace ``args`` by the settings of the run in ``args.resume`` (its config.json); ValueError if
    there is none, it was another command, or an explicit flag contradicts it."""
    directory: Path = args.resume
    path = directory / "config.json"
    try:
        config = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"--resume {directory}: no {path} (not a hireps results directory)") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"--resume {directory}: cannot read {path} ({exc})") from exc
    command = args.command if args.command in ("viapoint", "tetherball") else f"reproduce {args.figure}"
    if not isinstance(config, dict) or not isinstance(config.get("args"), dict):
        raise ValueError(f"--resume {directory}: {path} holds no run arguments (written by an older hireps?)")
    if config.get("command") != command:
        raise ValueError(f"--resume {directory}: that run was {config.get('command')!r}, not {command!r}")
    saved: dict[str, Any] = config["args"]
    explicit = _explicit_args(argv)
    if "out" in explicit and Path(explicit["out"]).resolve() != directory.resolve():
        raise ValueError(f"--resume {directory} writes into {directory}; --out {explicit['out']} conflicts")
    for key, value in explicit.items():
        if key in _FREE_ARGS:
            continue
        if key not in saved or _json(value) != saved[key]:
            flag = "--" + key.replace("_", "-")
            raise ValueError(
                f"--resume {directory}: {flag} {_json(value)!r} conflicts with the run's {saved.get(key)!r}"
            )
    current = _run_args(args)
    if set(saved) != set(current):
        raise ValueError(f"--resume {directory}: {path} does not match the options of {command}")
    for key, value in saved.items():
        setattr(args, key, value)
    args.out = directory


def _check_writable(out: Path) -> None:
    """Create the output directory and prove it writable, or raise OSError."""
    out.mkdir(parents=True, exist_ok=True)
    probe = out / ".hireps-write-test"
    probe.write_text("")
    probe.unlink()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hireps`` console script; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parser().parse_args(argv)
    try:
        if args.command != "plot" and getattr(args, "resume", None) is not None:
            _apply_resume(args, argv)
        if args.command != "plot":
            _check_writable(args.out)  # before minutes of work, not after
        if args.command == "viapoint":
            _viapoint(args)
        elif args.command == "tetherball":
            tetherball_experiment.run_command(args, "tetherball", _run_args(args))
        elif args.command == "reproduce" and args.figure == "tetherball-degeneration":
            tetherball_degeneration.run_from_args(args)
        elif args.command == "reproduce" and args.figure in ("fig8", "fig9"):
            tetherball_experiment.run_command(args, f"reproduce {args.figure}", _run_args(args))
        elif args.command == "reproduce" and args.figure in ("degeneration", "contextual"):
            module = degeneration_experiment if args.figure == "degeneration" else contextual_experiment
            module.run_from_args(args, _run_args(args))
        elif args.command == "plot":
            _plot(args)
        else:
            {"fig3": _fig3, "fig2": _fig2, "fig5": _fig5}[args.figure](args)
    except (ValueError, OSError) as error:
        print(f"hireps: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
