"""Command line: ``hireps viapoint`` (the main job), ``hireps tetherball``, ``hireps reproduce FIGURE`` and
``hireps plot``.

Tetherball commands (``tetherball``, ``reproduce fig8|fig9|tetherball-degeneration``) are described in
`hireps.experiments.tetherball`; ``reproduce degeneration|contextual`` in their modules. What follows holds
for the via-point commands.

Every command writes into ``--out DIR``: ``curves.csv`` (one row per method, trial and iteration),
``summary.json`` (per method: final sampling-average reward and, per mode, the exact optimum, the best
option's reward and the fraction of trials that found the mode), ``config.json`` (the settings) and PNG
figures (`hireps.experiments.plotting`: medians with 25–75% bands, every method in every panel).
``hireps plot DIR`` redraws the figures of any command's results directory from its files, as PNG and PDF
(``--formats``), and says which figures it cannot redraw and why.

Runs are resumable: every trial appends its learning-curve row to ``DIR/checkpoints/{method}-{trial}.csv``
after each iteration and checkpoints itself in ``DIR/checkpoints/`` every few seconds, at its end and when
interrupted; ``config.json`` is written when the run starts, and ``--resume DIR`` rebuilds the run from it
and continues every trial from its checkpoint. The final files are bit-identical to those of an
uninterrupted run.

Every command that writes a results directory (all but ``plot``) follows one policy:

* every flag is checked before anything touches the disk (a usage error: exit status 2, one line);
* an ``--out DIR`` that already holds a run (a ``config.json``, results, checkpoints or stored trials) is
  refused with exit status 2 unless ``--resume DIR`` continues it or ``--overwrite`` replaces it (the old
  run's files are removed first; files hireps does not write are left alone);
* ``--out`` is made absolute before it reaches any worker;
* Ctrl-C stops the run within a second or two (running trials checkpoint first), prints
  ``interrupted — continue with: hireps … --resume DIR`` and exits with status 130.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Callable, Sequence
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
from .experiments.executors import (
    add_executor_arguments,
    add_resume_argument,
    executor_from_args,
    method_names,
    positive_int,
)
from .experiments.figures import fig2_experiment, fig3_experiment, kappa_label
from .experiments.methods import MethodConfig, check_methods
from .experiments.results import TABLE_NOTE, Curves, format_table, write_curves, write_json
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


def _add_overwrite(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run that --out DIR already holds (its files are removed first); without it, "
        "such a DIR is refused: continue its run with --resume DIR instead",
    )
    return p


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
    add_resume_argument(p)
    _add_overwrite(p)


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

    tb = sub.add_parser(
        "tetherball",
        help="learn robot tetherball (MuJoCo WAM) with the versatile optimiser (about a minute)",
        description="Learn the 29 meta-parameters of the two chained hitting DMPs with the versatile "
        "optimiser (--methods hireps: the paper's HiREPS, 30 options, reusing the last 400), 50 episodes "
        "per iteration; prints per iteration the "
        "reward, the winding episodes and their directions, at the end a table (trials whose "
        "options wind, in both directions, best speeds) and writes CSV, JSON, the learning curves, "
        "a top view with the best left and right option's ball paths and their swings.",
    )
    tetherball_experiment.add_arguments(
        tb, "results/tetherball", trials=1, iterations=60, methods="versatile"
    )
    _add_overwrite(tb)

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
        "learning curves: median over trials and 25–75% band.",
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
    _add_overwrite(figs.choices["degeneration"])
    contextual_experiment.add_arguments(
        figs.add_parser(
            "contextual",
            help="the contextual versatile optimiser vs contextual HiREPS and REPS where the best mode "
            "switches with the context",
            description="Learn ContextualViaPoint with the contextual versatile optimiser, contextual HiREPS "
            "and contextual REPS and compare the greedy policies' expected reward over the contexts with the "
            "exact per-context optimum.",
        )
    )
    _add_overwrite(figs.choices["contextual"])

    tetherball_experiment.add_arguments(
        figs.add_parser(
            "fig8",
            help="tetherball: the versatile optimiser against REPS (--methods hireps,reps: the paper's)",
            description="Fig 8: the versatile optimiser (--methods hireps,reps: the paper's HiREPS from 30 "
            "options, deleting down to no fewer than 5, reusing the last 400) against REPS, 50 new "
            "episodes per iteration, 200 iterations; learning curves (median over trials, 25–75% band) "
            "and, per trial, which directions its options wind.",
        ),
        "results/fig8",
        trials=5,
        iterations=200,
        methods="versatile,reps",
    )
    _add_overwrite(figs.choices["fig8"])
    tetherball_degeneration.add_arguments(
        figs.add_parser(
            "tetherball-degeneration",
            help="block the side a learned tetherball policy winds: select another option, or re-learn",
            description="From the optimisers saved by hireps reproduce fig8 (--learned DIR): block the side "
            "each trial's best option winds, evaluate the option means on the changed scene without "
            "learning (HiREPS picks its best option), then learn on until an option winds again.",
        )
    )
    _add_overwrite(figs.choices["tetherball-degeneration"])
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
    _add_overwrite(figs.choices["fig9"])

    pl = sub.add_parser(
        "plot",
        help="redraw the figures of a results directory from its files (PNG and PDF)",
        description="Redraw the figures of a results directory from the files its command wrote, as PNG "
        "and PDF (--formats): the learning curves of viapoint, reproduce fig2|fig3|fig5 and of "
        "tetherball, reproduce fig8|fig9 (DIR/curves.csv); reproduce degeneration's figure (curves.csv, "
        "trials.csv) and reproduce contextual's (contexts.csv). Figures that need the saved optimisers "
        "(fig5's option trajectories, the tetherball top view, swings and films) are not redrawn; "
        "reproduce tetherball-degeneration has no curves (its results are a table).",
    )
    pl.add_argument("dir", type=Path, help="a results directory (the --out of a hireps command)")
    pl.add_argument(
        "--formats",
        default="png,pdf",
        help=f"comma-separated file formats among {', '.join(_PLOT_FORMATS)} (default: png,pdf)",
    )
    return parser


def _write(
    out: Path, results: Sequence[TrialResult], task: ViaPoint, config: dict[str, Any]
) -> tuple[dict[str, Any], Curves]:
    """Write the files of a finished via-point run; returns its summary and curves."""
    from .experiments.plotting import plot_curves, viapoint_title

    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(results, task)
    write_curves(out / "curves.csv", results)
    write_json(out / "summary.json", summary)
    _write_config(out, config)
    optima = {m: o.reward for m, o in task.mode_optima().items()}
    curves = curves_from_results(results)
    plot_curves(curves, optima, out / "curves.png", viapoint_title(config))
    return summary, curves


_TIME_NOTE = (
    "trial time: wall-clock seconds of the method's trials, summed over them (with several workers they\n"
    "overlap, so the sums can exceed the run's wall time)."
)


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
    """Start (or resume) the run in ``args.out`` and run every trial, checkpointing as it goes."""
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


Command = Callable[[], None]
"""A command whose flags have all been checked: calling it runs it (and only then writes)."""


def _check_runs(methods: Sequence[MethodConfig], settings: Sequence[RunSettings]) -> None:
    """ValueError unless `run_trials` can run ``methods`` (at least one, distinct names), each building on
    its settings' task (``settings``: one for all methods, or one each)."""
    first = settings[0]
    if not (math.isfinite(first.init_std) and first.init_std > 0):
        raise ValueError(f"--init-std must be a positive number, got {first.init_std}")
    check_methods(methods, first.task(), first.samples_per_iteration, first.keep_samples)
    if len(settings) > 1:
        for m, s in zip(methods, settings, strict=True):
            check_methods([m], s.task(), s.samples_per_iteration, s.keep_samples)


