"""Results on disk and on screen: per-iteration CSV, JSON summary, and the text table.

``curves.csv`` has one row per method, trial and iteration with the columns of `CURVE_COLUMNS`.
``summary.json`` maps each method name to ``{"mean_reward": float, "modes": {label: {"optimum": float,
"best_option_reward": float | null, "found_fraction": float}}}``.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..tasks.viapoint import MODES, ViaPoint
from .engine import write_json, write_records
from .runner import TrialResult

__all__ = [
    "CURVE_COLUMNS",
    "FOUND_WITHIN",
    "TABLE_NOTE",
    "Curves",
    "curves_from_results",
    "format_table",
    "read_curves",
    "summarise",
    "write_curves",
    "write_json",
]

FOUND_WITHIN = 2.0
"""A mode counts as found when an option mean in it has a reward within this of the mode's exact optimum."""

CURVE_COLUMNS: tuple[str, ...] = (
    "method",
    "trial",
    "iteration",
    "samples",
    "mean_reward",
    "n_options",
    *(f"best_{m}" for m in MODES),
)

Curves = dict[str, dict[str, NDArray[np.float64]]]
"""Method → column → array of shape (n_trials, n_iterations), from `curves_from_results` or `read_curves`."""


def curves_from_results(results: Sequence[TrialResult]) -> Curves:
    """Stack the per-iteration records of each method into (n_trials, n_iterations) arrays."""
    curves: Curves = {}
    for method in dict.fromkeys(r.method for r in results):
        rs = sorted((r for r in results if r.method == method), key=lambda r: r.trial)
        columns = {
            "samples": np.array([r.samples for r in rs], dtype=float),
            "mean_reward": np.array([r.mean_reward for r in rs]),
            "n_options": np.array([r.n_options for r in rs], dtype=float),
        }
        for j, m in enumerate(MODES):
            columns[f"best_{m}"] = np.array([r.best_mode_reward[:, j] for r in rs])
        curves[method] = columns
    return curves


def write_curves(path: Path, results: Sequence[TrialResult]) -> None:
    """Write ``curves.csv``: one row per method, trial and iteration (NaN: no option in that mode)."""
    columns = {c: "int" if c in ("samples", "n_options") else "float" for c in CURVE_COLUMNS[3:]}
    rows = []
    for r in results:
        records = {"samples": r.samples, "mean_reward": r.mean_reward, "n_options": r.n_options}
        records.update({c: r.best_mode_reward[:, j] for j, c in enumerate(CURVE_COLUMNS[6:])})
        rows.append((r.method, r.trial, records))
    write_records(path, columns, rows)


def read_curves(path: Path) -> Curves:
    """Read a ``curves.csv`` written by `write_curves` back into `Curves`."""
    rows: dict[str, dict[int, list[dict[str, str]]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            rows.setdefault(row["method"], {}).setdefault(int(row["trial"]), []).append(row)
    curves: Curves = {}
    for method, trials in rows.items():
        ordered = [sorted(trials[k], key=lambda r: int(r["iteration"])) for k in sorted(trials)]
        curves[method] = {
            col: np.array([[float(r[col]) for r in trial] for trial in ordered]) for col in CURVE_COLUMNS[3:]
        }
    return curves


def summarise(results: Sequence[TrialResult], task: ViaPoint) -> dict[str, Any]:
    """The ``summary.json`` content: per method, final sampling-average reward and per-mode results.

    ``best_option_reward`` averages, over the trials that end with an option mean in the mode, the best
    such mean's reward (``None`` if no trial does); ``found_fraction`` is the fraction of all trials in
    which that reward is within `FOUND_WITHIN` of the exact optimum.
    """
    optima = task.mode_optima()
    summary: dict[str, Any] = {}
    for method, cols in curves_from_results(results).items():
        modes: dict[str, dict[str, float | None]] = {}
        for m in MODES:
            best = cols[f"best_{m}"][:, -1]
            held = ~np.isnan(best)
            optimum = optima[m].reward
            found = held & (optimum - np.where(held, best, -np.inf) <= FOUND_WITHIN)
            modes[m] = {
                "optimum": optimum,
                "best_option_reward": float(np.mean(best[held])) if held.any() else None,
                "found_fraction": float(np.mean(found)),
            }
        summary[method] = {"mean_reward": float(np.mean(cols["mean_reward"][:, -1])), "modes": modes}
    return summary


def format_table(summary: dict[str, Any], curves: Curves, seconds: dict[str, float] | None = None) -> str:
    """The text tables of the via-point commands (at most 100 columns), from ``summary.json``'s content and
    the curves it was computed from (for the spreads, which ``summary.json`` does not hold).

    First table, per method: the final sampling-average reward, mean ± std over trials, and with
    ``seconds`` the wall-clock seconds of the method's trials summed over its trials. Second table, per
    mode and method: *held*, the trials that end with an option mean in the mode; *best option reward*,
    the reward of each such trial's best option mean in the mode, mean ± std over the held trials (``-``
    where none); *gap*, the mode's exact optimum − that mean; *found*, the trials within `FOUND_WITHIN` of
    the optimum. The means and ``found`` are those of ``summary.json``.
    """
    width = max(10, *(len(m) + 2 for m in summary))
    lines = [
        f"{'':<{width}} {'final sampling-avg reward':>26}"
        + ("" if seconds is None else f" {'trial time [s]':>15}"),
        f"{'method':<{width}} {'mean ± std over trials':>26}"
        + ("" if seconds is None else f" {'(wall, summed)':>15}"),
    ]
    for method, s in summary.items():
        spread = np.std(curves[method]["mean_reward"][:, -1])
        reward = f"{s['mean_reward']:.1f} ± {spread:.1f}"
        line = f"{method:<{width}} {reward:>26}"
        if seconds is not None:
            line += f" {seconds.get(method, float('nan')):>15.1f}"
        lines.append(line)
    lines += [
        "",
        f"{'mode':<5} {'optimum':>8}  {'method':<{width}} {'held':>6}  {'best option reward':>20} "
        f"{'gap':>8} {'found':>6}",
    ]
    for m in MODES:
        for k, (method, s) in enumerate(summary.items()):
            cell = s["modes"][m]
            last = curves[method][f"best_{m}"][:, -1]
            held = last[~np.isnan(last)]
            n = len(last)
            best = cell["best_option_reward"]
            if best is None:
                reward = "-"
            else:  # no spread to show over one trial
                reward = f"{best:.2f}" + (f" ± {np.std(held):.2f}" if len(held) > 1 else "")
            gap = "-" if best is None else f"{cell['optimum'] - best:.3g}"
            found = round(cell["found_fraction"] * n)
            head = f"{m:<5} {cell['optimum']:>8.2f}" if k == 0 else f"{'':<5} {'':>8}"
            counts = f"{len(held)}/{n}", f"{found}/{n}"
            lines.append(f"{head}  {method:<{width}} {counts[0]:>6}  {reward:>20} {gap:>8} {counts[1]:>6}")
    return "\n".join(lines)


TABLE_NOTE = (
    "held: trials ending with an option mean in the mode; best option reward: per held trial, the\n"
    "reward of its best option mean in the mode, mean ± std over the held trials; gap: the mode's\n"
    f"optimum − that mean; found: trials with an option mean within {FOUND_WITHIN} of the optimum."
)
"""What the columns of `format_table` mean (printed under it)."""
