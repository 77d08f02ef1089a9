"""LeRobot's own ACT and Diffusion Policy, trained with the real `lerobot-train` CLI on an encoded dataset
(latent alone, cameras dropped; and latent + images), reloaded with `from_pretrained`, and run with the
latent computed live by the `kepler_latent` step: the deployment path, where train-time and run-time
features must match."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.policies.factory import make_pre_post_processors
from lerobot.processor import PolicyProcessorPipeline, TransitionKey
from safetensors.torch import load_file

from lerobot_kepler.spec import features as kf
from lerobot_kepler.latent_step import KeplerLatentProcessorStep

from .. import tolerances as tol

ENV = "observation.environment_state"
SHARD = "rh20t_cfg1"
STEPS = 2
TRAIN_TIMEOUT_S = 400
# Small networks so that a CPU step takes well under a second. Neither policy can download torchvision's
# ImageNet ResNet weights here (no internet), so both train their ResNet from scratch.
POLICY_ARGS = {
    "act": ["--policy.pretrained_backbone_weights=null", "--policy.dim_model=32", "--policy.n_heads=2",
            "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
            "--policy.latent_dim=8", "--policy.chunk_size=4", "--policy.n_action_steps=4"],
    "diffusion": ["--policy.pretrained_backbone_weights=null", "--policy.down_dims=[16,32]", "--policy.horizon=8",
                  "--policy.n_action_steps=4", "--policy.num_inference_steps=2", "--policy.diffusion_step_embed_dim=16",
                  "--policy.crop_shape=null"],
}
POLICY_CLASS = {"act": ACTPolicy, "diffusion": DiffusionPolicy}


def _lerobot_train(policy: str, root: Path, output_dir: Path) -> subprocess.CompletedProcess:
    command = [
        str(Path(sys.executable).with_name("lerobot-train")), f"--policy.type={policy}", *POLICY_ARGS[policy],
        f"--dataset.repo_id=local/{root.name}", f"--dataset.root={root}", "--dataset.video_backend=pyav",
        f"--steps={STEPS}", "--batch_size=2", "--num_workers=0", f"--save_freq={STEPS}", "--env_eval_freq=0",
        f"--output_dir={output_dir}", "--policy.push_to_hub=false", "--policy.device=cpu", "--wandb.enable=false",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run(command, capture_output=True, text=True, timeout=TRAIN_TIMEOUT_S, env=env)


def _with_latent_step(preprocessor: PolicyProcessorPipeline, encoder_dir: Path) -> KeplerLatentProcessorStep:
    """Insert the kepler_latent step before the checkpoint's normaliser, writing observation.environment_state."""
    names = [type(step).__name__ for step in preprocessor.steps]
    step = KeplerLatentProcessorStep(encoder_path=str(encoder_dir), output_key=ENV)
    preprocessor.steps.insert(names.index("NormalizerProcessorStep"), step)
    return step


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["act", "diffusion"])
@pytest.mark.parametrize("variant", ["latent_only", "latent_and_images"])
def test_builtin_policy_trains_reloads_and_acts_on_the_live_latent(policy, variant, request, converted_root, encoder_dir,
                                                                   open_dataset, tmp_path):
    root = request.getfixturevalue("cfg1_latent_only" if variant == "latent_only" else "cfg1_encoded")
    done = _lerobot_train(policy, root, tmp_path / "run")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    checkpoint = tmp_path / "run" / "checkpoints" / f"{STEPS:06d}" / "pretrained_model"

    loaded = POLICY_CLASS[policy].from_pretrained(checkpoint)
    saved = load_file(str(checkpoint / "model.safetensors"))
    assert set(saved) == set(loaded.state_dict())  # LeRobot loads non-strictly: check nothing was left out
    assert all(torch.equal(saved[k], v) for k, v in loaded.state_dict().items())
    assert tuple(loaded.config.env_state_feature.shape) == (64,)
    assert bool(loaded.config.image_features) == (variant == "latent_and_images")

    # Run time: a raw frame of the source shard (no latent column), the latent computed live by the step.
    preprocessor, postprocessor = make_pre_post_processors(loaded.config, pretrained_path=checkpoint)
    step = _with_latent_step(preprocessor, encoder_dir)
    row = 7
    source = open_dataset(converted_root / SHARD)
    observation = {k: v for k, v in source[row].items() if k.startswith("observation.")}
    assert ENV not in observation
    after_step = list(preprocessor.step_through(observation))[preprocessor.steps.index(step) + 1]
    column = np.stack(pq.read_table(root / "data" / "chunk-000" / "file-000.parquet").column(ENV).to_numpy(zero_copy_only=False))
    torch.testing.assert_close(after_step[TransitionKey.OBSERVATION][ENV][0], torch.from_numpy(column[row]), rtol=0,
                               atol=tol.encoder_outputs(np.abs(column).max(), step.encoder))  # one frame against batches of 32

    batch = preprocessor(observation)
    loaded.reset()
    torch.manual_seed(0)
    action = postprocessor(loaded.select_action(batch))
    assert action.shape == (1, kf.STATE_DIM) and torch.isfinite(action).all()
    # The policy reads the latent: another vector gives another action (same noise for diffusion).
    loaded.reset()
    torch.manual_seed(0)
    moved = postprocessor(loaded.select_action({**batch, ENV: batch[ENV] + 1.0}))
    assert not torch.equal(moved, action)  # the same computation on the same noise: any change is the latent's
