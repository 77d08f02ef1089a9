"""Resumable stages of the study, per task: demos -> backbone -> encoder -> z_v, token and state-only datasets.

Each stage writes its folder, then `DONE.json` last; a folder without it is a killed stage and is
redone from scratch. DONE.json also records the stage's settings (`settings`: its own options, those of
the stages it reads, and the device), so that a rerun with other options refuses to reuse it, naming the
stage and what differs, unless --resume-anyway. The Kepler tools run as their real CLIs, in subprocesses,
on the study's device.
"""

from __future__ import annotations

import json
import logging
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from lerobot.datasets import LeRobotDataset
from lerobot.utils.constants import DEFAULT_FEATURES

from converters.metaworld.record import RecordConfig, record
from lerobot_kepler.closed_loop.config import DEMO_SEED, StudyConfig
from lerobot_kepler.closed_loop.recipes import train_run
from lerobot_kepler.closed_loop.rows import BASELINES, ENV_STATE, ROWS
from lerobot_kepler.pretraining.configuration_pretrain import PretrainConfig
from lerobot_kepler.spec import features as kf

logger = logging.getLogger(__name__)

DONE = "DONE.json"
SETTINGS = "settings"  # DONE.json's record of what the stage was made with


def settings(cfg: StudyConfig, stage: str, policy: str | None = None, run: dict | None = None) -> dict:
    """What the result of `stage` ("demos", "backbone", "encoder", "data_z_v", "data_tokens", "data_state",
    "train", "eval") depends on: its own options and those of the stages it reads (so a change upstream is
    caught at every stage below it), and the device it ran on. `run` is a training run's own settings
    (recipes.train_run: steps, learning rate, training seed, budget; evaluation seeds), cfg's first by default."""
    demos = {"demos": cfg.n_demos, "demo_seed": DEMO_SEED, "size": cfg.size}
    backbone = {**demos, "backbone_epochs": cfg.backbone_epochs, "tiny": cfg.tiny, "device": cfg.device}
    encoder = {**backbone, "pretrain_backbone": cfg.pretrain_backbone, "encoder_epochs": cfg.encoder_epochs,
               "kepler_train_args": list(cfg.kepler_train_args)}
    evaluation = {"eval_episodes": cfg.eval_episodes, "eval_seed": cfg.eval_seed, "episode_length": cfg.episode_length,
                  "size": cfg.size}
    if stage in ("demos", "data_state"):
        return demos
    if stage == "backbone":
        return backbone
    if stage in ("encoder", "data_z_v", "data_tokens"):
        return encoder
    if policy in BASELINES:
        return {**evaluation, "policy": policy}
    row = ROWS[policy]
    run = train_run(cfg, policy) if run is None else run
    own = {k: v for k, v in run.items() if k != "eval_seeds"}
    train = {**(encoder if row.needs_encoder else demos), "policy": policy, **own, "batch_size": cfg.batch_size,
             "tiny": cfg.tiny, "device": cfg.device, "augment": row.augment, "tap_latents": cfg.tap_latents and policy == "act_z_v"}
    if stage == "train":
        return train
    if stage == "eval":
        if "eval_seeds" in run:  # the recipe search: validation seeds
            evaluation = {**evaluation, "eval_episodes": len(run["eval_seeds"]), "eval_seed": run["eval_seeds"][0]}
        return {**train, **evaluation, "eval_batch_size": cfg.eval_batch_size}
    raise KeyError(f"unknown stage {stage!r}")


def is_done(folder: Path) -> bool:
    return (folder / DONE).is_file()


def _read(folder: Path) -> dict:
    path = folder / DONE
    try:
        info = json.loads(path.read_text())
    except ValueError as err:
        raise ValueError(f"{path}: empty or broken stage file ({err}); remove it to redo the stage") from None
    if not isinstance(info, dict):
        raise ValueError(f"{path}: broken stage file (not a JSON object); remove it to redo the stage")
    return info


def read_done(folder: Path) -> dict:
    """A finished stage's record (without its settings); a damaged DONE.json is named."""
    return {k: v for k, v in _read(folder).items() if k != SETTINGS}


def reusable(folder: Path, wanted: dict, resume_anyway: bool = False) -> bool:
    """Whether the stage in `folder` is finished and may be reused: False when it must run; a ValueError
    naming the stage and every differing setting (old -> new) when it was made with other settings,
    unless `resume_anyway` (then it is reused, with a warning)."""
    if not is_done(folder):
        return False
    old = _read(folder).get(SETTINGS)
    wanted = json.loads(json.dumps(wanted))  # as DONE.json holds it (tuples as lists)
    if old == wanted:
        return True
    if old is None:
        diff = "its DONE.json records no settings"
    else:
        diff = ", ".join(f"{k} {old.get(k, 'unset')} -> {wanted.get(k, 'unset')}"
                         for k in sorted(set(old) | set(wanted)) if old.get(k) != wanted.get(k))
    if resume_anyway:
        logger.warning("WARNING: %s: reused as --resume-anyway asks, though made with other settings (%s)", folder, diff)
        return True
    raise ValueError(f"stage {folder.name} ({folder}) was made with other settings: {diff}; rerun with the same options, "
                     f"use another --out, remove {folder} to redo the stage, or pass --resume-anyway to reuse it as it is")