def _viapoint(args: argparse.Namespace) -> Command:
    names = [] if args.faithful and not args.methods.strip() else method_names(args.methods, CONFIGS)
    if args.faithful:
        names += [n for n in ("hireps", "hireps-faithful", "reps-faithful") if n not in names]
    methods = [get_config(n) for n in names]
    settings = RunSettings(args.samples_per_iteration, args.total_samples, args.keep_samples, args.init_std)
    _check_runs(methods, [settings])
    config = {
        "command": "viapoint",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "methods": names,
    }

    def run() -> None:
        start = time.perf_counter()
        results = _run(args, config, methods, settings)
        wall = time.perf_counter() - start
        summary, curves = _write(args.out, results, settings.task(), config)
        used = settings.iterations * settings.samples_per_iteration
        print(
            f"via-point task: {args.trials} trials, {settings.iterations} iterations of N = "
            f"{settings.samples_per_iteration} ({used} samples), reuse of the last {settings.keep_samples}"
        )
        print(format_table(summary, curves, _seconds(results)))
        print(TABLE_NOTE)
        print(_TIME_NOTE)
        print(f"{wall:.1f} s wall clock; results in {args.out}/")

    return run


def _fig3(args: argparse.Namespace) -> Command:
    extra = method_names(args.extra, CONFIGS) if args.extra.strip() else []
    labels = [kappa_label(k) for k in args.kappas]
    twice = sorted({k for k in labels if labels.count(k) > 1})
    if twice:
        raise ValueError(f"--kappas: {twice[0].removeprefix('kappa=')} given twice")
    methods = fig3_experiment(args.kappas, args.method, args.baseline, extra)
    total = args.iterations * args.samples_per_iteration
    settings = RunSettings(args.samples_per_iteration, total, 0, args.init_std)
    _check_runs(methods, [settings])
    config = {
        "command": "reproduce fig3",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "kappas": labels,
        "method": args.method,
        "baseline": args.baseline,
        "extra": extra,
    }

    def run() -> None:
        results = _run(args, config, methods, settings)
        summary, curves = _write(args.out, results, settings.task(), config)
        print(format_table(summary, curves, _seconds(results)))
        print(TABLE_NOTE)
        print(_TIME_NOTE)
        print(f"results in {args.out}/")

    return run


