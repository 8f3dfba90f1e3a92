"""Gymnasium environments: one step is one whole movement, the API passes Gymnasium's own checker."""

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hireps.tasks.gym  # noqa: F401  (registers the environments)
from hireps.tasks import MODES, ViaPoint
from hireps.tasks.gym import EpisodicTaskEnv

# Gymnasium's advice for policy-gradient agents; our boxes are in task units on purpose (module docstring).
NORMALISED_BOX_ADVICE = "we recommend using a symmetric and normalized space"


def _check_env_cleanly(env: gym.Env) -> None:
    """check_env passes and warns about nothing but the normalised-box advice."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=env.spec is None)  # no spec: no registered render modes to try
    others = [str(w.message) for w in caught if NORMALISED_BOX_ADVICE not in str(w.message)]
    assert others == []


def test_importing_hireps_does_not_import_gymnasium_or_dask():
    code = (
        "import sys, hireps, hireps.tasks, hireps.experiments, hireps.cli\n"
        "assert not {'gymnasium', 'distributed', 'dask'} & set(sys.modules), 'imported'\n"
        "import gymnasium as gym\n"
        "env = gym.make('hireps.tasks.gym:hireps/ViaPoint-v0')\n"  # the id form that imports the module
        "print(env.spec.id)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "hireps/ViaPoint-v0"


def test_viapoint_env_passes_check_env():
    env = gym.make("hireps/ViaPoint-v0")
    _check_env_cleanly(env.unwrapped)
    env.close()


def test_one_step_is_one_episode_with_the_task_reward():
    env = gym.make("hireps/ViaPoint-v0")
    task = ViaPoint()
    context, info = env.reset(seed=0)
    assert context.shape == (0,) and info == {}
    w = task.mode_optima()["+-"].weights
    obs, reward, terminated, truncated, _ = env.step(w)
    assert obs.shape == (0,) and terminated and not truncated
    assert reward == task.evaluate(w)[0]  # exactly the task's number
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(w)  # the episode is over
    env.reset()
    assert env.step(np.zeros(10))[1] == task.evaluate(np.zeros((1, 10)))[0]


def test_the_action_box_contains_every_modes_optimum():
    env = gym.make("hireps/ViaPoint-v0")
    box = env.action_space
    assert isinstance(box, gym.spaces.Box) and box.shape == (10,)
    assert np.allclose(box.high, 50 * 500.0) and np.allclose(box.low, -50 * 500.0)
    for optimum in ViaPoint().mode_optima().values():
        assert optimum.weights in box
    assert set(ViaPoint().mode_of(np.array([box.sample() for _ in range(400)]))) == set(MODES)


def test_task_kwargs_reach_the_task():
    env = gym.make("hireps/ViaPoint-v0", task_kwargs={"init_std": 100.0})
    assert np.allclose(env.action_space.high, 50 * 100.0)


class _LinearQuadratic:
    """A contextual toy task: reward −‖a − s‖², contexts uniform in [−1, 1]²."""

    action_dim = 2
    context_dim = 2
    context_range = (-1.0, 1.0)
    init_mean = np.zeros(2)
    init_cov = np.eye(2)

    def sample_contexts(self, n, rng):
        return rng.uniform(-1.0, 1.0, (n, 2))

    def evaluate(self, actions, contexts):
        return -np.sum((np.asarray(actions) - np.asarray(contexts)) ** 2, axis=1)


def test_a_contextual_env_returns_contexts_drawn_from_its_own_np_random():
    env = EpisodicTaskEnv(_LinearQuadratic(), action_bound=3.0)
    _check_env_cleanly(env)
    s1, _ = env.reset(seed=7)
    s2, _ = env.reset(seed=7)
    s3, _ = env.reset(seed=8)
    assert np.array_equal(s1, s2) and not np.array_equal(s1, s3)
    assert np.array_equal(s1, np.random.default_rng(7).uniform(-1.0, 1.0, 2))  # seeded as Gymnasium does
    env.reset(seed=7)
    assert env.step(s1)[1] == 0.0  # the action equal to the context is optimal
    assert env.observation_space.shape == (2,)


def test_tetherball_is_registered_without_importing_its_task():
    spec = gym.spec("hireps/Tetherball-v0")
    assert spec.entry_point == "hireps.tasks.gym:EpisodicTaskEnv"
    assert spec.kwargs["task"] == "hireps.tasks.tetherball:Tetherball"


def test_a_missing_task_is_a_clear_error():
    with pytest.raises(ImportError, match="cannot load the task"):
        EpisodicTaskEnv("hireps.tasks.viapoint:NoSuchTask")


def test_contextual_viapoint_env_passes_check_env_and_scores_like_its_task():
    from hireps.tasks.contextual_viapoint import ContextualViaPoint

    env = gym.make("hireps/ContextualViaPoint-v0")
    _check_env_cleanly(env.unwrapped)
    context, _ = env.reset(seed=3)
    assert context.shape == (1,) and -1.0 <= context[0] <= 1.0
    action = env.action_space.sample()
    reward = env.step(action)[1]
    task = ContextualViaPoint()
    expected = task.evaluate(action[None].astype(float), context[None].astype(float))[0]
    assert reward == pytest.approx(float(expected))
