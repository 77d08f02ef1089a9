"""The scene probe (closed_loop.probe) on constructed frames whose answer is known: a blob drawn where the
object is, read from raw pixels (the evaluation's extractor), against a target shuffled across rows and a
feature of noise; the ridge penalty is chosen on the train episodes only; the scene_state columns are found
by name."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_env_kepler.kepler_metaworld import SCENE_NAMES
from lerobot_kepler.closed_loop.probe import ALPHAS, MIN_CLUSTERS, fit_ridge, probe
from lerobot_kepler.closed_loop.probe_stage import position_columns
from lerobot_kepler.evaluation.extractors.pixels import RawPixels

EPISODES, FRAMES, SIZE, SIGMA = 60, 10, 48, 4.0
# Rows beyond 4 sigma of the sample correlation of two independent columns: |rho| > 4 / sqrt(n) has
# probability about 6e-5 per column.
Z = 4.0


def blob_frames(positions: np.ndarray) -> np.ndarray:
    """[N, SIZE, SIZE, 3] uint8: a Gaussian blob (sigma SIGMA px, peak 255) centred at positions [N, 2] in
    [0, 1]^2, mapped to pixels 12..36, so at least 3 sigma of it lies inside every frame."""
    grid = np.arange(SIZE, dtype=np.float64)
    centre = 12 + 24 * positions
    gx = np.exp(-((grid[None, :] - centre[:, :1]) ** 2) / (2 * SIGMA**2))
    gy = np.exp(-((grid[None, :] - centre[:, 1:]) ** 2) / (2 * SIGMA**2))
    image = 255 * gy[:, :, None] * gx[:, None, :]
    return np.repeat(np.round(image).astype(np.uint8)[..., None], 3, axis=-1)


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(0)
    episode = np.repeat(np.arange(EPISODES), FRAMES)
    start = rng.uniform(0.1, 0.6, (EPISODES, 2))  # the object moves within its episode, as when pushed
    positions = start[episode] + rng.uniform(0, 0.3, (len(episode), 2))
    frames = torch.as_tensor(blob_frames(positions))
    pixels = RawPixels(size=8)(None, frames, None)["pixels"].numpy()  # 6x6 blocks: [N, 192], a fast ridge
    held_out = episode % 5 < 2  # 24 of 60 episodes
    return {"pixels": pixels, "noise": rng.normal(size=(len(episode), 32))}, positions, held_out, episode, rng


def test_pixels_read_the_blob_and_a_shuffled_target_reads_nothing(case):
    features, positions, held_out, episode, rng = case
    shuffled = positions[rng.permutation(len(positions))]
    result = probe(features, {"object": positions, "shuffled": shuffled}, held_out, episode, stream="blob")
    scores = {(s["feature"], s["target"]): s for s in result["scores"]}
    assert result["n_held_out_episodes"] == 24 and result["n_train_episodes"] == 36
    # The blob's centroid is a linear function of its pixels (its mass is the same in every frame), so a linear
    # read-out recovers it up to the uint8 rounding and the penalty.
    pix = scores[("pixels", "object")]
    assert pix["r2"] > 0.95 and pix["ci_low"] <= pix["r2"] <= pix["ci_high"]
    # A prediction p independent of held-out targets y scores R^2 = 1 - SSE/SST <= rho^2 per column (the maximum
    # over p's scale of 2 rho t - t^2), rho their sample correlation: |rho| < Z / sqrt(n) but for ~1e-4.
    bound = Z**2 / result["n_held_out"]
    for feature in ("pixels", "noise"):
        assert scores[(feature, "shuffled")]["r2"] < bound, feature
    assert scores[("noise", "object")]["r2"] < bound
    diff = {(d["a"], d["target"]): d for d in result["differences"]}
    assert set(diff) == {("noise", "object"), ("noise", "shuffled")}  # every feature against pixels, per target
    worse = diff[("noise", "object")]
    assert worse["difference"] == pytest.approx(scores[("noise", "object")]["r2"] - pix["r2"])
    assert worse["ci_high"] < 0 and worse["p"] < 0.01


def test_the_penalty_is_chosen_without_the_held_out_episodes(case):
    features, positions, held_out, episode, rng = case
    permuted = positions.copy()
    permuted[held_out] = positions[held_out][rng.permutation(int(held_out.sum()))]
    first = probe(features, {"object": positions}, held_out, episode, stream="blob")
    second = probe(features, {"object": permuted}, held_out, episode, stream="blob")
    alphas = [{s["feature"]: s["alpha"] for s in r["scores"]} for r in (first, second)]
    assert alphas[0] == alphas[1]
    assert first["scores"][0]["r2"] - second["scores"][0]["r2"] > 0.5  # the permutation reached the score
    train = ~held_out
    _, alpha, folds = fit_ridge(features["pixels"][train], positions[train], episode[train])
    assert alpha == alphas[0]["pixels"] and alpha in ALPHAS and folds == 5
    # The choice depends on the train rows: make them noise and the penalty grows to the largest.
    _, noisy, _ = fit_ridge(features["pixels"][train], rng.normal(size=(int(train.sum()), 2)), episode[train])
    assert noisy > alpha


def test_position_columns_are_found_by_name():
    columns = position_columns(list(SCENE_NAMES))
    assert [SCENE_NAMES[i] for i in columns["object"]] == ["obj1_x", "obj1_y", "obj1_z"]
    assert [SCENE_NAMES[i] for i in columns["goal"]] == ["goal_x", "goal_y", "goal_z"]
    reordered = list(reversed(SCENE_NAMES))
    assert [reordered[i] for i in position_columns(reordered)["goal"]] == ["goal_x", "goal_y", "goal_z"]
    with pytest.raises(ValueError, match="goal_x"):
        position_columns([n for n in SCENE_NAMES if not n.startswith("goal")])


def test_too_few_held_out_episodes_give_no_interval(case):
    features, positions, _, episode, _ = case
    held_out = episode < MIN_CLUSTERS - 1
    result = probe({"pixels": features["pixels"]}, {"object": positions}, held_out, episode, stream="blob")
    assert np.isnan(result["scores"][0]["ci_low"]) and result["interval"].startswith("none")
    assert np.isfinite(result["scores"][0]["r2"])  # the score itself stands
    with pytest.raises(ValueError, match="train and held-out"):
        probe(features, {"object": positions}, np.ones(len(episode), bool), episode, stream="blob")
