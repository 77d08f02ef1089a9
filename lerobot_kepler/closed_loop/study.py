"""The study in order: per task every stage (each resumable), every row at each training seed and budget
(equal steps or the recipes' steps; then, with --wall-clock-budget, the steps each row's measured rate
buys), then results.json, results.md, the success-rate plot and the task's rollout strip, rewritten after
every task so a partial study already has its tables."""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_env_kepler.kepler_metaworld import KeplerMetaworldEnv
from lerobot_kepler.closed_loop import evaluate, policies, probe, probe_stage, readme, recipes, report, stages
from lerobot_kepler.closed_loop.budget import wall_clock_steps
from lerobot_kepler.closed_loop.config import StudyConfig
from lerobot_kepler.closed_loop.rows import BASELINES, ROWS

README_FILE = "readme_section.md"  # the README's tables (closed_loop.readme), rewritten with results.json


class StageError(RuntimeError):
    """A stage of one task failed (a CLI's exit status, a seed clash, a refused overwrite); the message
    names the task and keeps the failed CLI's log tail."""


def prepare(cfg: StudyConfig, task: str, stage=lambda name, fn, *a: fn(*a)) -> tuple[Path, Path | None, dict | None, dict]:
    """Demonstrations, encoder (where a row needs it) and each row's dataset: (demos, encoder, backbone, {row: dataset})."""
    demos_root = stage("demos", stages.demos, cfg, task)
    evaluate.check_unseen(cfg, task)
    encoder_dir, backbone = None, None
    if any(ROWS[p].needs_encoder for p in cfg.policies):
        backbone = stage("backbone", stages.backbone, cfg, task, demos_root)
        encoder_dir = stage("encoder", stages.encoder, cfg, task, demos_root, backbone)
    kinds = {ROWS[p].data for p in cfg.policies}
    made = {"demos": demos_root}
    if "state" in kinds:
        made["state"] = stages.state_only_dataset(cfg, task, demos_root)
    if "z_v" in kinds:
        made["z_v"] = stages.encoded_dataset(cfg, task, demos_root, encoder_dir)
    if "tokens" in kinds:
        made["tokens"] = stages.encoded_dataset(cfg, task, demos_root, encoder_dir, tokens=True)
    return demos_root, encoder_dir, backbone, {p: made[ROWS[p].data] for p in cfg.policies}


