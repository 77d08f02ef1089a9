"""Split assignment, one-pass frame decoding against LeRobotDataset, and probe targets."""

import inspect

import numpy as np
import pandas as pd
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_kepler.spec import features as kf
from lerobot_kepler.data import datasets as D
from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.evaluation.targets import (TargetSpec, add_force_perp_pose, joint_angles, partial_out,
                                               regression_targets)

from .. import tolerances as tol


def test_splits_csv_holds_out_whole_groups(tiny_converted_root):
    ds = D.load_dataset(tiny_converted_root / "rh20t_cfg3")
    table = pd.read_csv(tiny_converted_root / "splits.csv")
    held_groups = {f"cfg{r.cfg}/task{r.task}/user{r.user}" for r in table.itertuples() if r.split == "test"}
    assert set(ds.group[ds.held_out]) == held_groups & set(ds.group)
    assert not set(ds.group[ds.held_out]) & set(ds.group[~ds.held_out])
    assert ds.split_source.endswith("splits.csv")


def test_hash_split_is_deterministic_and_keeps_groups_whole():
    values = np.repeat(np.arange(6), 3)
    groups, labels = D.hash_split("ds", "episode_index", values)
    again = D.hash_split("ds", "episode_index", values)[1]
    assert (labels == again).all() and (labels == "train").any() and (labels != "train").any()
    for g in np.unique(groups):
        assert len(set(labels[groups == g])) == 1


def test_a_dataset_with_few_groups_keeps_one_train_and_one_held_out_group():
    for n in range(2, 12):
        _, labels = D.hash_split(f"few{n}", "episode_index", np.arange(n))
        assert (labels == "train").any() and (labels != "train").any(), n


def test_unknown_split_label_is_named(tmp_path):
    path = tmp_path / "splits.csv"
    pd.DataFrame([{"cfg": 1, "task": 1, "user": 1, "split": "later"}]).to_csv(path, index=False)
    with pytest.raises(ValueError, match="unknown split 'later'"):
        D.read_splits(path)


def test_not_a_dataset_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="meta/info.json"):
        D.find_datasets([tmp_path])


def test_sequential_decode_matches_lerobot_random_access(tiny_converted_root):
    root = tiny_converted_root / "rh20t_cfg6"
    ds = D.load_dataset(root)
    frames = {}
    for rows, batch in iter_frames(root, kf.IMAGE, ds.episode_index, ds.columns["timestamp"], batch_size=7, fps=ds.fps):
        frames.update(zip(rows.tolist(), batch))
    assert sorted(frames) == list(range(len(ds)))
    reference = LeRobotDataset("local/x", root=root, video_backend="pyav")
    for i in (0, 11, 12, len(ds) - 1):
        expected = (reference[i][kf.IMAGE] * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()
        np.testing.assert_array_equal(frames[i], expected)


def test_targets_follow_the_packet_encodings(tiny_converted_root):
    ds = D.load_dataset(tiny_converted_root / "rh20t_cfg3")  # ur5: 6 joints, F/T sensor
    targets = regression_targets(ds)
    assert targets["motor"].shape[1] == 2 * 6 + 1 and targets["ee"].shape[1] == 15
    q = ds.columns[kf.STATE][:, :6]
    # float32 sin and cos on both sides and the test's float32 atan2 (the float64 one counted as one more)
    np.testing.assert_allclose(joint_angles(targets["motor"], 6), np.arctan2(np.sin(q), np.cos(q)), rtol=0,
                               atol=tol.elementary(np.pi, np.float32, calls=6))
    add_force_perp_pose(targets, ~ds.held_out)
    residual = targets["force_perp_pose"][~ds.held_out]
    design = np.concatenate([targets["pose"][~ds.held_out], np.ones((len(residual), 1))], 1)
    # Orthogonal to pose on train rows: the ridge fit's normal equations leave design' residual = ridge * coef
    # exactly, plus the rounding of forming and solving them (gamma_(n + 3m) of |A'||A||c| + |A'||f|, Higham
    # Thm 9.4) and of the product itself. coef's norm is at most the least-squares fit's.
    ridge = inspect.signature(partial_out).parameters["ridge"].default
    force = targets["force"][~ds.held_out]
    coef = np.linalg.norm(np.linalg.lstsq(design, force, rcond=None)[0])
    a, f, r = (np.linalg.norm(m) for m in (design, force, residual))
    bound = ridge * coef + tol.reordered(len(design) + 3 * design.shape[1], a * a * coef + a * f + a * r, np.float64)
    assert np.linalg.norm(design.T @ residual) <= bound
    custom = regression_targets(ds, [TargetSpec.parse("fz=observation.force_torque:2")])
    np.testing.assert_array_equal(custom["fz"][:, 0], ds.columns[kf.FORCE_TORQUE][:, 2])


def test_partial_out_removes_a_linear_pose_component():
    rng = np.random.default_rng(0)
    pose = rng.normal(size=(200, 3))
    force = pose @ rng.normal(size=(3, 2)) + 0.01 * rng.normal(size=(200, 2))
    assert np.abs(partial_out(force, pose, np.ones(200, bool))).max() < 0.05
