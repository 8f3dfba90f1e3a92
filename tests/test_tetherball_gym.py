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
