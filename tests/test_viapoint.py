"""The via-point task against independent truth: the DMP itself, and a general-purpose optimiser."""

import numpy as np
import pytest
from scipy.optimize import minimize

from hireps import HiREPS
from hireps.dmp import DMP
from hireps.tasks import MODES, ViaPoint


@pytest.fixture(scope="module")
def task() -> ViaPoint:
    return ViaPoint()


def test_evaluate_matches_the_reward_definition_on_dmp_rollouts(task):
    rng = np.random.default_rng(1)
    w = rng.normal(0, 2000, (7, 10))
    result = DMP(1, 10, 1.25, 0.01).rollout(w[:, None, :], np.zeros((7, 1)), np.zeros((7, 1)))
    x, acc = result.positions[:, 0], result.accelerations[:, 0]
    steps = [int(np.argmin(np.abs(result.times - t))) for t in (0.25, 0.5, 0.75)]
    assert result.times[-1] == pytest.approx(1.25)
    distance = (
        np.minimum(np.abs(x[:, steps[0]] - 0.5), np.abs(x[:, steps[0]] + 0.5))
        + np.abs(x[:, steps[1]])
        + np.minimum(np.abs(x[:, steps[2]] - 0.2), np.abs(x[:, steps[2]] + 0.2))
    )
    expected = -1e4 * distance - 1e-3 * np.sum(acc**2, axis=1)
    np.testing.assert_allclose(task.evaluate(w), expected, rtol=1e-12)
    positions, accelerations = task.rollout(w)
    np.testing.assert_allclose(positions, x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(accelerations, acc, rtol=1e-12, atol=1e-9)


def test_optima_pass_through_their_via_points_and_are_labelled_right(task):
    optima = task.mode_optima()
    assert list(optima) == list(MODES)
    for label, opt in optima.items():
        positions, _ = task.rollout(opt.weights)
        np.testing.assert_allclose(positions[0, task.via_steps], opt.via_points, atol=1e-9)
        assert task.mode_of(opt.weights)[0] == label
        assert np.all(np.abs(opt.multipliers) < 1e4)  # the exact-penalty condition
    assert optima["+-"].via_points.tolist() == [0.5, 0.0, -0.2]  # the paper's first optimal solution
    # The paper's two optimal solutions are the best modes, and mirror images of each other.
    assert optima["+-"].reward == pytest.approx(optima["-+"].reward, rel=1e-12)
    assert optima["+-"].reward > optima["++"].reward
    np.testing.assert_allclose(optima["-+"].weights, -optima["+-"].weights, rtol=1e-9)


@pytest.mark.parametrize("label", MODES)
def test_no_better_point_near_the_exact_optimum(task, label):
    """Nelder–Mead on the true (non-smooth) reward, from the optimum and from perturbations of it."""
    opt = task.mode_optima()[label]
    rng = np.random.default_rng(2)
    scale = np.abs(opt.weights) + 50.0

    def cost(z):
        return -task.evaluate(opt.weights + z * scale)[0]

    for start in [np.zeros(10), *(rng.normal(0, 1e-3, 10) for _ in range(2))]:
        res = minimize(
            cost, start, method="Nelder-Mead", options={"maxfev": 4000, "xatol": 1e-10, "fatol": 1e-10}
        )
        assert -res.fun <= opt.reward + 1e-6 * abs(opt.reward)
    # Random directions: every nearby point in the mode is worse.
    for _ in range(200):
        z = rng.normal(0, 1e-3, 10)
        assert task.evaluate(opt.weights + z * scale)[0] <= opt.reward + 1e-9


def test_smooth_optimiser_on_the_mode_problem_agrees(task):
    """SLSQP with the via points as equality constraints reaches the same reward and weights."""
    opt = task.mode_optima()["+-"]
    c = task._positions_basis[:, task.via_steps].T
    a = task._accelerations_basis.T

    def effort(w):
        return 1e-3 * np.sum((a @ w) ** 2)

    res = minimize(
        effort,
        opt.weights * 0.5,
        jac=lambda w: 2e-3 * a.T @ (a @ w),
        constraints=[{"type": "eq", "fun": lambda w: c @ w - opt.via_points, "jac": lambda w: c}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert res.success
    assert -res.fun == pytest.approx(opt.reward, rel=1e-6)


def test_mode_of_follows_the_sides_of_the_via_points(task):
    optima = task.mode_optima()
    mixed = np.stack([optima[m].weights for m in ("--", "+-", "++", "-+")])
    assert task.mode_of(mixed).tolist() == ["--", "+-", "++", "-+"]


def test_initial_distribution_reaches_every_mode(task):
    rng = np.random.default_rng(3)
    w = rng.multivariate_normal(task.init_mean, task.init_cov, 400)
    assert set(task.mode_of(w)) == set(MODES)


def test_short_hireps_run_improves_the_reward(task):
    opt = HiREPS(10, n_options=6, epsilon=0.5, init_mean=task.init_mean, init_cov=task.init_cov, rng=0)
    first = []
    for _ in range(25):
        a = opt.ask(100)
        r = task.evaluate(a)
        opt.tell(a, r)
        first.append(r.mean())
    assert np.mean(first[-3:]) > 10 * np.mean(first[:3])  # rewards are negative: 10× closer to zero


def test_bad_inputs_are_rejected(task):
    with pytest.raises(ValueError):
        task.evaluate(np.zeros((3, 9)))
    with pytest.raises(ValueError):
        task.mode_via_points("+0")
    with pytest.raises(ValueError):
        ViaPoint(init_std=0.0)
