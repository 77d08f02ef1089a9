"""Simulate one synthetic RH20T scene in memory: cameras, tick timelines and the state at every tick.

Nothing is written here (see write.py); everything is a deterministic function of the SceneSpec.
Timeline: each camera ticks irregularly at 7-15 Hz with its own start offset; the high-frequency
stream ticks at 100-125 Hz over the whole scene. Physics runs on active time (gaps removed);
wall-clock timestamps are 13-digit epoch milliseconds with the gap (if any) added after `gap_at`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from converters.rh20t.configs import CONFIGS, RH20TConfig
from kepler_fixtures.rh20t_synth.physics import Motion, Table, contact_wrench, forward_kinematics, matrix_to_quat, place_table
from kepler_fixtures.rh20t_synth.render import TOOL_TO_IN_HAND, Camera, external_camera_pose, in_hand_view, intrinsics_matrix

# Fixed (external) camera serials per config. cfg1's are the documented examples; the others are
# plausible stand-ins, with L515-style serials (starting with "f") among them.
EXTERNAL_SERIALS: dict[int, tuple[str, ...]] = {
    1: ("750612070851", "039422060546", "035622060973", "750612070853", "038522063145"),
    2: ("036422060909", "f0271510", "104122062295", "037522062165"),
    3: ("038522062288", "104122063678", "f0461559", "135122071236"),
    4: ("038522062288", "104122063678", "135122071236", "037522061512"),
    5: ("036422060215", "104122062823", "f0172289"),
    6: ("036422060909", "104122061602", "038522062547"),
    7: ("036422060909", "104122061602", "f0172289", "038522062547"),
}
CALIB_EPOCH_MS = 1_629_000_000_000
SCENE_EPOCH_MS = 1_631_000_000_000
GAP_THRESHOLD_MS = 500  # a reader splits a scene where consecutive ticks are further apart


@dataclass(frozen=True)
class SceneSpec:
    cfg: int
    task: int = 1
    user: int = 1
    scene: int = 1
    human: bool = False
    n_frames: int = 30  # camera ticks per camera (before any length_mismatch shortening)
    cameras: tuple[str, ...] | None = None  # None: the config's first 3 fixed cameras + its in-hand ones
    fps_range: tuple[float, float] = (7.0, 15.0)  # camera tick rate bounds (Hz)
    hf_rate_range: tuple[float, float] = (100.0, 125.0)
    image_size: tuple[int, int] = (128, 96)  # (W, H); both even (yuv420p)
    traps: frozenset[str] = frozenset()
    seed: int = 0
    trap_camera: str | None = None  # None: the first fixed camera
    kuka_extra: str = "torque"  # what joint.npy entries 14..20 of KUKA hold: "torque" | "acceleration" (unverified)
    ft_files_without_sensor: str = "estimate"  # cfg5: force_torque*.npy hold robot_ft ("estimate") or are "absent"
    hf_empty_form: str = "lists"  # hf_empty writes {key: []} ("lists") or {} ("dict")
    missing_camera_part: str = "color.mp4"  # what missing_camera_file removes: "color.mp4" | "timestamps.npy"
    hf_max_samples: int | None = None  # keep only the first N hf samples (some real files hold a handful; unverified)
    rating: int | None = None  # metadata rating; None draws 2..9 (0 = emergency stop and 1 = failed occur in real data)
    calibrated: bool = True  # False writes metadata "calib": -1 (no calibration)

    @property
    def config(self) -> RH20TConfig:
        return CONFIGS[self.cfg]

    def camera_serials(self) -> tuple[str, ...]:
        if self.cameras is not None:
            return tuple(self.cameras)
        fixed = EXTERNAL_SERIALS[self.cfg][:3]
        return fixed if self.human else fixed + self.config.in_hand_serials


def calibration(cfg: int) -> tuple[int, dict[str, Camera]]:
    """The calib folder of a config: its timestamp and every camera, the same for every scene and seed."""
    rng = np.random.default_rng([cfg, 2026])
    cameras = {}
    # Stations go by serial order, so the lowest serial (the converter's default camera) gets the oblique view.
    for i, serial in enumerate(sorted(EXTERNAL_SERIALS[cfg])):
        cameras[serial] = Camera(serial, intrinsics_matrix(rng), external_camera_pose(i, rng), in_hand=False)
    dof = CONFIGS[cfg].dof
    home_points, home_rot = forward_kinematics(Motion.random(dof, np.random.default_rng([cfg, 7])).home[None])
    home_pose = np.eye(4)
    home_pose[:3, :3], home_pose[:3, 3] = home_rot[0], home_points[0, -1]
    for serial in CONFIGS[cfg].in_hand_serials:
        cameras[serial] = Camera(serial, intrinsics_matrix(rng), in_hand_view(home_pose), in_hand=True)
    calib_ts = CALIB_EPOCH_MS + cfg * 86_400_000 + zlib.crc32(str(cfg).encode()) % 3_600_000
    return calib_ts, cameras


def calibration_tcp(cfg: int) -> np.ndarray:
    """The calibration-time TCP (x, y, z, qw, qx, qy, qz): the in-hand cameras' calibration pose."""
    _, cameras = calibration(cfg)
    pose = np.linalg.inv(cameras[CONFIGS[cfg].in_hand_serials[0]].extrinsics) @ np.linalg.inv(TOOL_TO_IN_HAND)
    return np.concatenate([pose[:3, 3], matrix_to_quat(pose[:3, :3])])


