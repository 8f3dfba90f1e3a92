"""Gymnasium environments of the tasks, episodic ("black-box") style: one step is one whole movement.

Needs the optional extra ``hireps[gym]``; ``import hireps`` never imports Gymnasium. Importing this module
registers the environments (`register_envs`, idempotent):

================================  ========================================  ==============  ===========
id                                task                                      action          observation
================================  ========================================  ==============  ===========
``hireps/ViaPoint-v0``            `hireps.tasks.ViaPoint` (10 DMP weights)  Box(10), ±50 σ  Box(0)
``hireps/Tetherball-v0``          ``tasks.tetherball.Tetherball`` (29-D)    Box(29), ±10 σ  Box(0)
``hireps/ContextualViaPoint-v0``  ``ContextualViaPoint`` (10 DMP weights)   Box(10), ±50 σ  Box(1)
================================  ========================================  ==============  ===========

::

    import gymnasium as gym
    import hireps.tasks.gym  # noqa: F401  (registers; or gym.make("hireps.tasks.gym:hireps/ViaPoint-v0"))

    env = gym.make("hireps/ViaPoint-v0")
    context, info = env.reset(seed=0)      # the context: empty, shape (0,), for a task without one
    _, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert terminated and not truncated    # every episode is one step

Gymnasium 1.x no longer discovers plugin environments through package entry points (the
``gymnasium.envs`` entry-point group of gym < 1.0 is gone), so registration is by import, as for
``ale_py``; ``gym.make("hireps.tasks.gym:hireps/ViaPoint-v0")`` does the import itself.

Choices, documented once:

* **Observation.** `reset` returns the task's context. The via-point task and tetherball have none; their
  observation space is an empty ``Box`` of shape (0,) — it passes ``check_env`` without a warning, where
  a constant 1-D zero draws "maximum and minimum values are equal". A contextual task (one with
  ``context_dim > 0``, ``sample_contexts(n, rng)`` and ``evaluate(actions, contexts)``, such as
  `hireps.tasks.contextual_viapoint.ContextualViaPoint`) gets a ``Box(context_dim)`` bounded by its
  ``context_range = (low, high)`` if it has one (unbounded otherwise), and a context drawn from the
  environment's ``np_random`` on each reset.
* **Action space.** ``Box(init_mean − k·σ, init_mean + k·σ)`` with σ the square roots of the diagonal of
  the task's ``init_cov`` and ``k = action_bound``. For the via-point task ``k = 50``: the largest
  optimal weight is 35 σ (mode "++"), so every mode's exact optimum lies inside. Actions are *not*
  clipped — the box describes where solutions lie (and what ``action_space.sample()`` draws from); the
  task is defined everywhere. Gymnasium's checker recommends a normalised [−1, 1] box; we keep task
  units so that an action means the same here as in ``task.evaluate``.
* **Episodes.** `step` evaluates the action in the current context and returns its reward with
  ``terminated=True``; a second `step` without a `reset` in between raises ``RuntimeError``.
* **Seeding.** ``reset(seed=...)`` seeds the environment's own ``np_random`` (no global RNG); the tasks
  here are deterministic, so the seed matters only for contexts.
* **Lazy tasks.** An environment is registered with its task as an import string
  (``"hireps.tasks.tetherball:Tetherball"``), imported only by ``gym.make``; the MuJoCo model is not
  loaded until an environment is made.
"""

from __future__ import annotations

import importlib
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from .objective import Task

__all__ = ["ENVIRONMENTS", "EpisodicTaskEnv", "register_envs"]

Array = NDArray[np.float64]

ENVIRONMENTS: dict[str, dict[str, Any]] = {
    "hireps/ViaPoint-v0": {"task": "hireps.tasks.viapoint:ViaPoint", "action_bound": 50.0},
    "hireps/Tetherball-v0": {"task": "hireps.tasks.tetherball:Tetherball", "action_bound": 10.0},
    "hireps/ContextualViaPoint-v0": {
        "task": "hireps.tasks.contextual_viapoint:ContextualViaPoint",
        "action_bound": 50.0,
    },
}
"""Registered ids → keyword arguments of `EpisodicTaskEnv`."""


def _load_task(spec: str, kwargs: dict[str, Any]) -> Task:
    module_name, _, name = spec.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), name)
    except (ImportError, AttributeError) as exc:
        raise ImportError(f"cannot load the task {spec!r} ({exc})") from exc
    task = factory(**kwargs)
    if not isinstance(task, Task):
        raise TypeError(f"{spec} is not a task (needs action_dim, init_mean, init_cov and evaluate)")
    return task