def _fig2(args: argparse.Namespace) -> Command:
    twice = sorted({n for n in args.sizes if args.sizes.count(n) > 1})
    if twice:
        raise ValueError(f"--sizes: {twice[0]} given twice")
    runs = fig2_experiment(args.sizes, args.keep_samples, args.total_samples, args.method, args.init_std)
    methods, settings = [m for m, _ in runs], [s for _, s in runs]
    _check_runs(methods, settings)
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

    def run() -> None:
        results = _run(args, config, methods, settings)
        summary, curves = _write(args.out, results, settings[0].task(), config)
        print(format_table(summary, curves, _seconds(results)))
        print(TABLE_NOTE)
        print(_TIME_NOTE)
        print(f"results in {args.out}/")

    return run


def _fig5(args: argparse.Namespace) -> Command:
    settings = RunSettings(args.samples_per_iteration, args.total_samples, args.keep_samples, args.init_std)
    method: MethodConfig = get_config(args.method)
    _check_runs([method], [settings])
    task = settings.task()
    config = {
        "command": "reproduce fig5",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "method": args.method,
    }

    def run() -> None:
        from .experiments.plotting import plot_trajectories

        results = _run(args, config, [method], settings)
        summary, curves = _write(args.out, results, task, config)
        for r in results:
            path = args.out / f"trajectories_trial{r.trial}.png"
            title = f"hireps reproduce fig5 — {method.name}, trial {r.trial}: the option means at the end"
            plot_trajectories(task, r.final_means, r.final_priors, path, title)
            modes = ", ".join(
                f"{m} (reward {task.evaluate(w)[0]:.1f}, prior {p:.2f})"
                for m, w, p in zip(task.mode_of(r.final_means), r.final_means, r.final_priors, strict=True)
            )
            print(f"trial {r.trial}: options {modes} -> {path}")
        print(format_table(summary, curves))
        print(TABLE_NOTE)

    return run


def _tetherball(args: argparse.Namespace, command: str) -> Command:
    """Check the flags of ``tetherball`` / ``reproduce fig8|fig9`` (`tetherball_experiment.run_command`
    builds the run from them once they hold)."""
    method_names(args.methods, tetherball_experiment.TETHERBALL_CONFIGS)
    tetherball_experiment.TetherballSettings(
        iterations=args.iterations,
        samples_per_iteration=args.samples_per_iteration,
        keep_samples=args.keep_samples,
        reward_noise=args.reward_noise,
    )
    for flag, value, least in (
        ("--trials", args.trials, 1),
        ("--options", args.options, 1),
        ("--min-options", args.min_options, 1),
        ("--workers", 1 if args.workers is None else args.workers, 1),
    ):
        if value < least:
            raise ValueError(f"{flag} must be >= {least}, got {value}")
    if not (math.isfinite(args.epsilon) and args.epsilon > 0):
        raise ValueError(f"--epsilon must be a positive number, got {args.epsilon}")
    if not (math.isfinite(args.cov_shrinkage) and args.cov_shrinkage >= 0):
        raise ValueError(f"--cov-shrinkage must be >= 0, got {args.cov_shrinkage}")
    loss = args.max_entropy_loss
    if loss is not None and not (math.isfinite(loss) and loss > 0):
        raise ValueError(f"--max-entropy-loss must be a positive number, got {loss}")
    run_args = _run_args(args)

    def run() -> None:
        tetherball_experiment.run_command(args, command, run_args)

    return run


