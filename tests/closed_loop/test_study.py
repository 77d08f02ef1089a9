"""The closed-loop study end to end at toy size (4 demos, 2 lerobot-train steps, 2 lerobot-eval episodes):
its reported success counts are the env's own `is_success` records, a rerun resumes without redoing a
stage, the z_v that `lerobot-eval` computes live from the rendered frame (the `kepler_latent` step
saved in the act_z_v checkpoint) equals the dataset column `kepler-encode-dataset` wrote for that frame,
and a row trained at two seeds and again for the steps a wall-clock budget buys reports both; the probe stage
scores every feature the rows made."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.datasets import LeRobotDataset

from lerobot_env_kepler.constants import ENV_TYPE
from lerobot_env_kepler.latent_tap import read_tap
from lerobot_kepler.closed_loop import stages
from lerobot_kepler.closed_loop.budget import wall_clock_steps
from lerobot_kepler.closed_loop.cli import main
from lerobot_kepler.closed_loop.config import BASELINES, TRAIN_SEED, VALIDATION_SEED
from lerobot_kepler.closed_loop.evaluate import env_success_count
from lerobot_kepler.closed_loop.policies import LATENT_TAP_FILE
from lerobot_kepler.closed_loop.probe import ALPHAS, BASELINE, RESULTS_KEY
from lerobot_kepler.evaluation.extractors.pixels import PIXELS_SIZE
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.spec.features import IMAGE

from .. import tolerances as tol

TASK = "reach-v3"
DEMOS = 4  # reach-v3's seeds 0-3 split train, test, train, val: two episodes on each side for the probe
EPISODES = 2
LENGTH = 80
ENV_STATE = "observation.environment_state"


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("closed_loop")
    argv = ["--task", TASK, "--demos", str(DEMOS), "--train-steps", "2", "--eval-episodes", str(EPISODES), "--out", str(out),
            "--policies", "act_z_v", "act_images", "--tiny", "--tap-latents", "--episode-length", str(LENGTH),
            "--batch-size", "4", "--no-progress"]
    assert main(argv) == 0
    return out


@pytest.mark.slow
def test_reported_successes_are_the_envs_own(study):
    results = json.loads((study / "results.json").read_text())
    records = {r["policy"]: r for r in results["records"]}
    assert sorted(records) == ["act_images", "act_z_v", "expert", "random"]
    for policy, r in records.items():
        assert r["metric"] == "success_rate" and r["n_episodes"] == EPISODES
        assert r["ci_low"] <= r["value"] <= r["ci_high"]
        # The env plugin logs every step whose info has is_success (lerobot-eval's own env for the trained rows).
        folder = study / TASK / "eval" / policy
        assert r["successes"] == env_success_count(folder if policy in BASELINES else folder / "seed0"), policy
    assert records["expert"]["successes"] == EPISODES  # reach-v3's expert succeeds well within 80 steps
    assert records["act_z_v"]["train_samples_per_s"] > 0 and records["act_z_v"]["eval_s_per_episode"] > 0
    for png in ("success_rate.png", f"rollout_strip_{TASK}.png"):
        assert (study / png).stat().st_size > 1000
    assert "act_z_v" in (study / "results.md").read_text()


@pytest.mark.slow
def test_the_z_v_training_set_holds_only_what_act_reads(study):
    """ACT on z_v + state loads no camera and none of the Kepler streams it ignores (they cost data time)."""
    info = json.loads((study / TASK / "data_z_v" / TASK / "meta" / "info.json").read_text())
    observed = sorted(k for k in info["features"] if k.startswith("observation."))
    assert observed == [ENV_STATE, "observation.state"]
    assert info["features"][ENV_STATE]["shape"] == [KeplerEncoder.from_pretrained(study / TASK / "encoder" / "pretrained_model").config.dim]


@pytest.mark.slow
def test_the_probe_reads_every_feature_the_study_made(study):
    """The rows trained here made z_v (act_z_v's dataset) and act_images' ResNet; raw pixels always exist; no
    token row ran, so no tokens. Each reads the object's and the goal's position on the demos' held-out
    episodes, and each non-pixel feature is paired against pixels."""
    results = json.loads((study / "results.json").read_text())
    scene = results[RESULTS_KEY][TASK]
    dim = KeplerEncoder.from_pretrained(study / TASK / "encoder" / "pretrained_model").config.dim
    assert {n: f["dim"] for n, f in scene["features"].items()} == {"z_v": dim, "pixels": 3 * PIXELS_SIZE**2, "act_images": 512}
    splits = pd.read_csv(study / TASK / "demos" / "splits.csv")
    assert (scene["n_train_episodes"], scene["n_held_out_episodes"]) == ((splits.split == "train").sum(), (splits.split != "train").sum())
    assert scene["targets"]["goal"] == ["goal_x", "goal_y", "goal_z"]  # reach-v3 draws its goal per seed
    assert set(scene["targets"]) == {"object", "goal"}
    scores = {(s["feature"], s["target"]): s for s in scene["scores"]}
    assert set(scores) == {(f, t) for f in scene["features"] for t in scene["targets"]}
    for s in scores.values():
        assert s["r2"] <= 1 and s["alpha"] in ALPHAS and s["cv_folds"] == scene["n_train_episodes"]
    for d in scene["differences"]:
        assert d["b"] == BASELINE and d["a"] != BASELINE
        assert d["difference"] == pytest.approx(scores[(d["a"], d["target"])]["r2"] - scores[(BASELINE, d["target"])]["r2"])
    assert len(scene["differences"]) == 2 * len(scene["targets"])
    assert "Held-out R^2" in (study / "readme_section.md").read_text()


@pytest.mark.slow
def test_rerun_resumes_without_redoing_a_stage(study):
    marks = sorted((study / TASK).glob("**/DONE.json"))
    before = {p: p.stat().st_mtime_ns for p in marks}
    assert main(["--task", TASK, "--demos", str(DEMOS), "--train-steps", "2", "--eval-episodes", str(EPISODES), "--out", str(study),
                 "--policies", "act_z_v", "act_images", "--tiny", "--tap-latents", "--episode-length", str(LENGTH),
                 "--batch-size", "4", "--no-progress"]) == 0
    assert len(marks) >= 7 and {p: p.stat().st_mtime_ns for p in marks} == before


@pytest.mark.slow
def test_live_latent_in_lerobot_eval_equals_the_dataset_column(study):
    """lerobot-eval from a demonstration's seed: its first frame is that demo's frame 0 (same env, same seed),
    so the latent the checkpoint's kepler_latent step computed from the render must equal the column."""
    kept = json.loads((study / TASK / "demos" / "DONE.json").read_text())["kept_seeds"]
    checkpoint = json.loads((study / TASK / "policies" / "act_z_v" / "seed0" / "DONE.json").read_text())["checkpoint"]
    tap = study / TASK / "policies" / "act_z_v" / "seed0" / LATENT_TAP_FILE
    tap.unlink()
    # No --env.discover_packages_path: lerobot-eval imports the installed lerobot_env_kepler by its name.
    command = [str(Path(sys.executable).with_name("lerobot-eval")), f"--policy.path={checkpoint}", f"--env.type={ENV_TYPE}", f"--env.task={TASK}",
               "--env.size=64", "--env.episode_length=3", "--eval.n_episodes=1", "--eval.batch_size=1",
               f"--seed={kept[0]}", "--policy.device=cpu", f"--output_dir={study / 'eval_from_demo_seed'}"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env={"OMP_NUM_THREADS": "1", **os.environ, "HF_HUB_OFFLINE": "1"})
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    live = np.array(read_tap(tap))[:, 0]  # [calls, d]: one preprocessor call per env step
    table = pq.read_table(study / TASK / "data_z_v" / TASK / "data" / "chunk-000" / "file-000.parquet",
                          columns=[ENV_STATE, "episode_index", "frame_index"]).to_pandas()
    columns = np.stack(table[ENV_STATE].to_numpy())
    row = int(np.flatnonzero((table["episode_index"] == 0).to_numpy() & (table["frame_index"] == 0).to_numpy())[0])
    assert live.shape == (3, columns.shape[1])
    # Same pixels, same computation: the decoded demo frame through the same encoder, one frame per call
    # as in lerobot-eval (in its own process, whose kernels may split sums otherwise), gives the live latent.
    demo = LeRobotDataset(f"local/{TASK}", root=study / TASK / "demos" / TASK, video_backend="pyav")
    encoder = KeplerEncoder.from_pretrained(study / TASK / "encoder" / "pretrained_model").eval()
    with torch.no_grad():
        offline = encoder.encode_images(demo[row][IMAGE][None]).numpy()[0]
    rounding = tol.encoder_outputs(np.abs(offline).max(), encoder)
    np.testing.assert_allclose(live[0], offline, rtol=0, atol=rounding)
    # The column was encoded 32 frames per call: kernels sum in other orders for other batch sizes.
    np.testing.assert_allclose(live[0], columns[row], rtol=0, atol=rounding)
    assert int(np.argmin(np.abs(columns - live[0]).max(1))) == row
    # The latent follows the frame: after the policy's first actions, the live latent moves (one frame per call
    # each time: an unchanged latent would repeat its bits).
    assert not np.array_equal(live[2], live[0])


@pytest.fixture(scope="module")
def searched(study) -> Path:
    """The recipe search on act_state (no encoder: the demos stage is reused), one learning rate, checkpoints
    at steps 1 and 2, scored on 2 validation episodes."""
    assert main(["--search", "--task", TASK, "--demos", str(DEMOS), "--eval-episodes", str(EPISODES), "--out", str(study),
                 "--policies", "act_state", "--tiny", "--episode-length", str(LENGTH), "--batch-size", "4",
                 "--search-lr", "1e-4", "--search-steps", "1", "2", "--validation-episodes", "2", "--no-progress"]) == 0
    return study / "recipes.json"


@pytest.mark.slow
def test_the_search_scores_each_checkpoint_on_validation_seeds(study, searched):
    search = json.loads((study / "search.json").read_text())
    assert search["validation_seeds"] == [VALIDATION_SEED, VALIDATION_SEED + 1]
    assert [(c["steps"], c["n"]) for c in search["cells"]] == [(1, 2), (2, 2)]
    for c in search["cells"]:
        done = stages.read_done(study / TASK / "search" / "act_state" / "lr0.0001" / f"eval_{c['steps']}")
        assert done["seeds"] == [VALIDATION_SEED, VALIDATION_SEED + 1] and sum(done["successes"]) == c["successes"]
    best = max(search["cells"], key=lambda c: (c["success_rate"], -c["steps"]))
    assert json.loads(searched.read_text())["recipes"] == {"act": {"optimizer_lr": 1e-4, "steps": best["steps"]}}


@pytest.mark.slow
def test_training_seeds_and_the_wall_clock_budget(study, searched):
    """act_state with the search's recipe at 2 training seeds, then for the steps 2 s buy at its measured
    rate: both budgets reported over both seeds, the allotment in results.json. Last: it rewrites
    results.json with this run's rows."""
    budget = 2.0
    steps = json.loads(searched.read_text())["recipes"]["act"]["steps"]
    assert main(["--task", TASK, "--demos", str(DEMOS), "--recipes", str(searched), "--eval-episodes", str(EPISODES), "--out", str(study),
                 "--policies", "act_state", "--tiny", "--episode-length", str(LENGTH), "--batch-size", "4",
                 "--train-seeds", "2", "--wall-clock-budget", str(budget), "--no-progress"]) == 0
    results = json.loads((study / "results.json").read_text())
    rows = {(r["policy"], r["budget"]): r for r in results["records"]}
    assert sorted(rows) == [("act_state", "recipe"), ("act_state", "wall_clock"), ("expert", "recipe"), ("random", "recipe")]
    trained = [stages.read_done(study / TASK / "policies" / "act_state" / f"seed{k}") for k in range(2)]
    assert [(t["train_seed"], t["train_steps"], t["optimizer_lr"]) for t in trained] == [(TRAIN_SEED + k, steps, 1e-4) for k in range(2)]
    rate = sum(t["train_samples_per_s"] for t in trained) / 2
    allotted = results["wall_clock"][TASK]["act_state"]
    assert allotted["samples_per_s"] == pytest.approx(rate) and allotted["steps"] == wall_clock_steps(rate, 4, budget)
    for k in range(2):
        assert stages.read_done(study / TASK / "policies" / "act_state" / "wall_clock" / f"seed{k}")["train_steps"] == allotted["steps"]
    for r in (rows[("act_state", "recipe")], rows[("act_state", "wall_clock")]):
        assert r["n_train_seeds"] == 2 and r["interval"].startswith("two-level") and len(r["successes_per_seed"]) == 2
        assert r["ci_low"] <= r["value"] <= r["ci_high"]
    assert rows[("act_state", "wall_clock")]["train_steps"] == allotted["steps"]
    assert (study / "readme_section.md").read_text().count("act_state") >= 2
