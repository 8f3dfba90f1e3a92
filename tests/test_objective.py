"""make_objective: a task as f(x) -> float for other optimisers; pycma finds a via-point optimum with it."""

import pickle

import numpy as np
import pytest

from hireps.tasks import MODES, ViaPoint, make_objective


def test_the_objective_is_the_task_reward_of_one_action():
    task = ViaPoint()
    w = np.random.default_rng(0).normal(0.0, 500.0, (5, 10))
    f, g = make_objective(task), make_objective(task, negate=True)
    rewards = task.evaluate(w)
    for x in w:
        r = task.evaluate(x[None])[0]
        assert isinstance(f(x), float) and f(x) == r and g(x) == -r
    assert np.array_equal(f.batch(w), rewards) and np.array_equal(g.batch(w), -rewards)
    assert np.allclose([f(x) for x in w], rewards, rtol=1e-12)  # one at a time or batched: the same
    assert np.array_equal(f.x0, task.init_mean) and np.allclose(f.stds, task.init_std)
    with pytest.raises(ValueError, match="shape"):
        f(w)  # a batch is not one action


def test_the_objective_survives_pickling_for_process_pools():
    f = make_objective(ViaPoint(), negate=True)
    g = pickle.loads(pickle.dumps(f))  # noqa: S301  (a process pool's transport, not a file)
    x = np.full(10, 100.0)
    assert g(x) == f(x)


def test_cma_minimising_the_negated_objective_reaches_a_modes_optimum():
    """The documented pycma example: within 2.0 of the exact optimum of the mode it ends in."""
    import cma

    task = ViaPoint()
    f = make_objective(task, negate=True)
    rng = np.random.default_rng(0)
    options = {
        "CMA_stds": f.stds,
        "popsize": 30,
        "maxfevals": 6000,
        "randn": lambda lam, n: rng.standard_normal((lam, n)),
        "seed": np.nan,
        "verbose": -9,
    }
    es = cma.CMAEvolutionStrategy(f.x0, 1.0, options)
    es.optimize(f)
    mode = task.mode_of(es.result.xbest)[0]
    assert mode in MODES
    assert -es.result.fbest > task.mode_optima()[mode].reward - 2.0