def _tetherball_degeneration(args: argparse.Namespace) -> Command:
    if args.learned is None:
        raise ValueError("--learned DIR is required: the output directory of hireps reproduce fig8")
    learned = args.learned = Path(os.path.abspath(args.learned))
    if learned == args.out:
        raise ValueError(f"--out {args.out} is the --learned directory: give another --out")
    saved = [p for p in (learned / "trials").glob("*.npz") if not p.name.endswith(".ckpt.npz")]
    if not saved:
        raise ValueError(f"{args.learned}/trials holds no saved optimisers (run hireps reproduce fig8 first)")
    for flag, value, least in (
        ("--iterations", args.iterations, 1),
        ("--samples-per-iteration", args.samples_per_iteration, 2),
        ("--eval-every", args.eval_every, 1),
    ):
        if value < least:
            raise ValueError(f"{flag} must be >= {least}, got {value}")
    run_args = _run_args(args)
    return lambda: tetherball_degeneration.run_from_args(args, run_args)


def _command(args: argparse.Namespace) -> Command:
    """The command of ``args``, every flag checked (ValueError otherwise); nothing written yet."""
    if args.command == "viapoint":
        return _viapoint(args)
    if args.command == "tetherball":
        return _tetherball(args, "tetherball")
    figure = args.figure
    if figure in ("fig8", "fig9"):
        return _tetherball(args, f"reproduce {figure}")
    if figure == "tetherball-degeneration":
        return _tetherball_degeneration(args)
    if figure in ("degeneration", "contextual"):
        module = degeneration_experiment if figure == "degeneration" else contextual_experiment
        module.check_args(args)
        run_args = _run_args(args)
        return lambda: module.run_from_args(args, run_args)
    return {"fig3": _fig3, "fig2": _fig2, "fig5": _fig5}[figure](args)


_PLOT_FORMATS = ("png", "pdf", "svg")
_VIAPOINT_COMMANDS = ("viapoint", "reproduce fig2", "reproduce fig3", "reproduce fig5")
_TETHERBALL_COMMANDS = ("tetherball", "reproduce fig8", "reproduce fig9")


def _plot_command(directory: Path) -> tuple[str, dict[str, Any]]:
    """The command that wrote ``directory`` and its ``config.json`` content ({} without one); ValueError
    if it holds no hireps results."""
    path = directory / "config.json"
    if path.is_file():
        try:
            config = json.loads(path.read_text())
        except ValueError as exc:
            raise ValueError(f"cannot read {path} ({exc})") from exc
        if isinstance(config, dict) and isinstance(config.get("command"), str):
            return config["command"], config
    if (directory / "degeneration.csv").is_file():  # tetherball-degeneration writes no config.json
        return "reproduce tetherball-degeneration", {}
    curves = directory / "curves.csv"
    if not curves.is_file():
        raise ValueError(f"{directory} holds no hireps results (no config.json, no curves.csv)")
    with open(curves, newline="") as f:
        header = next(csv.reader(f), [])
    if "best_+-" in header:
        return "viapoint", {}
    if "wound" in header:
        return "tetherball", {}
    raise ValueError(f"{curves} is not the curves.csv of a via-point or tetherball run")


