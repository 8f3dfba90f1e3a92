"""The tetherball task: model against the DH table, rest pose, both winding modes, winding test,
divergence handling, batched = serial = any thread count, stored demonstration = its recipe."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from hireps.tasks.tetherball import FAILURE_REWARD, Scene, Tetherball, load_demonstration, synthesise, winding
from hireps.tasks.tetherball.model import JOINT_LIMITS, dh_forward, scene_xml
from hireps.tasks.tetherball.task import CHUNK_DURATION

FIXTURES = json.loads((Path(__file__).parent / "data" / "tetherball_fixtures.json").read_text())


@pytest.fixture(scope="module")
def task() -> Tetherball:
    return Tetherball(threads=2)


def fixture_actions() -> np.ndarray:
    return np.array([FIXTURES["left"]["action"], FIXTURES["right"]["action"]])


def test_kinematics_match_the_dh_table() -> None:
    model = mujoco.MjModel.from_xml_string(scene_xml())
    data = mujoco.MjData(model)
    flange = model.site("flange").id
    rng = np.random.default_rng(0)
    poses = [np.zeros(7), *rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], size=(4, 7))]
    for q in poses:
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        expected = dh_forward(q, Scene().base_height)
        np.testing.assert_allclose(data.site_xpos[flange], expected[:3, 3], atol=1e-12)
        np.testing.assert_allclose(data.site_xmat[flange].reshape(3, 3), expected[:3, :3], atol=1e-12)
    # Zero posture: the arm points straight up, 0.55 + 0.3 + 0.0609 m above the shoulder.
    np.testing.assert_allclose(dh_forward(np.zeros(7))[:3, 3], [0, 0, 0.6 + 0.346 + 0.9109], atol=1e-12)


def test_masses_and_limits_are_the_wams(task: Tetherball) -> None:
    m = task.model
    np.testing.assert_allclose(m.jnt_range[:7], JOINT_LIMITS)
    for i, mass in enumerate([10.77, 3.87, 1.80, 2.17, 0.357, 0.409, 0.0755]):
        assert m.body(f"link{i + 1}").mass[0] == pytest.approx(mass)


def test_ball_hangs_at_rest_where_designed(task: Tetherball) -> None:
    m = task.model
    data = mujoco.MjData(m)
    mujoco.mj_setState(m, data, task.initial_state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    ball = m.body("ball").id
    hold = np.concatenate([data.qpos[:7], np.zeros(7)])
    for _ in range(500):  # 1 s holding the start posture
        data.ctrl[:] = hold
        mujoco.mj_step(m, data)
    np.testing.assert_allclose(data.xpos[ball], Scene().ball_rest, atol=2e-4)
    assert np.linalg.norm(data.cvel[ball]) < 1e-3
    # In front of the pole, between it and the robot, within the paddle's reach of the shoulder.
    rest, pole = Scene().ball_rest, np.array(Scene().pole_xy)
    assert 0 < rest[0] < pole[0]
    assert np.linalg.norm(rest - [0, 0, 0.946]) < 0.55 + 0.3 + 0.06 + 0.15


def test_both_winding_modes_exist(task: Tetherball) -> None:
    ep = task.simulate(fixture_actions())
    assert ep.wound.tolist() == [True, True]
    assert ep.direction.tolist() == [1, -1]
    assert not ep.diverged.any()
    np.testing.assert_allclose(ep.speed, [FIXTURES["left"]["speed"], FIXTURES["right"]["speed"]], rtol=1e-9)
    np.testing.assert_allclose(ep.reward, ep.speed - ep.penalty)


def _circle(turn: float, n: int = 400, radius: float = 0.4, centre=(1.1, 0.0)) -> np.ndarray:
    """Path starting on the robot's side of the pole (angle π) and turning by ``turn`` radians."""
    phi = np.pi + np.linspace(0, turn, n)
    return np.stack([centre[0] + radius * np.cos(phi), centre[1] + radius * np.sin(phi)], axis=-1)


