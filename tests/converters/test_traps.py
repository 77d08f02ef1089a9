"""Each trap of the synthetic corpus gets its documented behaviour (converters/README.md), and bad
files skip a scene with an error naming the file, without stopping the run."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from converters.rh20t.configs import CONFIGS
from lerobot_kepler.spec import features as kf

MIN_FRAMES, DAMAGED_VIDEO = 10, {"missing_camera_file", "truncated_mp4"}


def _manifest(rh20t_root) -> list[dict]:
    return json.loads((rh20t_root / "synth_manifest.json").read_text())["scenes"]


def _report(converted_root) -> dict[str, dict]:
    return {s["scene"]: s for s in json.loads((converted_root / "conversion_report.json").read_text())["scenes"]}


def _expected_camera(entry: dict) -> str:
    """Lowest external serial whose video is intact (the camera rule)."""
    external = sorted(set(entry["cameras"]) - set(entry["in_hand"]))
    damaged = entry["trap_camera"] if DAMAGED_VIDEO & set(entry["traps"]) else None
    return next(s for s in external if s != damaged)


def _expected_segments(entry: dict, camera: str) -> list[int]:
    """Kept frames per episode from the manifest's facts about `camera`."""
    traps, cfg = set(entry["traps"]), entry["cfg"]
    n = entry["timestamps"][camera]
    prefix = min(n, entry["video_frames"][camera])
    if "length_mismatch" in traps and camera == entry["trap_camera"]:
        prefix = min(prefix, n - 1)  # tcp lists lose 1 entry
        if CONFIGS[cfg].has_force_sensor:
            prefix = min(prefix, n - 3)  # force lists lose 3 (ignored without a sensor)
    prefix = min(prefix, entry["frames_within_finish"][camera])
    nan = set(entry["nan_frames"].get(camera, []))
    if not CONFIGS[cfg].has_force_sensor and nan:
        nan.discard(entry["nan_frames"][camera][1])  # the force NaN does not matter without a sensor
    kept, start = [], 0
    for length in entry["segment_lengths"][camera]:
        count = sum(1 for k in range(start, start + length) if k < prefix and k not in nan)
        start += length
        if count >= MIN_FRAMES:
            kept.append(count)
    return kept


def test_each_scene_gets_its_documented_outcome(rh20t_root, converted_root):
    report = _report(converted_root)
    seen = set()
    for entry in _manifest(rh20t_root):
        got = report[entry["name"]]
        traps = set(entry["traps"])
        seen |= traps
        if entry["human"]:
            assert (got["status"], got["reason"]) == ("skipped", "human_demonstration")
            continue
        if "missing_joint" in traps:
            assert (got["status"], got["reason"]) == ("skipped", "missing_joint")
            assert "joint.npy" in got["detail"]
            continue
        camera = _expected_camera(entry)
        segments = _expected_segments(entry, camera)
        assert segments, f"{entry['name']}: fixture should keep a convertible scene"
        assert got["status"] == "converted", got
        assert got["camera"] == camera
        assert got["frames"] == sum(segments), (entry["name"], traps, got)
        assert got["episodes"] == len(segments)
        if DAMAGED_VIDEO & traps and entry["trap_camera"] < camera:
            assert any(f"cam_{entry['trap_camera']}" in r for r in got["repairs"])
        if entry["nan_hf_samples"] and CONFIGS[entry["cfg"]].has_force_sensor:
            assert any("NaN" in r and "high_freq_data.npy" in r for r in got["repairs"])
        if camera in entry["nan_frames"]:
            assert any("NaN" in r and "joint.npy" in r for r in got["repairs"])
    assert seen >= {"missing_joint", "hf_empty", "hf_absent", "gap", "past_finish", "missing_camera_file",
                    "truncated_mp4", "nan", "length_mismatch", "kuka21", "rating_missing"}


def _episodes_by_scene(converted_root, columns_of) -> dict[str, list[tuple[dict, dict]]]:
    """scene folder -> [(sidecar row, that episode's columns)]"""
    out = {}
    for cfg in range(1, 8):
        root = converted_root / f"rh20t_cfg{cfg}"
        sidecar = pd.read_parquet(root / "meta/rh20t_episodes.parquet")
        data = columns_of(root)
        for row in sidecar.to_dict("records"):
            rows = data["episode_index"] == row["episode_index"]
            out.setdefault(row["scene_folder"], []).append((row, {k: v[rows] for k, v in data.items()}))
    return out


def test_trap_contents(rh20t_root, converted_root, columns_of):
    by_scene = _episodes_by_scene(converted_root, columns_of)
    for entry in _manifest(rh20t_root):
        if entry["name"] not in by_scene:
            continue
        traps, cfg = set(entry["traps"]), entry["cfg"]
        episodes = by_scene[entry["name"]]
        ts = np.concatenate([c[kf.SOURCE_TIMESTAMP_MS].reshape(-1) for _, c in episodes])
        masks = np.concatenate([c[kf.EE_WINDOW_MASK] for _, c in episodes])
        assert (ts <= entry["finish_time"]).all()  # past_finish: nothing after finish_time
        assert (np.diff(ts) > 0).all()
        if "hf_empty" in traps or "hf_absent" in traps or not CONFIGS[cfg].has_force_sensor:
            assert not masks.any()
        else:
            assert masks.any()
        if "gap" in traps and len(episodes) == 2:
            (first, a), (second, b) = episodes
            assert a[kf.SOURCE_TIMESTAMP_MS].max() <= entry["gap"][0] < entry["gap"][1] <= b[kf.SOURCE_TIMESTAMP_MS].min()
            assert (first["segment"], second["segment"]) == (0, 1)
        for row, _ in episodes:
            if "rating_missing" in traps:
                assert pd.isna(row["rating"])
            else:
                assert row["rating"] == entry["rating"]


