"""The `kepler_metaworld` env as LeRobot builds it: what `lerobot-eval` hands a policy carries every Kepler stream
under the data contract's names, the Sawyer schema's joint limits are the model file's, the simulated wrist F/T
is zero in free motion and grows in contact, and the scene is MetaWorld's own object and goal positions."""

from __future__ import annotations

import gc

import mujoco
import numpy as np
import pytest
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.metaworld import MetaworldEnv
from lerobot.envs.utils import preprocess_observation

from lerobot_env_kepler import ENV_TYPE, KeplerMetaworldEnvConfig
from lerobot_env_kepler.kepler_metaworld import (SAWYER_JOINTS, SCENE_DIM, SCENE_NAMES, STREAM_KEYS, KeplerMetaworldEnv,
                                                   free_render_contexts)
from lerobot_env_kepler.wrist_ft import hand_wrench, subtree_bodies
from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.robots import get_robot

from .. import tolerances as tol

TASK = "reach-v3"
SIZE = 32


def test_lerobot_eval_observations_carry_the_contract_streams():
    cfg = make_env_config(ENV_TYPE, task=f"metaworld-{TASK}", size=SIZE, episode_length=4)
    assert isinstance(cfg, KeplerMetaworldEnvConfig)
    assert set(cfg.features_map.values()) == {kf.ACTION, kf.IMAGE, kf.STATE}
    envs = make_env(cfg, n_envs=2)  # the path lerobot-eval takes: {suite: {task_id: vector env}}
    vec = envs[ENV_TYPE][0]
    try:
        raw, _ = vec.reset(seed=[3, 4])
        obs = preprocess_observation(raw)
        assert set(obs) == {kf.IMAGE, kf.STATE, *STREAM_KEYS.values()}
        shapes = {kf.IMAGE: (2, 3, SIZE, SIZE), kf.STATE: (2, kf.STATE_DIM), kf.JOINT_VELOCITY: (2, kf.MAX_JOINTS),
                  kf.TCP_POSE: (2, kf.TCP_DIM), kf.EE_WINDOW: (2, kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM),
                  kf.SCENE_STATE: (2, SCENE_DIM), kf.SCENE_STATE_MASK: (2, SCENE_DIM)}
        for key, shape in shapes.items():
            assert tuple(obs[key].shape) == shape, key
        # Each env moves its own arm: opposite x actions take the two hands (TCP x) apart.
        actions = np.array([[1, 0, 0, 0], [-1, 0, 0, 0]], dtype=np.float32)
        for _ in range(2):
            raw, *_ = vec.step(actions)
        tcp = preprocess_observation(raw)[kf.TCP_POSE].numpy()
        assert tcp[0, 0] - tcp[1, 0] > 1e-3
    finally:
        vec.close()


def test_sawyer_schema_limits_are_the_model_files():
    robot = get_robot("sawyer")
    env = KeplerMetaworldEnv(TASK, size=SIZE)
    try:
        env.reset(seed=0)
        model_limits = [tuple(env._env.model.joint(j).range) for j in SAWYER_JOINTS]
        base = env._env.data.body("base")  # TCP pose and F/T are world-frame values: base-frame ones only so
        assert not base.xpos.any() and np.array_equal(base.xquat, [1, 0, 0, 0])
    finally:
        env.close()
    # the schema writes the model's ranges with 4 decimals
    np.testing.assert_allclose(np.array(robot.joint_limits_rad), np.array(model_limits), rtol=0, atol=tol.decimals(4))
    assert robot.dof == 7 and robot.joint_velocity and robot.force_sensor  # the simulated wrist F/T


def test_a_closed_env_leaves_the_frames_of_another_intact():
    """Several envs in one process (lerobot-eval's vector env, one task after another, a replay beside a
    recording): each renders in its own GL context, and a closed env's render context, once collected, must
    not delete the framebuffer of the env whose context is current (GL names are the same in every context)."""
    env, other = KeplerMetaworldEnv(TASK, size=SIZE), KeplerMetaworldEnv("push-v3", size=SIZE)
    try:
        first = env.reset(seed=1)[0]["pixels"]["primary"]
        other.reset(seed=1)  # its context is made, and current, after the first env's
        assert first.max() > 0 and np.array_equal(env.render(), first)
        other.close()
        assert np.array_equal(env.render(), first)  # the first env's context is current again
        del other
        gc.collect()  # the closed env (a reference cycle) and its render context go now
        assert np.array_equal(env.render(), first)
    finally:
        env.close()


@pytest.mark.parametrize("hand_geom, table_geom, hand_first", [
    ('type="sphere" size="0.05"', 'type="box" size="1 1 0.5" pos="0 0 -0.5"', True),  # MuJoCo orders a pair by geom type
    ('type="box" size="0.05 0.05 0.05"', 'type="plane" size="1 1 0.1"', False)])
def test_the_wrench_is_the_one_on_the_hand_whichever_geom_mujoco_lists_first(hand_geom, table_geom, hand_first):
    """A hand resting on a table: the table pushes it up with its weight, in world (= base) axes, whether the
    contact's geom1 (from which MuJoCo's contact normal points) is the hand's or the table's."""
    hand = f'<body name="hand" pos="0 0 0.1"><freejoint/><geom {hand_geom} mass="2"/></body>'
    table = f'<body name="table"><geom {table_geom}/></body>'
    model = mujoco.MjModel.from_xml_string(f"<mujoco><worldbody>{hand}{table}</worldbody></mujoco>")
    data = mujoco.MjData(model)
    for _ in range(2000):  # 4 s: settled
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    inside = subtree_bodies(model, "hand")
    assert data.ncon >= 1 and all(inside[model.geom_bodyid[data.contact.geom1[:data.ncon]]] == hand_first)
    wrench, weight = hand_wrench(model, data, inside), float(model.body("hand").mass[0] * -model.opt.gravity[2])
    assert abs(wrench[2] - weight) < abs(wrench[2] + weight)  # up, not down: the force on the hand, not on the table
    assert np.abs(wrench[:2]).max() < wrench[2] / 2 and np.abs(wrench[3:]).max() < wrench[2] / 2