@dataclass
class StateSamples:
    """The robot state at a set of ticks, base frame unless noted. T = number of ticks."""

    wall_ms: np.ndarray  # [T] int64, 13-digit epoch ms
    active_s: np.ndarray  # [T] seconds of recording time
    joints: np.ndarray  # [T, dof] rad
    joint_velocity: np.ndarray  # [T, dof] rad/s
    joint_acceleration: np.ndarray  # [T, dof] rad/s^2
    points: np.ndarray  # [T, dof + 1, 3] joint positions (base first, TCP last)
    tcp_rot: np.ndarray  # [T, 3, 3]
    tcp: np.ndarray  # [T, 7] x y z qw qx qy qz
    gripper_mm: np.ndarray  # [T] measured width
    gripper_target_mm: np.ndarray  # [T] commanded width
    wrench: np.ndarray  # [T, 6] true contact wrench at the sensor


@dataclass
class SceneData:
    spec: SceneSpec
    calib_ts: int
    cameras: dict[str, Camera]  # serial -> camera used in this scene
    camera_states: dict[str, StateSamples]  # serial -> state at that camera's ticks
    hf: StateSamples
    table: Table
    motion: Motion
    finish_time: int
    gap: tuple[int, int] | None  # wall ms where the gap starts and ends: every tick is <= gap[0] or >= gap[1]
    start_ms: int
    rating: int
    calib_quality: int
    ft_bias: np.ndarray  # [6] sensor offset added to raw (base frame)
    noise_seed: int
    fps: float
    hf_rate: float


def _ticks(rng: np.random.Generator, n: int, rate_hz: float, bounds_hz: tuple[float, float], jitter: float) -> np.ndarray:
    """n tick times (active ms, int) with intervals around 1000/rate, kept within the rate bounds."""
    nominal = 1000.0 / rate_hz
    lo, hi = int(np.ceil(1000.0 / bounds_hz[1])), int(np.floor(1000.0 / bounds_hz[0]))
    steps = np.clip(np.rint(nominal * rng.uniform(1 - jitter, 1 + jitter, n - 1)), lo, hi)
    return np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


def _states(motion: Motion, table: Table, active_ms: np.ndarray, wall_ms: np.ndarray) -> StateSamples:
    t = active_ms / 1000.0
    joints = motion.joints(t)
    points, rot = forward_kinematics(joints)
    return StateSamples(
        wall_ms=wall_ms.astype(np.int64),
        active_s=t,
        joints=joints,
        joint_velocity=motion.joint_velocity(t),
        joint_acceleration=motion.joint_acceleration(t),
        points=points,
        tcp_rot=rot,
        tcp=np.concatenate([points[:, -1], matrix_to_quat(rot)], axis=1),
        gripper_mm=motion.gripper_mm(t),
        gripper_target_mm=motion.gripper_mm(t + 0.25),  # the command leads the measured width
        wrench=contact_wrench(motion, t, table),
    )


