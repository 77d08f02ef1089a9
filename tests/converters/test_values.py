"""Every value of a converted dataset equals its source: joints, gripper, TCP, F/T, ee windows, action,
times and frames, for every configuration (trap-free scenes with simulated ground truth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from converters.rh20t.configs import CONFIGS
from converters.rh20t.reader import decode_frames, load_pickled_npy
from converters.rh20t.video import psnr_db
from lerobot_kepler.spec import features as kf


def _scene_rows(out: Path, cfg: int):
    root = out / f"rh20t_cfg{cfg}"
    sidecar = pd.read_parquet(root / "meta/rh20t_episodes.parquet")
    return root, sidecar


@pytest.mark.parametrize("cfg", range(1, 8))
def test_every_value_matches_the_source(truth_corpus, columns_of, cfg):
    src, out, truth, _ = truth_corpus
    root, sidecar = _scene_rows(out, cfg)
    cols = columns_of(root)
    config = CONFIGS[cfg]
    assert len(sidecar) == 1, "a trap-free scene is one episode"
    row = sidecar.iloc[0]
    data = truth[row.scene_folder]
    serial = row.camera_serial
    assert serial not in config.in_hand_serials
    states = data.camera_states[serial]
    ts = cols[kf.SOURCE_TIMESTAMP_MS].reshape(-1)
    assert len(ts) == len(states.wall_ms) == 24, "every native tick becomes a frame"
    idx = np.searchsorted(states.wall_ms, ts)
    np.testing.assert_array_equal(states.wall_ms[idx], ts)  # the true source time is kept

    dof = config.dof
    expected_q = np.zeros((len(ts), 7))
    expected_q[:, :dof] = states.joints[idx]
    np.testing.assert_array_equal(cols[kf.STATE][:, :7], expected_q.astype(np.float32))
    np.testing.assert_array_equal(cols[kf.STATE][:, 7], (states.gripper_mm[idx] / 1000.0).astype(np.float32))

    expected_dq = np.zeros((len(ts), 7))
    if config.joint_velocity_slice is not None:  # 14/21-long vectors: entries DOF:2*DOF (also for KUKA's 21)
        expected_dq[:, :dof] = states.joint_velocity[idx]
    np.testing.assert_array_equal(cols[kf.JOINT_VELOCITY], expected_dq.astype(np.float32))
    np.testing.assert_array_equal(cols[kf.TCP_POSE], states.tcp[idx].astype(np.float32))

    nxt = np.minimum(np.arange(len(ts)) + 1, len(ts) - 1)  # next frame; the last keeps its own
    np.testing.assert_array_equal(cols[kf.ACTION][:, :7], expected_q[nxt].astype(np.float32))
    np.testing.assert_array_equal(cols[kf.ACTION][:, 7], (states.gripper_target_mm[idx][nxt] / 1000.0).astype(np.float32))

    scene_dir = src / f"RH20T_cfg{cfg}" / row.scene_folder / "transformed"
    if config.has_force_sensor:
        by_ts = {e["timestamp"]: e["zeroed"] for e in load_pickled_npy(scene_dir / "force_torque_base.npy")[serial]}
        np.testing.assert_array_equal(cols[kf.FORCE_TORQUE], np.stack([by_ts[t] for t in ts]).astype(np.float32))
        _check_windows(cols, scene_dir, states.wall_ms, ts)
    else:  # Franka: no sensor -> zero F/T and empty windows, whatever force_torque*.npy holds
        assert not cols[kf.FORCE_TORQUE].any()
        assert not cols[kf.EE_WINDOW_MASK].any() and not cols[kf.EE_WINDOW].any()


def _check_windows(cols, scene_dir: Path, ticks: np.ndarray, ts: np.ndarray) -> None:
    hf = load_pickled_npy(scene_dir / "high_freq_data.npy")["base"]
    hf_ts = np.array([e["timestamp"] for e in hf])
    hf_rows = np.stack([np.concatenate([e["zeroed"], e["tcp"]]) for e in hf])
    interval = np.median(np.diff(ticks))
    for i, t in enumerate(ts):
        k = int(np.searchsorted(ticks, t))
        end = ticks[k + 1] if k + 1 < len(ticks) else t + interval
        inside = np.flatnonzero((hf_ts >= t) & (hf_ts < end))
        if len(inside) > 13:
            inside = inside[np.round(np.linspace(0, len(inside) - 1, 13)).astype(int)]
        n = len(inside)
        assert n > 0
        np.testing.assert_array_equal(cols[kf.EE_WINDOW_MASK][i], (np.arange(13) < n).astype(np.float32))
        np.testing.assert_array_equal(cols[kf.EE_WINDOW][i, :n], hf_rows[inside].astype(np.float32))
        assert not cols[kf.EE_WINDOW][i, n:].any()
        np.testing.assert_array_equal(cols[kf.EE_WINDOW_DT_MS][i, :n], (hf_ts[inside] - t).astype(np.float32))
        assert (cols[kf.EE_WINDOW_DT_MS][i, :n] >= 0).all() and (cols[kf.EE_WINDOW_DT_MS][i, n:] == 0).all()


def test_windows_are_subsampled_somewhere(truth_corpus, columns_of):
    """At 100-125 Hz against 7-15 Hz ticks some windows exceed 13 samples: they are full (13 rows)."""
    _, out, _, _ = truth_corpus
    full = sum(int((columns_of(out / f"rh20t_cfg{c}")[kf.EE_WINDOW_MASK].sum(axis=1) == 13).sum()) for c in (1, 2, 3, 4, 6, 7))
    assert full > 0


@pytest.mark.parametrize("cfg", [1, 3, 5, 6])
def test_frames_decode_to_the_source(truth_corpus, columns_of, frames_of, cfg):
    src, out, _, _ = truth_corpus
    root, sidecar = _scene_rows(out, cfg)
    row = sidecar.iloc[0]
    cam = src / f"RH20T_cfg{cfg}" / row.scene_folder / f"cam_{row.camera_serial}"
    source, error = decode_frames(cam / "color.mp4", (96, 64))
    assert error is None
    ticks = load_pickled_npy(cam / "timestamps.npy")["color"]
    ts = columns_of(root)[kf.SOURCE_TIMESTAMP_MS].reshape(-1)
    k = np.searchsorted(np.asarray(ticks), ts)
    converted = frames_of(root, step=3)  # LeRobot decodes per item: every third frame keeps this quick
    assert converted.shape == source[k][::3].shape
    assert psnr_db(converted, source[k][::3]) > 30.0


def test_metadata_and_sidecar(truth_corpus):
    _, out, truth, report = truth_corpus
    import json

    for cfg in range(1, 8):
        info = json.loads((out / f"rh20t_cfg{cfg}" / "meta/info.json").read_text())
        assert info["robot_type"] == CONFIGS[cfg].robot_type
        assert info["features"][kf.IMAGE]["shape"] == [64, 96, 3]
        sidecar = pd.read_parquet(out / f"rh20t_cfg{cfg}" / "meta/rh20t_episodes.parquet")
        row = sidecar.iloc[0]
        data = truth[row.scene_folder]
        assert (row.cfg, row.task, row.user, row.scene, row.segment) == (cfg, 10 + cfg, 3, 1, 0)
        assert row.rating == data.rating
        assert row.first_source_timestamp_ms == data.camera_states[row.camera_serial].wall_ms[0]
        assert row.last_source_timestamp_ms == data.camera_states[row.camera_serial].wall_ms[-1]
    tasks = pd.read_parquet(out / "rh20t_cfg1" / "meta/tasks.parquet")
    assert list(tasks.index) == ["RH20T task_0011"]
    assert all(s["status"] == "converted" for s in report["scenes"])