class EpisodicTaskEnv(gymnasium.Env[Array, Array]):
    """A task as a one-step Gymnasium environment: ``reset() -> context``, ``step(action) -> reward``.

    Parameters
    ----------
    task : Task or str
        The task object, or ``"module:factory"`` to build it from (imported here, not at registration).
    task_kwargs : dict, optional
        Keyword arguments of the factory, e.g. ``gym.make("hireps/ViaPoint-v0", task_kwargs={"init_std":
        2000.0})``.
    action_bound : float
        Half-width of the action box in initial standard deviations (see the module docstring).
    render_mode : None or "rgb_array"
        ``"rgb_array"`` (tetherball only: tasks with a MuJoCo ``model``): `render` returns an image of the
        last episode, the moment the ball wound round the pole (or the episode's end), shape (240, 320, 3).

    A task with ``simulate`` (tetherball) also reports in ``info`` of each step: ``wound``, ``direction``
    (+1 left, −1 right, 0), ``speed`` (m/s when winding) and ``diverged``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 15}  # noqa: RUF012

    def __init__(
        self,
        task: Task | str,
        task_kwargs: dict[str, Any] | None = None,
        action_bound: float = 10.0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: None or 'rgb_array'")
        if not (np.isfinite(action_bound) and action_bound > 0):
            raise ValueError(f"action_bound must be a positive number, got {action_bound!r}")
        self.task: Task = _load_task(task, task_kwargs or {}) if isinstance(task, str) else task
        renders = hasattr(self.task, "model")  # a MuJoCo task
        if render_mode is not None and not renders:
            raise ValueError(f"render_mode {render_mode!r}: {type(self.task).__name__} does not render")
        self.metadata = {"render_modes": ["rgb_array"] if renders else [], "render_fps": 15}
        self._last_action: Array | None = None
        self._last_time = 0.0
        self._renderer: Any = None
        self.render_mode = render_mode
        mean = np.asarray(self.task.init_mean, dtype=np.float64)
        std = np.sqrt(np.diag(np.asarray(self.task.init_cov, dtype=np.float64)))
        self.action_space = spaces.Box(mean - action_bound * std, mean + action_bound * std, dtype=np.float64)
        self.context_dim = int(getattr(self.task, "context_dim", 0))
        if self.context_dim > 0:
            low, high = getattr(self.task, "context_range", (-np.inf, np.inf))
            self.observation_space = spaces.Box(low, high, shape=(self.context_dim,), dtype=np.float64)
        else:
            self.observation_space = spaces.Box(0.0, 0.0, shape=(0,), dtype=np.float64)
        self._context: Array = np.zeros(self.context_dim)
        self._episode_open = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        """Start an episode: seed ``np_random`` if ``seed`` is given, draw the context and return it."""
        super().reset(seed=seed)
        if self.context_dim > 0:
            contexts = self.task.sample_contexts(1, self.np_random)  # type: ignore[attr-defined]
            self._context = np.asarray(contexts, dtype=np.float64).reshape(self.context_dim)
        self._episode_open = True
        return self._context.copy(), {}

    def step(self, action: Array) -> tuple[Array, SupportsFloat, bool, bool, dict[str, Any]]:
        """Run one whole movement: the action's reward, with ``terminated=True``."""
        if not self._episode_open:
            raise RuntimeError("call reset() before step(): every episode is one step")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        info: dict[str, Any] = {}
        if self.context_dim > 0:
            rewards = self.task.evaluate(a[None], self._context[None])  # type: ignore[call-arg]
        elif hasattr(self.task, "simulate"):
            ep = self.task.simulate(a[None], keep_paths=self.render_mode is not None)
            rewards = ep.reward
            info = {
                "wound": bool(ep.wound[0]),
                "direction": int(ep.direction[0]),
                "speed": float(ep.speed[0]),
                "diverged": bool(ep.diverged[0]),
            }
            if self.render_mode is not None:
                self._last_action, self._last_time = a.copy(), self._moment(ep)
        else:
            rewards = self.task.evaluate(a[None])
        self._episode_open = False
        return self._context.copy(), float(np.asarray(rewards)[0]), True, False, info

    def _moment(self, ep: Any) -> float:
        """When the ball wound in the episode ``ep`` (its end if it did not)."""
        task: Any = self.task
        if not ep.wound[0] or ep.ball_path is None:
            return float(task.episode_duration)
        p, pole = ep.ball_path[0], np.asarray(task.scene.pole_xy)
        theta = np.unwrap(np.arctan2(p[:, 1] - pole[1], p[:, 0] - pole[0]))
        return float(np.argmax(np.abs(theta - theta[0]) >= np.pi) * task.dt)

    def render(self) -> Any:
        """The last episode at the moment the ball wound (``render_mode="rgb_array"``); before the first
        step, the scene at rest (every action starts from that state)."""
        if self.render_mode is None:
            return None
        from .tetherball.render import episode_frames, renderer_or_reason

        if self._renderer is None:
            self._renderer, why = renderer_or_reason(self.task, 240, 320)  # type: ignore[arg-type]
            if self._renderer is None:
                raise RuntimeError(why)
        task: Any = self.task
        if self._last_action is None:
            return episode_frames(task, task.init_mean, [0.0], self._renderer)[0]
        return episode_frames(task, self._last_action, [self._last_time], self._renderer)[0]

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


def register_envs() -> None:
    """Register every id of `ENVIRONMENTS` with Gymnasium (once; later calls do nothing)."""
    for env_id, kwargs in ENVIRONMENTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point="hireps.tasks.gym:EpisodicTaskEnv", kwargs=dict(kwargs))


register_envs()