def simulate(spec: SceneSpec) -> SceneData:
    """Everything about one scene that the files will show, as arrays."""
    if spec.cfg not in CONFIGS:
        raise ValueError(f"unknown RH20T configuration {spec.cfg}; known: {sorted(CONFIGS)}")
    for name, value, allowed in [
        ("kuka_extra", spec.kuka_extra, ("torque", "acceleration")),
        ("ft_files_without_sensor", spec.ft_files_without_sensor, ("estimate", "absent")),
        ("hf_empty_form", spec.hf_empty_form, ("lists", "dict")),
        ("missing_camera_part", spec.missing_camera_part, ("color.mp4", "timestamps.npy")),
    ]:
        if value not in allowed:
            raise ValueError(f"SceneSpec.{name}={value!r}: must be one of {allowed}")
    if spec.hf_max_samples is not None and spec.hf_max_samples < 1:
        raise ValueError(f"SceneSpec.hf_max_samples={spec.hf_max_samples}: must be None or >= 1")
    if spec.rating is not None and spec.rating not in range(10):
        raise ValueError(f"SceneSpec.rating={spec.rating}: RH20T ratings are 0..9")
    if spec.n_frames < 8:
        raise ValueError(f"n_frames={spec.n_frames}: a synthetic scene needs at least 8 frames per camera")
    w, h = spec.image_size
    if w % 2 or h % 2:
        raise ValueError(f"image_size {spec.image_size}: width and height must be even for yuv420p video")
    rng = np.random.default_rng([spec.seed, spec.cfg, spec.task, spec.user, spec.scene, int(spec.human)])
    calib_ts, all_cameras = calibration(spec.cfg)
    serials = spec.camera_serials()
    missing = [s for s in serials if s not in all_cameras]
    if missing:
        raise ValueError(f"cameras {missing} are not part of RH20T cfg{spec.cfg}; known: {sorted(all_cameras)}")
    fps = float(rng.uniform(max(spec.fps_range[0], 8.0), min(spec.fps_range[1], 14.0)))
    hf_rate = float(rng.uniform(*spec.hf_rate_range))
    active = {s: int(rng.integers(0, 40)) + _ticks(rng, spec.n_frames, fps, spec.fps_range, 0.25) for s in serials}
    first = min(int(a[0]) for a in active.values())
    last = max(int(a[-1]) for a in active.values())
    hf_active = _ticks(rng, int((last - first + 60) * hf_rate / 1000) + 1, hf_rate, spec.hf_rate_range, 0.08) + first - 30

    motion = Motion.random(spec.config.dof, rng)
    table = place_table(motion, (last + 100) / 1000.0, peak_force_n=float(rng.uniform(25.0, 60.0)))
    start_ms = SCENE_EPOCH_MS + int(rng.integers(0, 30_000_000_000))

    gap_at, gap_ms = None, 0
    if "gap" in spec.traps:
        anchor = active[serials[0]]
        k = int(rng.integers(spec.n_frames * 2 // 5, spec.n_frames * 3 // 5))
        gap_at = int(anchor[k] + anchor[k + 1]) // 2
        gap_ms = int(rng.integers(800, 90_000))

    def wall(a: np.ndarray) -> np.ndarray:
        return start_ms + a + (gap_ms * (a > gap_at) if gap_at is not None else 0)

    camera_states = {s: _states(motion, table, active[s], wall(active[s])) for s in serials}
    hf = _states(motion, table, hf_active, wall(hf_active))
    gap = None
    if gap_at is not None:
        gap = (int(start_ms + gap_at), int(start_ms + gap_at + gap_ms))

    if "past_finish" in spec.traps:
        anchor = camera_states[serials[0]].wall_ms
        tail = max(2, spec.n_frames // 6)
        finish_time = int(anchor[-tail - 1] + anchor[-tail]) // 2
    else:
        finish_time = int(max(s.wall_ms[-1] for s in camera_states.values()) + rng.integers(5, 60))
        finish_time = max(finish_time, int(hf.wall_ms[-1]) + 1)
    bias = rng.normal(0.0, [3.0, 3.0, 6.0, 0.2, 0.2, 0.2])
    return SceneData(
        spec=spec,
        calib_ts=calib_ts,
        cameras={s: all_cameras[s] for s in serials},
        camera_states=camera_states,
        hf=hf,
        table=table,
        motion=motion,
        finish_time=finish_time,
        gap=gap,
        start_ms=start_ms,
        rating=int(rng.integers(2, 10)) if spec.rating is None else spec.rating,
        calib_quality=int(rng.integers(1, 4)),
        ft_bias=bias,
        noise_seed=int(rng.integers(0, 2**31)),
        fps=fps,
        hf_rate=hf_rate,
    )
