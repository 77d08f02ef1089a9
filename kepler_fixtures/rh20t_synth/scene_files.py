"""Write a simulated scene in the official RH20T layout, switch its traps on, and describe the result.

Layout and structures follow RH20T's official data format: every transformed/*.npy and cam_*/timestamps.npy
is a pickled dict (`np.save(path, dict)`), joint.npy and gripper.npy are keyed by int timestamp,
TCP quaternions are (w, x, y, z), `tcp.npy` / `force_torque.npy` are in each camera's frame and the
`*_base.npy` files in the robot base frame. calib/<ts>/tcp.npy is a plain array, as the official API
loads it with `np.load` alone.
"""

from __future__ import annotations

import json
import wave
from pathlib import Path

import av
import numpy as np

from converters.rh20t.configs import scene_name
from kepler_fixtures.rh20t_synth.physics import matrix_to_quat, pose_matrix
from kepler_fixtures.rh20t_synth.render import FIXED_CAMERA_GRIPPER_SCALE, Backdrop, in_hand_view, render_frame, truncate_mp4, write_mp4
from kepler_fixtures.rh20t_synth.scene import GAP_THRESHOLD_MS, SceneData, StateSamples, calibration, calibration_tcp

# length_mismatch: the trap camera keeps all timestamps but loses this many entries at the end of each stream.
MISMATCH_DROP = {"video": 2, "tcp": 1, "force": 3}
CAMERA_TRAPS = frozenset({"missing_camera_file", "truncated_mp4", "nan", "length_mismatch"})
GRIPPER_SPEED_MM_S, GRIPPER_FORCE_N = 50.0, 20.0  # command elements 1-2 (undocumented in RH20T)


def _save(path: Path, obj) -> None:
    np.save(path, obj, allow_pickle=True)


def _camera_frame_tcp(view: np.ndarray, tcp: np.ndarray) -> np.ndarray:
    """Base-frame TCP poses [T, 7] -> the same poses in the camera frame of `view` [4, 4]."""
    cam = view @ pose_matrix(tcp[:, :3], tcp[:, 3:])
    return np.concatenate([cam[:, :3, 3], matrix_to_quat(cam[:, :3, :3])], axis=1)