def _plot(args: argparse.Namespace) -> None:
    """``hireps plot DIR``: redraw the figures of a results directory from its files."""
    formats = [f.strip().lower() for f in args.formats.split(",") if f.strip()]
    unknown = [f for f in formats if f not in _PLOT_FORMATS]
    if unknown or not formats:
        raise ValueError(f"--formats: choose among {', '.join(_PLOT_FORMATS)} (got {args.formats!r})")
    directory: Path = args.dir
    if not directory.is_dir():
        raise ValueError(f"{directory} is not a directory")
    command, config = _plot_command(directory)

    def need(*names: str) -> None:
        missing = [n for n in names if not (directory / n).is_file()]
        if missing:
            raise ValueError(
                f"{directory} holds a `hireps {command}` run without {', '.join(missing)} (unfinished? "
                f"continue it with --resume {directory})"
            )

    not_redrawn = ""
    if command in _VIAPOINT_COMMANDS:
        from .experiments.plotting import plot_curves, viapoint_title

        need("curves.csv")
        task = ViaPoint(init_std=float(config.get("init_std", 500.0)))
        optima = {m: o.reward for m, o in task.mode_optima().items()}
        curves = read_curves(directory / "curves.csv")
        title = viapoint_title(config) if config else f"via-point run in {directory}"
        written = plot_curves(curves, optima, directory / "curves.png", title, formats)
        if command == "reproduce fig5":
            not_redrawn = "trajectories_trial*.png (they need the final option means, not in curves.csv)"
    elif command in _TETHERBALL_COMMANDS:
        from .experiments.tetherball_plots import (
            draw_tetherball_curves,
            read_tetherball_curves,
            tetherball_title,
        )

        need("curves.csv")
        curves_tb = read_tetherball_curves(directory / "curves.csv")
        settings = config.get("settings", {})
        first = next(iter(curves_tb.values()))
        title = tetherball_title(
            command,
            max(len(c["samples"]) for c in curves_tb.values()),
            first["samples"].shape[1],
            int(first["samples"][0, 0]),
            float(settings.get("reward_noise", 0.0)),
        )
        written = draw_tetherball_curves(curves_tb, directory / "curves.png", title, formats)
        not_redrawn = "topview.png, swings.png, filmstrip.png and the GIFs (they simulate the saved options)"
    elif command == "reproduce degeneration":
        from .experiments.degeneration import degeneration_title, draw_degeneration, read_degeneration_curves

        need("curves.csv", "trials.csv")
        curves_dg = read_degeneration_curves(directory)
        n_trials = max(len(c.before) for c in curves_dg.values())
        title = degeneration_title(config, n_trials)
        written = draw_degeneration(curves_dg, directory / "degeneration.png", title, formats)
    elif command == "reproduce contextual":
        from .experiments.contextual import (
            ContextualSettings,
            contextual_title,
            draw_contextual,
            read_contextual,
        )

        need("contexts.csv")
        fields = ("samples_per_iteration", "total_samples", "keep_samples", "shift", "grid", "near")
        settings_c = ContextualSettings(**{k: config[k] for k in fields if k in config})
        contexts, rewards, modes, optimum, optimal_mode = read_contextual(directory)
        title = contextual_title(settings_c, max(len(v) for v in rewards.values()))
        threshold = settings_c.task().threshold()
        written = draw_contextual(
            contexts,
            rewards,
            modes,
            optimum,
            optimal_mode,
            threshold,
            directory / "contextual.png",
            title,
            formats,
        )
    elif command == "reproduce tetherball-degeneration":
        raise ValueError(
            f"{directory} holds a `hireps reproduce tetherball-degeneration` run: it has no curves to draw "
            "(its results are the table in summary.json and the rows of degeneration.csv)"
        )
    else:
        raise ValueError(f"{directory} holds a run of an unknown command {command!r}: nothing to draw")
    for path in written:
        print(f"wrote {path}")
    if not_redrawn:
        print(f"not redrawn: {not_redrawn}")


