"""A run's directory, its files, its table and its figures: the same for every experiment (docs/formats.md).

``config.json``, ``records.csv`` (a row per method, trial and iteration), ``trials.csv`` and ``trials.npz``
(each trial's result), ``summary.json`` (the experiment's ``summarise`` of those files) and the figures (its
``figure`` of the same files, as ``hireps plot`` draws them). `stat` is the one summary of a quantity over
trials, `format_table` the one table printer.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
import sys
import textwrap
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .engine import Outcome, csv_line, run_trials
from .executors import open_executor
from .spec import by_method

__all__ = ["Records", "Table", "format_table", "read_config", "stat", "write_json"]

FORMAT, VERSION = "hireps-run", 2
DATA = ("config.json", "summary.json", "records.csv", "trials.csv", "trials.npz")
LEGACY = ("curves.csv", "contexts.csv", "degeneration.csv")  # files of the runs of hireps before version 2
FORMATS = ("png", "pdf", "svg")
WIDTH = 100
Records = dict[str, dict[str, NDArray[np.float64]]]
"""Method → column → array of shape (n_trials, n_iterations), as read back from ``records.csv``."""


def stat(values: Iterable[Any]) -> dict[str, Any]:
    """Mean, std (ddof 0), median, n and a 95% interval of the mean (percentile bootstrap, 9,999 resamples,
    a fixed generator: the same numbers every time) of the finite ``values``; None where undefined."""
    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if not len(x):
        return {"mean": None, "std": None, "median": None, "ci95": None, "n": 0}
    ci = None
    if len(x) > 1:
        from scipy.stats import bootstrap

        res = bootstrap((x,), np.mean, method="percentile", rng=np.random.default_rng(0))
        ci = [float(res.confidence_interval.low), float(res.confidence_interval.high)]
        ci = [min(ci[0], float(x.mean())), max(ci[1], float(x.mean()))]  # one value repeated: a point
    return dict(mean=float(x.mean()), std=float(x.std()), median=float(np.median(x)), ci95=ci, n=len(x))


@dataclasses.dataclass(frozen=True)
class Table:
    """Columns (a title each, "\\n" between header lines) and rows of cells: text, or ``(stat, fmt)``
    shown as ``mean ± std`` with its ``[95% interval]`` on the line below; a note printed under it."""

    columns: Sequence[str]
    rows: Sequence[Sequence[Any]]
    note: str = ""
    left: int = 1  # columns aligned left (labels)


def _cell(cell: Any) -> tuple[str, str]:
    if not isinstance(cell, tuple):
        return ("-" if cell is None else str(cell)), ""
    s, fmt = cell
    if s.get("mean") is None:
        return "-", ""
    ci = "" if s["ci95"] is None else f"[{s['ci95'][0]:{fmt}}, {s['ci95'][1]:{fmt}}]"
    return f"{s['mean']:{fmt}} ± {s['std']:{fmt}}", ci


def format_table(table: Table) -> str:
    """The table as text, columns two spaces apart: labels left-aligned, the others right-aligned."""
    heads = [c.split("\n") for c in table.columns]
    depth = max(len(h) for h in heads)
    heads = [[""] * (depth - len(h)) + h for h in heads]
    cells = [[_cell(c) for c in row] for row in table.rows]
    widths = [max([*map(len, heads[j]), *(len(a) for r in cells for a in r[j])]) for j in range(len(heads))]
    gap = "  " if sum(widths) + 2 * len(widths) <= WIDTH else " "  # fits in 100 columns where it can

    def line(texts: Sequence[str]) -> str:
        pairs = enumerate(zip(texts, widths, strict=True))
        return gap.join(t.ljust(w) if j < table.left else t.rjust(w) for j, (t, w) in pairs).rstrip()

    lines = [line([h[i] for h in heads]) for i in range(depth)]
    for row in cells:
        lines.append(line([a for a, _ in row]))
        if any(b for _, b in row):
            lines.append(line([b for _, b in row]))
    return "\n".join(lines + ([textwrap.fill(table.note, WIDTH)] if table.note else []))


def write_json(path: Path, content: Any) -> None:
    """Write standard JSON (NaN and inf become null) atomically: a run killed at any moment leaves a
    readable file."""

    def clean(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, float | np.floating):
            return float(x) if math.isfinite(x) else None
        return int(x) if isinstance(x, np.integer) else str(x) if isinstance(x, Path) else x

    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(clean(content), indent=2) + "\n")
    os.replace(tmp, path)


def read_config(directory: Path, use: str, remedy: str = "run it again with this hireps") -> dict[str, Any]:
    """The ``config.json`` of a run of this version; ValueError starting with ``use`` (e.g. ``--resume``)
    if there is none, it cannot be read, or an earlier hireps wrote it (ending with ``remedy``)."""
    path = directory / "config.json"
    try:
        config = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{use} {directory}: no {path} (not a hireps results directory)") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"{use} {directory}: cannot read {path} ({exc})") from exc
    if not isinstance(config, dict) or (config.get("format"), config.get("version")) != (FORMAT, VERSION):
        old = f"{use} {directory}: written by an earlier hireps (not a {FORMAT} version {VERSION} directory)"
        raise ValueError(f"{old}; {remedy}")
    return config


def _diff(old: Any, new: Any, path: str) -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for k in sorted(set(old) | set(new)) for d in _diff(old.get(k), new.get(k), f"{path}.{k}")]
    return [] if old == new else [f"{path} not recorded"] if old is None else [f"{path} {old!r} -> {new!r}"]


def check_provenance(directory: Path, use: str, provenance: dict[str, Any], remedy: str) -> None:
    """ValueError unless ``directory``'s config.json records ``provenance`` (e.g. this hireps's physics);
    the message names every field that differs."""
    config = read_config(directory, use, remedy)
    changed = "; ".join(d for key, value in provenance.items() for d in _diff(config.get(key), value, key))
    if changed:
        other = f"its trials ran with another model than this hireps's ({changed})"
        raise ValueError(f"{use} {directory}: {other}; {remedy}")


def claim(out: Path, command: str, overwrite: bool, pictures: tuple[str, ...], fresh: bool = True) -> None:
    """Make ``out`` a run's directory: refused (ValueError) if it holds a run, unless ``overwrite`` (or the
    run is resumed, not ``fresh``); checked to be writable (before minutes of work, not after); then a
    fresh run removes the old run's files: only those hireps writes, figures of a name in ``pictures``."""
    data: list[Path] = []
    if fresh and out.is_dir():
        data = [out / n for n in (*DATA, *LEGACY) if (out / n).is_file()]
        data += sorted(p for p in out.glob("trials/*") if p.suffix in (".npz", ".csv", ".tmp", ".lock"))
    if data and not overwrite:
        try:
            previous = read_config(out, "--out").get("command")
        except ValueError:
            previous = None  # no config.json, or one of an earlier hireps: --resume cannot continue it
        advice = "choose another --out, or pass --overwrite to replace it"
        advice = f"continue it with --resume {out}, or pass --overwrite" if previous == command else advice
        what = f"a {previous} run" if isinstance(previous, str) else "the results of an earlier run"
        raise ValueError(f"{out} holds {what}: {advice}")
    out.mkdir(parents=True, exist_ok=True)
    (out / ".hireps-write-test").write_text("")
    (out / ".hireps-write-test").unlink()
    drawn = [p for p in out.iterdir() if p.suffix[1:] in (*FORMATS, "gif") and p.stem.startswith(pictures)]
    for path in [*data, *drawn, *out.glob("*.json.tmp")] if fresh else []:
        path.unlink(missing_ok=True)


