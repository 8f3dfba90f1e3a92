"""The exact merge of the tetherball model (`Scene.fuse_static`, ``Scene.actuators="pd"``): the same physics
as the shipped model in fewer bodies and actuators, to rounding; off by default, so the shipped model and
the physics record that run directories hold are as they were."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from hireps.tasks.tetherball import Scene, Tetherball, load_demonstration, physics_record
from hireps.tasks.tetherball.model import (
    JOINT_LIMITS,
    TORQUE_LIMITS,
    actuator_controls,
    dh_forward,
    scene_xml,
)

FIXTURES = json.loads((Path(__file__).parent / "data" / "tetherball_fixtures.json").read_text())
TOLERANCE = 1e-9  # the merge changes only the order of floating-point operations


def merged(scene: Scene, fuse: bool = True) -> Scene:
    return dataclasses.replace(scene, fuse_static=fuse, actuators="pd")


def _actions(task: Tetherball, n_random: int, seed: int) -> np.ndarray:
    fixtures = [FIXTURES["left"]["action"], FIXTURES["right"]["action"]]
    rng = np.random.default_rng(seed)
    return np.vstack([fixtures, rng.multivariate_normal(task.init_mean, task.init_cov, size=n_random)])


def test_the_shipped_model_and_its_record_are_unchanged() -> None:
    """Defaults: two servos per joint and every DH frame a body; the record lists no field it did not list
    before the options existed, so run directories written before still resume."""
    model = mujoco.MjModel.from_xml_string(scene_xml(Scene()))
    assert (model.nbody, model.nu) == (17, 14)
    assert "fusestatic" not in scene_xml(Scene()) and "<general" not in scene_xml(Scene())
    assert not {"fuse_static", "actuators"} & set(physics_record()["scene"])


def test_merged_model_keeps_the_kinematics_in_fewer_bodies() -> None:
    """Fused: the base and frames 1–6 merge into their parents (17 → 10 bodies); the paddle's frame stays a
    body, not gravity-compensated while its link is; the flange is where the DH table puts it."""
    model = mujoco.MjModel.from_xml_string(scene_xml(merged(Scene())))
    assert (model.nbody, model.nu) == (10, 7)
    assert (
        model.body_gravcomp[model.body("frame7").id] == 0 and model.body_gravcomp[model.body("link7").id] == 1
    )
    data = mujoco.MjData(model)
    flange = model.site("flange").id
    for q in np.random.default_rng(0).uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], size=(4, 7)):
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        expected = dh_forward(q, Scene().base_height)
        np.testing.assert_allclose(data.site_xpos[flange], expected[:3, 3], atol=1e-12)
        np.testing.assert_allclose(data.site_xmat[flange].reshape(3, 3), expected[:3, :3], atol=1e-12)


def test_pd_actuator_applies_the_servo_pairs_clipped_torque() -> None:
    """At every state of an episode, the PD actuator's joint torque is the servo pair's, within the WAM's
    torque limits, on a movement where the limits act and the position reference leaves the joint range."""
    demo = load_demonstration()
    servos = Tetherball(threads=1, demonstration=demo)
    pd = Tetherball(merged(Scene(), fuse=False), threads=1, demonstration=demo)
    references = servos.controls(np.array([FIXTURES["left"]["action"]]))[0]
    u = actuator_controls(pd.scene, references)
    assert u.shape == (len(references), 7)
    beyond = (references[:, :7] < JOINT_LIMITS[:, 0]) | (references[:, :7] > JOINT_LIMITS[:, 1])
    kind = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data_s, data_p = mujoco.MjData(servos.model), mujoco.MjData(pd.model)
    mujoco.mj_setState(servos.model, data_s, servos.initial_state, kind)
    state = np.empty(mujoco.mj_stateSize(servos.model, kind))
    at_limit = np.zeros(7, dtype=bool)
    for k in range(len(references)):
        mujoco.mj_getState(servos.model, data_s, state, kind)
        mujoco.mj_setState(pd.model, data_p, state, kind)
        data_s.ctrl[:], data_p.ctrl[:] = references[k], u[k]
        mujoco.mj_forward(servos.model, data_s)
        mujoco.mj_forward(pd.model, data_p)
        np.testing.assert_allclose(data_p.qfrc_actuator[:7], data_s.qfrc_actuator[:7], rtol=0, atol=1e-9)
        at_limit |= np.abs(data_s.qfrc_actuator[:7]) >= TORQUE_LIMITS - 1e-12
        mujoco.mj_step(servos.model, data_s)
    assert at_limit.any(), "the movement reaches a torque limit, so the clipping is compared"
    assert beyond.any(), "and its reference leaves the joint range, so the position clip is compared"


@pytest.mark.parametrize(("integrator", "timestep"), [("implicitfast", 0.0005), ("rk4", 0.002)])
def test_exact_merge_gives_todays_episodes(integrator: str, timestep: float) -> None:
    """The merged model simulates today's episodes: the same verdicts, rewards and states to rounding, from
    the same 14 servo references (the caller's interface is unchanged)."""
    demo = load_demonstration()
    scene = Scene(integrator=integrator, timestep=timestep)
    today = Tetherball(scene, threads=2, demonstration=demo)
    fewer = Tetherball(merged(scene), threads=2, demonstration=demo)
    actions = _actions(today, 6, seed=17)
    a, b = today.simulate(actions), fewer.simulate(actions)
    assert a.wound.any() and not a.wound.all()
    np.testing.assert_array_equal(b.wound, a.wound)
    np.testing.assert_array_equal(b.direction, a.direction)
    np.testing.assert_array_equal(b.diverged, a.diverged)
    for name in ("reward", "speed", "max_angle"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=TOLERANCE, err_msg=name)
    references = today.controls(actions[:3])
    np.testing.assert_array_equal(fewer.controls(actions[:3]), references)
    np.testing.assert_allclose(fewer.rollout(references), today.rollout(references), rtol=0, atol=TOLERANCE)


def test_the_model_form_keeps_the_stored_demonstration() -> None:
    """Fusing and the PD actuator leave the kinematics alone, so the stored demonstration is the default's."""
    stored = load_demonstration().params
    np.testing.assert_array_equal(Tetherball(merged(Scene()), threads=1).demonstration.params, stored)


def test_unknown_actuators_are_refused() -> None:
    with pytest.raises(ValueError, match="actuators"):
        Scene(actuators="PD")
    with pytest.raises(ValueError, match="14 servo references"):
        actuator_controls(Scene(actuators="pd"), np.zeros((3, 7)))


class _RecordingRenderer:
    """Stands in for `mujoco.Renderer`: keeps the arm's joint angles of every frame."""

    def __init__(self) -> None:
        self.frames: list[np.ndarray] = []

    def update_scene(self, data: mujoco.MjData, camera: object) -> None:
        self.frames.append(data.qpos[:7].copy())

    def render(self) -> np.ndarray:
        return np.zeros((2, 2, 3), dtype=np.uint8)


def test_the_renderer_steps_the_merged_model_through_the_same_episode() -> None:
    from hireps.tasks.tetherball.render import episode_frames

    demo = load_demonstration()
    action = np.array(FIXTURES["right"]["action"])
    poses = []
    for scene in (Scene(), merged(Scene())):
        renderer = _RecordingRenderer()
        episode_frames(Tetherball(scene, threads=1, demonstration=demo), action, [0.2, 0.6], renderer)
        poses.append(np.array(renderer.frames))
    assert poses[0].shape == (2, 7) and np.ptp(poses[0], axis=0).max() > 0.01  # the arm moved between frames
    np.testing.assert_allclose(poses[1], poses[0], rtol=0, atol=TOLERANCE)
