"""Fair budgets: the three env seed ranges are disjoint (a clash is named), the search picks each policy
type's best (learning rate, steps) on validation success with its tie rule and writes a recipes.json the
study reads back, a broken recipes file stops before any work, and the equal wall-clock budget gives each
policy the steps its measured rate buys."""

from __future__ import annotations

import json

import pytest

from lerobot_kepler.closed_loop import recipes
from lerobot_kepler.closed_loop.budget import wall_clock_steps
from lerobot_kepler.closed_loop.config import DEMO_SEED, EVAL_SEED, VALIDATION_SEED, StudyConfig
from lerobot_kepler.closed_loop.evaluate import eval_seeds, seed_clashes, validation_seeds
from lerobot_kepler.closed_loop.search import checkpoint_dir, choose


def _cfg(tmp_path, **kw) -> StudyConfig:
    return StudyConfig(tasks=["reach-v3"], demos=20, train_steps=10, eval_episodes=50, out=tmp_path, **kw)


def test_the_default_seed_ranges_are_disjoint(tmp_path):
    cfg = _cfg(tmp_path, validation_episodes=50)
    demo_tries = range(DEMO_SEED, DEMO_SEED + 10 * cfg.n_demos)  # the recorder retries failed seeds: room for 10x
    assert seed_clashes(demo_tries, validation_seeds(cfg), eval_seeds(cfg)) == []
    assert validation_seeds(cfg)[0] == VALIDATION_SEED and eval_seeds(cfg)[0] == EVAL_SEED


def test_a_shared_seed_is_named_with_the_two_ranges(tmp_path):
    cfg = _cfg(tmp_path, validation_seed=EVAL_SEED - 10)  # validation 99990..100009 runs into evaluation
    clashes = seed_clashes([0, 1, 2], validation_seeds(cfg), eval_seeds(cfg))
    assert clashes == [f"validation and evaluation seeds share {list(range(EVAL_SEED, EVAL_SEED + 5))}"]
    assert seed_clashes([5, 50_003], range(50_000, 50_010), [5]) == ["demonstration and validation seeds share [50003]",
                                                                     "demonstration and evaluation seeds share [5]"]


def _cell(recipe, lr, steps, rate, task="reach-v3"):
    return {"task": task, "policy": "p", "recipe": recipe, "optimizer_lr": lr, "steps": steps, "success_rate": rate}


def test_the_search_picks_the_best_mean_validation_success_per_type():
    cells = [_cell("act", 1e-5, 400, 0.1), _cell("act", 1e-4, 400, 0.5), _cell("act", 1e-4, 800, 0.7),
             _cell("act", 1e-4, 800, 0.3, task="drawer-close-v3"),  # mean 0.5 at 800: a tie with 400
             _cell("act", 1e-3, 400, 0.4), _cell("act", 1e-3, 400, 0.6, task="drawer-close-v3"),  # mean 0.5 again
             _cell("kepler_mlp", 1e-3, 800, 0.2), _cell("kepler_mlp", 1e-4, 800, 0.4)]
    chosen, scores = choose(cells)
    # Three ties at 0.5: fewer steps first (400), then the lower rate (1e-4).
    assert chosen == {"act": {"optimizer_lr": 1e-4, "steps": 400}, "kepler_mlp": {"optimizer_lr": 1e-4, "steps": 800}}
    assert {(s["recipe"], s["optimizer_lr"], s["steps"]): s["cells"] for s in scores}[("act", 1e-4, 800)] == 2


def test_recipes_round_trip_and_a_broken_file_is_named(tmp_path):
    path = tmp_path / "recipes.json"
    recipes.write(path, {"act": {"optimizer_lr": 1e-4, "steps": 400}}, {"search": "search.json"})
    assert recipes.load(path) == {"act": {"optimizer_lr": 1e-4, "steps": 400}}
    for content, message in [("{}", "no 'recipes'"), ('{"recipes": {"acts": {}}}', "unknown policy type 'acts'"),
                             ('{"recipes": {"act": {"optimizer_lr": 0}}}', "optimizer_lr 0"),
                             ('{"recipes": {"act": {"steps": 2.5}}}', "steps 2.5"),
                             ('{"recipes": {"act": {"lr": 1}}}', "only"), ("{not json", "cannot read")]:
        path.write_text(content)
        with pytest.raises(ValueError, match=message):
            recipes.load(path)


def test_a_broken_recipes_file_stops_the_cli_in_one_line(tmp_path, capsys):
    from lerobot_kepler.closed_loop.cli import main

    bad = tmp_path / "recipes.json"
    bad.write_text(json.dumps({"recipes": {"act": {"optimizer_lr": -1}}}))
    assert main(["--task", "reach-v3", "--demos", "2", "--eval-episodes", "1", "--out", str(tmp_path / "out"),
                 "--recipes", str(bad), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "optimizer_lr -1" in err[0] and not (tmp_path / "out").exists()


def test_the_wall_clock_budget_buys_steps_at_each_rate():
    assert wall_clock_steps(80.0, 16, 600) == 3000  # 600 s x 80 samples/s / 16 per step
    assert wall_clock_steps(16.0, 16, 600) == 600  # five times slower: a fifth of the steps
    assert wall_clock_steps(80.0, 16, 600) == 5 * wall_clock_steps(16.0, 16, 600)
    assert wall_clock_steps(1.0, 16, 1) == 1  # never zero steps
    with pytest.raises(ValueError, match="must be > 0"):
        wall_clock_steps(0.0, 16, 600)


def test_search_checkpoints_are_lerobot_trains_own_names(tmp_path):
    from lerobot.common.train_utils import get_step_checkpoint_dir

    for step, total in [(400, 1600), (1600, 1600), (5, 2_000_000)]:
        assert checkpoint_dir(tmp_path, step, total) == get_step_checkpoint_dir(tmp_path, total, step) / "pretrained_model"
