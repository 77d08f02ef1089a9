"""The paper's secondary ablations as experiments, each on a case with a known answer: the joint-SIGReg
ablation's paired test, the triplet probe's tiers and probe-based state retrieval."""

import numpy as np
import pytest

from lerobot_kepler.evaluation.experiments import Runner
from lerobot_kepler.evaluation.report import render
from lerobot_kepler.evaluation.scoring import RobotRows
from lerobot_kepler.evaluation.triplets import retrieval_recall, task_of, triplet_accuracy

SCENES, TICKS = 12, 20


def _layout():
    """12 scenes of 20 ticks; 2 scenes per (task, user) group, 2 groups per task (3 tasks)."""
    scene = np.repeat(np.arange(SCENES), TICKS)
    tick = np.tile(np.arange(TICKS), SCENES)
    group = np.array([f"rh20t_cfg3:cfg3/task{s // 4}/user{(s // 2) % 2}" for s in scene])
    return scene, tick, group


def test_task_labels_come_from_the_group_names():
    assert list(task_of(np.array(["d:cfg3/task5/user1", "d:cfg3/task12/user0", "episode7"]))) == ["5", "12", "episode7"]


def test_a_feature_that_keeps_scene_and_time_passes_every_tier_and_noise_sits_at_chance():
    scene, tick, group = _layout()
    ordered = np.c_[10.0 * np.eye(SCENES)[scene], tick]  # scenes 10 apart, ticks 1 apart: positives always nearer
    acc = triplet_accuracy(ordered, scene, tick, group, n_triplets=500)
    assert set(acc) == {"same_scene_far", "same_group", "same_task", "other_task"}
    assert all(a == 1.0 for a, _ in acc.values())
    noise = triplet_accuracy(np.random.default_rng(0).normal(size=(len(scene), 8)), scene, tick, group, n_triplets=2000)
    assert all(abs(a - 0.5) < 0.05 for a, _ in noise.values()), noise
    # the same-scene tier is the hard one for a feature that only knows the scene
    scene_only = triplet_accuracy(np.eye(SCENES)[scene] + 0.01 * np.random.default_rng(1).normal(size=(len(scene), SCENES)),
                                  scene, tick, group, n_triplets=500)
    assert abs(scene_only["same_scene_far"][0] - 0.5) < 0.1 and scene_only["other_task"][0] == 1.0


def test_retrieval_finds_each_frame_from_an_exact_state_feature_and_chance_from_noise():
    rng = np.random.default_rng(2)
    y_train, y_held = rng.normal(size=(400, 3)), rng.normal(size=(300, 3))
    exact = retrieval_recall(y_train, y_train, y_held, y_held)
    assert exact[1] > 0.9 and exact[10] == 1.0
    noise = retrieval_recall(rng.normal(size=(400, 6)), y_train, rng.normal(size=(300, 6)), y_held)
    assert noise[10] < 0.1  # chance 10 / 300 = 0.033


def _rows(rng, robot):
    scene, tick, group = _layout()
    n = len(scene)
    y = rng.normal(size=(n, 4)) + np.eye(4)[scene % 4]
    held = np.isin(scene, [0, 5, 9, 11, 2, 7])
    feats = {"kepler.z_v": [np.c_[y + 0.3 * rng.normal(size=y.shape), rng.normal(size=(n, 4))]],
             "nojsig.z_v": [np.c_[y + 1.5 * rng.normal(size=y.shape), rng.normal(size=(n, 4))]]}
    return RobotRows(robot, 7, feats, {"motor": y, "ee": y[:, :3]}, held, group, scene, tick, None)


def test_the_joint_sigreg_ablation_pairs_the_two_encoders_on_the_robot_mean():
    rng = np.random.default_rng(3)
    robots = {r: _rows(rng, r) for r in ("flexiv", "ur5", "kuka")}
    records = Runner(robots, n_boot=200).run(["sigreg_ablation", "triplet", "retrieval"])
    diff = next(r for r in records if r["experiment"] == "sigreg_ablation" and r["robot"] == "all" and r["metric"] == "r2_diff"
                and r["target"] == "motor")
    assert diff["feature"] == "kepler.z_v - nojsig.z_v" and diff["factor"] == "joint SIGReg"
    assert diff["ci_low"] > 0 and diff["p"] < 0.05  # the less noisy encoder wins: a known difference
    mean = {(r["feature"], r["metric"]): r["value"] for r in records if r["robot"] == "all" and r["target"] == "motor"}
    assert diff["value"] == pytest.approx(mean[("kepler.z_v", "r2")] - mean[("nojsig.z_v", "r2")])
    recall = {(r["feature"], r["metric"]): r for r in records if r["experiment"] == "retrieval" and r["robot"] == "ur5"}
    assert recall[("kepler.z_v", "recall@10")]["value"] > recall[("nojsig.z_v", "recall@10")]["value"]
    assert recall[("kepler.z_v", "recall@10")]["pool"] == 6 * TICKS
    text = render(records)
    assert "Joint-SIGReg ablation" in text and "Triplet accuracy" in text and "State retrieval" in text
