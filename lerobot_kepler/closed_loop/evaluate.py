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
from lerobot_kepler.closed_loop.policies import run_folder
from lerobot_kepler.closed_loop.recipes import train_run

EPISODE_LOG = "env_episode_log.jsonl"
# act_state reads the TCP pose as observation.environment_state (see stages.state_only_dataset).
RENAME = {"act_state": {"observation.tcp_pose": "observation.environment_state"}}


def eval_seeds(cfg: StudyConfig) -> list[int]:
    return list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes))


def validation_seeds(cfg: StudyConfig) -> list[int]:
    """The recipe search's env seeds (search.py)."""
    return list(range(cfg.validation_seed, cfg.validation_seed + cfg.validation_episodes))


def seed_clashes(demo_seeds, validation, evaluation) -> list[str]:
    """Each pair of the three env seed sets that shares a seed, with the first shared seeds: a recipe chosen
    on a seed the table scores, or a policy scored on a seed it was shown, would flatter it."""
    sets = {"demonstration": set(demo_seeds), "validation": set(validation), "evaluation": set(evaluation)}
    names = list(sets)
    return [f"{a} and {b} seeds share {sorted(sets[a] & sets[b])[:5]}" for i, a in enumerate(names) for b in names[i + 1:]
            if sets[a] & sets[b]]


def check_unseen(cfg: StudyConfig, task: str) -> None:
    """No evaluation or validation seed was tried by the demonstration recorder (kept or failed), and the
    validation and evaluation seeds are disjoint."""
    tried = {t["seed"] for t in stages.read_done(cfg.task_dir(task) / "demos")["tried"]}
    clash = seed_clashes(tried, validation_seeds(cfg), eval_seeds(cfg))
    if clash:
        raise ValueError(f"{'; '.join(clash)}: move --eval-seed or --validation-seed")


def eval_command(cfg: StudyConfig, task: str, policy: str, checkpoint: str, out: Path, seeds: list[int] | None = None) -> list[str]:
    seeds = seeds or eval_seeds(cfg)  # lerobot-eval runs episode i on seed --seed + i
    command = [stages.bin_path("lerobot-eval"), f"--policy.path={checkpoint}", f"--env.type={ENV_TYPE}", f"--env.task={task}",
               f"--env.size={cfg.size}", f"--env.episode_length={cfg.episode_length}",
               f"--env.episode_log={out / EPISODE_LOG}", f"--eval.n_episodes={len(seeds)}",
               f"--eval.batch_size={min(cfg.eval_batch_size, len(seeds))}", "--eval.use_async_envs=false",
               f"--seed={seeds[0]}", f"--policy.device={cfg.device}", f"--output_dir={out / 'lerobot_eval'}"]
    if policy in RENAME:
        command.append(f"--rename_map={json.dumps(RENAME[policy])}")
    return command


def eval_policy(cfg: StudyConfig, task: str, policy: str, checkpoint: str, run: dict | None = None,
                folder: Path | None = None) -> dict:
    """lerobot-eval of one trained checkpoint on the evaluation seeds (or on run["eval_seeds"]: the search's)."""
    run = run or train_run(cfg, policy)
    seeds = run.get("eval_seeds") or eval_seeds(cfg)
    folder = folder or run_folder(cfg, task, policy, run, kind="eval")
    made_with = stages.settings(cfg, "eval", policy, run)
    if stages.reusable(folder, made_with, cfg.resume_anyway):
        return stages.read_done(folder)
    stages.fresh(folder).mkdir(parents=True)
    seconds = stages.run_cli(eval_command(cfg, task, policy, checkpoint, folder, seeds), folder / "eval.log")
    info = json.loads((folder / "lerobot_eval" / "eval_info.json").read_text())
    metrics = info["per_task"][0]["metrics"]
    successes = [bool(s) for s in metrics["successes"]]
    return stages.mark_done(folder, {
        "policy": policy, "task": task, "seeds": seeds, "successes": successes, **run,
        "n_episodes": len(successes), "eval_wall_s": seconds, "eval_s_per_episode": info["overall"]["eval_ep_s"],
        "videos": metrics.get("video_paths", []), "source": "lerobot-eval",
    }, made_with)


def _rollout(env: KeplerMetaworldEnv, policy: str, seed: int, max_steps: int, rng: np.random.Generator) -> int | None:
    """The step (1-based) at which the episode first succeeds, or None."""
    env.reset(seed=seed)
    for step in range(1, max_steps + 1):
        if policy == "expert":
            action = np.clip(env.expert_policy.get_action(env.last_raw_obs), -1, 1).astype(np.float32)
        else:
            action = rng.uniform(-1, 1, size=4).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        if info["is_success"]:
            return step
        if terminated or truncated:
            return None
    return None


def expert_check(task: str, seeds: list[int], max_steps: int, size: int = 64) -> dict:
    """The scripted expert's success rate on `seeds` and the steps it took: whether a task can join the
    study (its demonstrations keep only successful episodes, so a weak expert means a biased demo set)."""
    env = KeplerMetaworldEnv(task, size=size, max_episode_steps=max_steps)
    try:
        steps = [_rollout(env, "expert", seed, max_steps, np.random.default_rng(0)) for seed in seeds]
    finally:
        env.close()
    done = [s for s in steps if s is not None]
    return {"task": task, "seeds": seeds, "max_steps": max_steps, "successes": len(done), "n": len(seeds),
            "success_rate": len(done) / len(seeds), "steps_to_success": steps,
            "max_steps_to_success": max(done) if done else None}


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
        successes = [_rollout(env, policy, seed, cfg.episode_length, rng) is not None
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
