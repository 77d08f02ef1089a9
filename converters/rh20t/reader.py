"""Read one RH20T scene folder: metadata, the chosen external camera, and its state streams.

Layout and field meanings: RH20T's official data format and API. RH20T ships its `.npy` files as pickled
Python dicts, so this module is the ONLY place in the project that calls
`np.load(..., allow_pickle=True)`. Unpickling runs arbitrary code: never point the reader at
files you do not trust.

Documented rules implemented here (see converters/README.md):
- Camera probe (`usable_cameras`): an external camera (serial not among the config's in-hand
  serials) is usable when it has both `color.mp4` and `timestamps.npy`, the timestamps load (a
  non-empty 'color' list) and the mp4 opens and decodes its first frame. The choice among usable
  cameras (lowest serial whose video decodes without error) is made in scenes.load_scene.
- Streams are keyed per serial. The chosen serial's samples are used; when a file has no entry for
  that serial, the samples of all its serials are pooled (values are in the base frame, so any
  serial's sample is a native sample of the robot) and the tick matcher picks the nearest.
- A sample with a missing field, a wrong length or a non-finite value is discarded (counted in
  the scene's repairs); duplicate timestamps keep the first sample.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import av
import numpy as np

from converters.rh20t.configs import RH20TConfig
from lerobot_kepler.spec.features import FT_DIM, MAX_JOINTS, TCP_DIM


class SceneFileError(Exception):
    """A scene file that cannot be used; the message names the file and the problem."""

    def __init__(self, path: Path, problem: str, reason: str = "unreadable_file"):
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem
        self.reason = reason  # short code used in conversion_report.json


def load_pickled_npy(path: Path) -> object:
    """The pickled object inside an RH20T `.npy` file (trusted RH20T files only)."""
    path = Path(path)
    if not path.is_file():
        raise SceneFileError(path, "file not found", reason=f"missing_{path.stem}")
    try:
        array = np.load(path, allow_pickle=True)
    except Exception as err:  # truncated pickle, bad header, ...: all mean "unreadable"
        raise SceneFileError(path, f"unreadable npy ({type(err).__name__}: {err})") from err
    if isinstance(array, np.ndarray) and array.dtype == object and array.shape == ():
        return array.item()
    raise SceneFileError(path, f"expected a pickled dict, found an array of shape {getattr(array, 'shape', '?')}")


@dataclass
class Stream:
    """Native samples of one stream, sorted by time: ts [n] int64 ms, values [n, d] float64."""

    ts: np.ndarray
    values: np.ndarray
    pooled: bool = False  # True: the chosen serial had no entry, samples pooled over all serials

    def __len__(self) -> int:
        return len(self.ts)


@dataclass
class StreamLog:
    """What was discarded or worked around while reading a scene (goes to the report)."""

    repairs: list[str] = field(default_factory=list)

    def discarded(self, path: Path, count: int, why: str) -> None:
        if count:
            self.repairs.append(f"{path}: discarded {count} sample(s) with {why}")


def _finite_rows(values: np.ndarray) -> np.ndarray:
    return np.isfinite(values).all(axis=1)


def _make_stream(rows: list[tuple[int, np.ndarray]], dim: int, path: Path, log: StreamLog, pooled: bool) -> Stream:
    bad_shape = sum(1 for _, v in rows if v is None or v.shape != (dim,))
    rows = [(t, v) for t, v in rows if v is not None and v.shape == (dim,)]
    log.discarded(path, bad_shape, "a missing or malformed field")
    if not rows:
        return Stream(np.zeros(0, np.int64), np.zeros((0, dim)), pooled)
    ts = np.array([t for t, _ in rows], dtype=np.int64)
    values = np.stack([v for _, v in rows]).astype(np.float64)
    finite = _finite_rows(values)
    log.discarded(path, int((~finite).sum()), "NaN/inf values")
    ts, values = ts[finite], values[finite]
    order = np.argsort(ts, kind="stable")
    ts, values = ts[order], values[order]
    first = np.ones(len(ts), dtype=bool)
    first[1:] = ts[1:] != ts[:-1]
    log.discarded(path, int((~first).sum()), "a duplicate timestamp")
    return Stream(ts[first], values[first], pooled)


def _as_vector(value, length: int | None = None) -> np.ndarray | None:
    try:
        vec = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    if length is not None and vec.shape != (length,):
        return None
    return vec


def _timestamp(value, path: Path) -> int:
    try:
        return int(value)
    except (TypeError, ValueError) as err:
        raise SceneFileError(path, f"timestamp {value!r} is not an integer") from err


def _per_serial(data: object, serial: str, path: Path, log: StreamLog) -> tuple[list, bool]:
    """The entries for `serial` (a list or a {ts: value} dict), else all serials' entries pooled."""
    if not isinstance(data, dict):
        raise SceneFileError(path, f"expected a dict keyed by camera serial, found {type(data).__name__}")
    by_serial = {str(k): v for k, v in data.items()}
    if serial in by_serial:
        return [by_serial[serial]], False
    if not by_serial:
        raise SceneFileError(path, "no camera serial in the file", reason="empty_stream")
    log.repairs.append(f"{path}: no entry for serial {serial}; pooled the samples of {sorted(by_serial)}")
    return [by_serial[s] for s in sorted(by_serial)], True


