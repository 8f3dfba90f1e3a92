"""Smoke tests of every command, in a subprocess, with tiny budgets."""

import json
import subprocess
import sys

import pytest

from hireps.cli import main
from hireps.tasks import MODES


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hireps.cli", *args], capture_output=True, text=True, check=True, timeout=120
    )


def test_viapoint_writes_its_files_and_table(tmp_path):
    out = tmp_path / "vp"
    tiny = [
        "--trials",
        "2",
        "--samples-per-iteration",
        "20",
        "--total-samples",
        "100",
        "--keep-samples",
        "40",
    ]
    done = _run("viapoint", "--out", str(out), *tiny, "--workers", "2")
    for name in ("curves.csv", "summary.json", "config.json", "curves.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"versatile", "reps", "cmaes"}
    assert set(summary["versatile"]["modes"]) == set(MODES)
    for method in summary:
        assert method in done.stdout
    assert "[" in done.stderr and "6/6 trials" in done.stderr  # the progress bar
    # Same seed, one worker: identical results files.
    _run("viapoint", "--out", str(tmp_path / "vp1"), *tiny, "--workers", "1", "--quiet")
    assert (tmp_path / "vp1" / "curves.csv").read_text() == (out / "curves.csv").read_text()
    assert json.loads((tmp_path / "vp1" / "summary.json").read_text()) == summary
    _run("plot", str(out))


@pytest.mark.parametrize(
    ("figure", "flags"),
    [
        ("fig3", ["--iterations", "3", "--samples-per-iteration", "40", "--kappas", "none", "1.0"]),
        ("fig2", ["--sizes", "30", "60", "--total-samples", "120", "--keep-samples", "60"]),
        ("fig5", ["--samples-per-iteration", "40", "--total-samples", "120"]),
    ],
)
def test_reproduce_runs_tiny(tmp_path, figure, flags):
    out = tmp_path / figure
    _run("reproduce", figure, "--out", str(out), "--trials", "2", "--workers", "2", "--quiet", *flags)
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "curves.png").exists()
    if figure == "fig3":
        assert set(summary) == {"kappa=none", "kappa=1", "reps", "versatile"}
    if figure == "fig2":
        assert set(summary) == {"N30+IS", "N30", "N60+IS", "N60"}
    if figure == "fig5":
        assert (out / "trajectories_trial0.png").exists()


@pytest.mark.parametrize("command", [[], ["viapoint"], ["reproduce"], ["reproduce", "fig2"], ["plot"]])
def test_help_describes_each_command(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "usage: hireps" in text
    assert len(text.splitlines()) > 4


def test_bad_arguments_fail_cleanly(tmp_path, capsys):
    assert main(["viapoint", "--methods", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown method" in capsys.readouterr().err


def test_an_unwritable_output_directory_fails_before_any_work(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    result = subprocess.run(
        [sys.executable, "-m", "hireps.cli", "viapoint", "--out", str(blocker / "out"), "--quiet"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "hireps: error" in result.stderr and "trials" not in result.stdout


def test_version_and_python_m_hireps():
    import subprocess
    import sys

    import hireps

    out = subprocess.run(
        [sys.executable, "-m", "hireps", "--version"], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == f"hireps {hireps.__version__}"
    failed = subprocess.run(
        [sys.executable, "-m", "hireps", "no-such-command"], capture_output=True, text=True
    )
    assert failed.returncode == 2 and "invalid choice" in failed.stderr


def test_plot_of_a_run_it_cannot_redraw_is_a_clear_usage_error(tmp_path, capsys):
    out = tmp_path / "tb"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"command": "tetherball"}))
    (out / "curves.csv").write_text("method,trial,iteration,samples,mean_reward\n")  # not its columns
    assert main(["plot", str(out)]) == 2
    err = capsys.readouterr().err
    assert "tetherball run" in err and "wound" in err and "Traceback" not in err
    assert not (out / "curves.png").exists()
