"""Honest figures and tables: every listed method drawn with finite data in every panel (or named where a
statistic is undefined), percentile bands inside the attainable range, legends outside the axes, titles
that name the experiment and units on the axes; ``hireps plot DIR`` redraws each command's figures from its
files, as PNG and PDF; the via-point table fits in 100 columns and says what its numbers are."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from hireps.cli import main
from hireps.experiments.contextual import Contextual
from hireps.experiments.degeneration import Degeneration
from hireps.experiments.plotting import curves_figure
from hireps.experiments.results import read_data
from hireps.experiments.tetherball import TetherballRun
from hireps.tasks import MODES
from hireps.tasks.viapoint import ViaPoint

OPTIMA = {m: o.reward for m, o in ViaPoint().mode_optima().items()}
BEST = max(OPTIMA.values())


def _axes(fig: Figure) -> dict[str, Axes]:
    return {str(ax.get_gid()): ax for ax in fig.axes}


def _line(ax: Axes, label: str) -> Line2D:
    (line,) = [x for x in ax.get_lines() if x.get_label() == label]
    return line


def _finite(line: Line2D) -> np.ndarray:
    y = np.asarray(line.get_ydata(), dtype=float)
    return y[np.isfinite(y)]


def _band_y(ax: Axes) -> np.ndarray:
    ys = [
        path.vertices[:, 1] for c in ax.collections if isinstance(c, PolyCollection) for path in c.get_paths()
    ]
    return np.concatenate(ys)


def _legend_methods(fig: Figure) -> list[str]:
    (legend,) = fig.legends
    found = (re.match(r"(\S+) \(\d+ trials", t.get_text()) for t in legend.get_texts())
    return [m.group(1) for m in found if m]


def _assert_legends_outside(fig: Figure) -> None:
    """One figure legend, no axes legend, and the legend's box overlaps no axes' box."""
    FigureCanvasAgg(fig).draw()
    assert all(ax.get_legend() is None for ax in fig.axes)
    (legend,) = fig.legends
    box = legend.get_window_extent()
    for ax in fig.axes:
        assert not box.overlaps(ax.get_window_extent()), ax.get_gid()


def _viapoint_curves() -> dict[str, dict[str, np.ndarray]]:
    """Three methods, 10 trials, 40 iterations. Rewards are skewed (nine trials converge, one does not),
    so mean + std would rise above the optimum. "cmaes" holds each optimal mode in 3 of 10 trials (its
    median gap is undefined everywhere), "reps" holds "+-" in 6 trials until half way, then in 2."""
    trials, iterations = 10, 40
    x = np.tile(30.0 * np.arange(1, iterations + 1), (trials, 1))
    decay = np.exp(-np.arange(iterations) / 5.0)
    curves = {}
    for k, method in enumerate(["versatile", "reps", "cmaes"]):
        excess = np.full((trials, 1), 0.05 + 0.01 * k) + 5000.0 * decay
        excess[-1] += 300.0  # one trial far behind
        gap = 0.01 + 3000.0 * decay * np.ones((trials, 1))
        best = {m: OPTIMA[m] - gap for m in MODES}
        if method == "cmaes":
            for j, m in enumerate(MODES):
                best[m][:] = np.nan
                best[m][3 * j : 3 * j + 3] = (OPTIMA[m] - gap)[3 * j : 3 * j + 3] if j < 3 else np.nan
        if method == "reps":
            best["+-"][6:] = np.nan
            best["+-"][2:6, iterations // 2 :] = np.nan
        curves[method] = {
            "samples": x,
            "mean_reward": BEST - excess,
            "n_options": np.ones((trials, iterations)),
            **{f"best_{m}": best[m] for m in MODES},
        }
    return curves


def test_every_listed_method_is_drawn_in_every_viapoint_panel() -> None:
    curves = _viapoint_curves()
    fig = curves_figure(curves, OPTIMA, "hireps viapoint — test")
    axes = _axes(fig)
    assert _legend_methods(fig) == list(curves)
    note = next(t.get_text() for t in axes["gap"].texts if t.get_gid() == "not-drawn")
    for method, cols in curves.items():
        for gid in ("reward-final", "reward-all"):
            assert len(_finite(_line(axes[gid], method))) == cols["samples"].shape[1]
        final = _line(axes["reward-final"], method).get_ydata()[-1]
        low, high = axes["reward-final"].get_ylim()
        assert low < final < high  # the zoomed panel shows every method's final value
        for mode in ("+-", "-+"):
            held = _finite(_line(axes[f"held {mode}"], f"{method} {mode}"))
            assert len(held) == cols["samples"].shape[1] and held.min() >= 0 and held.max() <= 1
            if len(_finite(_line(axes["gap"], f"{method} {mode}"))) == 0:
                assert f"{method} {mode}" in note  # not drawn, and the panel says so
    assert "not drawn everywhere: cmaes +-, cmaes -+" in note
    assert "not drawn at the end: reps +-" in note
    assert len(_finite(_line(axes["gap"], "versatile +-"))) == 40
    _assert_legends_outside(fig)
    assert fig.get_suptitle().startswith("hireps viapoint")
    for ax in fig.axes:
        assert "[" in ax.get_xlabel() and "[" in ax.get_ylabel(), ax.get_gid()


def test_viapoint_bands_never_rise_above_the_optimum() -> None:
    curves = _viapoint_curves()
    rewards = curves["versatile"]["mean_reward"]
    assert (rewards.mean(0) + rewards.std(0)).max() > BEST  # what a mean ± std band would have drawn
    axes = _axes(curves_figure(curves, OPTIMA, ""))
    for gid in ("reward-final", "reward-all"):
        band = _band_y(axes[gid])
        assert band.max() <= BEST + 1e-9
        assert band.min() >= min(c["mean_reward"].min() for c in curves.values()) - 1e-9


def _tetherball_curves() -> dict[str, dict[str, np.ndarray]]:
    """Two methods, 5 trials, 20 iterations of 10 episodes; "hireps" winds in every episode in 4 trials
    and never in one (mean + std of the fraction: 1.2); option means evaluated every 5 iterations."""
    trials, iterations, n = 5, 20, 10
    samples = np.tile(n * np.arange(1, iterations + 1.0), (trials, 1))
    evaluated = np.where((np.arange(1, iterations + 1) % 5 == 0), 1.0, -1.0) * np.ones((trials, 1))
    curves = {}
    for name, wound, right in (("hireps", [n, n, n, n, 0], 2), ("reps", [3, 4, 5, 6, 7], 0)):
        w = np.array(wound, dtype=float)[:, None] * np.ones(iterations)
        curves[name] = {
            "samples": samples,
            "mean_reward": np.where(w > 0, 2.0, -1.0) + 0.01 * np.arange(iterations),
            "wound": w,
            "left": w,
            "right": np.zeros_like(w),
            "n_options": np.full_like(w, 3.0 if name == "hireps" else 1.0),
            "options_left": np.where(evaluated > 0, 1.0, np.nan),
            "options_right": np.where(evaluated > 0, float(right), np.nan),
        }
    return curves


def test_tetherball_figure_is_honest() -> None:
    curves = _tetherball_curves()
    wound = curves["hireps"]["wound"] / 10
    assert (wound.mean(0) + wound.std(0)).max() > 1  # what a mean ± std band would have drawn
    fig = _tetherball_figure(curves)
    axes = _axes(fig)
    assert _legend_methods(fig) == ["hireps", "reps"]
    for name in curves:
        assert len(_finite(_line(axes["reward"], name))) == 20
        assert len(_finite(_line(axes["wound"], name))) == 20
        for what in ("both", "any"):
            fractions = _finite(_line(axes["options"], f"{name} {what}"))
            assert len(fractions) == 4 and fractions.min() >= 0 and fractions.max() <= 1
    band = _band_y(axes["wound"])
    assert band.min() >= 0 and band.max() <= 1
    np.testing.assert_array_equal(_finite(_line(axes["options"], "reps both")), 0.0)
    _assert_legends_outside(fig)
    assert fig.get_suptitle().startswith("hireps tetherball")
    for ax in fig.axes:
        assert "[" in ax.get_xlabel() and "[" in ax.get_ylabel(), ax.get_gid()


def _tetherball_figure(records):
    """The curves figure of a tetherball run of these records (their final options: none winds)."""
    spec = TetherballRun(iterations=20, samples_per_iteration=10, methods=("hireps", "reps"), trials=5)
    empty = {k: np.zeros(0, dtype=int) for k in ("option_direction", "reference_direction")}
    trials = [{"method": m, "trial": k, **empty} for m in records for k in range(5)]
    for t in trials:
        t.update(option_speed=np.zeros(0), option_means=np.zeros((0, 29)))
    return spec.figure(records, trials)["curves"]


# ------------------------------------------------------------------------------------------------------
# hireps plot DIR: every command's output, PNG and PDF, the same figure the command drew
# ------------------------------------------------------------------------------------------------------


def _replot(out: Path, figure: str, capsys: pytest.CaptureFixture[str]) -> None:
    """``hireps plot out`` rewrites ``figure`` byte for byte (the same figure from the files) and a PDF;
    nothing else in ``out`` changes but the PDFs of the other figures."""
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    capsys.readouterr()
    assert main(["plot", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out / figure}" in printed
    pdf = (out / figure).with_suffix(".pdf")
    assert pdf.read_bytes().startswith(b"%PDF") and f"wrote {pdf}" in printed
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and p.suffix != ".pdf"}
    assert after == before


VIAPOINT_TINY = ["--trials", "2", "--samples-per-iteration", "20", "--total-samples", "200"]


def test_plot_redraws_a_viapoint_run_and_its_table_fits(tmp_path: Path, capsys) -> None:
    out = tmp_path / "vp"
    flags = [*VIAPOINT_TINY, "--keep-samples", "40", "--workers", "1", "--quiet", "--faithful"]
    assert main(["viapoint", "--out", str(out), *flags]) == 0
    table = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    lines = table.splitlines()
    assert max(len(line) for line in lines) <= 100
    assert (
        "mean ± std over trials" in table and "trial time [s]" in table and "95% bootstrap interval" in table
    )
    for method, s in summary.items():  # the summary's numbers, as printed before
        if method == "trial_seconds":
            continue
        (row,) = [line for line in lines if line.startswith(f"{method} ")]
        assert f"{s['mean_reward']:.1f} ± " in row
        for m in MODES:
            best = s["modes"][m]["best_option_reward"]
            found = f"{round(s['modes'][m]['found_fraction'] * 2)}/2"
            assert any(
                method in line and found in line and (best is None or f"{best:.2f}" in line) for line in lines
            )
    curves = read_data(out)[0]
    fig = curves_figure(curves, OPTIMA, "x")
    assert _legend_methods(fig) == [m for m in summary if m != "trial_seconds"]
    _replot(out, "curves.png", capsys)
    assert main(["plot", str(out), "--formats", "svg"]) == 0
    assert (out / "curves.svg").read_text().lstrip().startswith("<?xml")
    assert main(["viapoint", "--out", str(out), *flags, "--overwrite"]) == 0
    assert not (out / "curves.pdf").exists() and not (out / "curves.svg").exists()  # --overwrite removes them


def test_plot_redraws_a_tetherball_run(tmp_path: Path, capsys) -> None:
    out = tmp_path / "tb"
    assert (
        main(
            ["tetherball", "--out", str(out), "--iterations", "2", "--samples-per-iteration", "6", "--quiet"]
        )
        == 0
    )
    _replot(out, "curves.png", capsys)
    for name in ("topview.png", "swings.png", "filmstrip.png"):  # redrawn from the files too
        assert (out / name).with_suffix(".pdf").read_bytes().startswith(b"%PDF")


def test_plot_redraws_degeneration_and_contextual_runs(tmp_path: Path, capsys) -> None:
    deg, ctx = tmp_path / "deg", tmp_path / "ctx"
    common = ["--trials", "2", "--workers", "1", "--quiet"]
    deg_flags = ["--samples-per-iteration", "20", "--total-samples", "60", "--recover-samples", "40"]
    assert main(["reproduce", "degeneration", "--out", str(deg), *deg_flags, *common]) == 0
    ctx_flags = ["--samples-per-iteration", "50", "--total-samples", "150", "--grid", "21"]
    assert (
        main(["reproduce", "contextual", "--out", str(ctx), *ctx_flags, "--keep-samples", "100", *common])
        == 0
    )
    _replot(deg, "degeneration.png", capsys)
    _replot(ctx, "contextual.png", capsys)
    spec = Degeneration(trials=2, samples_per_iteration=20, total_samples=60, recover_samples=40)
    records, trials = read_data(deg)
    fig = spec.figure(records, trials)["degeneration"]
    assert _legend_methods(fig) == list(records)
    for method in records:
        gap = _finite(_line(_axes(fig)["gap"], method))
        assert len(gap) == 3 + 1 + 2 and np.all(gap >= 1e-3 - 1e-12)  # learn, the change, recover; floored
    _assert_legends_outside(fig)
    spec = Contextual(trials=2, samples_per_iteration=50, total_samples=150, grid=21, keep_samples=100)
    records, trials = read_data(ctx)
    fig = spec.figure(records, trials)["contextual"]
    optimum = spec._exact()[2]
    for method in records:
        assert len(_finite(_line(_axes(fig)["rewards"], f"{method} (median of 2 trials)"))) == 21
    band = _band_y(_axes(fig)["rewards"])
    assert band.min() >= -optimum.max() - 1e-9  # no band below the best possible −reward
    _assert_legends_outside(fig)


def test_plot_says_clearly_what_it_cannot_draw(tmp_path: Path, capsys) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["plot", str(empty)]) == 2
    assert "not a hireps results directory" in capsys.readouterr().err
    old = tmp_path / "old"  # written by an earlier hireps
    old.mkdir()
    (old / "config.json").write_text(json.dumps({"command": "reproduce fig8"}))
    assert main(["plot", str(old)]) == 2
    assert "written by an earlier hireps" in capsys.readouterr().err
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    config = {"format": "hireps-run", "version": 2, "command": "viapoint", "settings": {}}
    from dataclasses import asdict

    from hireps.experiments.viapoint import ViaPointRun

    config["settings"] = json.loads(json.dumps(asdict(ViaPointRun())))
    (unfinished / "config.json").write_text(json.dumps(config))
    assert main(["plot", str(unfinished)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["plot", str(unfinished), "--formats", "png,jpg"]) == 2
    assert "--formats" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.rglob("*.p*")) == []  # nothing drawn
