"""examples/robot_loop.py: stopped and resumed (twice, mid-batch), it ends where an uninterrupted run ends."""

import importlib.util
from pathlib import Path

import numpy as np

from hireps.io import read_npz

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _robot_loop():
    spec = importlib.util.spec_from_file_location("robot_loop", EXAMPLES / "robot_loop.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_robot_loop_stopped_and_resumed_equals_an_uninterrupted_run(tmp_path, capsys):
    loop = _robot_loop()
    whole, parts = tmp_path / "whole.npz", tmp_path / "parts.npz"
    common = ["--episodes", "75", "--batch", "15", "--seed", "4"]
    uninterrupted = loop.main(["--state", str(whole), *common])
    assert len(uninterrupted.history_) == 5
    loop.main(["--state", str(parts), *common, "--stop-after", "22"])  # in the middle of the 2nd batch
    assert "stopped after episode 22" in capsys.readouterr().out
    state = read_npz(parts)
    assert int(state["loop/episode"]) == 22 and len(state["loop/rewards"]) == 7
    loop.main(["--state", str(parts), *common, "--stop-after", "30"])
    assert "resumed at episode 22" in capsys.readouterr().out
    resumed = loop.main(["--state", str(parts), *common])
    assert "resumed at episode 52" in capsys.readouterr().out
    a, b = read_npz(whole), read_npz(parts)
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key]), key
    assert np.array_equal(resumed.solutions_, uninterrupted.solutions_)
    # and the run learned something from the noisy rewards
    assert uninterrupted.history_[-1].mean_reward > uninterrupted.history_[0].mean_reward


def test_ask_tell_finds_the_four_optima_with_the_versatile_optimiser(capsys):
    import runpy

    runpy.run_path(str(EXAMPLES / "ask_tell.py"), run_name="__main__")
    first = capsys.readouterr().out.splitlines()[0]
    assert first == "VersatileHiREPS: 4 of the 4 optima within 0.05 of a solution; 4 solutions"
