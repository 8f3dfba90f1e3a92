"""Properties of hireps.dmp, each checked against a truth derived independently of the code."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from hireps import dmp as dmp_module
from hireps.dmp import (
    ALPHA_X,
    ALPHA_Z,
    BETA_Z,
    DMP,
    FINAL_PHASE,
    ChainedHittingMovement,
    ChainedParams,
    HittingDMP,
    flatten_weights,
    unflatten_weights,
)

OMEGA_TAU = ALPHA_Z / 2.0  # ωτ of the critically damped error system


def critically_damped(e0: np.ndarray, de0: np.ndarray, t: np.ndarray, omega: float):
    """Closed-form e(t), ė(t) of ë + 2ω ė + ω² e = 0; inputs broadcast against t."""
    slope = de0 + omega * e0
    decay = np.exp(-omega * t)
    return (e0 + slope * t) * decay, (slope - omega * (e0 + slope * t)) * decay


def test_foh_propagator_matches_matrix_exponential():
    omega = 9.0
    generator = np.zeros((4, 4))
    generator[0, 1] = 1.0
    generator[1] = (-(omega**2), -2 * omega, 1.0, 0.0)
    generator[2, 3] = 1.0
    for step in (1e-4, 0.002, 0.05, 0.7):
        expected = expm(step * generator)[:2]
        got = dmp_module._foh_propagator(omega, step)
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)


def test_zero_weights_converge_to_goal():
    rng = np.random.default_rng(0)
    dmp = DMP(3, duration=1.0, dt=0.01)
    start, goal = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    result = dmp.rollout(np.zeros((4, 3, 10)), start, goal)
    # From rest the error decays as e0 (1 + ωt) e^(−ωt); the scheme is exact for this input.
    e, de = critically_damped((start - goal)[..., None], 0.0, result.times, OMEGA_TAU)
    np.testing.assert_allclose(result.positions, goal[..., None] + e, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.velocities, de, rtol=0, atol=1e-10)
    residual = (1 + OMEGA_TAU) * np.exp(-OMEGA_TAU)  # ≈ 5e-5 of the initial offset
    assert np.all(np.abs(result.positions[..., -1] - goal) <= 1.001 * residual * np.abs(start - goal))


def test_hitting_dmp_reaches_goal_and_goal_velocity_at_tau():
    rng = np.random.default_rng(1)
    tau = 0.8
    dmp = HittingDMP(4, duration=tau, dt=0.002)
    n = 50
    start, start_velocity = rng.uniform(-2, 2, (n, 4)), rng.uniform(-3, 3, (n, 4))
    goal, goal_velocity = rng.uniform(-2, 2, (n, 4)), rng.uniform(-3, 3, (n, 4))
    result = dmp.rollout(np.zeros((n, 4, 10)), start, goal, goal_velocity, start_velocity)
    # e = y − g_m decays freely from e(0) = y0 − g + ġτ, ė(0) = ẏ0 − ġ; the scheme is exact
    # for the linear ramp, so the end state must match the closed form to round-off.
    e, de = critically_damped(
        start - goal + goal_velocity * tau, start_velocity - goal_velocity, tau, OMEGA_TAU / tau
    )
    np.testing.assert_allclose(result.positions[..., -1], goal + e, rtol=0, atol=1e-11)
    np.testing.assert_allclose(result.velocities[..., -1], goal_velocity + de, rtol=0, atol=1e-9)
    # And the closed-form residual is small: |e(τ)| ≤ 1e-3, |ė(τ)| ≤ 1e-2 for these ranges.
    assert np.abs(result.positions[..., -1] - goal).max() < 1e-3
    assert np.abs(result.velocities[..., -1] - goal_velocity).max() < 1e-2


def test_hitting_dmp_end_error_with_forcing_is_within_phase_bound():
    rng = np.random.default_rng(2)
    dmp = HittingDMP(3, duration=1.0, dt=0.002)
    weights = rng.normal(scale=100.0, size=(20, 3, 10))
    goal, goal_velocity = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    start = goal - goal_velocity  # e(0) = 0: only the forcing term moves the end state
    result = dmp.rollout(weights, start, goal, goal_velocity, goal_velocity)
    # A force decaying like the phase leaves |e(τ)| ≈ x(τ) |w| / (α_z/2 − α_x)².
    bound = 2 * FINAL_PHASE * np.abs(weights).max(axis=-1) / (ALPHA_Z / 2 - ALPHA_X) ** 2
    assert np.all(np.abs(result.positions[..., -1] - goal) <= bound)
    assert np.all(np.abs(result.velocities[..., -1] - goal_velocity) <= ALPHA_X * bound)


@pytest.mark.parametrize("hitting", [False, True])
def test_batched_rollout_equals_per_sample_loop(hitting):
    rng = np.random.default_rng(3)
    n = 6
    weights = rng.normal(scale=50, size=(n, 2, 8))
    start, goal, goal_velocity, v0 = (rng.normal(size=(n, 2)) for _ in range(4))
    if hitting:
        dmp: DMP | HittingDMP = HittingDMP(2, 8, 0.5, 0.005)
        batch = dmp.rollout(weights, start, goal, goal_velocity, v0)
        singles = [
            dmp.rollout(
                weights[i : i + 1],
                start[i : i + 1],
                goal[i : i + 1],
                goal_velocity[i : i + 1],
                v0[i : i + 1],
            )
            for i in range(n)
        ]
    else:
        dmp = DMP(2, 8, 0.5, 0.005)
        batch = dmp.rollout(weights, start, goal)
        singles = [dmp.rollout(weights[i : i + 1], start[i : i + 1], goal[i : i + 1]) for i in range(n)]
    for name in ("positions", "velocities", "accelerations"):
        looped = np.concatenate([getattr(single, name) for single in singles])
        np.testing.assert_allclose(getattr(batch, name), looped, rtol=1e-13, atol=1e-12)


def test_accelerations_are_consistent_with_velocities():
    rng = np.random.default_rng(4)
    dmp = HittingDMP(2, duration=1.0, dt=0.001)
    result = dmp.rollout(
        rng.normal(scale=30, size=(2, 2, 10)), np.zeros((2, 2)), np.ones((2, 2)), np.ones((2, 2))
    )
    finite_difference = np.gradient(result.velocities, result.times, axis=-1)
    scale = np.abs(result.accelerations).max()
    np.testing.assert_allclose(
        finite_difference[..., 1:-1], result.accelerations[..., 1:-1], rtol=0, atol=1e-4 * scale
    )


def minimum_jerk(t: np.ndarray, start: np.ndarray, goal: np.ndarray, duration: float):
    s = t / duration
    return start[:, None] + (goal - start)[:, None] * (10 * s**3 - 15 * s**4 + 6 * s**5)


def test_imitation_reproduces_smooth_demonstration():
    times = np.linspace(0.0, 1.5, 301)
    start, goal = np.array([0.0, 1.0]), np.array([1.0, -2.0])
    demo = minimum_jerk(times, start, goal, 1.5)
    dmp = DMP(2, duration=1.5, dt=0.005)  # the demonstration's own duration replays it
    weights = dmp.imitate(times, demo)
    result = dmp.rollout(weights[None], start[None], goal[None])
    rms = np.sqrt(np.mean((result.positions[0] - demo) ** 2, axis=1))
    assert np.all(rms < 1e-3 * np.ptp(demo, axis=1))


def test_hitting_imitation_reproduces_demonstration_with_final_velocity():
    times = np.linspace(0.0, 0.8, 401)
    s = times / 0.8
    demo = np.stack([0.5 + 2 * s**2 - s**3, np.sin(2.5 * s) - s**2])  # ends moving, starts at rest
    dmp = HittingDMP(2, duration=0.8, dt=0.002)
    weights = dmp.imitate(times, demo)
    velocity = np.gradient(demo, times, axis=1, edge_order=2)
    result = dmp.rollout(
        weights[None],
        demo[None, :, 0],
        demo[None, :, -1],
        velocity[None, :, -1],
        velocity[None, :, 0],
    )
    rms = np.sqrt(np.mean((result.positions[0] - demo) ** 2, axis=1))
    assert np.all(rms < 1e-2 * np.ptp(demo, axis=1))
    np.testing.assert_allclose(result.positions[0, :, -1], demo[:, -1], atol=1e-2)


def test_imitation_weights_give_time_scaled_demonstration():
    times = np.linspace(0.0, 1.5, 301)
    demo = minimum_jerk(times, np.zeros(1), np.ones(1), 1.5)
    weights = DMP(1).imitate(times, demo)
    fast = DMP(1, duration=0.75, dt=0.0025).rollout(weights[None], np.zeros((1, 1)), np.ones((1, 1)))
    np.testing.assert_allclose(fast.positions[0], demo, atol=2e-3)  # same steps, half the time


@pytest.mark.parametrize("hitting", [False, True])
def test_convergence_order_is_two_as_dt_halves(hitting):
    rng = np.random.default_rng(5)
    weights = rng.normal(scale=200, size=(3, 2, 10))
    start, goal, goal_velocity = (rng.normal(size=(3, 2)) for _ in range(3))

    def positions(dt: float) -> np.ndarray:
        if hitting:
            result = HittingDMP(2, 10, 1.0, dt).rollout(weights, start, goal, goal_velocity)
        else:
            result = DMP(2, 10, 1.0, dt).rollout(weights, start, goal)
        every = round(0.01 / dt)
        return result.positions[..., ::every]  # on the common 10 ms grid

    reference = positions(0.01 / 64)
    errors = [np.abs(positions(dt) - reference).max() for dt in (0.01, 0.005, 0.0025)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # A forcing term evaluated one step late would show order 1.
    assert np.all((orders > 1.8) & (orders < 2.3)), orders


def test_time_scaling_keeps_the_shape():
    rng = np.random.default_rng(6)
    weights = rng.normal(scale=100, size=(2, 3, 10))
    start, goal, goal_velocity = (rng.normal(size=(2, 3)) for _ in range(3))
    slow = HittingDMP(3, duration=2.0, dt=0.004).rollout(weights, start, goal, goal_velocity / 2)
    fast = HittingDMP(3, duration=1.0, dt=0.002).rollout(weights, start, goal, goal_velocity)
    np.testing.assert_allclose(slow.times, 2 * fast.times)
    np.testing.assert_allclose(slow.positions, fast.positions, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(slow.velocities, fast.velocities / 2, rtol=1e-10, atol=1e-10)
    # On the same step the doubled duration differs only by the O(dt²) discretisation error.
    same_dt = DMP(3, duration=2.0, dt=0.002).rollout(weights, start, goal)
    classic = DMP(3, duration=1.0, dt=0.002).rollout(weights, start, goal)
    np.testing.assert_allclose(same_dt.positions[..., ::2], classic.positions, atol=1e-4)


def test_via_point_shape_weights_move_the_trajectory_when_start_equals_goal():
    dmp = DMP(1, 10, duration=1.25, dt=0.01)
    weights = np.zeros((2, 1, 10))
    weights[1, 0, 4] = 500.0
    result = dmp.rollout(weights, np.zeros((2, 1)), np.zeros((2, 1)))
    assert np.all(result.positions[0] == 0.0)
    assert np.abs(result.positions[1]).max() > 0.1


def make_chain(n_dims: int = 7) -> ChainedHittingMovement:
    rng = np.random.default_rng(7)
    return ChainedHittingMovement(
        start=rng.normal(scale=0.3, size=n_dims),
        swing_weights=rng.normal(scale=50, size=(n_dims, 10)),
        hit_weights=rng.normal(scale=50, size=(n_dims, 10)),
        swing_duration=0.5,
        hit_duration=0.4,
        brake_time=0.1,
    )


def chain_params(waiting_times: np.ndarray, n_dims: int = 7) -> np.ndarray:
    rng = np.random.default_rng(8)
    params = rng.normal(size=(len(waiting_times), 4 * n_dims + 1))
    params[:, -1] = waiting_times
    return params


def test_chained_params_have_29_numbers_for_seven_joints_and_round_trip():
    chain = make_chain()
    params = chain_params(np.array([0.0, 0.3, 1.2]))
    assert chain.n_params == 29
    split = ChainedParams.from_flat(params, 7)
    np.testing.assert_array_equal(split.swing_goal, params[:, :7])
    np.testing.assert_array_equal(split.hit_goal_velocity, params[:, 21:28])
    np.testing.assert_array_equal(split.to_flat(), params)


def test_flat_weights_round_trip_exactly():
    weights = np.random.default_rng(9).normal(size=(5, 7, 10))
    flat = flatten_weights(weights)
    assert flat.shape == (5, 70)
    np.testing.assert_array_equal(unflatten_weights(flat, 7, 10), weights)


def test_chained_movement_honours_the_waiting_time():
    chain = make_chain()
    waiting = np.array([0.0, 0.25, 0.6])  # multiples of the control step
    params = chain_params(waiting)
    dt = 0.002
    ref = chain.reference(params, dt, 2.5)
    split = ChainedParams.from_flat(params, 7)
    swing = HittingDMP(7, 10, 0.5, dt).rollout(
        np.broadcast_to(chain.swing_weights, (3, 7, 10)),
        np.broadcast_to(chain.start, (3, 7)),
        split.swing_goal,
        split.swing_goal_velocity,
    )
    y1, v1 = swing.positions[..., -1], swing.velocities[..., -1]
    for i, w in enumerate(waiting):
        # Waiting: closed-form exponential braking from the swing-in's final state.
        n_wait = round(w / dt)
        s = np.arange(n_wait + 1) * dt
        decay = np.exp(-s / chain.brake_time)
        braking = y1[i, :, None] + v1[i, :, None] * chain.brake_time * (1 - decay)
        np.testing.assert_allclose(ref.positions[i, :, 250 : 251 + n_wait], braking, atol=1e-12)
        # Hitting: a stand-alone hitting DMP started τ₁ + w into the episode.
        hit = HittingDMP(7, 10, 0.4, dt).rollout(
            chain.hit_weights[None],
            braking[None, :, -1],
            split.hit_goal[i : i + 1],
            split.hit_goal_velocity[i : i + 1],
            (v1[i] * decay[-1])[None],
        )
        first = 250 + n_wait
        window = slice(first, first + 201)
        np.testing.assert_allclose(ref.positions[i, :, window], hit.positions[0], atol=1e-11)
        np.testing.assert_allclose(ref.velocities[i, :, window], hit.velocities[0], atol=1e-9)


def test_chained_movement_with_off_grid_waiting_time_converges_with_order_two():
    chain = make_chain(3)
    params = chain_params(np.array([0.2013, 0.0007]), 3)  # on the 0.1 ms grid only
    fine = chain.reference(params, 0.0001, 2.0)

    def error(dt: float) -> float:
        coarse = chain.reference(params, dt, 2.0)
        return float(np.abs(coarse.positions - fine.positions[..., :: round(dt / 0.0001)]).max())

    # Rounding the waiting time to the control grid would leave a first-order error.
    assert np.log2(error(0.002) / error(0.001)) > 1.7


def test_chained_movement_is_continuous_at_the_junctions():
    chain = make_chain()
    params = chain_params(np.array([0.1237, 0.0, 0.4011]))

    def largest_steps(dt: float) -> np.ndarray:
        ref = chain.reference(params, dt, 2.0)
        return np.array([np.abs(np.diff(ref.positions)).max(), np.abs(np.diff(ref.velocities)).max()])

    # Continuous q and q̇: the largest change per step shrinks in proportion to dt; a jump at
    # a junction would not shrink.
    ratio = largest_steps(0.002) / largest_steps(0.001)
    assert np.all(ratio > 1.8), ratio


def test_negative_waiting_time_is_clipped_to_zero():
    chain = make_chain()
    params = chain_params(np.array([-0.3, 0.0]))
    params[1, :-1] = params[0, :-1]
    ref = chain.reference(params, 0.002, 1.5)
    np.testing.assert_array_equal(ref.positions[0], ref.positions[1])
    assert ChainedParams.from_flat(params, 7).waiting_time[0] == 0.0


def test_episode_shorter_than_the_movement_is_cut():
    ref = make_chain().reference(chain_params(np.array([0.5])), 0.002, 0.3)
    assert ref.positions.shape == (1, 7, 151)
    assert ref.times[-1] == pytest.approx(0.3)


BAD_CONSTRUCTORS = [
    lambda: DMP(0),
    lambda: DMP(1, n_basis=1),
    lambda: DMP(1, duration=0.0),
    lambda: DMP(1, duration=-1.0),
    lambda: DMP(1, dt=0.0),
    lambda: DMP(1, duration=1.0, dt=2.0),
    lambda: DMP(1, duration=1.0, dt=0.3),
    lambda: HittingDMP(1, duration=float("nan")),
    lambda: HittingDMP(1, dt=float("inf")),
    lambda: ChainedHittingMovement(np.zeros(7), np.zeros((7, 10)), np.zeros((6, 10))),
    lambda: ChainedHittingMovement(np.zeros(7), np.zeros((7, 10)), np.zeros((7, 10)), -1.0),
]


@pytest.mark.parametrize("make", BAD_CONSTRUCTORS)
def test_bad_construction_raises_value_error(make):
    with pytest.raises(ValueError):
        make()


def test_bad_rollout_inputs_raise_value_error_naming_the_problem():
    dmp, hit = DMP(2), HittingDMP(2)
    w, y = np.zeros((3, 2, 10)), np.zeros((3, 2))
    with pytest.raises(ValueError, match="weights"):
        dmp.rollout(np.zeros((2, 10)), y, y)
    with pytest.raises(ValueError, match="start"):
        dmp.rollout(w, np.zeros((2, 2)), y)
    with pytest.raises(ValueError, match="goal"):
        dmp.rollout(w, y, np.zeros(2))
    with pytest.raises(ValueError, match="NaN or inf"):
        dmp.rollout(w, y, np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="NaN or inf"):
        hit.rollout(np.full((3, 2, 10), np.inf), y, y, y)
    with pytest.raises(ValueError, match="goal_velocity"):
        hit.rollout(w, y, y, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="start_velocity"):
        hit.rollout(w, y, y, y, np.zeros((3,)))
    with pytest.raises(ValueError, match="positions"):
        dmp.imitate(np.linspace(0, 1, 5), np.zeros((3, 5)))
    with pytest.raises(ValueError, match="times"):
        dmp.imitate(np.array([0.0, 1.0, 0.5]), np.zeros((2, 3)))
    chain = make_chain()
    with pytest.raises(ValueError, match="params"):
        chain.reference(np.zeros((2, 28)), 0.002, 2.0)
    with pytest.raises(ValueError, match="NaN or inf"):
        chain.reference(np.full((2, 29), np.nan), 0.002, 2.0)
    with pytest.raises(ValueError, match="multiple"):
        chain.reference(np.zeros((2, 29)), 0.003, 2.0)
    with pytest.raises(ValueError, match="multiple"):
        chain.reference(np.zeros((2, 29)), 0.0015, 2.1)


def test_inputs_are_not_mutated():
    rng = np.random.default_rng(10)
    arrays = [rng.normal(size=(3, 2, 10)), *(rng.normal(size=(3, 2)) for _ in range(4))]
    copies = [a.copy() for a in arrays]
    HittingDMP(2).rollout(*arrays)
    DMP(2).rollout(*arrays[:3])
    times, demo = np.linspace(0, 1, 50), rng.normal(size=(2, 50))
    demo_copy = demo.copy()
    HittingDMP(2).imitate(times, demo)
    params = chain_params(np.array([-0.1, 0.2]))
    params_copy = params.copy()
    chain = make_chain()
    chain.reference(params, 0.002, 2.0)
    for a, c in zip(arrays, copies, strict=True):
        np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(demo, demo_copy)
    np.testing.assert_array_equal(params, params_copy)


def test_constants_are_the_documented_ones():
    assert BETA_Z == ALPHA_Z / 4
    assert np.exp(-ALPHA_X) == pytest.approx(FINAL_PHASE)


def test_classic_zero_weights_agree_with_movement_primitives():
    # Reference rollouts of movement_primitives 0.9.1 (tests/data/make_movement_primitives_fixture.py): the
    # package is not a test dependency, so its output is kept, and this check always runs.
    fixture = json.loads((Path(__file__).parent / "data" / "movement_primitives_dmp.json").read_text())
    assert fixture["settings"]["execution_time"] == 1.0 and fixture["settings"]["dt"] == 0.01
    for case in fixture["cases"]:
        start, goal = np.array([case["start"]]), np.array([case["goal"]])
        their_times, their_positions = np.array(case["times"]), np.array(case["positions"])
        n_dims = start.shape[1]
        ours = DMP(n_dims, duration=1.0, dt=0.01).rollout(np.zeros((1, n_dims, 10)), start, goal)
        n = min(len(their_positions), ours.times.size)
        assert n >= 100
        np.testing.assert_allclose(ours.times[:n], their_times[:n], atol=1e-12)
        np.testing.assert_allclose(ours.positions[0, :, :n], their_positions[:n].T, atol=1e-4)