def mark_done(folder: Path, info: dict, made_with: dict) -> dict:
    """Write DONE.json (info and the stage's settings) atomically; returns `info`."""
    tmp = folder / (DONE + ".tmp")
    tmp.write_text(json.dumps({**info, SETTINGS: made_with}, indent=1))
    os.replace(tmp, folder / DONE)
    return info


def device_env(device: str) -> dict:
    """The environment that puts a Kepler tool (which has no device option: accelerate takes the GPU where
    one is visible) on `device`: no GPU for cpu, only GPU N for cuda:N."""
    if device == "cpu":
        return {"CUDA_VISIBLE_DEVICES": ""}
    if device.startswith("cuda:"):
        return {"CUDA_VISIBLE_DEVICES": device.split(":", 1)[1]}
    return {}


def fresh(folder: Path) -> Path:
    """An empty parent for a stage that did not finish (a killed run's leftovers are removed)."""
    shutil.rmtree(folder, ignore_errors=True)
    folder.parent.mkdir(parents=True, exist_ok=True)
    return folder


def bin_path(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def run_cli(command: list[str], log: Path, timeout: float | None = None, extra_env: dict | None = None) -> float:
    """Run a CLI with its output in `log` (and `extra_env` set); a non-zero exit raises with the log's tail.
    Returns seconds."""
    # One OpenMP thread per CLI unless the caller chose: on a busy 2-core machine, torch's spin-waiting
    # thread barriers made a 2-thread lerobot-train step 10x slower than a 1-thread one.
    env = {"OMP_NUM_THREADS": "1", **os.environ, "HF_HUB_OFFLINE": "1", "TOKENIZERS_PARALLELISM": "false", **(extra_env or {})}
    start = time.perf_counter()
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as f:
        f.write("$ " + shlex.join(command) + "\n")
        f.flush()
        done = subprocess.run(command, stdout=f, stderr=subprocess.STDOUT, env=env, timeout=timeout, cwd=Path.cwd())
    if done.returncode != 0:
        tail = "\n".join(log.read_text().splitlines()[-40:])
        raise RuntimeError(f"{command[0]} failed (exit {done.returncode}); log {log}:\n{tail}")
    return time.perf_counter() - start


def demos(cfg: StudyConfig, task: str) -> Path:
    """Expert demonstrations: <task>/demos/<task>/ (LeRobotDataset), splits.csv, record_report.json."""
    folder = cfg.task_dir(task) / "demos"
    made_with = settings(cfg, "demos")
    if not reusable(folder, made_with, cfg.resume_anyway):
        report = record(RecordConfig(tasks=[task], episodes=cfg.n_demos, seed=DEMO_SEED, out=fresh(folder), size=cfg.size,
                                     progress=cfg.progress))
        mark_done(folder, report["tasks"][0], made_with)
    return folder / task


def backbone(cfg: StudyConfig, task: str, demos_root: Path) -> dict:
    """The encoder's backbone fields: LeJEPA-pretrained on the train split's frames (`kepler-pretrain-backbone
    --tiny`), or whatever kepler_train_args name."""
    if not cfg.pretrain_backbone:
        return {"backbone": "from --kepler-train-args: " + shlex.join(cfg.kepler_train_args)}
    folder = cfg.task_dir(task) / "backbone"
    pre = PretrainConfig.tiny(datasets=[str(demos_root)], out=str(folder), image_size=cfg.size)
    made_with = settings(cfg, "backbone")
    if not reusable(folder, made_with, cfg.resume_anyway):
        epochs = cfg.backbone_epochs
        seconds = run_cli([bin_path("kepler-pretrain-backbone"), "--dataset", str(demos_root), "--out", str(fresh(folder)),
                           "--tiny", "--image-size", str(cfg.size), "--epochs", str(epochs), "--no-progress"],
                          cfg.task_dir(task) / "logs" / "backbone.log", extra_env=device_env(cfg.device))
        mark_done(folder, {"backbone": pre.backbone, "model_kwargs": pre.model_kwargs, "image_size": cfg.size,
                           "epochs": epochs, "seconds": seconds, "weights": str(folder)}, made_with)
    return read_done(folder)


def encoder(cfg: StudyConfig, task: str, demos_root: Path, backbone_info: dict) -> Path:
    """`kepler-train` on the train split's demonstrations; returns the encoder folder (save_pretrained)."""
    folder = cfg.task_dir(task) / "encoder"
    made_with = settings(cfg, "encoder")
    if not reusable(folder, made_with, cfg.resume_anyway):
        epochs = cfg.encoder_epochs
        args = [bin_path("kepler-train"), "--dataset", str(demos_root), "--out", str(fresh(folder)), "--tiny",
                "--image-size", str(cfg.size), "--epochs", str(epochs), "--batch-size", "64", "--no-progress"]
        if cfg.pretrain_backbone:
            args += ["--backbone", backbone_info["backbone"], "--backbone-weights", backbone_info["weights"],
                     "--backbone-kwargs", json.dumps(backbone_info["model_kwargs"])]
        seconds = run_cli(args + cfg.kepler_train_args, cfg.task_dir(task) / "logs" / "encoder.log",
                          extra_env=device_env(cfg.device))
        mark_done(folder, {"epochs": epochs, "seconds": seconds, "backbone": backbone_info, "command": shlex.join(args)},
                  made_with)
    return folder / "pretrained_model"


def encoded_dataset(cfg: StudyConfig, task: str, demos_root: Path, encoder_dir: Path, tokens: bool = False) -> Path:
    """`kepler-encode-dataset`: z_v as observation.environment_state (and, with `tokens`, the Kepler tokens
    as observation.kepler_tokens), cameras dropped, then only the columns the policy reads kept
    (policy_dataset): the Kepler streams it ignores cost a third of ACT's data time."""
    name = "data_tokens" if tokens else "data_z_v"
    folder = cfg.task_dir(task) / name
    made_with = settings(cfg, name)
    if not reusable(folder, made_with, cfg.resume_anyway):
        encoded = fresh(folder) / "encoded" / task
        seconds = run_cli([bin_path("kepler-encode-dataset"), "--dataset", str(demos_root), "--encoder", str(encoder_dir),
                           "--out", str(encoded), "--drop-cameras", "--device", cfg.device, *(["--tokens"] if tokens else [])],
                          cfg.task_dir(task) / "logs" / f"encode_{name}.log")
        columns = {kf.STATE: kf.STATE, **({kf.KEPLER_TOKENS: kf.KEPLER_TOKENS} if tokens else {ENV_STATE: ENV_STATE})}
        rows = policy_dataset(encoded, folder / task, columns)
        shutil.rmtree(encoded.parent)
        mark_done(folder, {"seconds": seconds, "rows": rows}, made_with)
    return folder / task


def state_only_dataset(cfg: StudyConfig, task: str, demos_root: Path) -> Path:
    """Proprioception only, no camera: observation.state (joints + gripper) and the TCP pose as
    observation.environment_state. LeRobot's ACT needs an image or an environment state, and its VAE
    encoder reads observation.state (0.6.1 fails without it), so the hand pose takes the environment-state
    slot; lerobot-eval renames the env's observation.tcp_pose the same way (--rename_map)."""
    folder = cfg.task_dir(task) / "data_state"
    made_with = settings(cfg, "data_state")
    if not reusable(folder, made_with, cfg.resume_anyway):
        rows = policy_dataset(demos_root, fresh(folder) / task, {kf.STATE: kf.STATE, ENV_STATE: kf.TCP_POSE})
        mark_done(folder, {"rows": rows}, made_with)
    return folder / task


def policy_dataset(source_root: Path, out: Path, columns: dict[str, str]) -> int:
    """A copy of `source_root` with only what a policy without a camera reads: `columns` ({new name: source
    column}) and the non-observation columns (action, success, reward, seed); any other observation (the
    Kepler streams, a scene state) is left out. Written frame by frame with LeRobot's writer
    (dataset_tools.modify_features fails on the 2-D ee_window in pandas). Returns the number of rows."""
    source = LeRobotDataset(f"local/{source_root.name}", root=source_root, video_backend="pyav")
    keep = {k: v for k, v in source.meta.features.items()
            if not k.startswith("observation.") and v["dtype"] not in ("video", "image") and k not in DEFAULT_FEATURES}
    features = {**keep, **{new: source.meta.features[old] for new, old in columns.items()}}
    target = LeRobotDataset.create(f"local/{out.name}_policy", fps=source.fps, features=features, root=out,
                                   robot_type=source.meta.robot_type, use_videos=False, video_backend="pyav")
    rows = source.hf_dataset.with_format("numpy")
    tasks = source.meta.tasks.index.tolist()  # task strings, by task_index
    episode = rows[0]["episode_index"]
    for i in range(len(rows)):
        row = rows[i]
        if row["episode_index"] != episode:
            target.save_episode()
            episode = row["episode_index"]
        frame = {k: np.asarray(row[k]).reshape(spec["shape"]) for k, spec in keep.items()}
        for new, old in columns.items():
            spec = features[new]
            frame[new] = np.asarray(row[old], dtype=np.float32 if spec["dtype"] == "float32" else None).reshape(spec["shape"])
        target.add_frame({**frame, "task": tasks[int(row["task_index"])]})
    target.save_episode()
    target.finalize()
    return len(rows)