def test_winding_test_on_synthetic_paths() -> None:
    paths = np.stack([_circle(1.5 * np.pi), _circle(-1.5 * np.pi), _circle(0.9 * np.pi), _circle(0.0)])
    velocities = np.zeros((4, 400, 3))
    velocities[..., 0] = np.arange(400) / 100.0  # speed = step / 100
    wound, direction, speed, max_angle = winding(paths, velocities, (1.1, 0.0))
    assert wound.tolist() == [True, True, False, False]
    assert direction.tolist() == [1, -1, 0, 0]
    # First step at or beyond π: step k turns 1.5π k / 399, so k = ceil(399 / 1.5) = 266.
    np.testing.assert_allclose(speed, [2.66, 2.66, 0, 0])
    # How far the ball got: up to the winding step for a wound ball, over the whole path otherwise.
    at_wind = 1.5 * np.pi * 266 / 399
    np.testing.assert_allclose(max_angle, [at_wind, at_wind, 0.9 * np.pi, 0.0], atol=1e-12)
    # Going past π and back still counts once wound; unwrapping handles the atan2 jump at ±π.
    back = np.concatenate([_circle(1.2 * np.pi, 200), _circle(1.2 * np.pi, 200)[::-1]])
    assert winding(back[None], np.zeros((1, 400, 3)), (1.1, 0.0))[0].tolist() == [True]


def test_reward_orders_outcomes(task: Tetherball) -> None:
    rng = np.random.default_rng(3)
    ep = task.simulate(rng.multivariate_normal(task.init_mean, task.init_cov, size=24))
    failed = ~ep.wound
    assert failed.any()
    np.testing.assert_allclose(ep.reward[failed], ep.max_angle[failed] - np.pi - ep.penalty[failed])
    assert np.all(ep.reward[failed] >= -np.pi - ep.penalty[failed])
    assert np.all(ep.reward > FAILURE_REWARD)


def test_clipping_is_penalised(task: Tetherball) -> None:
    a = fixture_actions()[:1].copy()
    a[0, 3] = JOINT_LIMITS[3, 1] + 0.5  # final swing-in elbow far beyond its limit
    a[0, 28] = -0.25  # negative waiting time
    clipped, penalty = task.clip(a)
    assert clipped[0, 28] == 0.0
    assert clipped[0, 3] == pytest.approx(JOINT_LIMITS[3, 1] - 0.02)
    assert penalty[0] == pytest.approx(0.5 + 0.02 + 0.25)
    ep = task.simulate(a)
    assert ep.penalty[0] == pytest.approx(penalty[0])


