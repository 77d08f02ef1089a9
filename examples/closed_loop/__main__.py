"""`python -m examples.closed_loop --task T [--task T2 ...] --demos N --train-steps K --eval-episodes E --out DIR [--device cuda]`

Per task: expert demonstrations (converters.metaworld), a LeJEPA backbone (kepler-pretrain-backbone) and a
Kepler encoder (kepler-train) on their train split, z_v as a dataset column (kepler-encode-dataset), the
policies trained by lerobot-train and scored by lerobot-eval on unseen seeds, expert and random rows
beside them. Writes DIR/results.json, results.md, success_rate.png, rollout_strip_<task>.png. Rerun
the same command to resume: finished stages (a DONE.json in their folder) are kept.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from examples.closed_loop import evaluate, policies, report, stages
from examples.closed_loop.config import BASELINES, POLICIES, StudyConfig

NEEDS_ENCODER = ("act_z_v", "kepler_plugin")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m examples.closed_loop", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", action="append", required=True, help="MetaWorld MT1 task (repeatable)")
    p.add_argument("--demos", type=int, required=True, help="expert demonstrations per task")
    p.add_argument("--train-steps", type=int, required=True, help="lerobot-train steps per policy")
    p.add_argument("--eval-episodes", type=int, required=True, help="lerobot-eval episodes per task and policy")
    p.add_argument("--out", required=True)
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--size", type=int, default=64, help="camera frame size")
    p.add_argument("--episode-length", type=int, default=200, help="eval steps before an episode fails")
    p.add_argument("--batch-size", type=int, default=16, help="lerobot-train batch size")
    p.add_argument("--eval-batch-size", type=int, default=5, help="envs per lerobot-eval batch")
    p.add_argument("--policies", nargs="+", default=list(POLICIES), help=f"subset of {list(POLICIES)}")
    p.add_argument("--backbone-epochs", type=int, default=10)
    p.add_argument("--encoder-epochs", type=int, default=10)
    p.add_argument("--kepler-train-args", default="", help="extra kepler-train options, e.g. \"--backbone vit_small_patch16_224\"")
    p.add_argument("--eval-seed", type=int, default=None, help="first evaluation seed (default 100000)")
    p.add_argument("--tiny", action="store_true", help="tiny networks, 1 backbone/encoder epoch (tests)")
    p.add_argument("--tap-latents", action="store_true", help="record act_z_v's live latent during lerobot-eval")
    p.add_argument("--no-progress", action="store_true")
    return p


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
    from lerobot_env_kepler.kepler_metaworld import KeplerMetaworldEnv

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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        extra = {"eval_seed": args.eval_seed} if args.eval_seed is not None else {}
        cfg = StudyConfig(tasks=args.task, demos=args.demos, train_steps=args.train_steps, eval_episodes=args.eval_episodes,
                          out=Path(args.out), device=args.device, size=args.size, episode_length=args.episode_length,
                          batch_size=args.batch_size, eval_batch_size=args.eval_batch_size, policies=args.policies, backbone_epochs=args.backbone_epochs,
                          encoder_epochs=args.encoder_epochs, kepler_train_args=shlex.split(args.kepler_train_args),
                          tiny=args.tiny, tap_latents=args.tap_latents, progress=not args.no_progress, **extra)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    cfg.out.mkdir(parents=True, exist_ok=True)
    records, evaluations, per_task = [], {}, {}
    for task in cfg.tasks:
        try:
            done, info = run_task(cfg, task)
        except (RuntimeError, ValueError, FileExistsError) as err:
            print(f"error: {task}: {err}", file=sys.stderr)
            return 1
        per_task[task] = {"expert_demos": stages.read_done(cfg.task_dir(task) / "demos"), **info}
        for policy, evaluation in done.items():
            evaluations[(task, policy)] = evaluation
            records.append(report.record_of(evaluation, info["trainings"].get(policy), info["backbone"]))
        rows = {"expert": expert_frames(cfg, task)}
        rows.update({p: report.video_frames(Path(done[p]["videos"][0])) for p in cfg.policies if done[p].get("videos")})
        report.strip(rows, cfg.out / f"rollout_strip_{task}.png", f"{task}, seed {cfg.eval_seed}: first evaluation episode")
        # Written after every task, so a partial study already has its tables.
        results = report.write_results(cfg.out, asdict(cfg), records, report.comparisons(evaluations),
                                       {"demos": {t: {k: v for k, v in d["expert_demos"].items() if k != "tried"}
                                                  for t, d in per_task.items()}})
        report.plot(records, cfg.out / "success_rate.png")
    print((cfg.out / "results.md").read_text())
    return 0 if results else 1


if __name__ == "__main__":
    sys.exit(main())
