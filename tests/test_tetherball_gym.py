"""hireps/Tetherball-v0 is a valid episodic Gymnasium environment (check_env) with the task's rewards."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium  # the optional extra "gym"; the test extra installs it
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hireps.tasks.gym  # noqa: F401  (registers the environments)
from hireps.tasks.tetherball import Tetherball

FIXTURES = json.loads((Path(__file__).parent / "data" / "tetherball_fixtures.json").read_text())


def test_tetherball_env_passes_check_env_and_gives_task_rewards() -> None:
    env = gymnasium.make("hireps/Tetherball-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (0,)
    assert env.action_space.shape == (29,)
    action = np.asarray(FIXTURES["left"]["action"], dtype=env.action_space.dtype)
    _, reward, terminated, truncated, _ = env.step(action)
    assert terminated and not truncated
    assert reward == pytest.approx(float(Tetherball().evaluate(action[None].astype(float))[0]))
    env.close()


def test_tetherball_env_reports_the_winding_in_info() -> None:
    env = gymnasium.make("hireps/Tetherball-v0")
    for side, sign in (("left", 1), ("right", -1)):
        env.reset(seed=0)
        action = np.asarray(FIXTURES[side]["action"], dtype=float)
        _, reward, _, _, info = env.step(action)
        ep = Tetherball().simulate(action[None])
        assert info == {
            "wound": True,
            "direction": sign,
            "speed": pytest.approx(float(ep.speed[0])),
            "diverged": False,
        }
        assert reward == pytest.approx(float(ep.reward[0]))
    env.close()


RENDER = """
import json, sys
import gymnasium, numpy as np
import hireps.tasks.gym
from hireps.tasks.tetherball.render import renderer_or_reason
from hireps.tasks.tetherball import Tetherball
renderer, why = renderer_or_reason(Tetherball(threads=1), 24, 32)
if renderer is None:
    print("NO-GL " + why); raise SystemExit(0)
env = gymnasium.make("hireps/Tetherball-v0", render_mode="rgb_array")
first = env.unwrapped.render()  # before the first step: the scene at rest (before issue 27: None)
assert first.shape == (240, 320, 3) and first.dtype == np.uint8 and first.std() > 5
import warnings
from gymnasium.utils.env_checker import check_env
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    check_env(gymnasium.make("hireps/Tetherball-v0", render_mode="rgb_array").unwrapped)
assert not [w for w in caught if "render" in str(w.message).lower()], [str(w.message) for w in caught]
env.reset(seed=0)
env.step(np.asarray(json.load(open(sys.argv[1]))["right"]["action"]))
frame = env.render()
env.close()
print("OK", frame.shape, frame.dtype, float(frame.std()))
"""


def test_tetherball_env_renders_rgb_arrays() -> None:
    import subprocess
    import sys

    fixtures = Path(__file__).parent / "data" / "tetherball_fixtures.json"
    done = subprocess.run(
        [sys.executable, "-c", RENDER, str(fixtures)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    if done.stdout.startswith("NO-GL"):
        pytest.skip(done.stdout.strip())
    words = done.stdout.split()
    assert words[:4] == ["OK", "(240,", "320,", "3)"] and words[4] == "uint8"
    assert float(words[5]) > 5  # a rendered scene, not a blank image


def test_only_mujoco_tasks_render() -> None:
    with pytest.raises(ValueError, match="does not render"):
        gymnasium.make("hireps/ViaPoint-v0", render_mode="rgb_array")
    from hireps.tasks.gym import EpisodicTaskEnv

    with pytest.raises(ValueError, match="render_mode"):
        EpisodicTaskEnv("hireps.tasks.tetherball:Tetherball", render_mode="human")