def write_data(out: Path, columns: dict[str, str], outcomes: Sequence[Outcome]) -> None:
    """``records.csv``, ``trials.csv`` and ``trials.npz`` of finished trials (see the module docstring)."""
    lines = [",".join(["method", "trial", "iteration", *columns]) + "\n"]
    for o in outcomes:
        n = len(o.records[next(iter(columns))])
        lines += [csv_line(o.method, o.trial, i, o.records, columns) for i in range(n)]
    (out / "records.csv").write_text("".join(lines))
    rows, arrays = [], {}
    for o in outcomes:
        rows.append(dict(method=o.method, trial=o.trial, constraint_warnings=o.warnings, seconds=o.seconds))
        for k, v in o.result.items():
            if isinstance(v, np.ndarray):
                arrays[f"{o.method}/{o.trial}/{k}"] = v
            else:
                rows[-1][k] = v
    names = list(dict.fromkeys(k for r in rows for k in r))
    with open(out / "trials.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(names)
        writer.writerows([[r.get(k) for k in names] for r in rows])  # floats exact (repr), None empty
    np.savez(out / "trials.npz", allow_pickle=False, **arrays)


def _typed(text: str) -> Any:
    if text in ("", "True", "False"):
        return None if text == "" else text == "True"
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def _need(out: Path, *names: str) -> None:
    missing = [n for n in names if not (out / n).is_file()]
    if missing:
        unfinished = f"(unfinished? continue it with --resume {out})"
        raise ValueError(f"{out} holds a run without {', '.join(missing)} {unfinished}")


def read_data(out: Path) -> tuple[Records, list[dict[str, Any]]]:
    """(records, trials) as `write_data` wrote them: trials in file order, each a dict of its scalars and
    arrays; ValueError naming what is missing."""
    _need(out, "records.csv", "trials.csv", "trials.npz")
    rows: dict[str, dict[int, list[list[float]]]] = {}
    with open(out / "records.csv", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)[3:]
        for method, trial, _, *values in reader:
            rows.setdefault(method, {}).setdefault(int(trial), []).append([float(v) for v in values])
    records = {
        m: {c: np.array([[r[j] for r in t[k]] for k in sorted(t)]) for j, c in enumerate(header)}
        for m, t in rows.items()
    }
    with open(out / "trials.csv", newline="") as f:
        trials = [{k: _typed(v) for k, v in row.items()} for row in csv.DictReader(f)]
    with np.load(out / "trials.npz", allow_pickle=False) as data:
        for key in data.files:
            method, trial, name = key.rsplit("/", 2)
            next(t for t in trials if t["method"] == method and t["trial"] == int(trial))[name] = data[key]
    return records, trials


def show(out: Path, spec: Any) -> str:
    """The report of a finished run, from its ``summary.json``: tables, and lines wrapped at 100 columns."""
    _need(out, "summary.json")
    items = [spec.describe(), *spec.report(json.loads((out / "summary.json").read_text()))]
    return "\n".join(format_table(x) if isinstance(x, Table) else textwrap.fill(x, WIDTH) for x in items)


def plot(out: Path, spec: Any, formats: Sequence[str] = ("png",)) -> list[str]:
    """Draw the experiment's figures from the files in ``out``, each in every format; what was written
    (or why a picture could not be, e.g. no OpenGL for a film)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    done = []
    for name, figure in spec.figure(*read_data(out)).items():
        if callable(figure):  # a picture of its own kind (a GIF): written by itself, or why not
            done.append(figure(out / name) or f"wrote {out / name}")
            continue
        FigureCanvasAgg(figure)
        for fmt in formats:
            figure.savefig(out / f"{name}.{fmt}", dpi="figure")
            done.append(f"wrote {out / name}.{fmt}")
    return done


def run(spec: Any, methods: Sequence[Any], flags: Any) -> None:
    """A command's run in ``flags.out`` (checked and claimed): config.json, the trials (continued from their
    checkpoints with ``flags.resume``), the files, summary.json (with each method's ``trial_seconds``: its
    trials' wall seconds, summed), the report, the figures."""
    out: Path = flags.out
    start = time.perf_counter()
    config = dict(format=FORMAT, version=VERSION, command=spec.command, settings=dataclasses.asdict(spec))
    config["methods"] = [{"name": m.name, "kind": m.kind, "params": dict(m.params)} for m in methods]
    for m, entry in zip(methods, config["methods"], strict=True):
        entry.update(samples_per_iteration=spec.batch(m), keep_samples=spec.keep(m))
    workers = flags.workers or spec.workers
    quiet = flags.quiet or workers != 1 or not spec.progress_lines
    lines = None if quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    with open_executor(flags.executor, flags.address, flags.workers) as executor:
        write_json(out / "config.json", {**config, **spec.provenance()})
        outcomes = run_trials(
            spec, methods, workers, executor, not flags.quiet and lines is None, out / "trials", lines
        )
    write_data(out, dict(spec.columns), outcomes)
    records, trials = read_data(out)
    seconds = {method: sum(t["seconds"] for t in ts) for method, ts in by_method(trials).items()}
    write_json(out / "summary.json", {**spec.summarise(records, trials), "trial_seconds": seconds})
    print(show(out, spec))
    for line in plot(out, spec):
        if not line.startswith("wrote"):
            print(line)
    resumed = " (this invocation)" if flags.resume is not None else ""
    print(f"{time.perf_counter() - start:.1f} s wall clock{resumed}; results in {out}/")
