"""Pictures and videos of synthetic RH20T scenes: a pinhole camera looking at a stick-figure arm.

The picture is a function of the state: the projected links move with the joints, the two gripper
fingers open with the gripper width, and the table lights up red around the TCP in proportion to
the contact force. Each camera has its own pose, so external cameras see different projections and
the in-hand camera, riding on the tool, sees the fingers and the moving table texture.
Camera convention is OpenCV's (x right, y down, z forward); extrinsics map base -> camera points.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

CALIB_SIZE = (1280, 720)  # RH20T intrinsics are calibrated at this (W, H)
LINK_RADIUS_M = 0.025
FINGER_RADIUS_M = 0.012
FINGER_LENGTH_M = 0.07
# Fixed cameras see the gripper this much larger than life, so its opening reads at 128x96 pixels.
FIXED_CAMERA_GRIPPER_SCALE = 2.0
NEAR_M = 0.03
CHECKER_M = 0.15
_LINK_COLORS = np.array(
    [[60, 90, 200], [40, 160, 220], [60, 200, 120], [200, 200, 60], [230, 140, 40], [200, 70, 160], [140, 80, 220]],
    dtype=np.float64,
)
_HUMAN_COLOR = np.array([225, 170, 140], dtype=np.float64)
_FINGER_COLOR = np.array([250, 250, 250], dtype=np.float64)
_CONTACT_COLOR = np.array([255, 30, 30], dtype=np.float64)
# One tool-to-camera transform for every in-hand camera: beside and behind the TCP, tilted 35 degrees
# towards the tool axis so both fingers stay in view.
_TILT = np.deg2rad(35.0)
TOOL_TO_IN_HAND = np.array(
    [[1, 0, 0, 0.0], [0, np.cos(_TILT), np.sin(_TILT), -0.07], [0, -np.sin(_TILT), np.cos(_TILT), -0.03], [0, 0, 0, 1]],
    dtype=np.float64,
)


@dataclass(frozen=True)
class Camera:
    serial: str
    intrinsics: np.ndarray  # [3, 4] at CALIB_SIZE, as calib/<ts>/intrinsics.npy stores it
    extrinsics: np.ndarray  # [4, 4] base -> camera; for an in-hand camera the calibration-time pose
    in_hand: bool

    def scaled_intrinsics(self, size: tuple[int, int]) -> np.ndarray:
        """The [3, 3] pinhole matrix for frames of size (W, H)."""
        k = self.intrinsics[:, :3].copy()
        k[0] *= size[0] / CALIB_SIZE[0]
        k[1] *= size[1] / CALIB_SIZE[1]
        return k


def intrinsics_matrix(rng: np.random.Generator) -> np.ndarray:
    f = rng.uniform(880.0, 930.0)
    return np.array([[f, 0, 640 + rng.uniform(-8, 8), 0], [0, f, 360 + rng.uniform(-6, 6), 0], [0, 0, 1, 0]])


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Extrinsics [4, 4] (base -> camera) of a camera at `position` looking at `target`, world z up."""
    forward = target - position
    forward = forward / np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rot = np.stack([right, down, forward])
    ext = np.eye(4)
    ext[:3, :3] = rot
    ext[:3, 3] = -rot @ position
    return ext


def external_camera_pose(index: int, rng: np.random.Generator) -> np.ndarray:
    """Extrinsics of the index-th fixed camera: oblique front-left, left, right, front, overhead, oblique front-right."""
    stations = [(1.2, 0.8, 1.0), (0.5, 1.1, 0.7), (0.5, -1.1, 0.7), (1.5, 0.0, 0.6), (0.6, 0.05, 1.6), (1.2, -0.8, 1.0)]
    position = np.asarray(stations[index % len(stations)]) + rng.uniform(-0.1, 0.1, 3)
    target = np.array([0.5, 0.0, 0.4]) + rng.uniform(-0.05, 0.05, 3)
    return look_at(position, target)


