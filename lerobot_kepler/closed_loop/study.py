"""The study in order: per task every stage (each resumable), then results.json, results.md, the
success-rate plot and the task's rollout strip, rewritten after every task so a partial study already
has its tables."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_env_kepler.kepler_metaworld import KeplerMetaworldEnv
from lerobot_kepler.closed_loop import evaluate, policies, report, stages
from lerobot_kepler.closed_loop.config import BASELINES, StudyConfig

NEEDS_ENCODER = ("act_z_v", "kepler_plugin")


class StageError(RuntimeError):
    """A stage of one task failed (a CLI's exit status, a seed clash, a refused overwrite); the message
    names the task and keeps the failed CLI's log tail."""


def run_task(cfg: StudyConfig, task: str) -> tuple[dict, dict]:
    """Every stage of one task; returns ({policy: evaluation}, {policy: training})."""
    steps = ["demos", *(["backbone", "encoder"] if set(cfg.policies) & set(NEEDS_ENCODER) else []),
             *[f"train {p}" for p in cfg.policies], *[f"eval {p}" for p in (*BASELINES, *cfg.policies)]]
    bar = tqdm(steps, desc=task, disable=not cfg.progress)
    done: dict = {}

    def stage(name, fn, *args):
        bar.set_postfix_str(name)
        value = fn(*args)
        bar.update(1)
        return value

    demos_root = stage("demos", stages.demos, cfg, task)
    evaluate.check_unseen(cfg, task)
    encoder_dir, backbone = None, None
    if "backbone" in steps:
        backbone = stage("backbone", stages.backbone, cfg, task, demos_root)
        encoder_dir = stage("encoder", stages.encoder, cfg, task, demos_root, backbone)
    data = {"act_images": demos_root, "kepler_plugin": demos_root}
    if "act_z_v" in cfg.policies:
        data["act_z_v"] = stages.encoded_dataset(cfg, task, demos_root, encoder_dir)
    if "act_state" in cfg.policies:
        data["act_state"] = stages.state_only_dataset(cfg, task, demos_root)
    trainings = {p: stage(f"train {p}", policies.train_policy, cfg, task, p, data[p], encoder_dir) for p in cfg.policies}
    for p in BASELINES:
        done[p] = stage(f"eval {p}", evaluate.eval_baseline, cfg, task, p)
    for p in cfg.policies:
        done[p] = stage(f"eval {p}", evaluate.eval_policy, cfg, task, p, trainings[p]["checkpoint"])
    bar.close()
    return done, {"trainings": trainings, "backbone": backbone}


def expert_frames(cfg: StudyConfig, task: str) -> list[np.ndarray]:
    """The rollout strip's expert row: evenly spaced frames of the expert's episode on the first eval seed."""
    env = KeplerMetaworldEnv(task, size=cfg.size, max_episode_steps=cfg.episode_length)
    try:
        obs, _ = env.reset(seed=cfg.eval_seed)
        frames = [obs["pixels"]["primary"]]
        for _ in range(cfg.episode_length):
            obs, _, terminated, truncated, _ = env.step(np.clip(env.expert_policy.get_action(env.last_raw_obs), -1, 1))
            frames.append(obs["pixels"]["primary"])
            if terminated or truncated:
                break
    finally:
        env.close()
    picks = np.linspace(0, len(frames) - 1, report.STRIP_FRAMES).round().astype(int)
    return [frames[i] for i in picks]


def run(cfg: StudyConfig) -> dict:
    """Every task of `cfg` under cfg.out; returns the results (also cfg.out/results.json). StageError
    stops the study at the first failed stage; finished stages stay for the rerun."""
    cfg.out.mkdir(parents=True, exist_ok=True)
    records, evaluations, per_task = [], {}, {}
    results: dict = {}
    for task in cfg.tasks:
        try:
            done, info = run_task(cfg, task)
        except (RuntimeError, ValueError, FileExistsError) as err:
            raise StageError(f"{task}: {err}") from err
        per_task[task] = {"expert_demos": stages.read_done(cfg.task_dir(task) / "demos"), **info}
        for policy, evaluation in done.items():
            evaluations[(task, policy)] = evaluation
            records.append(report.record_of(evaluation, info["trainings"].get(policy), info["backbone"]))
        rows = {"expert": expert_frames(cfg, task)}
        rows.update({p: report.video_frames(Path(done[p]["videos"][0])) for p in cfg.policies if done[p].get("videos")})
        report.strip(rows, cfg.out / f"rollout_strip_{task}.png", f"{task}, seed {cfg.eval_seed}: first evaluation episode")
        results = report.write_results(cfg.out, asdict(cfg), records, report.comparisons(evaluations),
                                       {"demos": {t: {k: v for k, v in d["expert_demos"].items() if k not in ("tried", "config")}
                                                  for t, d in per_task.items()}})
        report.plot(records, cfg.out / "success_rate.png")
    return results
