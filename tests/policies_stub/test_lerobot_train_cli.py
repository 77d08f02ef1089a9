"""End to end: the real `lerobot-train` CLI discovers the plugin, trains a few steps on a converted RH20T
shard (tests/conftest.py `converted_root`), and the checkpoint reloads through LeRobot's own factory
(`make_policy` with `pretrained_path`) and runs `select_action`."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.datasets import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from safetensors.torch import load_file

from lerobot_kepler.spec import features as kf
from lerobot_policy_kepler import KeplerConfig, KeplerPolicy

STEPS = 4
SHARD = "rh20t_cfg1"
TRAIN_TIMEOUT_S = 300


def _lerobot_train(encoder_dir: Path, dataset_root: Path, repo_id: str, output_dir: Path) -> subprocess.CompletedProcess:
    command = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=kepler",
        f"--policy.encoder_path={encoder_dir}",
        "--policy.chunk_size=4",
        "--policy.n_action_steps=4",
        f"--dataset.repo_id={repo_id}",
        f"--dataset.root={dataset_root}",
        "--dataset.video_backend=pyav",
        f"--steps={STEPS}",
        "--batch_size=2",
        "--num_workers=0",
        f"--save_freq={STEPS}",
        "--env_eval_freq=0",
        f"--output_dir={output_dir}",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--wandb.enable=false",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}  # everything is local; a hub call would be a bug
    return subprocess.run(command, capture_output=True, text=True, timeout=TRAIN_TIMEOUT_S, env=env)


@pytest.mark.slow
def test_lerobot_train_then_reload_and_act(encoder_dir, converted_root, tmp_path):
    repo_id, root = f"local/{SHARD}", converted_root / SHARD
    done = _lerobot_train(encoder_dir, root, repo_id, tmp_path / "run")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    checkpoint = tmp_path / "run" / "checkpoints" / f"{STEPS:06d}" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file() and (checkpoint / "policy_preprocessor.json").is_file()

    # Training left the frozen encoder bit-identical, and the checkpoint carries it.
    saved = load_file(str(checkpoint / "model.safetensors"))
    original = load_file(str(encoder_dir / "model.safetensors"))
    assert all(torch.equal(saved[f"encoder.{k}"], v) for k, v in original.items())

    # Reload as lerobot-eval / resume do: config from the checkpoint, then make_policy(pretrained_path=...).
    config = KeplerConfig.from_pretrained(checkpoint)
    config.pretrained_path = checkpoint
    dataset = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    policy = make_policy(config, ds_meta=dataset.meta)
    assert isinstance(policy, KeplerPolicy) and not policy.training
    direct = KeplerPolicy.from_pretrained(checkpoint)
    assert all(torch.equal(v, direct.state_dict()[k]) for k, v in policy.state_dict().items())

    pre, post = make_pre_post_processors(config, pretrained_path=checkpoint)
    observation = {k: v for k, v in dataset[7].items() if k.startswith("observation")}
    policy.reset()
    action = post(policy.select_action(pre(observation)))
    assert action.shape == (1, kf.STATE_DIM) and torch.isfinite(action).all()
