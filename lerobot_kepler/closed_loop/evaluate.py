"""Evaluation on `kepler_metaworld` over the same env seeds for every policy.

Trained policies run in the real `lerobot-eval` (which loads the env plugin, lerobot_env_kepler, by its
distribution name). The scripted expert (ceiling) and uniform random actions (floor) are not LeRobot
policies; they run here on the same env class, seeds and step budget, and count success the way
lerobot-eval does (any `info["is_success"]` within the episode).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_env_kepler.constants import ENV_TYPE
from lerobot_env_kepler.kepler_metaworld import KeplerMetaworldEnv
from lerobot_kepler.closed_loop import stages
from lerobot_kepler.closed_loop.config import StudyConfig

EPISODE_LOG = "env_episode_log.jsonl"
# act_state reads the TCP pose as observation.environment_state (see stages.state_only_dataset).
RENAME = {"act_state": {"observation.tcp_pose": "observation.environment_state"}}


def eval_seeds(cfg: StudyConfig) -> list[int]:
    return list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes))


def check_unseen(cfg: StudyConfig, task: str) -> None:
    """No evaluation seed was tried by the demonstration recorder (kept or failed)."""
    tried = {t["seed"] for t in stages.read_done(cfg.task_dir(task) / "demos")["tried"]}
    clash = sorted(tried & set(eval_seeds(cfg)))
    if clash:
        raise ValueError(f"evaluation seeds {clash[:5]} were used by demonstrations; raise the eval seed")


def eval_command(cfg: StudyConfig, task: str, policy: str, checkpoint: str, out: Path) -> list[str]:
    command = [stages.bin_path("lerobot-eval"), f"--policy.path={checkpoint}", f"--env.type={ENV_TYPE}", f"--env.task={task}",
               f"--env.size={cfg.size}", f"--env.episode_length={cfg.episode_length}",
               f"--env.episode_log={out / EPISODE_LOG}", f"--eval.n_episodes={cfg.eval_episodes}",
               f"--eval.batch_size={min(cfg.eval_batch_size, cfg.eval_episodes)}", "--eval.use_async_envs=false",
               f"--seed={cfg.eval_seed}", f"--policy.device={cfg.device}", f"--output_dir={out / 'lerobot_eval'}"]
    if policy in RENAME:
        command.append(f"--rename_map={json.dumps(RENAME[policy])}")
    return command


def eval_policy(cfg: StudyConfig, task: str, policy: str, checkpoint: str) -> dict:
    folder = cfg.task_dir(task) / "eval" / policy
    made_with = stages.settings(cfg, "eval", policy)
    if stages.reusable(folder, made_with, cfg.resume_anyway):
        return stages.read_done(folder)
    stages.fresh(folder).mkdir(parents=True)
    seconds = stages.run_cli(eval_command(cfg, task, policy, checkpoint, folder), cfg.task_dir(task) / "logs" / f"eval_{policy}.log")
    info = json.loads((folder / "lerobot_eval" / "eval_info.json").read_text())
    metrics = info["per_task"][0]["metrics"]
    successes = [bool(s) for s in metrics["successes"]]
    return stages.mark_done(folder, {
        "policy": policy, "task": task, "seeds": eval_seeds(cfg), "successes": successes,
        "n_episodes": len(successes), "eval_wall_s": seconds, "eval_s_per_episode": info["overall"]["eval_ep_s"],
        "videos": metrics.get("video_paths", []), "source": "lerobot-eval",
    }, made_with)


def _rollout(env: KeplerMetaworldEnv, policy: str, seed: int, max_steps: int, rng: np.random.Generator) -> bool:
    env.reset(seed=seed)
    for _ in range(max_steps):
        if policy == "expert":
            action = np.clip(env.expert_policy.get_action(env.last_raw_obs), -1, 1).astype(np.float32)
        else:
            action = rng.uniform(-1, 1, size=4).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        if info["is_success"]:
            return True
        if terminated or truncated:
            return False
    return False


def eval_baseline(cfg: StudyConfig, task: str, policy: str) -> dict:
    folder = cfg.task_dir(task) / "eval" / policy
    made_with = stages.settings(cfg, "eval", policy)
    if stages.reusable(folder, made_with, cfg.resume_anyway):
        return stages.read_done(folder)
    stages.fresh(folder).mkdir(parents=True)
    env = KeplerMetaworldEnv(task, size=cfg.size, max_episode_steps=cfg.episode_length,
                             episode_log=str(folder / EPISODE_LOG))
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    try:
        successes = [_rollout(env, policy, seed, cfg.episode_length, rng)
                     for seed in tqdm(eval_seeds(cfg), desc=f"{policy} {task}", disable=not cfg.progress)]
    finally:
        env.close()
    seconds = time.perf_counter() - start
    return stages.mark_done(folder, {
        "policy": policy, "task": task, "seeds": eval_seeds(cfg), "successes": successes, "n_episodes": len(successes),
        "eval_wall_s": seconds, "eval_s_per_episode": seconds / len(successes), "source": "env loop (same env and seeds)",
    }, made_with)


def env_success_count(folder: Path) -> int:
    """Episodes with an `is_success` step in the env's own log (one reset line per seeded episode)."""
    lines = [json.loads(line) for line in (folder / EPISODE_LOG).read_text().splitlines() if line.strip()]
    return len({e["seed"] for e in lines if e["event"] == "is_success"})
