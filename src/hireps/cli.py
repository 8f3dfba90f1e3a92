"""The ``hireps`` command line, built from the list of experiments, `SPECS`.

Each experiment's fields are its flags (`hireps.experiments.spec`), its docstring its ``--help``; every
command that runs trials also takes the `RunFlags`, which change no result. Every command follows one
policy:

* every flag is checked before anything touches the disk (a usage error: exit status 2, one line
  ``hireps: error: …`` naming the flag);
* an ``--out DIR`` that holds a run is refused unless ``--resume DIR`` continues it or ``--overwrite``
  replaces it (its files are removed first; files hireps does not write are left alone); ``--resume``
  refuses a run of another command, of an earlier hireps, or of another model (the task's provenance);
* ``--out`` is made absolute before it reaches any worker;
* Ctrl-C stops the run once the running trials have ended their iteration and checkpointed, prints
  ``interrupted — continue with: hireps … --resume DIR`` and exits with status 130.

``hireps show DIR`` prints a finished run's table again; ``hireps plot DIR`` redraws its figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import os
import shlex
import sys
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from .experiments import results
from .experiments.contextual import Contextual
from .experiments.degeneration import Degeneration
from .experiments.executors import EXECUTORS, TrialStopped
from .experiments.figures import Fig2, Fig3, Fig5, Fig8, Fig9
from .experiments.spec import Experiment, at_least, flag, option
from .experiments.tetherball import TetherballRun
from .experiments.tetherball_degeneration import TetherballDegeneration
from .experiments.viapoint import ViaPointRun

__all__ = ["SPECS", "main"]

SPECS: list[type[Experiment]] = [
    ViaPointRun,
    TetherballRun,
    Fig3,
    Fig2,
    Fig5,
    Degeneration,
    Contextual,
    Fig8,
    TetherballDegeneration,
    Fig9,
]
"""Every command that runs trials, in the order of ``hireps --help``."""
COMMANDS = {spec.command: spec for spec in SPECS}


@dataclass(frozen=True)
class RunFlags:
    """The flags of every command that runs trials; none of them changes a result."""

    out: Path | None = option(None, "output directory (default: results/COMMAND)", metavar="DIR")
    workers: int | None = option(
        None,
        "worker processes (default: every core; tetherball: 1, simulating each batch on every core); 1 runs "
        "in this process. Results do not depend on it",
        at_least(1),
    )
    quiet: bool = option(False, "no progress bar or progress lines")
    executor: str = option(
        "local",
        "'local' process pool, or 'dask' (pip install 'hireps[dask]'): a local Dask cluster of "
        "--workers processes, or the cluster at --address",
        choices=EXECUTORS,
    )
    address: str | None = option(
        None, "scheduler of a running Dask cluster, e.g. tcp://10.0.0.5:8786", metavar="ADDR"
    )
    resume: Path | None = option(
        None, "continue the interrupted run in DIR (its settings come from DIR/config.json)", metavar="DIR"
    )
    overwrite: bool = option(False, "replace the run that --out DIR holds (without it such a DIR is refused)")

    def __post_init__(self) -> None:
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")


FREE = {f.name for f in dataclasses.fields(RunFlags)} | {"command", "figure", "dir", "formats"}


class _Parser(argparse.ArgumentParser):
    """Usage errors as ValueErrors: `main` prints them as every other usage error (one line, status 2)."""

    def error(self, message: str) -> NoReturn:
        raise ValueError(f"{message} (see {self.prog} --help)")


def _hint(hint: Any) -> type:
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if args and typing.get_origin(hint) is not tuple else hint


def _add(parser: argparse.ArgumentParser, cls: type[Any]) -> None:
    """A flag for every field of the dataclass ``cls``, its help from the field's ``option``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        m, kind, default = f.metadata, _hint(hints[f.name]), f.default
        text = m["help"] + (f"; used by {' and '.join(m['used_by'])} only" if m.get("used_by") else "")
        if kind is bool:
            parser.add_argument(flag(f.name), action="store_true", help=text)
            continue
        shown = (
            " ".join("none" if v is None else str(v) for v in default)
            if isinstance(default, tuple)
            else default
        )
        text += "" if default is None or "(default" in text else f" (default: {shown})"
        parse = m.get("parse") or (kind if kind in (int, float, str, Path) else str)
        parser.add_argument(flag(f.name), type=parse, default=default, help=text, **m["kw"])


