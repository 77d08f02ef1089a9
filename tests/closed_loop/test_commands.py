"""Each row's `lerobot-train` command: its policy and head, its inputs (ACT reads only the features it names,
never a scene state a dataset carries, and act_images_only no robot state), the random shift of the
camera rows as LeRobot's own parser reads it, its recipe's learning rate, its training seed; and the
evaluation command on the seeds it is given."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lerobot_kepler.closed_loop import policies, recipes
from lerobot_kepler.closed_loop.config import TRAIN_SEED, StudyConfig
from lerobot_kepler.closed_loop.evaluate import eval_command
from lerobot_kepler.closed_loop.rows import ENV_STATE, POLICIES, ROWS, SCENE_STATE
from lerobot_kepler.spec import features as kf

SIZE = 32


@pytest.fixture()
def dataset(tmp_path) -> Path:
    """A dataset's meta/info.json with a camera, the robot state, z_v, the tokens and a scene state."""
    features = {kf.IMAGE: {"dtype": "video", "shape": [SIZE, SIZE, 3], "names": ["height", "width", "channels"]},
                kf.STATE: {"dtype": "float32", "shape": [8]}, ENV_STATE: {"dtype": "float32", "shape": [64]},
                kf.KEPLER_TOKENS: {"dtype": "float32", "shape": [8, 64]}, SCENE_STATE: {"dtype": "float32", "shape": [6]},
                "action": {"dtype": "float32", "shape": [4]}}
    root = tmp_path / "demo"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"features": features}))
    return root


def _cfg(tmp_path, **kw) -> StudyConfig:
    return StudyConfig(tasks=["reach-v3"], demos=2, eval_episodes=3, out=tmp_path / "out", **{"train_steps": 10, "size": SIZE, **kw})


def _options(command: list[str]) -> dict[str, str]:
    return dict(a[2:].split("=", 1) for a in command[1:] if a.startswith("--") and "=" in a)


@pytest.mark.parametrize("policy", POLICIES)
def test_each_row_trains_its_own_policy_on_its_inputs(tmp_path, dataset, policy):
    row = ROWS[policy]
    options = _options(policies.train_command(_cfg(tmp_path), policy, dataset, tmp_path / "encoder", tmp_path / "run"))
    assert options["policy.type"] == row.policy_type and options["seed"] == str(TRAIN_SEED)
    if row.policy_type == "act":
        inputs = json.loads(options["policy.input_features"])
        assert sorted(inputs) == sorted(row.inputs) and SCENE_STATE not in inputs
        assert (kf.STATE in inputs) == (policy != "act_images_only")
        if kf.IMAGE in inputs:
            assert inputs[kf.IMAGE] == {"type": "VISUAL", "shape": [3, SIZE, SIZE]}  # channels first, as ACT reads it
        assert options["policy.optimizer_lr"] == options["policy.optimizer_lr_backbone"] == "1e-05"  # LeRobot's preset
    else:
        assert options["policy.encoder_path"] == str(tmp_path / "encoder") and options["policy.optimizer_lr"] == "0.001"
        assert options.get("policy.head") == ("tokens" if row.recipe == "kepler_tokens" else None)
        assert options.get("policy.use_state") == ("false" if policy == "kepler_tokens_only" else None)
    assert ("dataset.image_transforms.enable" in options) == (policy in ("act_images", "act_images_only"))


def test_the_random_shift_is_what_lerobots_parser_builds(tmp_path, dataset):
    """The camera rows' options, read by lerobot-train's own config parser, give one transform: torchvision's
    RandomCrop back to the dataset's frame size after a 4-pixel edge pad, so frames move by up to 4 pixels."""
    import draccus
    import torch
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.transforms import ImageTransforms

    cfg = _cfg(tmp_path, size=2 * SIZE)  # the crop follows the dataset's frames, not the study's render size
    command = policies.train_command(cfg, "act_images", dataset, None, tmp_path / "run")
    cfg = draccus.parse(TrainPipelineConfig, args=[a for a in command[1:] if a.startswith(("--dataset.", "--policy.type"))])
    transforms = cfg.dataset.image_transforms
    assert transforms.enable and transforms.max_num_transforms == 1 and list(transforms.tfs) == ["shift"]
    frame = torch.rand(3, SIZE, SIZE)
    shifted = ImageTransforms(transforms)(frame)
    assert shifted.shape == frame.shape
    # Some shift of at most 4 pixels maps the frame's interior onto the output's.
    inner = frame[:, 4:-4, 4:-4]
    assert any(torch.equal(shifted[:, 4 + dy:SIZE - 4 + dy, 4 + dx:SIZE - 4 + dx], inner)
               for dy in range(-4, 5) for dx in range(-4, 5))


def test_a_recipe_sets_the_learning_rate_and_steps_of_its_type(tmp_path, dataset):
    chosen = {"act": {"optimizer_lr": 3e-4, "steps": 1600}, "kepler_tokens": {"optimizer_lr": 1e-4, "steps": 800}}
    cfg = _cfg(tmp_path, train_steps=None, recipes=chosen, train_seeds=3)
    act = _options(policies.train_command(cfg, "act_z_v", dataset, None, tmp_path / "run", recipes.train_run(cfg, "act_z_v", 2)))
    assert act["policy.optimizer_lr"] == act["policy.optimizer_lr_backbone"] == "0.0003" and act["steps"] == "1600"
    assert act["seed"] == str(TRAIN_SEED + 2)
    tokens = _options(policies.train_command(cfg, "kepler_tokens_only", dataset, tmp_path / "e", tmp_path / "run"))
    assert tokens["policy.optimizer_lr"] == "0.0001" and tokens["steps"] == "800"
    with pytest.raises(ValueError, match="kepler_plugin: no --train-steps"):  # kepler_mlp has no recipe here
        recipes.check_steps(_cfg(tmp_path, train_steps=None, recipes=chosen))
    equal = recipes.train_run(_cfg(tmp_path, recipes=chosen), "act_state")  # --train-steps: the same steps for every row
    assert equal == {"train_steps": 10, "optimizer_lr": 3e-4, "train_seed": TRAIN_SEED, "budget": "equal_steps"}


def test_an_act_row_refuses_a_dataset_without_its_inputs(tmp_path, dataset):
    info = json.loads((dataset / "meta" / "info.json").read_text())
    del info["features"][ENV_STATE]
    (dataset / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="act_z_v.*observation.environment_state"):
        policies.train_command(_cfg(tmp_path), "act_z_v", dataset, None, tmp_path / "run")


def test_the_evaluation_runs_on_the_seeds_it_is_given(tmp_path):
    cfg = _cfg(tmp_path)
    default = _options(eval_command(cfg, "reach-v3", "act_state", "ckpt", tmp_path))
    assert default["seed"] == str(cfg.eval_seed) and default["eval.n_episodes"] == "3"
    assert json.loads(default["rename_map"]) == {"observation.tcp_pose": ENV_STATE}
    validation = _options(eval_command(cfg, "reach-v3", "act_images_only", "ckpt", tmp_path, list(range(50_000, 50_020))))
    assert validation["seed"] == "50000" and validation["eval.n_episodes"] == "20" and "rename_map" not in validation

