"""The `kepler_latent` step's latent choice (z_v, z, z_state), as a robot at run time would call it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline

from lerobot_kepler.spec import features as kf
from lerobot_kepler.latent_step import KeplerLatentProcessorStep

from .. import tolerances as tol

ENV = "observation.environment_state"
CAMERA = "observation.images.wrist"


def _robot_observation(seed=0) -> dict:
    """What a franka driver hands over: channels-last uint8 frame, float64 state, no F/T window."""
    rng = np.random.default_rng(seed)
    return {CAMERA: rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), kf.STATE: rng.standard_normal(8),
            kf.JOINT_VELOCITY: rng.standard_normal(7)}


def _step(encoder_dir, **kwargs) -> KeplerLatentProcessorStep:
    return KeplerLatentProcessorStep(encoder_path=str(encoder_dir), camera_key=CAMERA, output_key=ENV, **kwargs)


def test_z_state_needs_no_camera_and_z_depends_on_both(encoder_dir):
    observation = _robot_observation()
    z_state = _step(encoder_dir, latent="z_state", robot_type="franka").observation({k: v for k, v in observation.items() if k != CAMERA})[ENV]
    z = _step(encoder_dir, latent="z", robot_type="franka").observation(dict(observation))[ENV]
    z_v = _step(encoder_dir).observation(dict(observation))[ENV]
    assert z_state.shape == z.shape == z_v.shape == (64,)
    other_frame = {**observation, CAMERA: _robot_observation(seed=1)[CAMERA]}
    other_state = {**observation, kf.STATE: observation[kf.STATE] + 0.5}
    # the same computation of the same shapes: a latent that ignored the change would be the same bits
    assert not torch.equal(_step(encoder_dir, latent="z", robot_type="franka").observation(other_frame)[ENV], z)
    assert not torch.equal(_step(encoder_dir, latent="z", robot_type="franka").observation(other_state)[ENV], z)
    # z_state ignores the frame entirely; z_v ignores the state.
    torch.testing.assert_close(_step(encoder_dir, latent="z_state", robot_type="franka").observation(other_frame)[ENV], z_state)
    torch.testing.assert_close(_step(encoder_dir).observation(other_state)[ENV], z_v)


def test_batched_tensors_give_the_unbatched_latents(encoder_dir):
    step = _step(encoder_dir, latent="z", robot_type="franka")
    observations = [_robot_observation(seed) for seed in (0, 1)]
    single = torch.stack([step.observation(dict(o))[ENV] for o in observations])
    batch = {CAMERA: torch.stack([torch.from_numpy(o[CAMERA]).permute(2, 0, 1) for o in observations]),
             kf.STATE: torch.tensor(np.stack([o[kf.STATE] for o in observations]), dtype=torch.float32),
             kf.JOINT_VELOCITY: torch.tensor(np.stack([o[kf.JOINT_VELOCITY] for o in observations]), dtype=torch.float32)}
    torch.testing.assert_close(step.observation(batch)[ENV], single, rtol=0, atol=tol.encoder_outputs(single.abs().max(), step.encoder))


def test_latent_options_survive_a_pipeline_round_trip(encoder_dir, tmp_path):
    pipeline = PolicyProcessorPipeline(steps=[_step(encoder_dir, latent="z_state", robot_type="franka")], name="pre")
    pipeline.save_pretrained(tmp_path)
    reloaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="pre.json").steps[0]
    assert (reloaded.latent, reloaded.robot_type, reloaded.output_key) == ("z_state", "franka", ENV)


def test_bad_latent_options_are_reported(encoder_dir):
    with pytest.raises(ValueError, match="latent='zz'"):
        _step(encoder_dir, latent="zz")
    with pytest.raises(ValueError, match="robot_type"):
        _step(encoder_dir, latent="z")
    with pytest.raises(KeyError, match="koch"):
        _step(encoder_dir, latent="z", robot_type="koch")
    with pytest.raises(KeyError, match=kf.JOINT_VELOCITY):  # franka's schema has joint velocities
        _step(encoder_dir, latent="z_state", robot_type="franka").observation({kf.STATE: np.zeros(8)})
    with pytest.raises(ValueError, match=r"\[\.\.\., 8\]"):
        _step(encoder_dir, latent="z_state", robot_type="franka").observation({kf.STATE: np.zeros(6), kf.JOINT_VELOCITY: np.zeros(7)})
