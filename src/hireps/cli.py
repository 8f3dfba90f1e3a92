"""The ``hireps`` command line, built from the list of experiments, `SPECS` (docs/experiments.md).

Each experiment's fields are its flags, its docstring its ``--help``; the `RunFlags` change no result. Every
flag is checked before anything touches the disk (``hireps: error: …``, status 2); an ``--out DIR`` that holds
a run is refused unless ``--resume DIR`` continues it or ``--overwrite`` replaces it; Ctrl-C stops once the
running trials have checkpointed and prints how to continue (status 130).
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
from .experiments.spec import Experiment, at_least, check_fields, flag, option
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
PICTURES = tuple(p for spec in SPECS for p in spec.pictures)
"""What the figures of every command are called (``--overwrite`` removes them, nothing else)."""


@dataclass(frozen=True)
class RunFlags:
    """The flags of every command that runs trials; none of them changes a result."""

    out: Path | None = option(None, "output directory (default: results/COMMAND)", metavar="DIR")
    workers: int | None = option(
        None, "worker processes (default: every core; tetherball: 1, simulating each batch on every core); 1 "
        "runs in this process. Results do not depend on it", at_least(1),
    )  # fmt: skip
    quiet: bool = option(False, "no progress bar or progress lines")
    executor: str = option(
        "local", "'local' process pool, or 'dask' (pip install 'hireps[dask]'): a local Dask cluster of "
        "--workers processes, or the cluster at --address", choices=EXECUTORS,
    )  # fmt: skip
    address: str | None = option(
        None, "scheduler of a running Dask cluster, e.g. tcp://10.0.0.5:8786", metavar="ADDR"
    )
    resume: Path | None = option(
        None, "continue the interrupted run in DIR (its settings come from DIR/config.json)", metavar="DIR"
    )
    overwrite: bool = option(False, "replace the run that --out DIR holds (without it such a DIR is refused)")

    def __post_init__(self) -> None:
        check_fields(self)


FREE = {f.name for f in dataclasses.fields(RunFlags)} | {"command", "figure", "dir", "formats"}


class _Parser(argparse.ArgumentParser):
    """Usage errors as ValueErrors: `main` prints them as every other usage error (one line, status 2)."""

    def error(self, message: str) -> NoReturn:
        raise ValueError(f"{message} (see {self.prog} --help)")


def _hint(hint: Any) -> type:
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if args and typing.get_origin(hint) is not tuple else hint


def _add(parser: argparse.ArgumentParser, cls: type[Any], explicit: bool) -> None:
    """A flag for every field of the dataclass ``cls``, its help from the field's ``option`` (``explicit``:
    without defaults, so that parsed flags hold only those given)."""
    hints, catalogue = typing.get_type_hints(cls), getattr(cls, "catalogue", {})
    for f in dataclasses.fields(cls):
        m, kind, default = f.metadata, _hint(hints[f.name]), argparse.SUPPRESS if explicit else f.default
        text = m["help"]
        if m.get("param"):  # an optimiser's hyper-parameter: its default is the one of the catalogue
            found = {dict(c.params).get(m["param"]) for c in catalogue.values() if c.kind in m["used_by"]}
            text += f" (default: {found.pop():g})" if len(found) == 1 and None not in found else ""
        text += f"; used by {' and '.join(m['used_by'])} only" if m.get("used_by") else ""
        if kind is bool:
            parser.add_argument(flag(f.name), action="store_true", help=text, default=default)
            continue
        shown = f.default
        if isinstance(f.default, tuple):
            shown = " ".join("none" if v is None else str(v) for v in f.default)
        text += "" if f.default is None or "(default" in text else f" (default: {shown})"
        parse = m.get("parse") or (kind if kind in (int, float, str, Path) else str)
        parser.add_argument(flag(f.name), type=parse, default=default, help=text, **m["kw"])


def from_values(cls: type[Any], values: dict[str, Any]) -> Any:
    """The dataclass ``cls`` of parsed flags or of a config.json's ``settings`` (lists as tuples)."""
    hints, kw = typing.get_type_hints(cls), {}
    for f in dataclasses.fields(cls):
        v = values[f.name]
        path = isinstance(v, str) and _hint(hints[f.name]) is Path
        kw[f.name] = tuple(v) if isinstance(v, list) else Path(v) if path else v
    return cls(**kw)


