"""Every command with tiny budgets, its help, its files, and `hireps show`."""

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


TINY = ["--trials", "2", "--samples-per-iteration", "20", "--total-samples", "100", "--keep-samples", "40"]


def test_viapoint_writes_its_files_and_table(tmp_path):
    out = tmp_path / "vp"
    done = _run("viapoint", "--out", str(out), *TINY, "--workers", "2")
    for name in ("records.csv", "trials.csv", "trials.npz", "summary.json", "config.json", "curves.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"versatile", "reps", "cmaes", "trial_seconds"}
    assert set(summary["versatile"]["modes"]) == set(MODES)
    for method in ("versatile", "reps", "cmaes"):
        assert method in done.stdout
    assert "[" in done.stderr and "6/6 trials" in done.stderr  # the progress bar
    # Same seed, one worker: identical results files.
    _run("viapoint", "--out", str(tmp_path / "vp1"), *TINY, "--workers", "1", "--quiet")
    for name in ("records.csv", "trials.npz"):
        assert (tmp_path / "vp1" / name).read_bytes() == (out / name).read_bytes()
    again = json.loads((tmp_path / "vp1" / "summary.json").read_text())
    assert {k: v for k, v in again.items() if k != "trial_seconds"} == {
        k: v for k, v in summary.items() if k != "trial_seconds"
    }


def test_show_prints_a_finished_runs_table_again(tmp_path, capsys):
    out = tmp_path / "vp"
    assert main(["viapoint", "--out", str(out), *TINY, "--workers", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert main(["show", str(out)]) == 0
    shown = capsys.readouterr().out
    assert shown.strip() and shown in printed  # the same table (the run's last line, its time, aside)
    assert main(["show", str(tmp_path / "none")]) == 2
    (out / "summary.json").unlink()
    assert main(["show", str(out)]) == 2
    assert "unfinished? continue it with --resume" in capsys.readouterr().err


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
    assert (
        main(["reproduce", figure, "--out", str(out), "--trials", "2", "--workers", "2", "--quiet", *flags])
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "curves.png").exists()
    methods = set(summary) - {"trial_seconds", "options"}
    if figure == "fig3":
        assert methods == {"kappa=none", "kappa=1", "reps", "versatile"}
    if figure == "fig2":
        assert methods == {"N30+IS", "N30", "N60+IS", "N60"}
    if figure == "fig5":
        assert (out / "trajectories_trial0.png").exists() and len(summary["options"]) == 2


@pytest.mark.parametrize(
    "command", [[], ["viapoint"], ["reproduce"], ["reproduce", "fig2"], ["plot"], ["show"]]
)
def test_help_describes_each_command(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "usage: hireps" in text and len(text.splitlines()) > 4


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
    import hireps

    out = subprocess.run(
        [sys.executable, "-m", "hireps", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"hireps {hireps.__version__}"
    failed = subprocess.run(
        [sys.executable, "-m", "hireps", "no-such-command"], capture_output=True, text=True
    )
    assert failed.returncode == 2 and "invalid choice" in failed.stderr


@pytest.mark.parametrize(
    "slow", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["via point", "tetherball"]
)
def test_every_table_fits_in_100_columns(tmp_path, capsys, slow):
    """Before, tetherball's table was up to 238 columns wide."""
    degeneration = "reproduce degeneration --trials 2 --samples-per-iteration 20 --total-samples 60"
    tetherball = "tetherball --iterations 2 --samples-per-iteration 6 --methods hireps,reps --options 3"
    runs = {
        "viapoint": ["viapoint", *TINY, "--faithful"],
        "degeneration": [*degeneration.split(), "--recover-samples", "40"],
        "tetherball": [*tetherball.split(), "--min-options", "2", "--keep-samples", "12", "--trials", "2"],
    }
    for name, argv in runs.items():
        if (name == "tetherball") != slow:
            continue
        assert main([*argv, "--out", str(tmp_path / name), "--workers", "1", "--quiet"]) == 0
        lines = capsys.readouterr().out.splitlines()[:-1]  # the last: the time and the (long) --out path
        assert max(len(line) for line in lines) <= 100, (name, max(lines, key=len))
