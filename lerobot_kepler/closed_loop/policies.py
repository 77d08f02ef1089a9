"""`lerobot-train` of every studied row (rows.py), and the act_z_v checkpoint's preprocessor given the `kepler_latent` step.

Each row's command is its policy's network size (config.py), its recipe's learning rate (recipes.py), its
inputs (ACT: `--policy.input_features`, so nothing else in a dataset reaches it), and for the camera rows
of ACT the random-shift augmentation of Hansen et al. (2023): LeRobot's dataset image transforms with
torchvision's RandomCrop, padding 4 by edge replication (DrQ's shift), applied to every training sample.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import make_pre_post_processors

from lerobot_env_kepler.latent_tap import LatentTapProcessorStep
from lerobot_kepler.closed_loop import stages
from lerobot_kepler.closed_loop.config import TRAIN_SEED, StudyConfig
from lerobot_kepler.closed_loop.recipes import lr_args, train_run
from lerobot_kepler.closed_loop.rows import ENV_STATE, ROWS, Row
from lerobot_kepler.latent_step import REGISTRY_NAME as LATENT_REGISTRY_NAME
from lerobot_kepler.latent_step import KeplerLatentProcessorStep
from lerobot_kepler.spec import features as kf

LATENT_TAP_FILE = "latent_tap.jsonl"
PREPROCESSOR_FILE = "policy_preprocessor.json"  # LeRobot's name for a saved policy preprocessor
SHIFT_PAD = 4  # random shift: pad 4 pixels, crop back to the frame size (Hansen et al. 2023; DrQ)
# lerobot-train's log line: "... smpl:32 ... updt_s:0.123 data_s:0.004"
_TIMING = re.compile(r"updt_s:([0-9.]+)\s+data_s:([0-9.]+)")


def input_features(row: Row, dataset: Path) -> dict:
    """The row's inputs as `--policy.input_features` ({key: {"type", "shape"}}, shapes as the policy sees them),
    from the dataset's meta/info.json."""
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = json.loads((dataset / "meta" / "info.json").read_text())["features"]
    absent = [k for k in row.inputs if k not in features]
    if absent:
        raise ValueError(f"{row.name}: {dataset} has no {absent}")
    policy = dataset_to_policy_features({k: features[k] for k in row.inputs})
    return {k: {"type": f.type.value, "shape": list(f.shape)} for k, f in policy.items()}


def augment_args(height: int, width: int) -> list[str]:
    """LeRobot's `--dataset.image_transforms` as one random shift per sample (every camera, training only),
    cropping back to the dataset's frame size."""
    shift = {"shift": {"weight": 1.0, "type": "RandomCrop",
                       "kwargs": {"size": [height, width], "padding": SHIFT_PAD, "padding_mode": "edge"}}}
    return ["--dataset.image_transforms.enable=true", "--dataset.image_transforms.max_num_transforms=1",
            f"--dataset.image_transforms.tfs={json.dumps(shift)}"]


