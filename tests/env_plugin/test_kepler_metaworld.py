"""The `kepler_metaworld` env as LeRobot builds it: what `lerobot-eval` hands a policy carries every Kepler stream
under the data contract's names, and the Sawyer schema's joint limits are the model file's."""

from __future__ import annotations

import numpy as np
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import preprocess_observation

from lerobot_env_kepler import ENV_TYPE, KeplerMetaworldEnvConfig
from lerobot_env_kepler.kepler_metaworld import SAWYER_JOINTS, STREAM_KEYS, KeplerMetaworldEnv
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
                  kf.TCP_POSE: (2, kf.TCP_DIM), kf.EE_WINDOW: (2, kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM)}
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
    finally:
        env.close()
    # the schema writes the model's ranges with 4 decimals
    np.testing.assert_allclose(np.array(robot.joint_limits_rad), np.array(model_limits), rtol=0, atol=tol.decimals(4))
    assert robot.dof == 7 and robot.joint_velocity and not robot.force_sensor
