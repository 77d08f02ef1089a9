"""Fixtures of the converter tests: a trap-free corpus with its simulated ground truth, and readers
of converted datasets (all non-video columns; decoded frames)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lerobot_kepler.spec.features import IMAGE


def _to_numpy(column: pa.ChunkedArray) -> np.ndarray:
    """An arrow column (scalars or nested lists) as a numpy array of its leaf dtype."""
    leaf = column.type
    while isinstance(leaf, pa.ExtensionType | pa.ListType | pa.FixedSizeListType | pa.LargeListType):
        leaf = leaf.storage_type if isinstance(leaf, pa.ExtensionType) else leaf.value_type
    return np.array(column.to_pylist(), dtype=leaf.to_pandas_dtype())


def dataset_columns(root: Path) -> dict[str, np.ndarray]:
    """Every non-video column of a converted dataset, in `index` order. (pyarrow, not pandas: pandas
    reads the 2-D ee_window column as a `datasets` extension dtype that cannot be concatenated.)"""
    tables = [pq.read_table(f) for f in sorted((Path(root) / "data").rglob("*.parquet"))]
    table = pa.concat_tables(tables)
    cols = {name: _to_numpy(table.column(name)) for name in table.column_names}
    order = np.argsort(cols["index"], kind="stable")
    return {name: values[order] for name, values in cols.items()}


def decoded_frames(root: Path, step: int = 1) -> np.ndarray:
    """Frames [n, H, W, 3] uint8 of every `step`-th dataset index, decoded by LeRobot with PyAV."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(f"local/{Path(root).name}", root=root, video_backend="pyav")
    frames = [dataset[i][IMAGE] for i in range(0, len(dataset), step)]
    return np.stack([(f.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for f in frames])


@pytest.fixture(scope="session")
def truth_corpus(tmp_path_factory):
    """One trap-free scene per configuration (kuka21 stays on for cfg6/7), converted.

    Returns (src, out, {scene folder name: SceneData}); cfg5 alternates nothing here: its F/T files
    hold the robot estimate, which the converter must ignore."""
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import SceneSpec, generate_scene_with_truth

    src = tmp_path_factory.mktemp("rh20t_truth_src")
    truth = {}
    for cfg in range(1, 8):
        spec = SceneSpec(cfg=cfg, task=10 + cfg, user=3, scene=1, n_frames=24, image_size=(96, 64), seed=5,
                         traps=frozenset({"kuka21"} if cfg in (6, 7) else ()))
        folder, _, data = generate_scene_with_truth(src, spec)
        truth[folder.name] = data
    out = tmp_path_factory.mktemp("rh20t_truth_out")
    report = convert(src, out)
    return src, out, truth, report


@pytest.fixture(scope="session")
def columns_of():
    return dataset_columns


@pytest.fixture(scope="session")
def frames_of():
    return decoded_frames


def assert_same_dataset(a: Path, b: Path, frame_step: int = 5) -> None:
    """Two conversions are equal: every non-video column exactly, the sidecar and the conversion
    record exactly, and decoded frames within codec tolerance (PSNR > 40 dB)."""
    import json

    from converters.rh20t.video import psnr_db

    cols_a, cols_b = dataset_columns(a), dataset_columns(b)
    assert sorted(cols_a) == sorted(cols_b)
    for name in cols_a:
        np.testing.assert_array_equal(cols_a[name], cols_b[name], err_msg=name)
    sidecar = "meta/rh20t_episodes.parquet"
    pd.testing.assert_frame_equal(pd.read_parquet(a / sidecar), pd.read_parquet(b / sidecar))
    record_a, record_b = (json.loads((r / "meta/rh20t_conversion.json").read_text()) for r in (a, b))
    assert record_a["scenes"] == record_b["scenes"]
    info_a, info_b = (json.loads((r / "meta/info.json").read_text()) for r in (a, b))
    for key in ("total_episodes", "total_frames", "total_tasks", "fps", "robot_type", "features"):
        assert info_a[key] == info_b[key], key
    assert psnr_db(decoded_frames(a, frame_step), decoded_frames(b, frame_step)) > 40.0


@pytest.fixture(scope="session")
def same_dataset():
    return assert_same_dataset
