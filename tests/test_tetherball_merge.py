"""The exact merge of the tetherball model (`Scene.fuse_static`, ``Scene.actuators="pd"``, and
`Scene.explicit_weights`): the same physics as the shipped model in fewer bodies, actuators and force
computations, to rounding; off by default, so the shipped model and the physics record that run directories
hold are as they were."""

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


def merged(scene: Scene, fuse: bool = True, weights: bool = False) -> Scene:
    return dataclasses.replace(scene, fuse_static=fuse, actuators="pd", explicit_weights=weights)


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
    assert not {"fuse_static", "actuators", "explicit_weights"} & set(physics_record()["scene"])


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


def test_explicit_weights_apply_the_same_forces() -> None:
    """Without a gravity field, the paddle's and the ball's weights as two constant forces and the torque
    limits on the PD actuators: at random states and controls, torque limits acting, the accelerations are
    the merged model's to rounding; the paddle's body stays apart from link 7 (its contact softness)."""
    weighted = mujoco.MjModel.from_xml_string(scene_xml(merged(Scene())))
    lean = mujoco.MjModel.from_xml_string(scene_xml(merged(Scene(), weights=True)))
    assert (lean.nbody, lean.nu) == (10, 9) and not lean.opt.gravity.any()
    np.testing.assert_array_equal(lean.body_invweight0, weighted.body_invweight0)
    assert not lean.jnt_actfrclimited.any() and lean.actuator_forcelimited[:7].all()
    rng = np.random.default_rng(3)
    d_w, d_l = mujoco.MjData(weighted), mujoco.MjData(lean)
    clipped = np.zeros(7, dtype=bool)
    for _ in range(100):
        qpos = np.concatenate([rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1]), [0.8, 0, 0.9]])
        quat = rng.normal(size=4)
        u = rng.normal(size=7) * 10 * TORQUE_LIMITS
        for model, data, ctrl in ((weighted, d_w, u), (lean, d_l, np.r_[u, 0.0, 0.0])):
            data.qpos[:] = np.concatenate([qpos, quat / np.linalg.norm(quat)])
            data.qvel[:] = rng.normal(size=model.nv) if data is d_w else d_w.qvel
            data.ctrl[:] = ctrl
            mujoco.mj_forward(model, data)
        clipped |= np.abs(d_w.qfrc_actuator[:7]) >= TORQUE_LIMITS - 1e-12
        np.testing.assert_allclose(d_l.qacc, d_w.qacc, rtol=0, atol=1e-9)
    assert clipped.all(), "every joint's torque limit acted"
    u = actuator_controls(merged(Scene(), weights=True), np.zeros((5, 14)))
    assert u.shape == (5, 9) and not u[:, 7:].any()


@pytest.mark.parametrize(
    ("integrator", "timestep", "weights"),
    [
        ("implicitfast", 0.0005, False),
        ("rk4", 0.002, False),
        ("implicitfast", 0.0005, True),
        ("rk4", 0.002, True),
    ],
)
def test_exact_merge_gives_todays_episodes(integrator: str, timestep: float, weights: bool) -> None:
    """The merged model simulates today's episodes: the same verdicts, rewards and states to rounding, from
    the same 14 servo references (the caller's interface is unchanged)."""
    demo = load_demonstration()
    scene = Scene(integrator=integrator, timestep=timestep)
    today = Tetherball(scene, threads=2, demonstration=demo)
    fewer = Tetherball(merged(scene, weights=weights), threads=2, demonstration=demo)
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
    """Fusing, the PD actuator and the explicit weights leave the kinematics alone, so the stored
    demonstration is the default's."""
    stored = load_demonstration().params
    for scene in (merged(Scene()), merged(Scene(), weights=True)):
        np.testing.assert_array_equal(Tetherball(scene, threads=1).demonstration.params, stored)


def test_unknown_actuators_are_refused() -> None:
    with pytest.raises(ValueError, match="actuators"):
        Scene(actuators="PD")
    with pytest.raises(ValueError, match="explicit_weights"):
        Scene(explicit_weights=True)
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
    for scene in (Scene(), merged(Scene()), merged(Scene(), weights=True)):
        renderer = _RecordingRenderer()
        episode_frames(Tetherball(scene, threads=1, demonstration=demo), action, [0.2, 0.6], renderer)
        poses.append(np.array(renderer.frames))
    assert poses[0].shape == (2, 7) and np.ptp(poses[0], axis=0).max() > 0.01  # the arm moved between frames
    for pose in poses[1:]:
        np.testing.assert_allclose(pose, poses[0], rtol=0, atol=TOLERANCE)


def test_the_reference_of_a_cheaper_model_is_the_implicitfast_reference_of_its_physics() -> None:
    """A task on RK4 at 2.5 ms is judged at the same converged reference as today's (implicitfast at
    `REFERENCE_TIMESTEP`), in its own model form."""
    from hireps.tasks.tetherball.task import REFERENCE_TIMESTEP

    fast = merged(Scene(integrator="rk4", timestep=0.0025), weights=True)
    reference = Tetherball(fast, threads=1, demonstration=load_demonstration()).reference().scene
    assert reference == dataclasses.replace(fast, integrator="implicitfast", timestep=REFERENCE_TIMESTEP)
