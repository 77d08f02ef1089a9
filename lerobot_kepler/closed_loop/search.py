"""The recipe search: one learning rate and step count per policy type, chosen on validation env seeds.

    kepler-closed-loop --search --task T [...] --demos N --eval-episodes E --out DIR \
        [--search-lr 1e-5 1e-4 1e-3] [--search-steps 400 800 1600] [--validation-episodes 20]

Per task, row (--policies) and learning rate, one lerobot-train run of the largest step count saves a
checkpoint at every grid step (both policies keep a constant learning rate, so the checkpoint at step s is
the s-step run); each is scored by lerobot-eval on the validation seeds (VALIDATION_SEED..), disjoint from
the demonstration and evaluation seeds (checked). A type's score at (lr, steps) is its mean validation
success over its rows and tasks; the best wins, a tie going to fewer steps, then to the lower rate.
Writes DIR/search.json (every cell, every score) and DIR/recipes.json (the study's --recipes).
"""

from __future__ import annotations

import json
import math
import os
from functools import reduce
from pathlib import Path

from lerobot_kepler.closed_loop import evaluate, policies, recipes, study
from lerobot_kepler.closed_loop.config import TRAIN_SEED, StudyConfig
from lerobot_kepler.closed_loop.rows import ROWS

SEARCH_FILE = "search.json"
RECIPES_FILE = "recipes.json"


def checkpoint_dir(run_dir: Path, step: int, total: int) -> Path:
    """lerobot-train's checkpoint of `step` in a `total`-step run (lerobot.common.train_utils.get_step_identifier)."""
    return run_dir / "checkpoints" / f"{step:0{max(6, len(str(total)))}d}" / "pretrained_model"


def choose(cells: list[dict]) -> tuple[dict[str, dict], list[dict]]:
    """({type: {"optimizer_lr", "steps"}}, scores): per policy type the (lr, steps) of the best mean validation
    success over its cells (rows x tasks), a tie going to fewer steps, then to the lower rate."""
    scores: dict[tuple, list] = {}
    for c in cells:
        scores.setdefault((c["recipe"], c["optimizer_lr"], c["steps"]), []).append(c["success_rate"])
    table = [{"recipe": r, "optimizer_lr": lr, "steps": n, "mean_success": sum(v) / len(v), "cells": len(v)}
             for (r, lr, n), v in sorted(scores.items())]
    chosen = {}
    for score in table:
        best = chosen.get(score["recipe"])
        if best is None or (-score["mean_success"], score["steps"], score["optimizer_lr"]) < (-best["mean_success"], best["steps"], best["optimizer_lr"]):
            chosen[score["recipe"]] = score
    return {r: {"optimizer_lr": s["optimizer_lr"], "steps": s["steps"]} for r, s in chosen.items()}, table


def task_cells(cfg: StudyConfig, task: str, lrs: list[float], grid: list[int], seeds: list[int]) -> list[dict]:
    """Every (row, learning rate, steps) cell of one task: its validation successes."""
    total, every = grid[-1], reduce(math.gcd, grid)
    _, encoder_dir, _, data = study.prepare(cfg, task)
    cells = []
    for p in cfg.policies:
        for lr in lrs:
            folder = cfg.task_dir(task) / "search" / p / f"lr{lr:g}"
            train = {"train_steps": total, "optimizer_lr": lr, "train_seed": TRAIN_SEED, "budget": "search"}
            policies.train_policy(cfg, task, p, data[p], encoder_dir, train, folder=folder / "train", save_freq=every)
            for n in grid:
                run_n = {**train, "train_steps": n, "eval_seeds": seeds}
                ckpt = checkpoint_dir(folder / "train" / "run", n, total)
                done = evaluate.eval_policy(cfg, task, p, str(ckpt), run_n, folder=folder / f"eval_{n}")
                cells.append({"task": task, "policy": p, "recipe": ROWS[p].recipe, "optimizer_lr": lr, "steps": n,
                              "successes": sum(done["successes"]), "n": done["n_episodes"],
                              "success_rate": sum(done["successes"]) / done["n_episodes"]})
    return cells


def run(cfg: StudyConfig, lrs: list[float], grid: list[int]) -> dict:
    grid = sorted(set(grid))
    seeds = evaluate.validation_seeds(cfg)
    cells = []
    for task in cfg.tasks:
        try:
            cells += task_cells(cfg, task, lrs, grid, seeds)
        except (RuntimeError, ValueError, FileExistsError) as err:
            raise study.StageError(f"{task} (search): {err}") from err
        chosen, scores = choose(cells)
        result = {"validation_seeds": [seeds[0], seeds[-1]], "eval_seeds": [cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes - 1],
                  "tasks": cfg.tasks, "demos": cfg.n_demos, "policies": cfg.policies, "lrs": lrs, "steps": grid,
                  "batch_size": cfg.batch_size, "device": cfg.device, "tiny": cfg.tiny, "cells": cells, "scores": scores,
                  "recipes": chosen}
        tmp = cfg.out / (SEARCH_FILE + ".tmp")
        tmp.write_text(json.dumps(result, indent=1))
        os.replace(tmp, cfg.out / SEARCH_FILE)  # rewritten after each task, as the study's results
        recipes.write(cfg.out / RECIPES_FILE, chosen, {"search": SEARCH_FILE, "validation_seeds": result["validation_seeds"],
                                                       "tasks": cfg.tasks[: cfg.tasks.index(task) + 1]})
    return result