# Arguments that do not change any result: they may differ between a run and its resumption.
_FREE_ARGS = ("command", "figure", "out", "resume", "overwrite", "workers", "quiet", "executor", "address")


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

    `main` has made sure that OUT holds no other run (refused, or removed with ``--overwrite``).
    """
    config["args"] = _run_args(args)
    _write_config(args.out, config)
    return args.out / "trials"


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


# What a run leaves in its --out (every command's files): a directory holding any of the data files, or a
# checkpoint or stored trial, holds a run; --overwrite removes these files (and the figures), nothing else.
_RUN_DATA = ("config.json", "summary.json", "curves.csv", "trials.csv", "contexts.csv", "degeneration.csv")
_RUN_OTHER = (
    "config.json.tmp",
    *(f"{name}.{fmt}" for name in ("curves", "degeneration", "contextual") for fmt in _PLOT_FORMATS),
    "topview.png",
    "swings.png",
)
_RUN_DIRS = ("checkpoints", "trials")  # their .npz, .csv and .tmp files; the empty .lock files stay


def _command_name(args: argparse.Namespace) -> str:
    return args.command if args.command in ("viapoint", "tetherball") else f"reproduce {args.figure}"


def _run_files(out: Path) -> tuple[list[Path], list[Path]]:
    """(data, all): the files of a hireps run in ``out`` that make it a run, and every file of it."""
    if not out.is_dir():
        return [], []
    data = [out / name for name in _RUN_DATA if (out / name).is_file()]
    for name in _RUN_DIRS:
        if (out / name).is_dir():
            data += sorted(
                p for p in (out / name).iterdir() if p.is_file() and p.name.endswith((".npz", ".csv", ".tmp"))
            )
    other = [out / name for name in _RUN_OTHER if (out / name).is_file()]
    return data, data + other + sorted(out.glob("trajectories_trial*.png"))


def _claim(args: argparse.Namespace) -> Callable[[], None]:
    """Refuse (ValueError) an ``--out`` that holds a run, unless ``--overwrite``; returns what removes the
    old run's files then (called once the directory is known to be writable)."""
    out: Path = args.out
    data, files = _run_files(out)
    if not data:
        return lambda: None
    if not args.overwrite:
        command, resumable = _command_name(args), hasattr(args, "resume")
        try:
            previous = json.loads((out / "config.json").read_text()).get("command")
        except (OSError, ValueError, AttributeError):
            previous = None
        if previous == command and resumable:
            advice = f"continue it with --resume {out}, or pass --overwrite"
        else:
            advice = "choose another --out, or pass --overwrite to replace it"
        what = f"a {previous} run" if isinstance(previous, str) else "the results of an earlier run"
        raise ValueError(f"{out} holds {what}: {advice}")

    def remove() -> None:
        for path in files:
            path.unlink(missing_ok=True)

    return remove


def _resume_hint(args: argparse.Namespace, argv: Sequence[str]) -> str:
    """The one line printed when a run is interrupted."""
    out = getattr(args, "out", None)
    if not isinstance(out, Path) or not out.is_absolute():
        return "interrupted"
    if not hasattr(args, "resume"):  # tetherball-degeneration: no --resume
        kept = [a for a in argv if a != "--overwrite"]
        return f"interrupted — start again with: hireps {shlex.join([*kept, '--overwrite'])}"
    if not (out / "config.json").is_file():
        return "interrupted before the run started (nothing to resume)"
    kept, skip = [], False
    for a in argv:  # the same command line, but for what --resume DIR replaces
        if skip:
            skip = False
        elif a in ("--out", "--resume"):
            skip = True
        elif a != "--overwrite" and not a.startswith(("--out=", "--resume=")):
            kept.append(a)
    return f"interrupted — continue with: hireps {shlex.join([*kept, '--resume', str(out)])}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hireps`` console script; returns the exit status.

    Usage errors (bad flags, an ``--out`` that holds another run) exit with status 2 and one line, before
    anything is written; an interrupt (Ctrl-C) exits with status 130 and one line saying how to continue.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parser().parse_args(argv)
    try:
        if args.command == "plot":
            _plot(args)
            return 0
        if getattr(args, "resume", None) is not None:
            if args.overwrite:
                raise ValueError("--resume continues the run in DIR, --overwrite replaces it: give one")
            _apply_resume(args, argv)
        # Absolute before it reaches any worker (a Dask worker's working directory is its own).
        args.out = Path(os.path.abspath(args.out))
        command = _command(args)  # every flag checked: nothing touched the disk yet
        remove_old = _claim(args) if getattr(args, "resume", None) is None else (lambda: None)
        _check_writable(args.out)  # before minutes of work, not after
        remove_old()
        command()
    except (ValueError, OSError) as error:
        print(f"hireps: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        newline = "\n" if sys.stderr.isatty() else ""  # after a progress bar's unfinished line
        print(f"{newline}{_resume_hint(args, argv)}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