@pytest.mark.parametrize("bad", [np.zeros((2, 28)), np.zeros(29), np.full((1, 29), np.nan)])
def test_bad_actions_are_rejected(task: Tetherball, bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        task.evaluate(bad)


def test_divergence_is_flagged_and_never_nan(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    unstable = dataclasses.replace(Scene(), string_stiffness=1e9)  # explicit spring far too stiff for 0.5 ms
    task = Tetherball(unstable, threads=2, demonstration=load_demonstration())
    actions = np.vstack([fixture_actions(), task.init_mean[None]])
    for keep_paths in (False, True):  # stopped when flagged, or simulated to the end
        ep = task.simulate(actions, keep_paths=keep_paths)
        assert ep.diverged.all()
        assert np.all(ep.reward == FAILURE_REWARD)
        assert not ep.wound.any() and not ep.direction.any()
        assert np.isfinite(ep.reward).all() and np.isfinite(ep.speed).all()
    # Simulated to the end, the blown-up state makes MuJoCo warn.
    assert any("unstable" in w for w in task.warnings_), "MuJoCo's instability warnings are collected"
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists(), "and not written to the working directory"


def test_batched_equals_serial_and_any_thread_count(task: Tetherball) -> None:
    rng = np.random.default_rng(7)
    actions = np.vstack([fixture_actions(), rng.multivariate_normal(task.init_mean, task.init_cov, size=3)])
    states = task.rollout(task.controls(actions))
    one = Tetherball(threads=1)
    np.testing.assert_array_equal(one.rollout(one.controls(actions)), states)
    # A plain mj_step loop gives the same states, bit for bit, when it starts the constraint solver cold
    # at every chunk boundary, as each mujoco.rollout call does.
    m, data = task.model, mujoco.MjData(task.model)
    controls = task.controls(actions)[1]
    mujoco.mj_setState(m, data, task.initial_state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    serial = np.empty_like(states[1])
    chunk = round(CHUNK_DURATION / task.dt)
    for k in range(task.episode_steps):
        if k % chunk == 0:
            data.qacc_warmstart[:] = 0
        data.ctrl[:] = controls[k]
        mujoco.mj_step(m, data)
        mujoco.mj_getState(m, data, serial[k], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    np.testing.assert_array_equal(serial, states[1])
    # One batch = the same actions one at a time. The simulation of given controls is bit-identical
    # (above); the DMP references' BLAS products round differently with the batch size (~1e-14 rad),
    # which the simulation can carry to ~1e-11 in a reward.
    singles = np.concatenate([task.evaluate(a[None]) for a in actions])
    np.testing.assert_allclose(singles, task.evaluate(actions), rtol=0, atol=1e-9)


def test_stopping_decided_episodes_changes_no_verdict(task: Tetherball) -> None:
    """`simulate` stops wound episodes after their chunk; simulated to the end, the same verdicts, and the
    winding test on the whole kept path agrees with the one fed chunk by chunk."""
    rng = np.random.default_rng(11)
    actions = np.vstack([fixture_actions(), rng.multivariate_normal(task.init_mean, task.init_cov, size=4)])
    stopped, full = task.simulate(actions), task.simulate(actions, keep_paths=True)
    for name in ("reward", "wound", "direction", "speed", "max_angle", "diverged"):
        np.testing.assert_array_equal(getattr(stopped, name), getattr(full, name), err_msg=name)
    assert stopped.wound.any() and not stopped.wound.all()
    states = task.rollout(task.controls(actions))
    v0 = 1 + task.model.nq + task.model.jnt_dofadr[task.model.joint("ball").id]
    initial_velocity = np.broadcast_to(task.initial_state[v0 : v0 + 3], (len(actions), 1, 3))
    velocities = np.concatenate([initial_velocity, states[:, :, v0 : v0 + 3]], axis=1)
    assert full.ball_path is not None
    wound, direction, speed, max_angle = winding(full.ball_path, velocities, Scene().pole_xy)
    np.testing.assert_array_equal(wound, full.wound)
    np.testing.assert_array_equal(direction, full.direction)
    np.testing.assert_array_equal(speed, full.speed)
    np.testing.assert_array_equal(max_angle, full.max_angle)


def test_stored_demonstration_is_its_recipe() -> None:
    stored, fresh = load_demonstration(), synthesise()
    # To 1e-6 rad: the recipe's iterative inverse kinematics amplifies the CPU-dependent last bits of numpy's
    # kernels (the file was written on another machine; this AMD EPYC one differs by up to 1.7e-7).
    for name in ("start", "swing", "hit", "params", "swing_times", "hit_times"):
        np.testing.assert_allclose(getattr(stored, name), getattr(fresh, name), atol=1e-6, err_msg=name)
    assert stored.waiting_time == pytest.approx(fresh.waiting_time)


def test_public_names(task: Tetherball) -> None:
    assert task.action_dim == 29
    assert isinstance(task.model, mujoco.MjModel)
    assert task.episode_steps == round(4.5 / 0.0005)
    assert task.init_mean.shape == (29,) and task.init_cov.shape == (29, 29)
    np.testing.assert_array_equal(task.init_mean, load_demonstration().params)
    assert np.all(np.linalg.eigvalsh(task.init_cov) > 0)
    ep = task.simulate(fixture_actions(), keep_paths=True)
    assert ep.ball_path is not None and ep.ball_path.shape == (2, task.episode_steps + 1, 3)
    np.testing.assert_allclose(ep.ball_path[:, 0], np.tile(Scene().ball_rest, (2, 1)), atol=1e-12)
    with pytest.raises(ValueError):
        Tetherball(episode_duration=4.5001)
    with pytest.raises(ValueError):
        Tetherball(threads=0)


def test_blocking_a_side_removes_that_winding_direction() -> None:
    demo = load_demonstration()
    left, right = fixture_actions()
    no_left = Tetherball(dataclasses.replace(Scene(), blocked=1), threads=2, demonstration=demo)
    no_right = Tetherball(dataclasses.replace(Scene(), blocked=-1), threads=2, demonstration=demo)
    assert no_left.simulate(left[None]).direction[0] != 1
    assert no_left.simulate(right[None]).direction[0] == -1  # the plate is on the other side
    assert no_right.simulate(right[None]).direction[0] != -1
    # No draw from the initial distribution winds the blocked way.
    draws = np.random.default_rng(4).multivariate_normal(no_left.init_mean, no_left.init_cov, size=60)
    assert not np.any(no_left.simulate(draws).direction == 1)
    assert not np.any(no_right.simulate(draws).direction == -1)
    with pytest.raises(ValueError):
        Scene(blocked=2)


def test_option_selection_switches_to_the_other_direction(tmp_path) -> None:
    from hireps import HiREPS
    from hireps.experiments import run_trials
    from hireps.experiments.tetherball_degeneration import TetherballDegeneration
    from hireps.io import save

    task = Tetherball(threads=2)
    opt = HiREPS(29, n_options=2, min_options=1, init_mean=task.init_mean, init_cov=task.init_cov, rng=1)
    options = dataclasses.replace(opt.policy_.options, offsets=fixture_actions())
    opt.policy_ = dataclasses.replace(opt.policy_, options=options)
    (tmp_path / "learned" / "trials").mkdir(parents=True)
    save(opt, tmp_path / "learned" / "trials" / "hireps-0.npz")
    spec = TetherballDegeneration(
        learned=tmp_path / "learned", iterations=1, samples_per_iteration=4, eval_every=1
    )
    ((_, row),) = [(o.method, o.result) for o in run_trials(spec, workers=1, progress=False)]
    faster = 1 if FIXTURES["left"]["speed"] > FIXTURES["right"]["speed"] else -1
    assert row["blocked"] == faster  # the best option's side is blocked ...
    assert row["wound_after"] and row["direction_after"] == -faster  # ... and the other option is chosen
    assert row["samples_to_recover"] == 0 and row["selection_episodes"] == 2


@pytest.mark.parametrize("integrator", ["implicitfast", "implicit", "euler", "rk4"])
def test_every_documented_integrator_builds_and_runs(integrator) -> None:
    """Scene's integrator names are MuJoCo's (which spells two in capitals: Euler, RK4)."""
    scene = dataclasses.replace(Scene(), integrator=integrator)
    assert (
        mujoco.MjModel.from_xml_string(scene_xml(scene)).opt.integrator
        == {
            "euler": mujoco.mjtIntegrator.mjINT_EULER,
            "rk4": mujoco.mjtIntegrator.mjINT_RK4,
            "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
            "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        }[integrator]
    )
    with pytest.raises(ValueError, match="integrator"):
        dataclasses.replace(Scene(), integrator="RK4")


def test_torque_limited_servos_stay_within_the_wams_limits() -> None:
    """The default servos' summed torque on each joint never exceeds `TORQUE_LIMITS`; unlimited servos
    (``torque_limited=False``) exceed them on the same movement, so the limit acts."""
    from hireps.tasks.tetherball.model import TORQUE_LIMITS

    assert Scene().torque_limited
    assert "actuatorfrcrange" in scene_xml(Scene())
    assert "actuatorfrcrange" not in scene_xml(dataclasses.replace(Scene(), torque_limited=False))
    demo = load_demonstration()
    action = fixture_actions()[:1]
    peaks = {}
    for limited in (False, True):
        task = Tetherball(dataclasses.replace(Scene(), torque_limited=limited), threads=1, demonstration=demo)
        controls = task.controls(task.clip(action)[0])[0]
        data = mujoco.MjData(task.model)
        mujoco.mj_setState(task.model, data, task.initial_state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        peak = np.zeros(7)
        for u in controls:
            data.ctrl[:] = u
            mujoco.mj_step(task.model, data)
            peak = np.maximum(peak, np.abs(data.qfrc_actuator[:7]))
        peaks[limited] = peak
    assert np.all(peaks[True] <= TORQUE_LIMITS + 1e-9)
    assert np.any(peaks[False] > TORQUE_LIMITS)
