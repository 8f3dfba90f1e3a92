"""Command line: ``hireps viapoint`` (the main job), ``hireps reproduce fig2|fig3|fig5`` and ``hireps plot``.

Every command writes into ``--out DIR``: ``curves.csv`` (one row per method, trial and iteration),
``summary.json`` (per method: final sampling-average reward and, per mode, the exact optimum, the best
option's reward and the fraction of trials that found the mode), ``config.json`` (the settings) and PNG
figures.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .experiments import (
    CONFIGS,
    RunSettings,
    TrialResult,
    curves_from_results,
    get_config,
    read_curves,
    run_trial,
    run_trials,
    summarise,
)
from .experiments.figures import fig2_experiment, fig3_experiment, kappa_label
from .experiments.methods import MethodConfig
from .experiments.results import format_table, write_curves, write_json
from .experiments.runner import TrialJob
from .tasks.viapoint import ViaPoint

__all__ = ["main"]

_DEFAULT_METHODS = ("hireps", "reps", "cmaes")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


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
        type=_positive_int,
        default=trials,
        help=f"independent trials per method (default: {trials})",
    )
    p.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="worker processes (default: every core); 1 runs in this process. Results do not depend on it",
    )
    p.add_argument(
        "--init-std", type=float, default=500.0, help="initial std of every DMP weight (default: 500)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hireps",
        description="HiREPS (Daniel, Neumann & Peters, IROS 2012): via-point experiments and figures.",
    )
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
        type=_positive_int,
        default=30,
        help="new samples N per iteration (default: 30)",
    )
    vp.add_argument(
        "--total-samples", type=_positive_int, default=6200, help="budget of new samples (default: 6200)"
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
    vp.add_argument("--faithful", action="store_true", help="also run hireps-faithful and reps-faithful")

    rep = sub.add_parser(
        "reproduce",
        help="the paper's via-point figures (long: minutes)",
        description="Reproduce Fig 2, 3 or 5 of the paper.",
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
    f3.add_argument("--samples-per-iteration", type=_positive_int, default=200, help="(default: 200)")
    f3.add_argument("--iterations", type=_positive_int, default=100, help="updates per trial (default: 100)")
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

    f2 = figs.add_parser(
        "fig2",
        help="samples per iteration, with and without importance sampling",
        description="Fig 2: HiREPS with N new samples per iteration, each with reuse of the last KEEP "
        "samples by importance sampling and without reuse, until the sample budget is spent.",
    )
    _common(f2, "results/fig2", 10)
    f2.add_argument(
        "--sizes",
        type=_positive_int,
        nargs="+",
        default=[30, 50, 100, 200],
        help="values of N (default: 30 50 100 200)",
    )
    f2.add_argument("--total-samples", type=_positive_int, default=6200, help="(default: 6200)")
    f2.add_argument(
        "--keep-samples", type=_positive_int, default=200, help="samples reused with IS (default: 200)"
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
    f5.add_argument("--samples-per-iteration", type=_positive_int, default=200, help="(default: 200)")
    f5.add_argument("--total-samples", type=_positive_int, default=20000, help="(default: 20000)")
    f5.add_argument("--keep-samples", type=_non_negative_int, default=0, help="(default: 0)")
    f5.add_argument(
        "--method", default="hireps-faithful", help="HiREPS configuration (default: hireps-faithful)"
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
    write_json(out / "config.json", config)
    optima = {m: o.reward for m, o in task.mode_optima().items()}
    plot_curves(curves_from_results(results), optima, out / "curves.png", title)
    return summary


def _seconds(results: Sequence[TrialResult]) -> dict[str, float]:
    seconds: dict[str, float] = {}
    for r in results:
        seconds[r.method] = seconds.get(r.method, 0.0) + r.seconds
    return seconds


def _viapoint(args: argparse.Namespace) -> None:
    names = [n for n in args.methods.split(",") if n]
    if args.faithful:
        names += [n for n in ("hireps-faithful", "reps-faithful") if n not in names]
    methods = [get_config(n) for n in names]
    settings = RunSettings(args.samples_per_iteration, args.total_samples, args.keep_samples, args.init_std)
    start = time.perf_counter()
    results = run_trials(methods, settings, args.trials, args.seed, args.workers, progress=not args.quiet)
    wall = time.perf_counter() - start
    config = {
        "command": "viapoint",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "methods": names,
    }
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
    methods = fig3_experiment(args.kappas, args.method, args.baseline)
    total = args.iterations * args.samples_per_iteration
    settings = RunSettings(args.samples_per_iteration, total, 0, args.init_std)
    results = run_trials(methods, settings, args.trials, args.seed, args.workers, progress=not args.quiet)
    config = {
        "command": "reproduce fig3",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "kappas": [kappa_label(k) for k in args.kappas],
        "method": args.method,
        "baseline": args.baseline,
    }
    summary = _write(args.out, results, settings.task(), config, "Fig 3: entropy bound κ, N = 200, no IS")
    print(format_table(summary, args.trials, _seconds(results)))
    print(f"results in {args.out}/")


def _fig2(args: argparse.Namespace) -> None:
    runs = fig2_experiment(args.sizes, args.keep_samples, args.total_samples, args.method, args.init_std)
    methods, settings = [m for m, _ in runs], [s for _, s in runs]
    results = run_trials(methods, settings, args.trials, args.seed, args.workers, progress=not args.quiet)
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
    summary = _write(args.out, results, settings[0].task(), config, "Fig 2: samples per iteration, ± IS")
    print(format_table(summary, args.trials, _seconds(results)))
    print(f"results in {args.out}/")


def _fig5(args: argparse.Namespace) -> None:
    from .experiments.plotting import plot_trajectories

    settings = RunSettings(args.samples_per_iteration, args.total_samples, args.keep_samples, args.init_std)
    method: MethodConfig = get_config(args.method)
    seeds = np.random.SeedSequence(args.seed).spawn(args.trials)
    results = [run_trial(TrialJob(method, settings, k, seeds[k])) for k in range(args.trials)]
    task = settings.task()
    config = {
        "command": "reproduce fig5",
        "seed": args.seed,
        "trials": args.trials,
        **vars(settings),
        "method": args.method,
    }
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


def _plot(args: argparse.Namespace) -> None:
    from .experiments.plotting import plot_curves

    task = ViaPoint(init_std=args.init_std)
    optima = {m: o.reward for m, o in task.mode_optima().items()}
    plot_curves(read_curves(args.dir / "curves.csv"), optima, args.dir / "curves.png", str(args.dir))
    print(f"wrote {args.dir / 'curves.png'}")


def _check_writable(out: Path) -> None:
    """Create the output directory and prove it writable, or raise OSError."""
    out.mkdir(parents=True, exist_ok=True)
    probe = out / ".hireps-write-test"
    probe.write_text("")
    probe.unlink()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hireps`` console script; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        if args.command != "plot":
            _check_writable(args.out)  # before minutes of work, not after
        if args.command == "viapoint":
            _viapoint(args)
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