def _parser(explicit: bool = False) -> argparse.ArgumentParser:
    """The parser of ``hireps``; ``explicit``: one whose namespace holds only the options given."""
    from . import __version__

    what = "the via-point and tetherball experiments, their tables and figures"
    description = f"HiREPS (Daniel, Neumann & Peters, IROS 2012) and the versatile optimiser: {what}."
    parser = _Parser(prog="hireps", description=description)
    parser.add_argument("--version", action="version", version=f"hireps {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    groups = {"": sub}
    for spec in SPECS:
        first, _, rest = inspect.cleandoc(spec.__doc__ or "").partition("\n")
        head, raw = f"{first.rstrip('.')} ({spec.runtime} on 2 cores)", argparse.RawDescriptionHelpFormatter
        group, _, name = spec.command.rpartition(" ")
        if group not in groups:  # "reproduce", where its first experiment comes in the list
            rep = sub.add_parser(group, help="the paper's figures and the versatility experiments")
            groups[group] = rep.add_subparsers(dest="figure", required=True, metavar="FIGURE")
        p = groups[group].add_parser(name, help=head, description=f"{head}.\n{rest}", formatter_class=raw)
        _add(p, spec, explicit)
        _add(p, RunFlags, explicit)
    for name, what in (("show", "print a finished run's table again"), ("plot", "redraw a run's figures")):
        what += " from the files in DIR"
        p = sub.add_parser(name, help=what, description=f"{what}.")
        p.add_argument("dir", type=Path, help="a results directory (the --out of a hireps command)")
        if name == "plot":
            formats = "comma-separated among png, pdf, svg (default: png,pdf)"
            p.add_argument("--formats", default="png,pdf", help=formats)
    return parser


def _resumed(cls: type[Experiment], directory: Path, argv: Sequence[str]) -> Any:
    """The experiment of the run in ``--resume DIR``; ValueError if it is another command's, or a flag
    given contradicts it."""
    config = results.read_config(directory, "--resume", "start it afresh with --overwrite")
    if config.get("command") != cls.command:
        raise ValueError(f"--resume {directory}: that run was {config.get('command')!r}, not {cls.command!r}")
    spec = from_values(cls, config["settings"])
    saved = _normal(spec)
    for key, value in vars(_parser(explicit=True).parse_args(argv)).items():
        if key == "out" and Path(value).resolve() != directory.resolve():
            raise ValueError(f"--resume {directory} writes into {directory}; --out {value} conflicts")
        given = None if key in FREE else _normal(from_values(cls, {**saved, key: value}))[key]
        if key not in FREE and given != saved[key]:
            conflict = f"{flag(key)} {given!r} conflicts with the run's {saved[key]!r}"
            raise ValueError(f"--resume {directory}: {conflict}")
    return spec


def _normal(spec: Any) -> dict[str, Any]:
    """The settings of ``spec`` as config.json holds them."""
    return dict(json.loads(json.dumps(dataclasses.asdict(spec), default=str)))


def _hint_line(argv: Sequence[str], out: Path | None) -> str:
    """The one line printed when a run is interrupted: the same command line, but for what --resume DIR
    replaces."""
    if out is None or not (out / "config.json").is_file():
        return "interrupted before the run started (nothing to resume)"
    args, kept = iter(argv), []
    for a in args:
        if a in ("--out", "--resume"):
            next(args, None)  # and its DIR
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
        what = f"a {spec.command} run, which has no figures (its table: hireps show DIR)"
        raise ValueError(f"{args.dir} holds {what}")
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
        spec = from_values(cls, vars(args)) if flags.resume is None else _resumed(cls, flags.resume, argv)
        # Absolute before it reaches any worker (a Dask worker's working directory is its own).
        out = Path(os.path.abspath(flags.resume or flags.out or "results/" + cls.command.split()[-1]))
        methods = spec.plan()  # every flag checked: nothing touched the disk yet
        for use, directory in spec.inputs().items():
            if directory == out:
                raise ValueError(f"--out {out} is the {use} directory: give another --out")
            again = "learn them again with this hireps (fig8)"
            results.check_provenance(directory, use, spec.provenance(), again)
        if flags.resume is not None:
            results.check_provenance(out, "--resume", spec.provenance(), "start it afresh with --overwrite")
        results.claim(out, cls.command, flags.overwrite, PICTURES, fresh=flags.resume is None)
        results.run(spec, methods, dataclasses.replace(flags, out=out))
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