def _expert_rollout(env, seed: int, steps: int) -> tuple[list[dict], list[np.ndarray]]:
    """The observations [steps + 1] of the scripted expert from `seed` and the actions [steps] it took."""
    obs, _ = env.reset(seed=seed)
    frames, actions = [obs], []
    for _ in range(steps):
        actions.append(np.clip(env.expert_policy.get_action(env.last_raw_obs), -1.0, 1.0).astype(np.float32))
        frames.append(env.step(actions[-1])[0])
    return frames, actions


def test_the_wrist_wrench_is_zero_in_free_motion_and_grows_when_the_gripper_grasps_and_pushes():
    env = KeplerMetaworldEnv("push-v3", size=SIZE)
    try:
        frames, _ = _expert_rollout(env, seed=0, steps=60)  # reach above the puck, descend, grasp, push
        puck_weight = float(env._env.model.body("obj").mass[0] * -env._env.model.opt.gravity[2])
    finally:
        env.close()
    force = np.array([np.linalg.norm(f["force_torque"][:3]) for f in frames])
    assert (force[:10] == 0).all()  # the hand in the air: no contact, no wrench (no gravity or inertia enters)
    assert force.max() > puck_weight  # the grasp squeezes the puck harder than its own weight
    window = np.stack([f["ee_window"] for f in frames])
    mask = np.stack([f["ee_window_mask"] for f in frames])
    assert (mask[:, :5] == 1).all() and (mask[:, 5:] == 0).all()  # frame_skip 5: a tick's physics steps
    # the contract's dt = sample time - frame time: the tick's 5 physics steps of 2.5 ms, before the frame
    assert np.array_equal(frames[1]["ee_window_dt_ms"][:5], (np.arange(5) - 5) * 2.5)
    peak = int(force.argmax())
    assert np.abs(window[peak, :5, : kf.FT_DIM]).max() > 0  # the window's F/T columns see the contact too
    assert np.abs(window[:10, :5, : kf.FT_DIM]).max() == 0
    # row 0 is the state at the start of the tick's first physics step: the previous frame's, TCP pose bit for bit
    assert np.array_equal(window[2, 0, kf.FT_DIM:], frames[1]["tcp_pose"])


def test_the_physics_is_lerobots_metaworld_env_step_for_step():
    """Stepping the physics one step at a time (to read the wrench of each) gives LeRobot's own MetaworldEnv's
    trajectory, mj_step(nstep=5) per tick, bit for bit: reset (MetaWorld's 50 hand-reset ticks) included."""
    env = KeplerMetaworldEnv("push-v3", size=SIZE)
    plain = MetaworldEnv("push-v3", obs_type="pixels_agent_pos", observation_width=SIZE, observation_height=SIZE)
    try:
        frames, actions = _expert_rollout(env, seed=3, steps=40)
        assert max(np.abs(f["force_torque"]).max() for f in frames) > 0  # the path includes contact with the puck
        env.reset(seed=3)
        plain.reset(seed=3)
        assert np.array_equal(env._env.data.qpos, plain._env.data.qpos)
        for action in actions:
            env.step(action)
            raw = plain.step(action)[0]
            assert np.array_equal(env._env.data.qpos, plain._env.data.qpos)
            assert np.array_equal(env._env.data.qvel, plain._env.data.qvel)
            assert np.array_equal(env.last_raw_obs[:4], raw["agent_pos"])
    finally:
        env.close()
        free_render_contexts(plain._env)  # LeRobot's env leaves its render context to the garbage collector
        plain.close()


def test_the_scene_is_metaworlds_object_and_goal_positions():
    env = KeplerMetaworldEnv("push-v3", size=SIZE)
    try:
        obs, _ = env.reset(seed=5)
        raw = env.last_raw_obs
        puck = env._env._get_pos_objects()
    finally:
        env.close()
    scene, mask = obs["scene_state"], obs["scene_state_mask"]
    assert len(SCENE_NAMES) == SCENE_DIM == 17 and SCENE_NAMES[:3] == ["obj1_x", "obj1_y", "obj1_z"]
    assert np.array_equal(scene[:3], puck.astype(np.float32)) and np.array_equal(scene[-3:], raw[36:39].astype(np.float32))
    assert np.array_equal(mask, np.r_[np.ones(7), np.zeros(7), np.ones(3)])  # push-v3 has one object: the second is padding
    assert env.observation_space["scene_state"].shape == (SCENE_DIM,)


def test_a_second_object_without_a_quaternion_has_its_position_only():
    env = KeplerMetaworldEnv("stick-pull-v3", size=SIZE)  # the stick, and the insertion site MetaWorld gives no quaternion
    try:
        obs, _ = env.reset(seed=5)
        insertion = env._env._get_site_pos("insertion")
    finally:
        env.close()
    assert np.array_equal(obs["scene_state"][7:10], np.asarray(insertion, np.float32))
    assert np.array_equal(obs["scene_state_mask"], np.r_[np.ones(7), np.ones(3), np.zeros(4), np.ones(3)])