def train_command(cfg: StudyConfig, policy: str, dataset: Path, encoder_dir: Path | None, output_dir: Path,
                  run: dict | None = None, save_freq: int | None = None) -> list[str]:
    row = ROWS[policy]
    run = run or train_run(cfg, policy)
    if row.policy_type == "kepler":
        policy_args = ["--policy.type=kepler", f"--policy.encoder_path={encoder_dir}", *cfg.kepler_policy_args(), *row.args]
    else:
        inputs = input_features(row, dataset)
        policy_args = ["--policy.type=act", *cfg.act_args(), *row.args, f"--policy.input_features={json.dumps(inputs)}"]
        if row.augment:
            policy_args += augment_args(*inputs[kf.IMAGE]["shape"][1:])
    steps = run["train_steps"]
    log_freq = max(1, min(200, steps // 5))
    return [stages.bin_path("lerobot-train"), *policy_args, *lr_args(row, run["optimizer_lr"]),
            f"--dataset.repo_id=local/{dataset.name}", f"--dataset.root={dataset}", "--dataset.video_backend=pyav",
            f"--steps={steps}", f"--batch_size={cfg.batch_size}", "--num_workers=0", f"--save_freq={save_freq or steps}",
            "--env_eval_freq=0", f"--log_freq={log_freq}", f"--seed={run['train_seed']}", f"--output_dir={output_dir}",
            "--policy.push_to_hub=false", f"--policy.device={cfg.device}", "--wandb.enable=false"]


def timings(log: Path) -> list[tuple[float, float]]:
    """(update s, data s) per step of each lerobot-train log window."""
    return [(float(u), float(d)) for u, d in _TIMING.findall(log.read_text())]


def samples_per_second(log: Path, batch_size: int, skip_first: bool = False) -> float | None:
    """Training throughput from lerobot-train's own timers (update + data time per step), not wall time;
    `skip_first` drops the first log window (warm-up: allocator, first video decoder open)."""
    windows = timings(log)[1 if skip_first else 0:]
    if not windows:
        return None
    seconds = sum(u + d for u, d in windows) / len(windows)
    return batch_size / seconds if seconds > 0 else None


def throughput(log: Path, batch_size: int) -> dict:
    """The rate the study reports (the warm-up window dropped where a later one exists, as bench/policy_training
    does) and where the time goes: mean update and data seconds per step over the same windows."""
    windows = timings(log)
    kept = windows[1:] if len(windows) > 1 else windows
    if not kept:
        return {"train_samples_per_s": None, "updt_s": None, "data_s": None, "timed_windows": 0}
    updt, data = (sum(w[i] for w in kept) / len(kept) for i in (0, 1))
    return {"train_samples_per_s": batch_size / (updt + data) if updt + data > 0 else None, "updt_s": updt, "data_s": data,
            "timed_windows": len(kept), "warmup_dropped": len(windows) > 1}


def run_folder(cfg: StudyConfig, task: str, policy: str, run: dict, kind: str = "policies") -> Path:
    """<task>/<kind>/<policy>/[wall_clock/]seed<k>: one folder per training run (kind: policies, eval)."""
    folder = cfg.task_dir(task) / kind / policy
    if run["budget"] == "wall_clock":
        folder = folder / "wall_clock"
    return folder / f"seed{run['train_seed'] - TRAIN_SEED}"


def train_policy(cfg: StudyConfig, task: str, policy: str, dataset: Path, encoder_dir: Path | None,
                 run: dict | None = None, folder: Path | None = None, save_freq: int | None = None) -> dict:
    run = run or train_run(cfg, policy)
    folder = folder or run_folder(cfg, task, policy, run)
    made_with = stages.settings(cfg, "train", policy, run)
    if stages.reusable(folder, made_with, cfg.resume_anyway):
        return stages.read_done(folder)
    out = folder / "run"
    log = folder / "train.log"
    checkpoint = out / "checkpoints" / "last" / "pretrained_model"
    load = os.getloadavg()
    if finished_run(checkpoint, log):  # lerobot-train completed but the study was stopped before DONE.json
        seconds = None
    else:
        stages.fresh(folder).mkdir(parents=True)
        seconds = stages.run_cli(train_command(cfg, policy, dataset, encoder_dir, out, run, save_freq), log)
    if policy == "act_z_v":
        for ckpt in sorted((out / "checkpoints").glob("*/pretrained_model")):
            if f'"{LATENT_REGISTRY_NAME}"' not in (ckpt / PREPROCESSOR_FILE).read_text():
                add_latent_step(ckpt, encoder_dir, cfg.device, tap=folder / LATENT_TAP_FILE if cfg.tap_latents else None)
    return stages.mark_done(folder, {
        "policy": policy, "task": task, "checkpoint": str(checkpoint), "dataset": str(dataset), **run,
        "batch_size": cfg.batch_size, "train_wall_s": seconds, **throughput(log, cfg.batch_size),
        # The machine's load around the run: the rates of a shared machine move with it (results.md shows both).
        "load_average": [round(load[0], 2), round(os.getloadavg()[0], 2)],
        "encoder": str(encoder_dir) if ROWS[policy].needs_encoder else None,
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
                                       output_key=ENV_STATE, device=device)]
    if tap is not None:
        tap.unlink(missing_ok=True)
        steps.append(LatentTapProcessorStep(key=ENV_STATE, path=str(tap)))
    preprocessor.steps[at:at] = steps
    preprocessor.save_pretrained(str(checkpoint))