def _list_rows(entries: object, fields: tuple[str, ...], dims: tuple[int, ...]) -> list[tuple[int, np.ndarray | None]]:
    """[{'timestamp', field...}, ...] -> [(ts, concat(fields))]; a malformed entry gives value None."""
    rows = []
    for entry in entries if isinstance(entries, list | tuple) else []:
        try:
            ts = int(entry["timestamp"])
        except (KeyError, TypeError, ValueError):
            continue
        parts = [_as_vector(entry.get(f), d) if isinstance(entry, dict) else None for f, d in zip(fields, dims, strict=True)]
        rows.append((ts, None if any(p is None for p in parts) else np.concatenate(parts)))
    return rows


def read_list_stream(path: Path, serial: str, fields: tuple[str, ...], dims: tuple[int, ...], log: StreamLog) -> Stream:
    """tcp_base.npy / force_torque_base.npy: {serial: [{'timestamp', field: float[d]}, ...]}."""
    groups, pooled = _per_serial(load_pickled_npy(path), serial, path, log)
    rows = [row for entries in groups for row in _list_rows(entries, fields, dims)]
    return _make_stream(rows, sum(dims), path, log, pooled)


def read_joint_stream(path: Path, serial: str, cfg: RH20TConfig, log: StreamLog) -> Stream:
    """joint.npy {serial: {ts: float[L]}} -> values [n, 14]: q1..q7 (zero-padded past DOF), dq1..dq7.

    Positions are the first DOF entries; velocities entries DOF:2*DOF where the robot reports them
    (`cfg.joint_velocity_slice`, i.e. 14- and 21-long vectors), else zeros.
    """
    groups, pooled = _per_serial(load_pickled_npy(path), serial, path, log)
    velocity = cfg.joint_velocity_slice
    rows = []
    for entries in groups:
        if not isinstance(entries, dict):
            raise SceneFileError(path, f"expected {{timestamp: joint vector}} per serial, found {type(entries).__name__}")
        for ts, raw in entries.items():
            vec = _as_vector(raw)
            row = None
            if vec is not None and len(vec) >= cfg.dof and (velocity is None or len(vec) >= velocity.stop):
                row = np.zeros(2 * MAX_JOINTS)
                row[: cfg.dof] = vec[: cfg.dof]
                if velocity is not None:
                    row[MAX_JOINTS : MAX_JOINTS + cfg.dof] = vec[velocity]
            rows.append((_timestamp(ts, path), row))
    return _make_stream(rows, 2 * MAX_JOINTS, path, log, pooled)


def read_gripper_stream(path: Path, serial: str, log: StreamLog) -> Stream:
    """gripper.npy {serial: {ts: {'gripper_info', 'gripper_command'}}} -> [n, 2]: width m, command m."""
    groups, pooled = _per_serial(load_pickled_npy(path), serial, path, log)
    rows = []
    for entries in groups:
        if not isinstance(entries, dict):
            raise SceneFileError(path, f"expected {{timestamp: gripper dict}} per serial, found {type(entries).__name__}")
        for ts, sample in entries.items():
            try:
                info, command = _as_vector(sample["gripper_info"]), _as_vector(sample["gripper_command"])
                row = np.array([info[0], command[0]]) / 1000.0  # element 0 is the width in mm
            except (KeyError, TypeError, IndexError):
                row = None
            rows.append((_timestamp(ts, path), row))
    return _make_stream(rows, 2, path, log, pooled)


def read_high_freq(path: Path, log: StreamLog) -> Stream:
    """high_freq_data.npy 'base' -> [n, 13]: zeroed F/T (6) then TCP pose (7); absent/empty -> empty."""
    empty = Stream(np.zeros(0, np.int64), np.zeros((0, FT_DIM + TCP_DIM)))
    if not path.is_file():
        log.repairs.append(f"{path}: absent; ee windows left empty")
        return empty
    data = load_pickled_npy(path)
    entries = data.get("base") if isinstance(data, dict) else None
    if not entries:
        log.repairs.append(f"{path}: no 'base' samples; ee windows left empty")
        return empty
    return _make_stream(_list_rows(entries, ("zeroed", "tcp"), (FT_DIM, TCP_DIM)), FT_DIM + TCP_DIM, path, log, False)


