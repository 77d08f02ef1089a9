"""End to end in closed loop: the token head trains in the real `lerobot-train` on 2 MetaWorld demos recorded by
`python -m converters.metaworld`, its checkpoint reloads, and the real `lerobot-eval` runs it on the
`kepler_metaworld` env. Two ways in: the camera (tokens computed live, with the state), and the column
`kepler-encode-dataset --tokens --drop-cameras` writes (no video, no encoder pass in training; vision only),
where the env still gives only the camera and the policy computes the same tokens itself."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from lerobot_env_kepler.constants import ENV_TYPE
from lerobot_kepler.spec import features as kf
from lerobot_policy_kepler import KeplerPolicy
from lerobot_policy_kepler.token_head import TokenHead

TASK = "reach-v3"
SIZE = 64  # the tiny test encoder's input size (tests/policies_stub/conftest.py)
DEMO_SEED = 0
EVAL_SEED = 1000  # far from the demos' seeds 0, 1, ...
EPISODES = 2
STEPS = 30
LOG_FREQ = 10
TIMEOUT_S = 300
# What a study passes for a token-head row, at test size (plus --policy.use_state).
POLICY_ARGS = ["--policy.type=kepler", "--policy.head=tokens", "--policy.chunk_size=4",
               "--policy.n_action_steps=4", "--policy.dim_model=32", "--policy.n_heads=2", "--policy.n_decoder_layers=1",
               "--policy.dim_feedforward=64"]
_LOSS = re.compile(r"\bloss:(\S+)")


def _run(command: list[str], log: Path) -> str:
    # One OpenMP thread: on a busy 2-core machine torch's spinning thread barriers slow a step tenfold.
    env = {"OMP_NUM_THREADS": "1", **os.environ, "HF_HUB_OFFLINE": "1"}  # everything is local; a hub call would be a bug
    done = subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT_S, env=env)
    log.write_text(done.stdout + done.stderr)
    assert done.returncode == 0, f"{command[:3]} failed:\n" + (done.stdout + done.stderr)[-4000:]
    return done.stdout + done.stderr


def _bin(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


@pytest.fixture(scope="module")
def datasets(encoder_dir, tmp_path_factory) -> dict[str, Path]:
    """{"camera": the recorded demos, "column": the same with the encoder's tokens as a column, cameras dropped}."""
    out = tmp_path_factory.mktemp("metaworld")
    _run([sys.executable, "-m", "converters.metaworld", "--task", TASK, "--episodes", "2", "--seed", str(DEMO_SEED),
          "--size", str(SIZE), "--max-steps", "100", "--out", str(out / "demos"), "--no-progress"], out / "record.log")
    _run([_bin("kepler-encode-dataset"), "--dataset", str(out / "demos" / TASK), "--encoder", str(encoder_dir),
          "--out", str(out / "column" / TASK), "--tokens", "--drop-cameras"], out / "encode.log")
    return {"camera": out / "demos" / TASK, "column": out / "column" / TASK}


@pytest.mark.slow
@pytest.mark.parametrize(("source", "use_state", "inputs"), [("camera", True, {kf.IMAGE, kf.STATE}),
                                                              ("column", False, {kf.KEPLER_TOKENS})])
def test_token_head_trains_on_two_demos_and_runs_in_lerobot_eval(encoder_dir, datasets, tmp_path, source, use_state, inputs):
    dataset = datasets[source]
    train_log = _run([_bin("lerobot-train"), *POLICY_ARGS, f"--policy.use_state={str(use_state).lower()}",
                      f"--policy.encoder_path={encoder_dir}", f"--dataset.repo_id=local/{TASK}", f"--dataset.root={dataset}",
                      "--dataset.video_backend=pyav", f"--steps={STEPS}", "--batch_size=8", "--num_workers=0",
                      f"--save_freq={STEPS}", f"--log_freq={LOG_FREQ}", "--env_eval_freq=0", f"--output_dir={tmp_path / 'run'}",
                      "--policy.push_to_hub=false", "--policy.device=cpu", "--wandb.enable=false"], tmp_path / "train.log")
    losses = [float(v) for v in _LOSS.findall(train_log)]
    assert len(losses) == STEPS // LOG_FREQ and all(math.isfinite(v) for v in losses), losses
    assert losses[-1] < losses[0], losses  # L1 of normalised actions: the head fits the demos' actions

    checkpoint = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    policy = KeplerPolicy.from_pretrained(checkpoint)
    assert isinstance(policy.head, TokenHead) and set(policy.config.input_features) == inputs
    saved, original = load_file(str(checkpoint / "model.safetensors")), load_file(str(encoder_dir / "model.safetensors"))
    assert all(torch.equal(saved[f"encoder.{k}"], v) for k, v in original.items())  # frozen, and carried

    episode_log = tmp_path / "env_episode_log.jsonl"
    _run([_bin("lerobot-eval"), f"--policy.path={checkpoint}", f"--env.type={ENV_TYPE}", f"--env.task={TASK}",
          f"--env.size={SIZE}", "--env.episode_length=10", f"--env.episode_log={episode_log}",
          f"--eval.n_episodes={EPISODES}", f"--eval.batch_size={EPISODES}", "--eval.use_async_envs=false",
          f"--seed={EVAL_SEED}", "--policy.device=cpu", f"--output_dir={tmp_path / 'eval'}"], tmp_path / "eval.log")
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    metrics = info["per_task"][0]["metrics"]
    assert len(metrics["successes"]) == EPISODES and len(metrics["sum_rewards"]) == EPISODES
    assert all(math.isfinite(r) for r in metrics["sum_rewards"])
    resets = [json.loads(line) for line in episode_log.read_text().splitlines() if '"reset"' in line]
    assert sorted(e["seed"] for e in resets) == list(range(EVAL_SEED, EVAL_SEED + EPISODES))  # the env ran both episodes
