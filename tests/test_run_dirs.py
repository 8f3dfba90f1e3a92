"""Results are never lost: every flag is checked before anything touches the disk, an --out that holds a
run is refused unless --resume or --overwrite, and --out reaches the workers as an absolute path."""

import json
import os
import re
import shutil
from pathlib import Path

import pytest

from hireps.cli import main

TINY = ["--trials", "1", "--total-samples", "60", "--methods", "reps", "--workers", "1", "--quiet"]


def _status(argv) -> int:
    """main's exit status, argparse's own errors (SystemExit) included."""
    try:
        return main([str(a) for a in argv])
    except SystemExit as exit_:
        return int(exit_.code)


def _snapshot(directory: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``directory``: relative path -> (content, mtime in ns)."""
    return {
        str(p.relative_to(directory)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def finished_once(tmp_path_factory):
    out = tmp_path_factory.mktemp("finished") / "vp"
    assert main(["viapoint", "--out", str(out), *TINY]) == 0
    return out


@pytest.fixture
def finished(finished_once, tmp_path):
    """A finished ``hireps viapoint`` run (with its checkpoints), copied for this test, and its files."""
    out = tmp_path / "vp"
    shutil.copytree(finished_once, out)
    assert (out / "trials" / "reps-0.ckpt.npz").is_file()
    return out, _snapshot(out)


BAD = {
    "negative --init-std": ["viapoint", "--init-std", "-5"],
    "a method twice": ["viapoint", "--methods", "cmaes,cmaes"],
    "no method": ["viapoint", "--methods", ""],
    "unknown method": ["viapoint", "--methods", "nope"],
    "--keep-samples -1 (argparse)": ["viapoint", "--keep-samples", "-1"],
    "fig3: an extra method twice": ["reproduce", "fig3", "--extra", "versatile,versatile"],
    "fig3: a κ twice": ["reproduce", "fig3", "--kappas", "1.0", "1.0"],
    "fig2: an N twice": ["reproduce", "fig2", "--sizes", "30", "30"],
    "fig5: negative --init-std": ["reproduce", "fig5", "--init-std", "-1"],
    "degeneration: a method twice": ["reproduce", "degeneration", "--methods", "reps,reps"],
    "degeneration: no method": ["reproduce", "degeneration", "--methods", ""],
    "degeneration: negative --init-std": ["reproduce", "degeneration", "--init-std", "-5"],
    "contextual: a method twice (argparse)": ["reproduce", "contextual", "--methods", "reps,reps"],
    "contextual: a bad --shift": ["reproduce", "contextual", "--shift", "nan"],
    "tetherball: a method twice": ["tetherball", "--methods", "hireps,hireps"],
    "tetherball: --trials 0": ["tetherball", "--trials", "0"],
    "fig8: negative --epsilon": ["reproduce", "fig8", "--epsilon", "-1"],
    "fig9: negative --reward-noise": ["reproduce", "fig9", "--reward-noise", "-1"],
    "a budget below one iteration": ["viapoint", "--total-samples", "10"],
    "degeneration: a recovery budget below one iteration": [
        "reproduce",
        "degeneration",
        "--recover-samples",
        "5",
    ],
    "contextual: a grid of one context": ["reproduce", "contextual", "--grid", "1"],
    "tetherball: --samples-per-iteration 1": ["tetherball", "--samples-per-iteration", "1"],
    "tetherball: --keep-samples -1": ["tetherball", "--keep-samples", "-1"],
    "tetherball: --workers 0 (argparse)": ["tetherball", "--workers", "0"],
    "an unknown flag": ["viapoint", "--bogus"],
    "a negative --seed": ["viapoint", "--seed", "-1"],
    "tetherball: --epsilon for the versatile optimiser": ["tetherball", "--epsilon", "0.5"],
    "tetherball: --options for REPS": ["tetherball", "--methods", "reps", "--options", "3"],
    "viapoint: --keep-samples without a method that reuses": [
        "viapoint",
        "--methods",
        "cmaes",
        "--keep-samples",
        "9",
    ],
    "fig8: --options without hireps": ["reproduce", "fig8", "--options", "3"],
}


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "--overwrite"])
@pytest.mark.parametrize("argv", list(BAD.values()), ids=list(BAD))
def test_a_bad_flag_beside_a_finished_run_changes_no_file(finished, argv, overwrite, capsys):
    out, before = finished
    assert _status([*argv, "--out", out, *(["--overwrite"] if overwrite else [])]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hireps: error: ") and err.count("\n") == 1  # one line, one style, argparse's too
    assert not re.search(r"\b[a-z]+_[a-z_]+\b", err), err  # flags as the user types them, no field names
    assert "holds" not in err  # the flag's own error, found before the directory is looked at
    assert _snapshot(out) == before  # every file byte-identical, no mtime changed, none added
    if not overwrite:
        assert main(["viapoint", "--resume", str(out), "--quiet"]) == 0  # and the run still resumes


def test_a_second_run_into_the_same_out_is_refused(finished, capsys):
    out, before = finished
    assert main(["viapoint", "--out", str(out), *TINY]) == 2
    assert capsys.readouterr().err == (
        f"hireps: error: {out} holds a viapoint run: continue it with --resume {out}, or pass --overwrite\n"
    )
    assert main(["reproduce", "fig3", "--out", str(out), "--quiet"]) == 2  # another command's run
    assert "holds a viapoint run: choose another --out, or pass --overwrite" in capsys.readouterr().err
    assert _snapshot(out) == before
    # An interrupted run (config.json and checkpoints, no results yet) is refused the same way.
    (out / "summary.json").unlink()
    (out / "records.csv").unlink()
    assert main(["viapoint", "--out", str(out), *TINY]) == 2
    (out / "config.json").unlink()  # only checkpoints left: still a run
    assert main(["viapoint", "--out", str(out), *TINY]) == 2
    assert "holds the results of an earlier run" in capsys.readouterr().err
    assert main(["viapoint", "--out", str(out), *TINY, "--overwrite"]) == 0


def test_overwrite_removes_the_old_run_first_and_nothing_else(finished, capsys):
    out, _ = finished
    (out / "notes.txt").write_text("mine")
    (out / "trials" / "stale.ckpt.npz").write_bytes(b"not a checkpoint")  # a file of the old run
    argv = ["viapoint", "--out", str(out), *TINY, "--methods", "cmaes", "--seed", "3", "--overwrite"]
    assert main(argv) == 0
    assert json.loads((out / "config.json").read_text())["settings"]["seed"] == 3
    assert (out / "notes.txt").read_text() == "mine"
    left = sorted(p.name for p in (out / "trials").iterdir())
    assert left == ["cmaes-0.ckpt.npz", "cmaes-0.csv"]  # no stale .lock file
    assert main(["viapoint", "--resume", str(out), "--overwrite"]) == 2  # one or the other
    assert "give one" in capsys.readouterr().err


def test_tetherball_degeneration_refuses_its_own_learned_directory_and_old_results(tmp_path, capsys):
    learned = tmp_path / "learned"
    tiny = ["--iterations", "2", "--samples-per-iteration", "6", "--keep-samples", "12"]
    argv = ["reproduce", "fig8", "--methods", "reps", "--trials", "1", "--out", learned, *tiny, "--quiet"]
    assert _status(argv) == 0
    before = _snapshot(learned)
    deg = ["reproduce", "tetherball-degeneration", "--learned", learned, "--iterations", "1"]
    deg += ["--samples-per-iteration", "4", "--eval-every", "1", "--quiet"]
    assert _status([*deg, "--out", learned, "--overwrite"]) == 2  # would replace its own input
    assert "is the --learned directory" in capsys.readouterr().err
    assert _snapshot(learned) == before
    out = tmp_path / "deg"
    assert _status([*deg, "--out", out]) == 0
    results = _snapshot(out)
    assert _status([*deg, "--out", out]) == 2
    assert f"{out} holds a reproduce tetherball-degeneration run: continue it with --resume" in (
        capsys.readouterr().err
    )
    assert _snapshot(out) == results
    assert _status(["reproduce", "tetherball-degeneration", "--learned", learned, "--resume", out]) == 0
    assert _status([*deg, "--out", out, "--overwrite"]) == 0


class _Reached(Exception):
    pass


# command line (without --out); every command runs its trials through `run_trials`, whose 6th argument is
# the directory its workers write into
WORKER_DIRS = {
    "viapoint": ["viapoint", *TINY],
    "fig2": ["reproduce", "fig2", "--sizes", "30", "--total-samples", "60", "--trials", "1", "--quiet"],
    "degeneration": ["reproduce", "degeneration", "--methods", "reps", "--trials", "1", "--quiet"],
    "contextual": ["reproduce", "contextual", "--methods", "reps", "--trials", "1", "--quiet"],
    "tetherball": ["tetherball", "--iterations", "1", "--quiet"],
}


@pytest.mark.parametrize("name", list(WORKER_DIRS))
def test_a_relative_out_reaches_the_workers_as_an_absolute_path(name, tmp_path, monkeypatch):
    from hireps.experiments import results

    argv, seen = WORKER_DIRS[name], []

    def capture(*args, **kwargs):
        seen.append(args[5])
        raise _Reached

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(results, "run_trials", capture)
    with pytest.raises(_Reached):
        main([*argv, "--out", "rel"])
    with pytest.raises(_Reached):  # and so does a relative --resume
        main([argv[0], *([argv[1]] if argv[0] == "reproduce" else []), "--resume", "rel", "--quiet"])
    for directory in seen:
        assert Path(directory).is_absolute() and Path(directory).is_relative_to(tmp_path / "rel")
    assert (tmp_path / "rel" / "config.json").is_file()
    assert os.path.isabs(seen[0]) and seen[0] == seen[1]


def test_a_flag_a_method_does_not_use_is_refused_with_its_name(tmp_path, capsys):
    """Before, ``hireps tetherball --epsilon 0.5`` ran the versatile optimiser, ignored --epsilon and
    recorded it."""
    assert main(["tetherball", "--epsilon", "0.5", "--out", str(tmp_path / "tb")]) == 2
    assert capsys.readouterr().err == (
        "hireps: error: --epsilon is used by hireps and reps only; not by versatile\n"
    )
    assert not (tmp_path / "tb").exists()


def test_a_negative_seed_is_refused_before_anything_is_written(tmp_path, capsys):
    """Before, --seed -1 wrote config.json, then failed with numpy's message (no flag named)."""
    assert main(["viapoint", "--seed", "-1", "--out", str(tmp_path / "vp")]) == 2
    assert capsys.readouterr().err == "hireps: error: --seed must be >= 0, got -1\n"
    assert not (tmp_path / "vp").exists()


def test_a_finished_run_leaves_no_lock_file(finished):
    out, _ = finished
    assert not list(out.rglob("*.lock"))


def test_a_run_of_an_earlier_hireps_is_refused_not_resumed(tmp_path, capsys):
    """Run directories written before issue 27 (config.json without the run format, curves.csv) cannot be
    continued by this engine: --resume refuses them with a line saying so; --overwrite replaces them."""
    old = tmp_path / "old"
    (old / "trials").mkdir(parents=True)
    (old / "config.json").write_text(json.dumps({"command": "viapoint", "seed": 0, "args": {"trials": 1}}))
    (old / "curves.csv").write_text("method,trial,iteration\n")
    (old / "trials" / "reps-0.ckpt.npz").write_bytes(b"an old checkpoint")
    before = _snapshot(old)
    assert main(["viapoint", "--resume", str(old)]) == 2
    assert f"--resume {old}: written by an earlier hireps" in capsys.readouterr().err
    assert main(["viapoint", "--out", str(old), *TINY]) == 2
    assert "holds the results of an earlier run: choose another --out" in capsys.readouterr().err
    assert _snapshot(old) == before
    assert main(["viapoint", "--out", str(old), *TINY, "--overwrite"]) == 0
    assert not (old / "curves.csv").exists() and (old / "records.csv").exists()
