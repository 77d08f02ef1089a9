"""`lerobot-train` of every studied policy, and the act_z_v checkpoint's preprocessor given the `kepler_latent` step.

| policy | dataset | inputs |
|---|---|---|
| act_state | data_state (no camera; TCP pose as observation.environment_state) | state (8) + TCP pose (7) |
| act_images | demos | camera (ResNet-18 from scratch) + observation.state |
| act_z_v | data_z_v (kepler-encode-dataset, cameras dropped) | z_v as observation.environment_state + state |
| kepler_plugin | demos | the `kepler` policy: frozen encoder's z_v + state |
"""

from __future__ import annotations

import re
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import make_pre_post_processors

from lerobot_env_kepler.latent_tap import LatentTapProcessorStep
from lerobot_kepler.closed_loop import stages
from lerobot_kepler.closed_loop.config import StudyConfig
from lerobot_kepler.latent_step import REGISTRY_NAME as LATENT_REGISTRY_NAME
from lerobot_kepler.latent_step import KeplerLatentProcessorStep
from lerobot_kepler.spec import features as kf

TRAIN_SEED = 1000
LATENT_TAP_FILE = "latent_tap.jsonl"
PREPROCESSOR_FILE = "policy_preprocessor.json"  # LeRobot's name for a saved policy preprocessor
# lerobot-train's log line: "... smpl:32 ... updt_s:0.123 data_s:0.004"
_TIMING = re.compile(r"updt_s:([0-9.]+)\s+data_s:([0-9.]+)")


def train_command(cfg: StudyConfig, policy: str, dataset: Path, encoder_dir: Path, output_dir: Path) -> list[str]:
    if policy == "kepler_plugin":
        policy_args = ["--policy.type=kepler", f"--policy.encoder_path={encoder_dir}", *cfg.kepler_policy_args()]
    else:
        policy_args = ["--policy.type=act", *cfg.act_args()]
    log_freq = max(1, min(200, cfg.train_steps // 5))
    return [stages.bin_path("lerobot-train"), *policy_args, f"--dataset.repo_id=local/{dataset.name}",
            f"--dataset.root={dataset}", "--dataset.video_backend=pyav", f"--steps={cfg.train_steps}",
            f"--batch_size={cfg.batch_size}", "--num_workers=0", f"--save_freq={cfg.train_steps}", "--env_eval_freq=0",
            f"--log_freq={log_freq}", f"--seed={TRAIN_SEED}", f"--output_dir={output_dir}", "--policy.push_to_hub=false",
            f"--policy.device={cfg.device}", "--wandb.enable=false"]


def samples_per_second(log: Path, batch_size: int, skip_first: bool = False) -> float | None:
    """Training throughput from lerobot-train's own timers (update + data time per step), not wall time;
    `skip_first` drops the first log window (warm-up: allocator, first video decoder open)."""
    timings = [(float(u), float(d)) for u, d in _TIMING.findall(log.read_text())][1 if skip_first else 0:]
    if not timings:
        return None
    seconds = sum(u + d for u, d in timings) / len(timings)
    return batch_size / seconds if seconds > 0 else None


def train_policy(cfg: StudyConfig, task: str, policy: str, dataset: Path, encoder_dir: Path) -> dict:
    folder = cfg.task_dir(task) / "policies" / policy
    made_with = stages.settings(cfg, "train", policy)
    if stages.reusable(folder, made_with, cfg.resume_anyway):
        return stages.read_done(folder)
    run = folder / "run"
    log = cfg.task_dir(task) / "logs" / f"train_{policy}.log"
    checkpoint = run / "checkpoints" / "last" / "pretrained_model"
    if finished_run(checkpoint, log):  # lerobot-train completed but the study was stopped before DONE.json
        seconds = None
    else:
        stages.fresh(folder).mkdir(parents=True)
        seconds = stages.run_cli(train_command(cfg, policy, dataset, encoder_dir, run), log)
    if policy == "act_z_v" and f'"{LATENT_REGISTRY_NAME}"' not in (checkpoint / PREPROCESSOR_FILE).read_text():
        add_latent_step(checkpoint, encoder_dir, cfg.device, tap=folder / LATENT_TAP_FILE if cfg.tap_latents else None)
    return stages.mark_done(folder, {
        "policy": policy, "task": task, "checkpoint": str(checkpoint), "dataset": str(dataset),
        "train_steps": cfg.train_steps, "batch_size": cfg.batch_size, "train_wall_s": seconds,
        "train_samples_per_s": samples_per_second(log, cfg.batch_size),
        "encoder": str(encoder_dir) if policy in ("act_z_v", "kepler_plugin") else None,
    }, made_with)


def finished_run(checkpoint: Path, log: Path) -> bool:
    return (checkpoint / "model.safetensors").is_file() and log.is_file() and "End of training" in log.read_text()


def add_latent_step(checkpoint: Path, encoder_dir: Path, device: str, tap: Path | None = None) -> None:
    """Put `kepler_latent` (z_v of observation.images.primary -> observation.environment_state) before the
    normaliser of the checkpoint's saved preprocessor, so `lerobot-eval` computes z_v from the rendered
    frame exactly as kepler-encode-dataset computed the training column. `tap` also records what it gave."""
    config = PreTrainedConfig.from_pretrained(checkpoint)
    preprocessor, _ = make_pre_post_processors(config, pretrained_path=str(checkpoint))
    names = [type(step).__name__ for step in preprocessor.steps]
    at = names.index("NormalizerProcessorStep")
    steps = [KeplerLatentProcessorStep(encoder_path=str(encoder_dir), camera_key=kf.IMAGE,
                                       output_key=stages.ENV_STATE, device=device)]
    if tap is not None:
        tap.unlink(missing_ok=True)
        steps.append(LatentTapProcessorStep(key=stages.ENV_STATE, path=str(tap)))
    preprocessor.steps[at:at] = steps
    preprocessor.save_pretrained(str(checkpoint))