def _rotate_wrench(view: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    rot = view[:3, :3]
    return np.concatenate([wrench[:, :3] @ rot.T, wrench[:, 3:] @ rot.T], axis=1)


def write_calib(cfg_root: Path, cfg: int) -> Path:
    calib_ts, cameras = calibration(cfg)
    folder = cfg_root / "calib" / str(calib_ts)
    folder.mkdir(parents=True, exist_ok=True)
    _save(folder / "intrinsics.npy", {s: c.intrinsics for s, c in cameras.items()})
    _save(folder / "extrinsics.npy", {s: [c.extrinsics] for s, c in cameras.items()})
    np.save(folder / "tcp.npy", calibration_tcp(cfg))
    return folder


def render_camera_frames(data: SceneData, serial: str) -> list[np.ndarray]:
    """The frames [H, W, 3] uint8 camera `serial` records at its ticks, before video encoding."""
    states = data.camera_states[serial]
    camera, size, human = data.cameras[serial], data.spec.image_size, data.spec.human
    k = camera.scaled_intrinsics(size)
    backdrop = None if camera.in_hand else Backdrop.compute(k, camera.extrinsics, size, data.table.z)
    frames = []
    for i in range(len(states.wall_ms)):
        view = camera.extrinsics
        if camera.in_hand:
            view = in_hand_view(pose_matrix(states.tcp[i, :3], states.tcp[i, 3:]))
        frames.append(
            render_frame(k, view, states.points[i], states.tcp_rot[i], states.gripper_mm[i], data.table.z,
                         states.wrench[i, 2], size, human=human, backdrop=backdrop,
                         gripper_scale=1.0 if camera.in_hand else FIXED_CAMERA_GRIPPER_SCALE)
        )
    return frames


def count_decodable_frames(path: Path) -> int:
    """How many frames PyAV decodes from `path` before the end or the first error (0 when missing)."""
    if not path.exists():
        return 0
    count = 0
    try:
        with av.open(str(path)) as container:
            for _ in container.decode(video=0):
                count += 1
    except (av.error.FFmpegError, ValueError, IndexError):
        pass
    return count


def _readings(data: SceneData, states: StateSamples, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Sensor readings at the ticks of `states`, base frame: raw and zeroed F/T, robot_ft estimate."""
    n = len(states.wall_ms)
    noise = rng.normal(0.0, [0.15, 0.15, 0.15, 0.005, 0.005, 0.005], (n, 6))
    raw = states.wrench + data.ft_bias + noise
    robot_ft = states.wrench + rng.normal(0.0, [1.0, 1.0, 1.5, 0.05, 0.05, 0.05], (n, 6))
    if not data.spec.config.has_force_sensor:
        raw = robot_ft + data.ft_bias  # no sensor: the only wrench is the robot's own estimate
    return {"raw": raw, "zeroed": raw - data.ft_bias, "robot_ft": robot_ft}


def _joint_vector(data: SceneData, states: StateSamples) -> np.ndarray:
    """joint.npy entries [T, L]: positions, then velocities, then (KUKA) torques or accelerations."""
    length, dof = data.spec.config.joint_vector_length, data.spec.config.dof
    parts = [states.joints, states.joint_velocity]
    if data.spec.kuka_extra == "acceleration":
        parts.append(states.joint_acceleration)
    else:
        parts.append(8.0 * np.cos(states.joints) + 0.5 * states.joint_acceleration)  # a plausible torque
    return np.concatenate(parts, axis=1)[:, : max(length, dof)]


def write_scene(root: Path, data: SceneData) -> tuple[Path, dict]:
    """Write the scene under root/RH20T_cfgN/ (plus that config's calib folder); return its folder and manifest entry.

    The entry holds the scene's traps and per camera the ground truth a reader must reach:
    timestamps (ticks in timestamps.npy), video_frames (decodable), usable_frames (shortest stream),
    frames_within_finish, segment_lengths (split at gaps > gap_threshold_ms) and
    expected = {"frames", "segments"}: what is left after all of these cuts.
    """
    spec, traps = data.spec, data.spec.traps
    cfg_root = Path(root) / f"RH20T_cfg{spec.cfg}"
    write_calib(cfg_root, spec.cfg)
    folder = cfg_root / scene_name(spec.task, spec.user, spec.scene, spec.cfg, human=spec.human)
    folder.mkdir(parents=True, exist_ok=True)
    serials = list(data.cameras)
    trap_camera = None
    if traps & CAMERA_TRAPS:
        fixed = [s for s in serials if not data.cameras[s].in_hand]
        if spec.trap_camera is None and not fixed:
            raise ValueError(f"traps {sorted(traps & CAMERA_TRAPS)} need a fixed camera or SceneSpec.trap_camera")
        trap_camera = spec.trap_camera or fixed[0]
        if trap_camera not in serials:
            raise ValueError(f"SceneSpec.trap_camera={trap_camera!r} is not among the scene's cameras {serials}")

    metadata = {"finish_time": data.finish_time, "rating": data.rating, "calib_quality": data.calib_quality,
                "calib": data.calib_ts if spec.calibrated else -1, "action": data.start_ms}
    if "rating_missing" in traps:
        del metadata["rating"]
    (folder / "metadata.json").write_text(json.dumps(metadata))
    written_ticks, video_frames = _write_cameras(folder, data, trap_camera)
    _write_audio(folder / "audio_mixed")

    states = data.camera_states
    entry = {
        "path": str(folder.relative_to(root)), "name": folder.name, "cfg": spec.cfg,
        "robot_type": spec.config.robot_type, "human": spec.human, "seed": spec.seed, "traps": sorted(traps),
        "cameras": serials, "in_hand": [s for s in serials if data.cameras[s].in_hand], "trap_camera": trap_camera,
        "missing_camera_part": spec.missing_camera_part if "missing_camera_file" in traps else None,
        "calib": metadata["calib"], "finish_time": data.finish_time, "rating": metadata.get("rating"),
        "fps": data.fps, "image_size": list(spec.image_size), "timestamps": written_ticks, "video_frames": video_frames,
        "frames_within_finish": {s: int((states[s].wall_ms <= data.finish_time).sum()) for s in serials},
        "gap": list(data.gap) if data.gap else None, "gap_threshold_ms": GAP_THRESHOLD_MS,
        "segments": 2 if data.gap else 1,
        "segment_lengths": {s: _segment_lengths(states[s].wall_ms) for s in serials},
        "table_z": data.table.z, "table_stiffness_n_per_m": data.table.stiffness_n_per_m,
        "contact_fraction": {s: float((states[s].wrench[:, 2] > 0.5).mean()) for s in serials},
    }
    lengths = {s: [] for s in serials}
    if not spec.human:
        entry.update(_write_transformed(folder / "transformed", data, serials, trap_camera))
        lengths = entry.pop("_lengths")
    entry["usable_frames"] = {s: min([written_ticks[s], video_frames[s]] + lengths[s]) for s in serials}
    entry["expected"] = {}
    for s in serials:
        keep = min(entry["usable_frames"][s], entry["frames_within_finish"][s])
        entry["expected"][s] = {"frames": keep, "segments": _segment_lengths(states[s].wall_ms[:keep])}
    return folder, entry


def _write_cameras(folder: Path, data: SceneData, trap_camera: str | None) -> tuple[dict[str, int], dict[str, int]]:
    """cam_<serial>/timestamps.npy and color.mp4 with the camera traps; returns ticks written and frames decodable."""
    traps = data.spec.traps
    written_ticks, video_frames = {}, {}
    for s in data.cameras:
        cam_dir = folder / f"cam_{s}"
        cam_dir.mkdir(exist_ok=True)
        trapped = s == trap_camera
        missing = data.spec.missing_camera_part if trapped and "missing_camera_file" in traps else None
        ticks = [int(t) for t in data.camera_states[s].wall_ms]
        written_ticks[s] = 0 if missing == "timestamps.npy" else len(ticks)
        if missing != "timestamps.npy":
            _save(cam_dir / "timestamps.npy", {"color": ticks, "depth": list(ticks)})
        video = cam_dir / "color.mp4"
        if missing != "color.mp4":
            frames = render_camera_frames(data, s)
            if trapped and "length_mismatch" in traps:
                frames = frames[: -MISMATCH_DROP["video"]]
            write_mp4(video, frames, data.fps)
            if trapped and "truncated_mp4" in traps:
                truncate_mp4(video)
        video_frames[s] = count_decodable_frames(video)
    return written_ticks, video_frames


def _segment_lengths(wall_ms: np.ndarray) -> list[int]:
    """Lengths of the runs of ticks no further than GAP_THRESHOLD_MS apart."""
    if len(wall_ms) == 0:
        return []
    cuts = np.flatnonzero(np.diff(wall_ms) > GAP_THRESHOLD_MS) + 1
    return [len(part) for part in np.split(wall_ms, cuts)]


def _write_audio(folder: Path) -> None:
    """audio_mixed/ holds one file in the real data; a short silent wav stands in for it."""
    folder.mkdir(exist_ok=True)
    with wave.open(str(folder / "audio.wav"), "wb") as out:
        out.setnchannels(1)
        out.setsampwidth(2)
        out.setframerate(8000)
        out.writeframes(b"\0\0" * 400)


def _write_transformed(folder: Path, data: SceneData, serials: list[str], trap_camera: str | None) -> dict:
    """transformed/*.npy with the state traps; returns the manifest fields about them."""
    spec, config, traps = data.spec, data.spec.config, data.spec.traps
    rng = np.random.default_rng(data.noise_seed)
    mismatch = "length_mismatch" in traps
    folder.mkdir(exist_ok=True)
    has_sensor = config.has_force_sensor
    write_force = has_sensor or spec.ft_files_without_sensor == "estimate"
    nan_frames: dict[str, list[int]] = {}
    if "nan" in traps:
        # Frames 1..n-5 stay clear of the ends that length_mismatch and past_finish cut away.
        shortest = min(len(data.camera_states[s].wall_ms) for s in serials)
        picks = rng.choice(np.arange(1, shortest - 4), 3, replace=False)
        nan_frames[trap_camera] = [int(i) for i in picks]  # the tcp, force and joint entries, in that order
    tcp, tcp_base, ft, ft_base, joint, gripper, lengths = {}, {}, {}, {}, {}, {}, {}
    for s in serials:
        st, view = data.camera_states[s], data.cameras[s].extrinsics
        read = _readings(data, st, rng)
        ts = [int(t) for t in st.wall_ms]
        tcp_b, tcp_c = st.tcp.copy(), _camera_frame_tcp(view, st.tcp)
        raw_c, zeroed_c, rft_c = (_rotate_wrench(view, read[k]) for k in ("raw", "zeroed", "robot_ft"))
        raw_b, zeroed_b, rft_b = read["raw"].copy(), read["zeroed"].copy(), read["robot_ft"]
        jv = _joint_vector(data, st)
        if s in nan_frames:
            i_tcp, i_ft, i_joint = nan_frames[s]
            tcp_b[i_tcp, 0] = tcp_c[i_tcp, 0] = np.nan
            for arr in (raw_c, zeroed_c, raw_b, zeroed_b):
                arr[i_ft, 2] = np.nan
            jv[i_joint, 0] = np.nan
        keep_tcp = len(ts) - (MISMATCH_DROP["tcp"] if mismatch and s == trap_camera else 0)
        keep_ft = len(ts) - (MISMATCH_DROP["force"] if mismatch and s == trap_camera else 0)
        tcp[s] = [{"timestamp": ts[i], "tcp": tcp_c[i], "robot_ft": rft_c[i]} for i in range(keep_tcp)]
        tcp_base[s] = [{"timestamp": ts[i], "tcp": tcp_b[i], "robot_ft": rft_b[i]} for i in range(keep_tcp)]
        ft[s] = [{"timestamp": ts[i], "raw": raw_c[i], "zeroed": zeroed_c[i]} for i in range(keep_ft)]
        ft_base[s] = [{"timestamp": ts[i], "raw": raw_b[i], "zeroed": zeroed_b[i]} for i in range(keep_ft)]
        joint[s] = {ts[i]: jv[i] for i in range(len(ts))}
        info = np.stack([st.gripper_mm, np.zeros(len(ts)), np.zeros(len(ts))], axis=1)
        command = np.stack([st.gripper_target_mm, np.full(len(ts), GRIPPER_SPEED_MM_S), np.full(len(ts), GRIPPER_FORCE_N)], axis=1)
        gripper[s] = {ts[i]: {"gripper_command": command[i], "gripper_info": info[i]} for i in range(len(ts))}
        lengths[s] = [keep_tcp] + ([keep_ft] if write_force else [])
    _save(folder / "tcp.npy", tcp)
    _save(folder / "tcp_base.npy", tcp_base)
    if write_force:
        _save(folder / "force_torque.npy", ft)
        _save(folder / "force_torque_base.npy", ft_base)
    if "missing_joint" not in traps:
        _save(folder / "joint.npy", joint)
    _save(folder / "gripper.npy", gripper)
    hf_mode, hf_samples, hf_nan = _write_high_freq(folder / "high_freq_data.npy", data, serials, rng)
    return {
        "has_joint": "missing_joint" not in traps, "joint_vector_length": config.joint_vector_length,
        "kuka_extra": spec.kuka_extra if config.joint_vector_length > 2 * config.dof else None,
        "force_files": write_force, "force_source": "sensor" if has_sensor else ("estimate" if write_force else None),
        "nan_frames": nan_frames, "nan_hf_samples": hf_nan, "hf": hf_mode,
        "hf_samples": hf_samples, "hf_rate_hz": data.hf_rate,
        "_lengths": lengths,
    }


def _write_high_freq(path: Path, data: SceneData, serials, rng) -> tuple[str, int, list[int]]:
    """high_freq_data.npy: 'base' plus one key per camera, all sharing one timestamp list.

    Returns the hf mode ("present" | "empty" | "absent"), the samples written and the NaN samples.
    """
    traps, config = data.spec.traps, data.spec.config
    if "hf_absent" in traps or (not config.hf_stream and "hf_empty" not in traps):
        return "absent", 0, []
    if "hf_empty" in traps:
        _save(path, {} if data.spec.hf_empty_form == "dict" else {k: [] for k in ["base", *serials]})
        return "empty", 0, []
    hf = data.hf
    read = _readings(data, hf, rng)
    ts = [int(t) for t in hf.wall_ms][: data.spec.hf_max_samples]
    nan_samples = sorted(int(i) for i in rng.choice(len(ts), 1)) if "nan" in traps else []
    for key in ("raw", "zeroed"):
        read[key][nan_samples, 2] = np.nan
    frames = {"base": (np.eye(4), hf.tcp)}
    frames.update({s: (data.cameras[s].extrinsics, _camera_frame_tcp(data.cameras[s].extrinsics, hf.tcp)) for s in serials})
    out = {}
    for key, (view, tcp) in frames.items():
        raw, zeroed = _rotate_wrench(view, read["raw"]), _rotate_wrench(view, read["zeroed"])
        out[key] = [{"timestamp": ts[i], "tcp": tcp[i], "zeroed": zeroed[i], "raw": raw[i]} for i in range(len(ts))]
    _save(path, out)
    return "present", len(ts), nan_samples
