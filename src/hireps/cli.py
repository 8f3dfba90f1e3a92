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
import os
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from .experiments import (
    TrialResult,
    curves_from_results,
    engine,
    read_curves,
    summarise,
    tetherball_degeneration,
)
from .experiments import contextual as contextual_experiment
from .experiments import degeneration as degeneration_experiment
from .experiments import tetherball as tetherball_experiment
from .experiments.commands import COMMANDS, FREE_FLAGS, RunFlags, add_options, flag_names, from_args
from .experiments.engine import read_run_config
from .experiments.methods import MethodConfig
from .experiments.results import TABLE_NOTE, Curves, format_table, write_curves, write_json
from .tasks.viapoint import ViaPoint

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are ValueErrors: `main` prints them as every other usage error
    (one line ``hireps: error: …``, exit status 2)."""

    def error(self, message: str) -> NoReturn:
        raise ValueError(f"{message} (see {self.prog} --help)")


def _parser() -> argparse.ArgumentParser:
    """The parser of every command: its flags are the fields of the command's config dataclass
    (`hireps.experiments.commands`) and the `RunFlags` it takes."""
    from . import __version__

    parser = _Parser(
        prog="hireps",
        description="HiREPS (Daniel, Neumann & Peters, IROS 2012): via-point and tetherball experiments and "
        "figures.",
    )
    parser.add_argument("--version", action="version", version=f"hireps {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    figures = None
    for c in COMMANDS.values():
        if c.name.startswith("reproduce "):
            if figures is None:
                rep = sub.add_parser(
                    "reproduce",
                    help="the paper's figures and the versatility experiments (long: minutes)",
                    description="Reproduce Fig 2, 3, 5 (via-point), 8, 9 (tetherball) of the paper, or run "
                    "the degeneration and contextual experiments.",
                )
                figures = rep.add_subparsers(dest="figure", required=True, metavar="FIGURE")
            p = figures.add_parser(c.name.removeprefix("reproduce "), help=c.help, description=c.description)
        else:
            p = sub.add_parser(c.name, help=c.help, description=c.description)
        skip = tuple(name for name in FREE_FLAGS if name not in c.flags)
        add_options(p, RunFlags, {"out": Path(c.out)}, skip=skip, help_texts=c.flag_help)
        add_options(p, c.config, c.defaults)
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


Command = Callable[[], None]
"""A command whose flags have all been checked: calling it runs it (and only then writes)."""


def _viapoint(command: str, config: Any, args: argparse.Namespace) -> Command:
    """``viapoint`` and ``reproduce fig2|fig3|fig5``: the via-point runs (checked now, run when called)."""
    methods, settings = config.plan()
    record: dict[str, Any] = {"command": command, "seed": config.seed, "trials": config.trials}
    if command == "reproduce fig2":
        record.update(
            (k, getattr(config, k)) for k in ("sizes", "keep_samples", "total_samples", "method", "init_std")
        )
    else:
        record.update(vars(settings[0]))
    if command == "viapoint":
        record["methods"] = [m.name for m in methods]
    elif command == "reproduce fig3":
        kappas = [m.name for m in methods if m.name.startswith("kappa=")]
        extra = [m.name for m in methods[len(kappas) + 1 :]]
        record.update(kappas=kappas, method=config.method, baseline=config.baseline, extra=extra)
    elif command == "reproduce fig5":
        record["method"] = config.method

    def run() -> None:
        record["args"] = _run_args(args)
        shared = settings[0] if len(settings) == 1 else settings  # one for all methods, or one each
        results, wall = engine.run_experiment(
            methods, shared, config.trials, config.seed, args, record, args.workers, not args.quiet
        )
        task = settings[0].task()
        summary, curves = _write(args.out, results, task, record)
        if command == "viapoint":
            s = settings[0]
            print(
                f"via-point task: {config.trials} trials, {s.iterations} iterations of N = "
                f"{s.samples_per_iteration} ({s.iterations * s.samples_per_iteration} samples), reuse of the "
                f"last {s.keep_samples}"
            )
        if command == "reproduce fig5":
            _fig5_trajectories(task, methods[0], results, args.out)
            print(format_table(summary, curves))
            print(TABLE_NOTE)
            return
        print(format_table(summary, curves, _seconds(results)))
        print(TABLE_NOTE)
        print(_TIME_NOTE)
        print(
            f"{wall:.1f} s wall clock; results in {args.out}/"
            if command == "viapoint"
            else f"results in {args.out}/"
        )

    return run


def _fig5_trajectories(
    task: ViaPoint, method: MethodConfig, results: Sequence[TrialResult], out: Path
) -> None:
    from .experiments.plotting import plot_trajectories

    for r in results:
        path = out / f"trajectories_trial{r.trial}.png"
        title = f"hireps reproduce fig5 — {method.name}, trial {r.trial}: the option means at the end"
        plot_trajectories(task, r.final_means, r.final_priors, path, title)
        modes = ", ".join(
            f"{m} (reward {task.evaluate(w)[0]:.1f}, prior {p:.2f})"
            for m, w, p in zip(task.mode_of(r.final_means), r.final_means, r.final_priors, strict=True)
        )
        print(f"trial {r.trial}: options {modes} -> {path}")


def _command(args: argparse.Namespace) -> Command:
    """The command of ``args``, every flag checked (ValueError otherwise); nothing written yet."""
    name = _command_name(args)
    try:
        command = _checked_command(name, from_args(COMMANDS[name].config, args), args)
    except ValueError as exc:  # the settings' own names, as the flags that set them
        raise ValueError(flag_names(str(exc), COMMANDS[name].config)) from None
    _check_physics(name, args)
    return command


def _check_physics(name: str, args: argparse.Namespace) -> None:
    """ValueError if a tetherball run would continue (``--resume``) or judge (``--learned``) trials that
    were simulated with another model than this hireps's (`tetherball_experiment.check_physics`)."""
    if name not in ("tetherball", "reproduce fig8", "reproduce fig9", "reproduce tetherball-degeneration"):
        return
    if getattr(args, "resume", None) is not None:
        tetherball_experiment.check_physics(args.out, "--resume", "start it afresh with --overwrite")
    if name == "reproduce tetherball-degeneration":  # the learned optimisers are judged on this model
        tetherball_experiment.check_physics(
            args.learned, "--learned", "learn them again with hireps reproduce fig8"
        )


def _checked_command(name: str, config: Any, args: argparse.Namespace) -> Command:
    run_args = _run_args(args)
    if name in ("viapoint", "reproduce fig2", "reproduce fig3", "reproduce fig5"):
        return _viapoint(name, config, args)
    if name in ("tetherball", "reproduce fig8", "reproduce fig9"):
        methods, settings = config.plan()
        return lambda: tetherball_experiment.run_command(methods, settings, config, args, name, run_args)
    if name == "reproduce tetherball-degeneration":
        args.learned = config.plan(args.out)  # absolute: in config.json, for --resume
        run_args = _run_args(args)
        return lambda: tetherball_degeneration.run_from_args(args, run_args)
    module = degeneration_experiment if name == "reproduce degeneration" else contextual_experiment
    methods, settings = config.plan()
    return lambda: module.run(methods, settings, config, args, run_args)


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
_FREE_ARGS = ("command", "figure", *FREE_FLAGS)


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
    config = read_run_config(directory, "--resume")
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


def _resume_hint(args: argparse.Namespace | None, argv: Sequence[str]) -> str:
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
    args: argparse.Namespace | None = None
    try:
        args = _parser().parse_args(argv)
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