def in_hand_view(tcp_pose: np.ndarray) -> np.ndarray:
    """Base -> camera transform [4, 4] of an in-hand camera when the TCP is at `tcp_pose` [4, 4]."""
    return np.linalg.inv(tcp_pose @ TOOL_TO_IN_HAND)


def _pixel_rays(k: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ np.linalg.inv(k).T  # [H, W, 3] camera-frame directions with z = 1


@dataclass(frozen=True)
class Backdrop:
    """What a camera sees without the arm: the checkered table and the wall behind it.

    Fixed cameras compute it once per scene; only the in-hand camera needs one per frame.
    """

    image: np.ndarray  # [H, W, 3] float
    table_xy: np.ndarray  # [H, W, 2] base-frame table point seen by each pixel
    on_table: np.ndarray  # [H, W] bool

    @classmethod
    def compute(cls, k: np.ndarray, view: np.ndarray, size: tuple[int, int], table_z: float) -> Backdrop:
        rays = _pixel_rays(k, size) @ view[:3, :3]  # camera -> base rotation is view's transpose
        origin = -view[:3, :3].T @ view[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (table_z - origin[2]) / rays[..., 2]
        on_table = np.isfinite(s) & (s > 0)
        hit = origin[:2] + np.where(on_table, s, 0.0)[..., None] * rays[..., :2]
        checker = (np.floor(hit[..., 0] / CHECKER_M) + np.floor(hit[..., 1] / CHECKER_M)) % 2
        table = np.where(checker[..., None] > 0, [150.0, 110.0, 70.0], [190.0, 150.0, 100.0])
        wall_tone = 90 + 60 * np.clip(rays[..., 2] / np.linalg.norm(rays, axis=-1), -1, 1)[..., None]
        image = np.where(on_table[..., None], table, wall_tone * np.array([0.8, 0.85, 1.0]))
        return cls(image=image, table_xy=hit, on_table=on_table)

    def with_contact(self, tcp: np.ndarray, force_n: float) -> np.ndarray:
        """A copy of the backdrop with a red disc around the TCP that grows with the contact force."""
        img = self.image.copy()
        if force_n > 0.5:
            radius = 0.05 + 0.002 * min(force_n, 100.0)
            near = self.on_table & (np.linalg.norm(self.table_xy - tcp[:2], axis=-1) < radius)
            strength = min(1.0, 0.4 + force_n / 50.0)
            img[near] = (1 - strength) * img[near] + strength * _CONTACT_COLOR
        return img


def _draw_segment(img, k, a_cam, b_cam, radius_m, color):
    """Draw a 3-D segment (camera frame) as a thick anti-aliased 2-D stroke, clipped at the near plane."""
    if a_cam[2] < NEAR_M and b_cam[2] < NEAR_M:
        return
    if a_cam[2] < NEAR_M or b_cam[2] < NEAR_M:
        front, back = (a_cam, b_cam) if a_cam[2] >= NEAR_M else (b_cam, a_cam)
        s = (front[2] - NEAR_M) / (front[2] - back[2])
        a_cam, b_cam = front, front + s * (back - front)
    pa, pb = (k @ a_cam)[:2] / a_cam[2], (k @ b_cam)[:2] / b_cam[2]
    r_px = max(0.8, k[0, 0] * radius_m / (0.5 * (a_cam[2] + b_cam[2])))
    h, w = img.shape[:2]
    lo = np.floor(np.minimum(pa, pb) - r_px - 1).astype(int)
    hi = np.ceil(np.maximum(pa, pb) + r_px + 1).astype(int)
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    if x0 >= x1 or y0 >= y1:
        return
    du = (np.arange(x0, x1) + 0.5 - pa[0])[None, :]  # pixel offsets from the stroke start, broadcast to the box
    dv = (np.arange(y0, y1) + 0.5 - pa[1])[:, None]
    d = pb - pa
    t = np.clip((du * d[0] + dv * d[1]) / max(d @ d, 1e-9), 0.0, 1.0)
    dist = np.sqrt((du - t * d[0]) ** 2 + (dv - t * d[1]) ** 2)
    alpha = np.clip(r_px + 0.5 - dist, 0.0, 1.0)[..., None]
    patch = img[y0:y1, x0:x1]
    img[y0:y1, x0:x1] = (1 - alpha) * patch + alpha * color


def render_frame(
    camera_k: np.ndarray,
    view: np.ndarray,
    points: np.ndarray,
    tcp_rot: np.ndarray,
    gripper_mm: float,
    table_z: float,
    force_n: float,
    size: tuple[int, int],
    human: bool = False,
    backdrop: Backdrop | None = None,
    gripper_scale: float = 1.0,
) -> np.ndarray:
    """One RGB frame [H, W, 3] uint8 of the arm state.

    camera_k [3, 3] pinhole for `size` (W, H); view [4, 4] base -> camera; points [dof + 1, 3] joint
    positions from forward kinematics (base frame); tcp_rot [3, 3]; gripper_mm the opening (0..110);
    force_n the contact normal force (N), shown as a red disc on the table (not for human scenes);
    backdrop: a precomputed `Backdrop.compute(camera_k, view, size, table_z)` for a fixed camera;
    gripper_scale: drawn size of the fingers and their opening relative to life.
    """
    tcp = points[-1]
    backdrop = backdrop or Backdrop.compute(camera_k, view, size, table_z)
    img = backdrop.with_contact(tcp, 0.0 if human else force_n)
    half = 0.5e-3 * gripper_scale * gripper_mm * tcp_rot[:, 0]
    along = gripper_scale * FINGER_LENGTH_M * tcp_rot[:, 2]
    segments = [
        (points[i], points[i + 1], LINK_RADIUS_M, _HUMAN_COLOR if human else _LINK_COLORS[i % 7])
        for i in range(len(points) - 1)
    ]
    finger = gripper_scale * FINGER_RADIUS_M
    segments += [
        (tcp - half, tcp + half, finger, _FINGER_COLOR),
        (tcp - half, tcp - half + along, finger, _FINGER_COLOR),
        (tcp + half, tcp + half + along, finger, _FINGER_COLOR),
    ]
    cams = [(np.stack([a, b]) @ view[:3, :3].T + view[:3, 3], r, c) for a, b, r, c in segments]
    # Painter's algorithm: far strokes first so nearer links cover them.
    for ends, radius, color in sorted(cams, key=lambda item: -item[0][:, 2].mean()):
        _draw_segment(img, camera_k, ends[0], ends[1], radius, color)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def video_codec() -> str:
    for name in ("libx264", "libopenh264", "mpeg4"):
        if name in av.codecs_available:
            return name
    raise RuntimeError("PyAV offers no H.264 or MPEG-4 encoder (checked libx264, libopenh264, mpeg4)")


def write_mp4(path: Path, frames: list[np.ndarray], fps: float, crf: int = 18) -> None:
    """Encode RGB frames [H, W, 3] uint8 as yuv420p video, one frame per camera tick.

    The index (moov atom) goes first, so a file cut short still decodes up to the cut.
    """
    height, width = frames[0].shape[:2]
    codec = video_codec()
    with av.open(str(path), "w", options={"movflags": "faststart"}) as container:
        stream = container.add_stream(codec, rate=Fraction(round(fps * 1000), 1000))
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        if codec == "libx264":
            stream.options = {"crf": str(crf), "preset": "veryfast"}
        stream.codec_context.thread_count = 1  # single-threaded encoding keeps files byte-identical
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def truncate_mp4(path: Path) -> None:
    """Cut a video file in the middle of its middle packet, as an interrupted copy would.

    The frames before the cut still decode; decoding then fails with an FFmpeg error.
    """
    with av.open(str(path)) as container:
        packets = [(p.pos, p.size) for p in container.demux(video=0) if p.size]
    pos, size = packets[len(packets) // 2]
    path.write_bytes(path.read_bytes()[: pos + size // 2])
