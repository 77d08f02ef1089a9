"""A LeRobot dataset outside the Kepler data contract: unknown robot, no splits.csv, a wrench feature."""

import json

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_kepler.evaluation import probe
from lerobot_kepler.data.datasets import load_dataset


def _generic_dataset(root, nan_at: tuple[int, int] | None = None):
    features = {
        "observation.images.cam": {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["a", "b", "c"]},
        "observation.wrench": {"dtype": "float32", "shape": (6,), "names": None},
    }
    ds = LeRobotDataset.create("local/generic", fps=10, features=features, root=root, robot_type="koch", video_backend="pyav")
    rng = np.random.default_rng(0)
    for _ in range(8):
        for t in range(6):
            level = rng.uniform(0, 1)
            image = np.full((64, 64, 3), int(40 + 200 * level), np.uint8)
            wrench = np.full(6, np.nan if (ds.num_episodes, t) == nan_at else level, np.float32)
            ds.add_frame({"observation.images.cam": image, "observation.state": np.array([level, t, 0], np.float32),
                          "observation.wrench": wrench, "task": "t"})
        ds.save_episode()
    ds.finalize()
    return root


def test_generic_dataset_gets_a_hash_split_and_state_force_targets(tmp_path):
    root = _generic_dataset(tmp_path / "generic")
    data = load_dataset(root)
    assert data.split_source == "hash(episode_index)" and data.robot is None
    records = probe(root, "ptvit", tmp_path / "out", backbone="vit_tiny_patch16_224", experiments=["main"],
                    n_boot=20, figures=False)
    r2 = {r["target"]: r["value"] for r in records if r["metric"] == "r2" and r["robot"] == "koch"}
    assert set(r2) == {"state", "force"}
    assert r2["force"] > 0.5  # the wrench is drawn as image brightness
    assert json.loads((tmp_path / "out" / "results.json").read_text()) == records


def test_an_episode_split_file_is_applied_and_must_cover_every_episode(tmp_path, caplog):
    import pandas as pd
    import pytest

    root = _generic_dataset(tmp_path / "generic")
    held = [1, 4, 6]
    table = pd.DataFrame({"dataset": "generic", "episode_index": range(8), "group_key": [f"g{e // 2}" for e in range(8)],
                          "split": ["test" if e in held else "train" for e in range(8)]})
    table.to_csv(tmp_path / "splits.csv", index=False)
    data = load_dataset(root)
    assert data.split_source == str(tmp_path / "splits.csv")
    assert sorted(set(data.episode_index.ravel()[data.held_out].tolist())) == held
    assert set(data.group) == {"g0", "g1", "g2", "g3"}  # the file's groups are the bootstrap's clusters
    pd.concat([table, table.tail(1).assign(episode_index=9)]).to_csv(tmp_path / "splits.csv", index=False)
    with caplog.at_level("WARNING"):
        load_dataset(root)
    assert "names episode_index [9] of dataset 'generic'" in caplog.text  # rows for episodes that do not exist
    table[table.episode_index != 5].to_csv(tmp_path / "splits.csv", index=False)
    with pytest.raises(ValueError, match=r"splits.csv: no split for episode_index \[5\]"):
        load_dataset(root)
    table.assign(dataset="other").to_csv(tmp_path / "splits.csv", index=False)
    with pytest.raises(ValueError, match="no rows for dataset 'generic'"):
        load_dataset(root)


def test_a_three_way_split_keeps_groups_disjoint_and_a_choice_never_reads_the_test_rows(tmp_path):
    import pandas as pd

    from lerobot_kepler.evaluation.scoring import assemble

    root = _generic_dataset(tmp_path / "generic")
    side = {0: "train", 1: "val", 2: "test", 3: "train"}  # group g = episode // 2
    pd.DataFrame({"dataset": "generic", "episode_index": range(8), "group_key": [f"g{e // 2}" for e in range(8)],
                  "split": [side[e // 2] for e in range(8)]}).to_csv(tmp_path / "splits.csv", index=False)
    data = load_dataset(root)
    episode = data.episode_index.ravel()
    assert sorted(set(episode[data.validation])) == [2, 3] and sorted(set(episode[data.test])) == [4, 5]
    assert not (data.validation & data.test).any() and (data.held_out == (data.validation | data.test)).all()
    for a, b in [(~data.held_out, data.validation), (~data.held_out, data.test), (data.validation, data.test)]:
        assert not set(data.group[a]) & set(data.group[b])  # no group straddles two sides
    features = {"x": [np.arange(len(data), dtype=np.float32)[:, None]]}
    for score_on, scored in [("val", {2, 3}), ("test", {4, 5})]:
        rows = assemble("koch", [(data, features)], score_on=score_on)
        read = {int(s.split("/")[1]) for s in rows.scene}
        assert read == {0, 1, 6, 7} | scored  # the other held-out side is not in the rows at all
        assert {int(s.split("/")[1]) for s in rows.scene[rows.held_out]} == scored
    records = probe(root, "pixels:8", tmp_path / "out", experiments=["main"], n_boot=20, figures=False, score_on="val")
    assert records and "scored on the validation rows" in (tmp_path / "out" / "report.md").read_text()


def test_a_nan_is_named_by_file_column_and_row_when_the_dataset_loads(tmp_path):
    import pytest

    root = _generic_dataset(tmp_path / "generic", nan_at=(5, 3))
    with pytest.raises(ValueError, match=r"data/chunk-000/file-000.parquet: column 'observation.wrench' holds 1 rows "
                                         r"with NaN or inf; the first is row 33 \(episode_index 5, frame_index 3\)"):
        load_dataset(root)