def from_values(cls: type[Any], values: dict[str, Any]) -> Any:
    """The dataclass ``cls`` of parsed flags or of a config.json's ``settings`` (lists as tuples)."""
    hints = typing.get_type_hints(cls)
    kw = {}
    for f in dataclasses.fields(cls):
        v = values[f.name]
        if isinstance(v, list):
            v = tuple(v)
        elif isinstance(v, str) and _hint(hints[f.name]) is Path:
            v = Path(v)
        kw[f.name] = v
    return cls(**kw)


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(
        prog="hireps",
        description="HiREPS (Daniel, Neumann & Peters, IROS 2012) and the versatile "
        "optimiser: the via-point and tetherball experiments, their tables and figures.",
    )
    parser.add_argument("--version", action="version", version=f"hireps {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    reproduce = None
    for spec in SPECS:
        first, _, rest = inspect.cleandoc(spec.__doc__ or "").partition("\n")
        head = f"{first.rstrip('.')} ({spec.runtime} on 2 cores)"
        text = {"help": head, "description": f"{head}.\n{rest}"}
        text["formatter_class"] = argparse.RawDescriptionHelpFormatter  # type: ignore[assignment]
        if spec.command.startswith("reproduce "):
            if reproduce is None:
                rep = sub.add_parser("reproduce", help="the paper's figures and the versatility experiments")
                reproduce = rep.add_subparsers(dest="figure", required=True, metavar="FIGURE")
            p = reproduce.add_parser(spec.command.removeprefix("reproduce "), **text)  # type: ignore[arg-type]
        else:
            p = sub.add_parser(spec.command, **text)  # type: ignore[arg-type]
        _add(p, spec)
        _add(p, RunFlags)
    for name, what in (("show", "print a finished run's table again"), ("plot", "redraw a run's figures")):
        p = sub.add_parser(
            name, help=f"{what} from the files in DIR", description=f"{what} from the files in DIR."
        )
        p.add_argument("dir", type=Path, help="a results directory (the --out of a hireps command)")
        if name == "plot":
            p.add_argument(
                "--formats", default="png,pdf", help="comma-separated among png, pdf, svg (default: png,pdf)"
            )
    return parser


def _explicit(argv: Sequence[str]) -> dict[str, Any]:
    """The options given on the command line (parsed again with every default suppressed)."""
    parser, stack = _parser(), []
    stack.append(parser)
    while stack:
        for action in stack.pop()._actions:
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
            elif action.dest != "help":
                action.default = argparse.SUPPRESS
    return vars(parser.parse_args(argv))


def _resumed(cls: type[Experiment], flags: RunFlags, argv: Sequence[str]) -> Any:
    """The experiment of the run in ``--resume DIR``; ValueError if it is another command's, or a flag
    given contradicts it."""
    assert flags.resume is not None
    directory, config = (
        flags.resume,
        results.read_config(flags.resume, "--resume", "start it afresh with --overwrite"),
    )
    if config.get("command") != cls.command:
        raise ValueError(f"--resume {directory}: that run was {config.get('command')!r}, not {cls.command!r}")
    spec = from_values(cls, config["settings"])
    saved = json.loads(json.dumps(dataclasses.asdict(spec), default=str))
    for key, value in _explicit(argv).items():
        if key == "out" and Path(value).resolve() != directory.resolve():
            raise ValueError(f"--resume {directory} writes into {directory}; --out {value} conflicts")
        if key not in FREE:
            given = json.loads(
                json.dumps(dataclasses.asdict(from_values(cls, {**saved, key: value})), default=str)
            )
            if given[key] != saved[key]:
                raise ValueError(
                    f"--resume {directory}: {flag(key)} {given[key]!r} conflicts with the run's "
                    f"{saved[key]!r}"
                )
    return spec


def _hint_line(argv: Sequence[str], out: Path | None) -> str:
    """The one line printed when a run is interrupted."""
    if out is None or not (out / "config.json").is_file():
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


def _directory_command(args: argparse.Namespace) -> None:
    """``hireps show DIR`` and ``hireps plot DIR``."""
    config = results.read_config(args.dir, args.command)
    spec = from_values(COMMANDS[config["command"]], config["settings"])
    if args.command == "show":
        print(results.show(args.dir, spec))
        return
    formats = [f.strip().lower() for f in args.formats.split(",") if f.strip()]
    if not formats or set(formats) - set(results.FORMATS):
        raise ValueError(f"--formats: choose among {', '.join(results.FORMATS)} (got {args.formats!r})")
    lines = results.plot(args.dir, spec, formats)
    if not lines:
        raise ValueError(
            f"{args.dir} holds a {spec.command} run, which has no figures (its table: hireps show DIR)"
        )
    print("\n".join(lines))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hireps`` console script; returns the exit status (2: a usage error, before
    anything is written; 130: interrupted, with one line saying how to continue)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    out = None
    try:
        args = _parser().parse_args(argv)
        if args.command in ("show", "plot"):
            _directory_command(args)
            return 0
        cls = COMMANDS[f"reproduce {args.figure}" if args.command == "reproduce" else args.command]
        flags = from_values(RunFlags, vars(args))
        if flags.resume is not None and flags.overwrite:
            raise ValueError("--resume continues the run in DIR, --overwrite replaces it: give one")
        spec = from_values(cls, vars(args)) if flags.resume is None else _resumed(cls, flags, argv)
        # Absolute before it reaches any worker (a Dask worker's working directory is its own).
        out = Path(os.path.abspath(flags.resume or flags.out or cls.default_out()))
        flags = dataclasses.replace(flags, out=out)
        methods = spec.plan()  # every flag checked: nothing touched the disk yet
        for use, directory in spec.inputs().items():
            if directory == out:
                raise ValueError(f"--out {out} is the {use} directory: give another --out")
            results.check_provenance(
                directory, use, spec.provenance(), "learn them again with this hireps (fig8)"
            )
        if flags.resume is not None:
            results.check_provenance(out, "--resume", spec.provenance(), "start it afresh with --overwrite")
        remove = (
            (lambda: None) if flags.resume is not None else results.claim(out, cls.command, flags.overwrite)
        )
        out.mkdir(parents=True, exist_ok=True)  # writable? before minutes of work, not after
        (out / ".hireps-write-test").write_text("")
        (out / ".hireps-write-test").unlink()
        remove()
        results.run(spec, methods, flags)
    except (ValueError, OSError) as error:
        print(f"hireps: error: {error}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, TrialStopped):
        newline = "\n" if sys.stderr.isatty() else ""  # after a progress bar's unfinished line
        print(f"{newline}{_hint_line(argv, out)}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
