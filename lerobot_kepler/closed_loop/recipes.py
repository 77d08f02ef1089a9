"""Learning-rate / steps recipes: one per policy type (rows.Row.recipe), read from a `recipes.json`.

    {"recipes": {"act": {"optimizer_lr": 1e-4, "steps": 1600}, "kepler_mlp": {...}, "kepler_tokens": {...}},
     "chosen_by": {...}}

`kepler-closed-loop --search` writes the file (search.py) from validation env seeds disjoint from the demo
and evaluation seeds; the study reads it with `--recipes`. Without one, every row keeps its policy's
preset learning rate (ACT: LeRobot's 1e-5 for the transformer and the backbone; the kepler policy: 1e-3)
and trains `--train-steps`. A recipe's `steps` is used where `--train-steps` is not given (the recipe
budget); `--train-steps` gives every row the same steps (the equal-steps budget).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from lerobot_kepler.closed_loop.config import TRAIN_SEED, StudyConfig
from lerobot_kepler.closed_loop.rows import RECIPE_KEYS, ROWS, Row

# The presets a row trains with when no recipe names its type (LeRobot ACT's and the kepler policy's).
PRESET_LR = {"act": 1e-5, "kepler_mlp": 1e-3, "kepler_tokens": 1e-3}
FIELDS = ("optimizer_lr", "steps")


def check(recipes: dict, source: str = "recipes") -> dict[str, dict]:
    """{type: {"optimizer_lr": float > 0, "steps": int >= 1}}; a ValueError names the first bad entry."""
    if not isinstance(recipes, dict):
        raise ValueError(f"{source}: 'recipes' must be an object of policy types")
    for key, recipe in recipes.items():
        if key not in RECIPE_KEYS:
            raise ValueError(f"{source}: unknown policy type {key!r}; the types are {list(RECIPE_KEYS)}")
        if not isinstance(recipe, dict) or set(recipe) - set(FIELDS):
            raise ValueError(f"{source}: {key}: an object with {list(FIELDS)} only, got {recipe!r}")
        lr, steps = recipe.get("optimizer_lr"), recipe.get("steps")
        if lr is not None and (isinstance(lr, bool) or not isinstance(lr, (int, float)) or not lr > 0):
            raise ValueError(f"{source}: {key}: optimizer_lr {lr!r} must be a number > 0")
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
            raise ValueError(f"{source}: {key}: steps {steps!r} must be an integer >= 1")
    return recipes


def load(path: str | Path) -> dict[str, dict]:
    """The recipes of a recipes.json (ValueError on a missing, broken or wrong file, before any work)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"--recipes {path}: cannot read it ({err})") from None
    if not isinstance(data, dict) or "recipes" not in data:
        raise ValueError(f"--recipes {path}: no 'recipes' object (write it with kepler-closed-loop --search)")
    return check(data["recipes"], f"--recipes {path}")


def write(path: Path, recipes: dict[str, dict], chosen_by: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"recipes": check(recipes), "chosen_by": chosen_by}, indent=1))
    os.replace(tmp, path)


def learning_rate(row: Row, recipes: dict[str, dict]) -> float:
    return recipes.get(row.recipe, {}).get("optimizer_lr", PRESET_LR[row.recipe])


def lr_args(row: Row, lr: float) -> list[str]:
    """lerobot-train options that set the row's learning rate: ACT's ResNet has its own
    (optimizer_lr_backbone), trained from scratch here, so it gets the same rate."""
    args = [f"--policy.optimizer_lr={lr:g}"]
    return args + [f"--policy.optimizer_lr_backbone={lr:g}"] if row.policy_type == "act" else args


def steps(row: Row, recipes: dict[str, dict], train_steps: int | None) -> int:
    """--train-steps when given (equal steps for every row), else the recipe's."""
    if train_steps is not None:
        return train_steps
    chosen = recipes.get(row.recipe, {}).get("steps")
    if chosen is None:
        raise ValueError(f"{row.name}: no --train-steps and its recipe ({row.recipe}) names no steps")
    return chosen


def check_steps(cfg: StudyConfig) -> None:
    """Every row of cfg has steps: --train-steps, or its recipe's (a ValueError naming the row, before any work)."""
    for p in cfg.policies:
        steps(ROWS[p], cfg.recipes, cfg.train_steps)


def train_run(cfg: StudyConfig, policy: str, seed_index: int = 0, steps_override: int | None = None,
              budget: str | None = None) -> dict:
    """A training run's own settings: {"train_steps", "optimizer_lr", "train_seed", "budget"}. The budget is
    "equal_steps" (--train-steps), "recipe" (the recipe's steps) or "wall_clock" (`steps_override`, budget.py)."""
    row = ROWS[policy]
    if budget is None:
        budget = "equal_steps" if cfg.train_steps is not None else "recipe"
    n = steps_override if steps_override is not None else steps(row, cfg.recipes, cfg.train_steps)
    return {"train_steps": n, "optimizer_lr": learning_rate(row, cfg.recipes), "train_seed": TRAIN_SEED + seed_index,
            "budget": budget}