def run_task(cfg: StudyConfig, task: str, with_probe: bool = True) -> tuple[dict, dict]:
    """Every stage of one task at cfg's demonstration count (and, `with_probe`, the probe of its features:
    probe_stage.run_stage); returns ({(budget, policy): [evaluation per training seed]}, {"trainings": {(budget,
    policy): [training per seed]}, "backbone", "wall_clock", "budgets", "probe"})."""
    n_seeds = cfg.seeds_for(task)
    budgets = [recipes.train_run(cfg, cfg.policies[0])["budget"] if cfg.policies else "equal_steps"]
    budgets += ["wall_clock"] if cfg.wall_clock_budget else []
    steps = ["demos", *(["backbone", "encoder"] if any(ROWS[p].needs_encoder for p in cfg.policies) else []),
             *[f"train {p} {b} seed {k}" for b in budgets for p in cfg.policies for k in range(n_seeds)],
             *[f"eval {p}" for p in BASELINES], *(["probe"] if with_probe else [])]
    bar = tqdm(steps, desc=task, disable=not cfg.progress)

    def stage(name, fn, *args):
        bar.set_postfix_str(name)
        value = fn(*args)
        bar.update(1)
        return value

    demos_root, encoder_dir, backbone, data = prepare(cfg, task, stage)
    done: dict = {}
    trainings: dict = {}
    allotted: dict = {}
    for budget in budgets:
        for p in cfg.policies:
            for k in range(n_seeds):
                if budget == "wall_clock":  # steps bought by the row's rate at the first budget, mean over seeds
                    rate = report.mean(t["train_samples_per_s"] for t in trainings[(budgets[0], p)])
                    allotted[p] = {"budget_s": cfg.wall_clock_budget, "samples_per_s": rate,
                                   "steps": wall_clock_steps(rate, cfg.batch_size, cfg.wall_clock_budget)}
                    run = recipes.train_run(cfg, p, k, steps_override=allotted[p]["steps"], budget="wall_clock")
                else:
                    run = recipes.train_run(cfg, p, k)
                training = stage(f"train {p} {budget} seed {k}", policies.train_policy, cfg, task, p, data[p], encoder_dir, run)
                trainings.setdefault((budget, p), []).append(training)
                done.setdefault((budget, p), []).append(evaluate.eval_policy(cfg, task, p, training["checkpoint"], run))
    for p in BASELINES:
        evaluation = stage(f"eval {p}", evaluate.eval_baseline, cfg, task, p)
        for budget in budgets:  # they do not train: the same episodes serve every budget's comparisons
            done[(budget, p)] = [evaluation]
    scene = None
    if with_probe:  # act_images' first training seed at the first budget: the checkpoint the table's row starts from
        act = trainings.get((budgets[0], "act_images"), [None])[0]
        kinds = {ROWS[p].data: data[p] for p in cfg.policies if ROWS[p].data in ("z_v", "tokens")}
        scene = stage("probe", probe_stage.run_stage, cfg, task, demos_root, kinds, encoder_dir, act)
    bar.close()
    return done, {"trainings": trainings, "backbone": backbone, "wall_clock": allotted, "budgets": budgets, "probe": scene}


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
    """Every task of `cfg` under cfg.out, at each demonstration count (the largest on every task, the others
    on the sweep's tasks, equal steps only); returns the results (also cfg.out/results.json). StageError
    stops the study at the first failed stage; finished stages stay for the rerun."""
    cfg.out.mkdir(parents=True, exist_ok=True)
    records, evaluations, per_task = [], {}, {}
    results: dict = {}
    points = [(cfg.n_demos, cfg, cfg.tasks)]
    if len(cfg.demos) > 1:
        points += [(n, replace(cfg.at_demos(n), wall_clock_budget=None), cfg.sweep_tasks or cfg.tasks) for n in cfg.demos[:-1]]
    for n, sub, tasks in points:
        for task in tasks:
            try:
                done, info = run_task(sub, task, with_probe=n == cfg.n_demos)
            except (RuntimeError, ValueError, FileExistsError) as err:
                raise StageError(f"{task} ({n} demos): {err}") from err
            key = task if n == cfg.n_demos else f"{task} ({n} demos)"
            per_task[key] = {"expert_demos": stages.read_done(sub.task_dir(task) / "demos"), "wall_clock": info["wall_clock"],
                             "probe": info["probe"]}
            for (budget, policy), runs in done.items():
                evaluations[(task, n, budget, policy)] = runs
                if policy in BASELINES and budget != info["budgets"][0]:
                    continue  # one record per baseline
                records.append(report.record_of(runs, info["trainings"].get((budget, policy), [None]), info["backbone"],
                                                demos=n, budget=budget))
            if n == cfg.n_demos:
                first = {p: runs[0] for (b, p), runs in done.items() if b == info["budgets"][0]}
                rows = {"expert": expert_frames(cfg, task)}
                rows.update({p: report.video_frames(Path(first[p]["videos"][0])) for p in cfg.policies if first[p].get("videos")})
                report.strip(rows, cfg.out / f"rollout_strip_{task}.png", f"{task}, seed {cfg.eval_seed}: first evaluation episode")
            results = report.write_results(cfg.out, asdict(cfg), records, report.comparisons(evaluations), {
                "demos": {t: {k: v for k, v in d["expert_demos"].items() if k not in ("tried", "config")} for t, d in per_task.items()},
                "wall_clock": {t: d["wall_clock"] for t, d in per_task.items() if d["wall_clock"]},
                probe.RESULTS_KEY: {t: d["probe"] for t, d in per_task.items() if d["probe"]}})
            (cfg.out / README_FILE).write_text(readme.readme_section(results))
            report.plot([r for r in records if r["demos"] == cfg.n_demos and r["budget"] == records[0]["budget"]],
                        cfg.out / "success_rate.png")
    return results
