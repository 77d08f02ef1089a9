"""Synthetic RH20T scenes (the fixture generator): layout of the format doc, determinism, traps, state-dependent
content, and its two commands."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import av
import numpy as np
import pytest

from converters.rh20t.configs import CONFIGS, config_of_scene, parse_scene_name
from kepler_fixtures.rh20t_synth import (
    MANIFEST_NAME,
    SceneSpec,
    generate_corpus,
    generate_scene,
    generate_scene_with_truth,
    load_manifest,
    main,
    render_state,
)
from kepler_fixtures.rh20t_synth.physics import SYNERGIES, forward_kinematics, pose_matrix, synergy_matrix
from kepler_fixtures.rh20t_synth.traps import TRAPS, check_traps
from kepler_fixtures.rh20t_synth.scene_files import render_camera_frames
from lerobot_kepler.spec.robots import get_robot

from .. import tolerances as tol


def load(path: Path):
    return np.load(path, allow_pickle=True).item()


def decode(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("synth")
    generate_corpus(out, seed=3, frames_per_scene=20, image_size=(64, 48), progress=False)
    return out, load_manifest(out)


def scenes_with(manifest: dict, trap: str | None = None, human: bool = False) -> list[dict]:
    return [e for e in manifest["scenes"] if e["human"] == human and (trap is None or trap in e["traps"])]


def is_epoch_ms(values) -> bool:
    return all(isinstance(v, int) and len(str(v)) == 13 for v in values)


def test_configs_take_robot_facts_from_schemas():
    assert [CONFIGS[c].joint_vector_length for c in range(1, 8)] == [14, 14, 6, 6, 14, 21, 21]
    for cfg in CONFIGS.values():
        robot = get_robot(cfg.robot_type)
        assert cfg.dof == robot.dof
        assert (cfg.ft_sensor is not None) == robot.force_sensor == cfg.has_force_sensor
    assert not CONFIGS[5].hf_stream and CONFIGS[5].ft_sensor is None
    assert config_of_scene("/data/RH20T_cfg3/task_0001_user_0002_scene_0003_cfg_0003/") == 3
    assert parse_scene_name("task_0012_user_0007_scene_0003_cfg_0006_human") == {
        "task": 12, "user": 7, "scene": 3, "cfg": 6, "human": True
    }
    assert parse_scene_name("task_0012_user_0007_scene_0003_cfg_0006_human_2")["human"] is True
    with pytest.raises(ValueError, match="not an RH20T scene folder"):
        parse_scene_name("task_12_user_7_scene_3_cfg_6")
    with pytest.raises(ValueError, match="cfg_0009"):
        config_of_scene("task_0001_user_0001_scene_0001_cfg_0009")


def test_every_trap_appears_in_the_default_corpus(corpus):
    _, manifest = corpus
    seen = {t for e in manifest["scenes"] for t in e["traps"]}
    assert seen == set(TRAPS)
    assert {e["cfg"] for e in scenes_with(manifest, human=True)} == set(CONFIGS)
    with pytest.raises(ValueError, match="unknown synthetic RH20T trap"):
        check_traps(["gap", "nope"])


def test_clean_scene_layout_matches_format_doc(corpus):
    out, manifest = corpus
    entry = next(e for e in scenes_with(manifest) if e["cfg"] == 1 and not e["traps"])
    scene = out / entry["path"]
    assert parse_scene_name(scene.name)["cfg"] == 1 and scene.parent.name == "RH20T_cfg1"
    meta = json.loads((scene / "metadata.json").read_text())
    assert set(meta) == {"finish_time", "rating", "calib_quality", "calib", "action"}
    assert 0 <= meta["rating"] <= 9 and is_epoch_ms([meta["finish_time"], meta["calib"], meta["action"]])

    calib = scene.parent / "calib" / str(meta["calib"])
    intrinsics, extrinsics = load(calib / "intrinsics.npy"), load(calib / "extrinsics.npy")
    serials = entry["cameras"]
    assert "043322070878" in entry["in_hand"] and set(serials) <= set(intrinsics) == set(extrinsics)
    assert all(intrinsics[s].shape == (3, 4) and extrinsics[s][0].shape == (4, 4) for s in serials)
    assert np.load(calib / "tcp.npy").shape == (7,)

    ticks = {}
    for s in serials:
        stamps = load(scene / f"cam_{s}" / "timestamps.npy")
        assert set(stamps) == {"color", "depth"} and is_epoch_ms(stamps["color"])
        ticks[s] = stamps["color"]
        assert len(decode(scene / f"cam_{s}" / "color.mp4")) == len(ticks[s])

    t = scene / "transformed"
    for name, fields in [("tcp", {"timestamp", "tcp", "robot_ft"}), ("tcp_base", {"timestamp", "tcp", "robot_ft"}),
                         ("force_torque", {"timestamp", "raw", "zeroed"}), ("force_torque_base", {"timestamp", "raw", "zeroed"})]:
        stream = load(t / f"{name}.npy")
        assert set(stream) == set(serials)
        for s in serials:
            assert [item["timestamp"] for item in stream[s]] == ticks[s]  # camera-aligned, one to one
            assert all(set(item) == fields for item in stream[s])
    tcp = load(t / "tcp_base.npy")[serials[0]][0]["tcp"]
    # a normalised quaternion: a normalisation and this norm, fewer than 16 roundings of values <= 1
    assert tcp.shape == (7,) and np.isclose(np.linalg.norm(tcp[3:]), 1.0, rtol=0, atol=tol.rounded(1.0, tcp.dtype, roundings=16))
    joint, gripper = load(t / "joint.npy"), load(t / "gripper.npy")
    for s in serials:
        assert list(joint[s]) == ticks[s] and all(v.shape == (14,) for v in joint[s].values())
        entry_g = gripper[s][ticks[s][0]]
        assert set(entry_g) == {"gripper_command", "gripper_info"} and entry_g["gripper_info"].shape == (3,)
        widths = [g["gripper_info"][0] for g in gripper[s].values()]
        assert 0 <= min(widths) and max(widths) <= 110

    hf = load(t / "high_freq_data.npy")
    assert set(hf) == {"base", *serials}
    hf_ts = [item["timestamp"] for item in hf["base"]]
    assert all([item["timestamp"] for item in hf[s]] == hf_ts for s in serials)
    assert set(hf["base"][0]) == {"timestamp", "tcp", "zeroed", "raw"} and is_epoch_ms(hf_ts)
    assert hf_ts[0] <= min(v[0] for v in ticks.values()) and hf_ts[-1] >= max(v[-1] for v in ticks.values())


def test_ticks_are_irregular_7_to_15_hz_and_hf_100_to_125_hz(corpus):
    out, manifest = corpus
    for entry in scenes_with(manifest):
        scene = out / entry["path"]
        for s in entry["cameras"]:
            if not entry["timestamps"][s]:
                continue  # missing_camera_file took this camera's timestamps.npy
            steps = np.diff(load(scene / f"cam_{s}" / "timestamps.npy")["color"])
            steps = steps[steps <= 500]  # a recording gap is no tick interval
            assert steps.min() >= 1000 / 15 - 1 and steps.max() <= 1000 / 7 + 1 and len(set(steps)) > 3
        if entry["hf"] == "present":
            hf_ts = np.array([i["timestamp"] for i in load(scene / "transformed" / "high_freq_data.npy")["base"]])
            steps = np.diff(hf_ts)
            steps = steps[steps <= 500]
            assert 100 <= 1000 / steps.mean() <= 125 and steps.min() >= 8 and steps.max() <= 10


def test_same_seed_gives_identical_files_other_seed_differs(tmp_path):
    spec = SceneSpec(cfg=3, task=5, user=2, scene=1, n_frames=12, seed=11, traps=frozenset({"gap", "nan"}))
    a, b = generate_scene(tmp_path / "a", spec), generate_scene(tmp_path / "b", spec)
    c = generate_scene(tmp_path / "c", replace(spec, seed=12))

    def digest(folder: Path) -> dict[str, str]:
        return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}

    assert digest(a) == digest(b) and len(digest(a)) > 10
    assert digest(a)["transformed/joint.npy"] != digest(c)["transformed/joint.npy"]


def test_traps_show_up_as_specified(corpus):
    out, manifest = corpus
    for entry in scenes_with(manifest, "missing_joint"):
        assert not (out / entry["path"] / "transformed" / "joint.npy").exists() and not entry["has_joint"]
    for entry in scenes_with(manifest, "hf_absent"):
        assert not (out / entry["path"] / "transformed" / "high_freq_data.npy").exists()
    for entry in scenes_with(manifest, "hf_empty"):
        hf = load(out / entry["path"] / "transformed" / "high_freq_data.npy")
        assert all(len(v) == 0 for v in hf.values())
    for entry in scenes_with(manifest, "rating_missing"):
        assert "rating" not in json.loads((out / entry["path"] / "metadata.json").read_text())
    for entry in scenes_with(manifest, "gap"):
        assert entry["segments"] == 2
        for s in (s for s in entry["cameras"] if entry["timestamps"][s]):
            steps = np.diff(load(out / entry["path"] / f"cam_{s}" / "timestamps.npy")["color"])
            assert (steps > 500).sum() == 1 and len(entry["segment_lengths"][s]) == 2
    for entry in scenes_with(manifest, "past_finish"):
        for s in (s for s in entry["cameras"] if entry["timestamps"][s]):
            stamps = np.array(load(out / entry["path"] / f"cam_{s}" / "timestamps.npy")["color"])
            inside = int((stamps <= entry["finish_time"]).sum())
            assert inside == entry["frames_within_finish"][s] < len(stamps)
    for entry in scenes_with(manifest, "missing_camera_file"):
        cam, gone = out / entry["path"] / f"cam_{entry['trap_camera']}", entry["missing_camera_part"]
        kept = {"color.mp4": "timestamps.npy", "timestamps.npy": "color.mp4"}[gone]
        assert (cam / kept).exists() and not (cam / gone).exists()
        assert entry["usable_frames"][entry["trap_camera"]] == entry["expected"][entry["trap_camera"]]["frames"] == 0
    assert {e["missing_camera_part"] for e in scenes_with(manifest, "missing_camera_file")} == {"color.mp4", "timestamps.npy"}
    for entry in scenes_with(manifest, "truncated_mp4"):
        s = entry["trap_camera"]
        assert 0 < entry["video_frames"][s] < entry["timestamps"][s]
        with pytest.raises(av.error.FFmpegError):
            decode(out / entry["path"] / f"cam_{s}" / "color.mp4")
    for entry in scenes_with(manifest, "length_mismatch"):
        s, t = entry["trap_camera"], out / entry["path"] / "transformed"
        lengths = {entry["timestamps"][s], entry["video_frames"][s], len(load(t / "tcp.npy")[s])}
        if entry["force_files"]:
            lengths.add(len(load(t / "force_torque_base.npy")[s]))
        assert len(lengths) >= 3 and entry["usable_frames"][s] == min(lengths)
    for entry in scenes_with(manifest, "nan"):
        s, t = entry["trap_camera"], out / entry["path"] / "transformed"
        i_tcp, i_ft, i_joint = entry["nan_frames"][s]
        assert np.isnan(load(t / "tcp_base.npy")[s][i_tcp]["tcp"]).any()
        assert np.isnan(load(t / "force_torque.npy")[s][i_ft]["zeroed"]).any()
        if entry["has_joint"]:
            assert np.isnan(list(load(t / "joint.npy")[s].values())[i_joint]).any()
        clean = [i for i in range(entry["timestamps"][s] - 3) if i not in entry["nan_frames"][s]]
        assert not np.isnan([load(t / "tcp_base.npy")[s][i]["tcp"] for i in clean]).any()


def test_manifest_expectations_combine_traps(corpus):
    _, manifest = corpus
    for entry in manifest["scenes"]:
        for s in entry["cameras"]:
            expected = entry["expected"][s]
            assert sum(expected["segments"]) == expected["frames"]
            assert expected["frames"] == min(entry["usable_frames"][s], entry["frames_within_finish"][s])
            if not set(entry["traps"]) & {"past_finish", "length_mismatch", "missing_camera_file", "truncated_mp4"}:
                assert expected["frames"] == entry["timestamps"][s]
            if "gap" in entry["traps"] and expected["frames"]:
                assert len(expected["segments"]) == 2


def test_config_specific_streams(corpus):
    out, manifest = corpus
    for entry in scenes_with(manifest):
        t = out / entry["path"] / "transformed"
        assert entry["joint_vector_length"] == CONFIGS[entry["cfg"]].joint_vector_length
        if entry["has_joint"]:
            serial = entry["cameras"][0]
            lengths = {v.shape[0] for v in load(t / "joint.npy")[serial].values()}
            assert lengths == {CONFIGS[entry["cfg"]].joint_vector_length}
        if entry["cfg"] == 5:
            assert entry["hf"] in ("absent", "empty") and entry["force_source"] in ("estimate", None)
            assert (t / "force_torque.npy").exists() == entry["force_files"]
        if entry["cfg"] in (6, 7):
            assert "kuka21" in entry["traps"]
    assert {e["hf"] for e in scenes_with(manifest) if e["cfg"] == 5} == {"absent", "empty"}
    assert {e["force_files"] for e in scenes_with(manifest) if e["cfg"] == 5} == {True, False}
    for entry in scenes_with(manifest, human=True):
        assert not (out / entry["path"]).joinpath("transformed").exists() and entry["path"].endswith("_human")


def test_tcp_is_forward_kinematics_of_joints_in_every_frame(tmp_path):
    scene, entry, data = generate_scene_with_truth(tmp_path, SceneSpec(cfg=1, n_frames=10, seed=4))
    t = scene / "transformed"
    joint, tcp_base, tcp_cam = load(t / "joint.npy"), load(t / "tcp_base.npy"), load(t / "tcp.npy")
    for s in entry["cameras"]:
        q = np.stack(list(joint[s].values()))[:, :7]
        points, _ = forward_kinematics(q)
        base = np.stack([i["tcp"] for i in tcp_base[s]])
        assert np.array_equal(points[:, -1], base[:, :3])  # the generator's forward kinematics of the same joints
        cam = np.stack([i["tcp"] for i in tcp_cam[s]])
        extr = data.cameras[s].extrinsics
        # a 4 x 4 product after the pose's rotation matrix
        pose = pose_matrix(base[:, :3], base[:, 3:])
        bound = tol.summed(4, np.abs(extr) @ np.abs(pose), np.float64) + tol.rotation(np.float64, np.abs(extr) @ np.abs(pose))
        assert (np.abs((extr @ pose)[:, :3, 3] - cam[:, :3]) <= bound[:, :3, 3]).all()
        raw_minus_zeroed = np.stack([i["raw"] - i["zeroed"] for i in load(t / "force_torque_base.npy")[s]])
        raw = np.stack([i["raw"] for i in load(t / "force_torque_base.npy")[s]])
        # zeroed = raw - offset, subtracted back here: two roundings of values within |raw| + |offset|, per frame
        offset = tol.rounded(np.abs(raw).max() + np.abs(raw_minus_zeroed).max(), raw.dtype, roundings=4)
        assert np.allclose(raw_minus_zeroed, raw_minus_zeroed[0], rtol=0, atol=offset) and np.abs(raw_minus_zeroed[0]).max() > 0.05


def test_joints_move_in_the_arms_synergies_and_cover_every_joint(tmp_path):
    """Every scene's joint motion lies in the span of its arm's fixed synergy matrix (so held-out groups
    move like train groups), yet every joint moves and none sits where cos q is flat."""
    for cfg, seed in ((1, 4), (3, 5)):
        _, entry, data = generate_scene_with_truth(tmp_path, SceneSpec(cfg=cfg, n_frames=40, seed=seed))
        states = data.camera_states[entry["cameras"][0]]
        mixing = synergy_matrix(CONFIGS[cfg].dof)
        assert mixing.shape == (CONFIGS[cfg].dof, SYNERGIES) and np.linalg.matrix_rank(mixing) == SYNERGIES
        offsets = states.joints - states.joints.mean(0)
        residual = offsets - offsets @ np.linalg.pinv(mixing).T @ mixing.T
        assert np.abs(residual).max() < 1e-9 * max(1.0, np.abs(offsets).max()) + 1e-9
        assert (np.sin(states.joints).std(0) > 0.05).all() and (np.cos(states.joints).std(0) > 0.05).all()


def test_force_depends_on_contact(tmp_path):
    scene, entry, data = generate_scene_with_truth(tmp_path, SceneSpec(cfg=4, n_frames=40, seed=9))
    s = entry["cameras"][0]
    tcp = np.stack([i["tcp"] for i in load(scene / "transformed" / "tcp_base.npy")[s]])
    fz = np.array([i["zeroed"][2] for i in load(scene / "transformed" / "force_torque_base.npy")[s]])
    depth = entry["table_z"] - tcp[:, 2]
    touching, free = depth > 0, depth < 0
    assert touching.sum() >= 3 and free.sum() >= 3
    assert np.abs(fz[free]).max() < 1.5 and fz[touching].max() > 10.0
    # the normal force is the table's spring force on the penetration depth, up to sensor noise
    assert np.abs(fz[touching] - entry["table_stiffness_n_per_m"] * depth[touching]).max() < 1.0


def test_pictures_depend_on_state():
    q_a = np.array([0.0, 0.75, 0.0, 1.15, 0.0, 0.85, 0.0])
    q_b = q_a + np.array([0.6, -0.4, 0.0, 0.3, 0.0, 0.0, 0.0])
    a, b = render_state(1, q_a, 60.0), render_state(1, q_b, 60.0)
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 2.0
    assert not np.array_equal(render_state(1, q_a, 60.0), render_state(1, q_a, 60.0, serial="039422060546"))
    wrist = "043322070878"
    opened, closed = render_state(1, q_a, 105.0, serial=wrist), render_state(1, q_a, 5.0, serial=wrist)
    assert (np.abs(opened.astype(int) - closed.astype(int)).sum(-1) > 60).mean() > 0.02
    opened, closed = render_state(1, q_a, 105.0), render_state(1, q_a, 5.0)  # the default, fixed camera
    assert (np.abs(opened.astype(int) - closed.astype(int)).sum(-1) > 60).sum() >= 10
    pressed = render_state(1, q_a, 60.0, force_n=30.0, table_z=0.3)
    resting = render_state(1, q_a, 60.0, force_n=0.0, table_z=0.3)
    assert (np.abs(pressed.astype(int) - resting.astype(int)).sum(-1) > 60).sum() > 5


def test_video_frames_match_the_rendered_state(tmp_path):
    scene, entry, data = generate_scene_with_truth(tmp_path, SceneSpec(cfg=6, n_frames=10, seed=2))
    for s in (entry["cameras"][0], entry["in_hand"][0]):
        rendered = np.stack(render_camera_frames(data, s)).astype(float)
        decoded = np.stack(decode(scene / f"cam_{s}" / "color.mp4")).astype(float)
        assert decoded.shape == rendered.shape
        assert np.abs(decoded - rendered).mean() < 4.0
        # frame k of the video shows tick k, not some other tick
        assert np.abs(decoded[3] - rendered[3]).mean() < np.abs(decoded[3] - rendered[7]).mean()


def test_cli_writes_a_small_corpus(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--seed", "1", "--configs", "3", "--scenes-per-config", "1",
                 "--frames", "10", "--traps", "gap", "nan", "--image-size", "64x48"]) == 0
    manifest = json.loads((tmp_path / MANIFEST_NAME).read_text())
    robot = [e for e in manifest["scenes"] if not e["human"]]
    assert len(robot) == 1 and robot[0]["traps"] == ["gap", "nan"] and robot[0]["image_size"] == [64, 48]
    assert decode(tmp_path / robot[0]["path"] / f"cam_{robot[0]['cameras'][1]}" / "color.mp4")[0].shape == (48, 64, 3)


def test_console_script_and_python_m_write_the_same_corpus(tmp_path):
    """`kepler-synth-rh20t` (the README's command) and `python -m kepler_fixtures.rh20t_synth` are one generator."""
    args = ["--seed", "0", "--configs", "3", "--scenes-per-config", "1", "--frames", "8", "--image-size", "32x24"]
    commands = {"script": [str(Path(sys.executable).with_name("kepler-synth-rh20t"))],
                "module": [sys.executable, "-m", "kepler_fixtures.rh20t_synth"]}
    for name, command in commands.items():
        done = subprocess.run([*command, "--out", str(tmp_path / name), *args], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        assert f"wrote 2 scenes and {MANIFEST_NAME}" in done.stdout
    script, module = (load_manifest(tmp_path / name) for name in commands)
    assert script == module and script["generator"] == "kepler_fixtures.rh20t_synth"


def test_spec_options_and_bad_specs(tmp_path):
    few = generate_scene(tmp_path, SceneSpec(cfg=1, scene=1, n_frames=8, hf_max_samples=5, image_size=(32, 24)))
    hf = load(few / "transformed" / "high_freq_data.npy")
    assert all(len(v) == 5 for v in hf.values())
    empty = generate_scene(tmp_path, SceneSpec(cfg=1, scene=2, n_frames=8, traps=frozenset({"hf_empty"}),
                                               hf_empty_form="dict", image_size=(32, 24)))
    assert load(empty / "transformed" / "high_freq_data.npy") == {}
    stopped = generate_scene(tmp_path, SceneSpec(cfg=1, scene=3, n_frames=8, rating=0, calibrated=False, image_size=(32, 24)))
    meta = json.loads((stopped / "metadata.json").read_text())
    assert meta["rating"] == 0 and meta["calib"] == -1
    with pytest.raises(ValueError, match="kuka_extra"):
        generate_scene(tmp_path, SceneSpec(cfg=6, kuka_extra="jerk"))
    with pytest.raises(ValueError, match="exclude each other"):
        generate_scene(tmp_path, SceneSpec(cfg=1, traps=frozenset({"hf_empty", "hf_absent"})))
    with pytest.raises(ValueError, match="not part of RH20T cfg2"):
        generate_scene(tmp_path, SceneSpec(cfg=2, cameras=("750612070851",)))


def test_cli_rejects_unknown_traps_and_configs(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--traps", "gap", "wobble"])
    assert "unknown synthetic RH20T trap" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--configs", "9"])
    assert "--configs: wants numbers 1..7, got '9'" in capsys.readouterr().err


def test_matrix_to_quat_round_trips_every_rotation():
    from kepler_fixtures.rh20t_synth.physics import matrix_to_quat
    from lerobot_kepler.spec.encodings import quat_to_matrix

    rng = np.random.default_rng(0)
    quat = rng.normal(size=(500, 4))
    quat[:4] = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]]  # 180-degree turns and identity
    rot = quat_to_matrix(quat)
    back = matrix_to_quat(rot)
    assert np.allclose(quat_to_matrix(back), rot, rtol=0, atol=tol.rotation(np.float64)) and (back[:, 0] >= 0).all()
