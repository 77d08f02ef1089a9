"""Find the scenes of an RH20T tree, plan each one (skip, or convert with which cameras), and load it.

Planning is cheap (folder names, file presence, one probed frame per camera) and deterministic, so
every worker or cluster task agrees on the same scene order and dataset resolution.

Camera rule: among the usable external cameras (reader.usable_cameras, ascending serial), the
first whose color.mp4 decodes to the end without error is used. Fallback: when every usable
camera's video is damaged, the one with the most decodable frames (lowest serial on ties) is used
with its decodable prefix, noted as a repair.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from converters.rh20t.configs import CONFIGS, SCENE_NAME, parse_scene_name
from converters.rh20t.episodes import Episode, SceneStreams, build_episodes
from converters.rh20t.reader import (
    SceneFileError,
    StreamLog,
    decode_frames,
    read_color_timestamps,
    read_gripper_stream,
    read_high_freq,
    read_joint_stream,
    read_list_stream,
    read_metadata,
    usable_cameras,
)
from lerobot_kepler.spec.features import FT_DIM, TCP_DIM


@dataclass
class ScenePlan:
    name: str
    path: str
    cfg: int
    task: int
    user: int
    scene: int
    skip_reason: str | None = None  # set: the scene is skipped (reason code, detail below)
    detail: str = ""
    cameras: list[list] = field(default_factory=list)  # usable [serial, width, height], ascending serial
    notes: list[str] = field(default_factory=list)

    @property
    def width(self) -> int:
        return self.cameras[0][1]

    @property
    def height(self) -> int:
        return self.cameras[0][2]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ScenePlan:
        return cls(**d)


@dataclass
class LoadedScene:
    camera: str
    episodes: list[Episode]
    frames: np.ndarray  # [n, H, W, 3] uint8, indexed by Episode.frame_index
    rating: int | None
    repairs: list[str]
    dropped_ticks: dict[str, int]
    video_crf: int | None = None  # set where the encoder setting chooses a CRF per scene (dataset_shards.py)


def find_scenes(src: Path) -> list[Path]:
    """Scene folders under `src`: an RH20T root (RH20T_cfgN/<scene>) or one RH20T_cfgN folder, sorted by name."""
    src = Path(src)
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: RH20T source folder not found")
    candidates = [p for p in src.iterdir() if p.is_dir()]
    for sub in sorted(src.iterdir()):
        if sub.is_dir() and not SCENE_NAME.match(sub.name):
            candidates.extend(p for p in sub.iterdir() if p.is_dir())
    scenes = {p.name: p for p in candidates if SCENE_NAME.match(p.name)}
    return [scenes[name] for name in sorted(scenes)]


def plan_scene(path: Path) -> ScenePlan:
    ids = parse_scene_name(path.name)
    plan = ScenePlan(path.name, str(path), ids["cfg"], ids["task"], ids["user"], ids["scene"])
    transformed = path / "transformed"
    if ids["human"]:
        plan.skip_reason, plan.detail = "human_demonstration", f"{path}: human demonstration, no robot state"
    elif not (transformed / "joint.npy").is_file():
        plan.skip_reason, plan.detail = "missing_joint", f"{transformed / 'joint.npy'}: file not found"
    else:
        try:
            usable, plan.notes = usable_cameras(path, CONFIGS[plan.cfg])
            plan.cameras = [[c.serial, c.width, c.height] for c in usable]
        except SceneFileError as err:
            plan.skip_reason, plan.detail = err.reason, str(err)
    return plan


def dataset_size(plans: list[ScenePlan]) -> tuple[int, int] | None:
    """(W, H) of a config's dataset: that of its first scene (by name) with a chosen camera.

    Frames of scenes recorded at another size are rescaled to it (noted as a repair)."""
    for plan in plans:
        if plan.skip_reason is None:
            return plan.width, plan.height
    return None


def _pick_camera(plan: ScenePlan, size: tuple[int, int], log: StreamLog) -> tuple[str, np.ndarray]:
    """The camera rule of the module docstring: (serial, decoded frames)."""
    best = None
    for serial, width, height in plan.cameras:
        path = Path(plan.path) / f"cam_{serial}" / "color.mp4"
        frames, error = decode_frames(path, size)
        if error is None:
            if (width, height) != tuple(size):
                log.repairs.append(f"{path}: {width}x{height} rescaled to {size[0]}x{size[1]}")
            return serial, frames
        log.repairs.append(f"{path}: decode error after {len(frames)} frame(s) ({error})")
        if best is None or len(frames) > len(best[1]):
            best = (serial, frames)
    if best is None or len(best[1]) == 0:
        raise SceneFileError(Path(plan.path), "no external camera video decodes", reason="no_readable_camera")
    log.repairs.append(f"camera {best[0]}: every video is damaged; kept its {len(best[1])} decodable frame(s)")
    return best


def load_scene(plan: ScenePlan, size: tuple[int, int]) -> LoadedScene:
    """Read and decode a planned scene into episodes; SceneFileError when it must be skipped."""
    cfg = CONFIGS[plan.cfg]
    scene_dir = Path(plan.path)
    transformed = scene_dir / "transformed"
    log = StreamLog(repairs=list(plan.notes))
    meta = read_metadata(scene_dir)
    serial, frames = _pick_camera(plan, size, log)
    cam = scene_dir / f"cam_{serial}"
    tick_ts = read_color_timestamps(cam / "timestamps.npy")
    ft = None
    high_freq = None
    if cfg.has_force_sensor:
        ft = read_list_stream(transformed / "force_torque_base.npy", serial, ("zeroed",), (FT_DIM,), log)
        try:
            high_freq = read_high_freq(transformed / "high_freq_data.npy", log)
        except SceneFileError as err:  # auxiliary stream: an unreadable file empties the windows only
            log.repairs.append(f"{err}; ee windows left empty")
    streams = SceneStreams(
        tick_ts=tick_ts,
        joint=read_joint_stream(transformed / "joint.npy", serial, cfg, log),
        gripper=read_gripper_stream(transformed / "gripper.npy", serial, log),
        tcp=read_list_stream(transformed / "tcp_base.npy", serial, ("tcp",), (TCP_DIM,), log),
        ft=ft,
        high_freq=high_freq,
        finish_time=meta["finish_time"],
    )
    for name in ("joint", "gripper", "tcp", "ft"):
        stream = getattr(streams, name)
        if stream is not None and len(stream) == 0:
            raise SceneFileError(transformed, f"no usable {name} sample for camera {serial}", reason="empty_stream")
    if len(frames) != len(tick_ts):
        log.repairs.append(
            f"{cam}: color.mp4 has {len(frames)} frames, timestamps.npy {len(tick_ts)}; "
            f"truncated to the first {min(len(frames), len(tick_ts))}"
        )
    episodes, dropped = build_episodes(streams, len(frames), cfg.has_force_sensor)
    if not episodes:
        raise SceneFileError(scene_dir, f"no segment of >= 10 valid frames (dropped ticks: {dropped})", reason="no_episode")
    return LoadedScene(serial, episodes, frames, meta["rating"], log.repairs, dropped)
