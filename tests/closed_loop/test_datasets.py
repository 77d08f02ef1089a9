"""The study's derived datasets (stages.policy_dataset) hold only the columns a policy reads: a scene state
(object and goal positions) or any other observation of the source never reaches a baseline, and the
kept columns are the source's values under their new names."""

from __future__ import annotations

import json

import numpy as np
from lerobot.datasets import LeRobotDataset

from lerobot_kepler.closed_loop.rows import ENV_STATE, SCENE_STATE
from lerobot_kepler.closed_loop.stages import policy_dataset
from lerobot_kepler.spec import features as kf

FEATURES = {kf.STATE: {"dtype": "float32", "shape": (8,), "names": None},
            kf.TCP_POSE: {"dtype": "float32", "shape": (7,), "names": None},
            SCENE_STATE: {"dtype": "float32", "shape": (6,), "names": None},
            "action": {"dtype": "float32", "shape": (4,), "names": None}}


def test_a_scene_state_is_left_out_and_the_kept_columns_are_renamed(tmp_path):
    rng = np.random.default_rng(0)
    source = LeRobotDataset.create("local/source", fps=10, features=FEATURES, root=tmp_path / "source", use_videos=False)
    frames = []
    for _ in range(2):
        for _ in range(3):
            frame = {k: rng.standard_normal(v["shape"]).astype(np.float32) for k, v in FEATURES.items()}
            frames.append(frame)
            source.add_frame({**frame, "task": "reach"})
        source.save_episode()
    source.finalize()
    assert policy_dataset(tmp_path / "source", tmp_path / "out", {kf.STATE: kf.STATE, ENV_STATE: kf.TCP_POSE}) == 6
    info = json.loads((tmp_path / "out" / "meta" / "info.json").read_text())
    assert sorted(k for k in info["features"] if k.startswith("observation.")) == [ENV_STATE, kf.STATE]
    out = LeRobotDataset("local/out", root=tmp_path / "out")
    for i, frame in enumerate(frames):
        row = out[i]
        np.testing.assert_array_equal(row[ENV_STATE].numpy(), frame[kf.TCP_POSE])
        np.testing.assert_array_equal(row[kf.STATE].numpy(), frame[kf.STATE])
        np.testing.assert_array_equal(row["action"].numpy(), frame["action"])
    assert out.meta.total_episodes == 2