def read_metadata(scene_dir: Path) -> dict:
    """metadata.json -> {'finish_time': int | None, 'rating': int | None}; missing fields are None."""
    path = scene_dir / "metadata.json"
    if not path.is_file():
        return {"finish_time": None, "rating": None}
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise SceneFileError(path, f"unreadable json ({err})") from err
    if not isinstance(meta, dict):
        raise SceneFileError(path, "expected a JSON object")

    def as_int(key):
        value = meta.get(key)
        return int(value) if isinstance(value, int | float) and np.isfinite(value) else None

    return {"finish_time": as_int("finish_time"), "rating": as_int("rating")}


def read_color_timestamps(path: Path) -> np.ndarray:
    """timestamps.npy 'color' list -> int64 [n] (ms)."""
    data = load_pickled_npy(path)
    color = data.get("color") if isinstance(data, dict) else None
    if color is None or len(color) == 0:
        raise SceneFileError(path, "no 'color' timestamps")
    try:
        ts = np.asarray(color, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as err:
        raise SceneFileError(path, f"'color' timestamps are not numbers ({err})") from err
    if not np.isfinite(ts).all():
        raise SceneFileError(path, "'color' timestamps contain NaN/inf")
    return ts.astype(np.int64)


@dataclass(frozen=True)
class CameraChoice:
    serial: str
    width: int
    height: int


def probe_video(path: Path) -> tuple[int, int]:
    """(width, height) of an mp4 whose first frame decodes; SceneFileError otherwise."""
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise SceneFileError(path, "no video stream")
            frame = next(container.decode(video=0), None)
    except SceneFileError:
        raise
    except Exception as err:
        raise SceneFileError(path, f"cannot decode ({type(err).__name__}: {err})") from err
    if frame is None:
        raise SceneFileError(path, "no decodable frame")
    return frame.width, frame.height


def external_serials(scene_dir: Path, cfg: RH20TConfig) -> list[str]:
    serials = [p.name[len("cam_") :] for p in scene_dir.glob("cam_*") if p.is_dir()]
    return sorted(s for s in serials if s not in cfg.in_hand_serials)


def usable_cameras(scene_dir: Path, cfg: RH20TConfig) -> tuple[list[CameraChoice], list[str]]:
    """External cameras passing the probe, in ascending serial order, and why the others failed."""
    usable, notes = [], []
    for serial in external_serials(scene_dir, cfg):
        cam = scene_dir / f"cam_{serial}"
        try:
            for name in ("color.mp4", "timestamps.npy"):
                if not (cam / name).is_file():
                    raise SceneFileError(cam / name, "file not found")
            read_color_timestamps(cam / "timestamps.npy")
            width, height = probe_video(cam / "color.mp4")
        except SceneFileError as err:
            notes.append(f"camera {serial} passed over: {err}")
            continue
        usable.append(CameraChoice(serial, width, height))
    if not usable:
        detail = "; ".join(notes) or "no external cam_<serial> folder"
        raise SceneFileError(scene_dir, f"no readable external camera ({detail})", reason="no_readable_camera")
    return usable, notes


def _decode(path: Path, size: tuple[int, int], threaded: bool) -> tuple[list[np.ndarray], str | None]:
    width, height = size
    frames = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            if threaded:
                stream.thread_type = "AUTO"
            for frame in container.decode(stream):
                if (frame.width, frame.height) != (width, height):
                    frame = frame.reformat(width=width, height=height)
                frames.append(frame.to_ndarray(format="rgb24"))
    except Exception as err:  # truncated or corrupt packet: keep what decoded
        return frames, f"{type(err).__name__}: {err}"
    return frames, None


def decode_frames(path: Path, size: tuple[int, int]) -> tuple[np.ndarray, str | None]:
    """Decodable frames of an mp4 as uint8 [n, H, W, 3], scaled to size=(W, H) where it differs,
    and the decode error (None for a clean file). On an error the file is decoded again without
    frame threading, which would otherwise lose the frames in flight, so [0, k) is every frame
    before the damage."""
    frames, error = _decode(path, size, threaded=True)
    if error is not None:
        frames, error = _decode(path, size, threaded=False)
        error = error or "frame-threaded decode failed"
    if not frames:
        return np.zeros((0, size[1], size[0], 3), dtype=np.uint8), error or "no frame"
    return np.stack(frames), error
