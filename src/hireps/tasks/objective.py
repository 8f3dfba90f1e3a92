"""A task as a plain objective function, for black-box optimisers other than ours (pycma, nevergrad, scipy).

A *task* here is anything with ``action_dim``, ``init_mean``, ``init_cov`` and a vectorised
``evaluate(actions (n, action_dim)) -> rewards (n,)`` (`Task`); `ViaPoint` is one. `make_objective` turns it
into ``f(x) -> float`` on a single 1-D action, which is what most optimisers call::

    import cma
    import numpy as np
    from hireps.tasks import ViaPoint, make_objective

    f = make_objective(ViaPoint(), negate=True)    # cma minimises: f(w) = −R(w)
    rng = np.random.default_rng(0)
    options = {
        "CMA_stds": f.stds,                        # the task's initial search distribution
        "popsize": 30,
        "maxfevals": 6000,
        "randn": lambda lam, n: rng.standard_normal((lam, n)),
        "seed": np.nan,                            # leave numpy's global RNG alone (pycma issue #221)
        "verbose": -9,
    }
    es = cma.CMAEvolutionStrategy(f.x0, 1.0, options)
    es.optimize(f)
    print(-es.result.fbest, ViaPoint().mode_of(es.result.xbest))

The objective is a small picklable object (not a closure), so process pools can call it.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Objective", "Task", "make_objective"]

Array = NDArray[np.float64]


@runtime_checkable
class Task(Protocol):
    """An episodic black-box task: a vectorised reward of actions and an initial search distribution."""

    action_dim: int

    @property
    def init_mean(self) -> Array: ...

    @property
    def init_cov(self) -> Array: ...

    def evaluate(self, actions: ArrayLike) -> Array: ...


class Objective:
    """``f(x) = R(x)`` (or ``−R(x)`` with ``negate``) of one action; see `make_objective`.

    Attributes
    ----------
    task : Task
    negate : bool
    dimension : int
        ``task.action_dim``.
    x0 : array, shape (dimension,)
        The task's initial mean, a natural starting point.
    stds : array, shape (dimension,)
        Square roots of the diagonal of the task's initial covariance: per-coordinate initial step sizes.
    """

    def __init__(self, task: Task, negate: bool = False) -> None:
        self.task = task
        self.negate = bool(negate)
        self.dimension = int(task.action_dim)
        self.x0 = np.array(task.init_mean, dtype=np.float64)
        self.stds = np.sqrt(np.diag(np.asarray(task.init_cov, dtype=np.float64)))

    def __call__(self, x: ArrayLike) -> float:
        """The reward (or minus it) of one action ``x`` of shape (dimension,)."""
        action = np.asarray(x, dtype=np.float64)
        if action.shape != (self.dimension,):
            raise ValueError(f"expected one action of shape ({self.dimension},), got {action.shape}")
        return float(self.batch(action[None])[0])

    def batch(self, xs: ArrayLike) -> Array:
        """Values of many actions at once, shape (n,), from actions of shape (n, dimension)."""
        rewards = np.asarray(self.task.evaluate(np.asarray(xs, dtype=np.float64)), dtype=np.float64)
        return -rewards if self.negate else rewards

    def __repr__(self) -> str:
        sign = "-" if self.negate else ""
        return f"Objective({sign}{type(self.task).__name__}.evaluate, dimension={self.dimension})"


def make_objective(task: Task, negate: bool = False) -> Objective:
    """A plain callable ``f(x) -> float`` of one 1-D action, for other black-box optimisers.

    Parameters
    ----------
    task : Task
        E.g. `ViaPoint()`; anything with ``action_dim``, ``init_mean``, ``init_cov`` and ``evaluate``.
    negate : bool
        False: ``f`` is the reward, to be maximised (our convention). True: ``f`` is minus the reward, for
        minimisers such as ``cma``, ``scipy.optimize`` or nevergrad.

    Returns
    -------
    Objective
        Callable on one action of shape (action_dim,); ``f.batch(X)`` evaluates rows of ``X`` at once, and
        ``f.x0`` / ``f.stds`` describe the task's initial search distribution.
    """
    return Objective(task, negate)