def test_no_nan_is_ever_written(converted_root, columns_of):
    for cfg in range(1, 8):
        cols = columns_of(converted_root / f"rh20t_cfg{cfg}")
        for name, values in cols.items():
            if values.dtype.kind == "f":
                assert np.isfinite(values).all(), (cfg, name)


def test_bad_files_skip_with_the_file_named(tmp_path):
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import SceneSpec, generate_scene

    src = tmp_path / "src"
    scenes = [generate_scene(src, SceneSpec(cfg=3, task=1, user=1, scene=k, n_frames=14, image_size=(64, 48), seed=1))
              for k in range(1, 6)]
    (scenes[0] / "transformed/joint.npy").write_bytes(b"not a numpy file")
    serials = [p.name[4:] for p in scenes[4].glob("cam_*")]
    np.save(scenes[4] / "transformed/gripper.npy", {s: {"not a timestamp": {}} for s in serials}, allow_pickle=True)
    blob = (scenes[1] / "transformed/tcp_base.npy").read_bytes()
    (scenes[1] / "transformed/tcp_base.npy").write_bytes(blob[: len(blob) // 2])
    for cam in scenes[2].glob("cam_*"):
        (cam / "timestamps.npy").write_bytes(b"\x93NUMPY garbage")
    report = {s["scene"]: s for s in convert(src, tmp_path / "out")["scenes"]}
    bad_joint, bad_tcp, bad_ts, good, odd = (report[p.name] for p in scenes)
    assert odd["status"] == "skipped" and "gripper.npy" in odd["detail"] and "not an integer" in odd["detail"]
    assert bad_joint["status"] == "skipped" and "joint.npy" in bad_joint["detail"] and "unreadable" in bad_joint["detail"]
    assert bad_tcp["status"] == "skipped" and "tcp_base.npy" in bad_tcp["detail"]
    assert bad_ts["reason"] == "no_readable_camera" and "timestamps.npy" in bad_ts["detail"]
    assert good["status"] == "converted" and good["frames"] == 14


@pytest.mark.parametrize("form", ["absent", "estimate"])
def test_franka_ignores_force_files(tmp_path, columns_of, form):
    """cfg5 has no F/T sensor: force_torque*.npy absent or holding the robot's estimate give zero F/T."""
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import SceneSpec, generate_scene

    generate_scene(tmp_path / "src", SceneSpec(cfg=5, n_frames=12, image_size=(64, 48), ft_files_without_sensor=form))
    convert(tmp_path / "src", tmp_path / "out")
    cols = columns_of(tmp_path / "out" / "rh20t_cfg5")
    assert len(cols[kf.FORCE_TORQUE]) == 12 and not cols[kf.FORCE_TORQUE].any()
    shutil.rmtree(tmp_path / "src")


def test_action_reads_the_next_native_tick_across_a_dropped_frame(tmp_path, columns_of):
    """nan trap: the ticks with a NaN TCP or F/T sample lose their frame but keep valid joint and
    gripper samples, so the frame before each takes them as its action; the tick with a NaN joint
    sample cannot serve, so the frame before it takes the next kept frame's."""
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import SceneSpec, generate_scene_with_truth

    spec = SceneSpec(cfg=3, n_frames=24, image_size=(64, 48), seed=2, traps=frozenset({"nan"}))
    _, entry, data = generate_scene_with_truth(tmp_path / "src", spec)
    report = convert(tmp_path / "src", tmp_path / "out")["scenes"][0]
    camera = entry["trap_camera"]
    assert report["camera"] == camera and report["episodes"] == 1
    i_tcp, i_ft, i_joint = entry["nan_frames"][camera]
    states = data.camera_states[camera]
    cols = columns_of(tmp_path / "out/rh20t_cfg3")
    kept = np.searchsorted(states.wall_ms, cols[kf.SOURCE_TIMESTAMP_MS].reshape(-1))
    assert set(range(len(states.wall_ms))) - set(kept.tolist()) == {i_tcp, i_ft, i_joint}
    source = [k + 1 if k + 1 < len(states.wall_ms) and k + 1 != i_joint else kept[min(i + 1, len(kept) - 1)]
              for i, k in enumerate(kept)]
    assert {i_tcp, i_ft} & set(source), "a dropped frame's tick must serve as an action"
    dof = CONFIGS[3].dof
    np.testing.assert_array_equal(cols[kf.ACTION][:, :dof], states.joints[source].astype(np.float32))
    np.testing.assert_array_equal(cols[kf.ACTION][:, 7], (states.gripper_target_mm[source] / 1000.0).astype(np.float32))
