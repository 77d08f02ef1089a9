"""RH20T converter throughput: the fast encoder path vs LeRobot's straightforward path, side by side.

Both runs convert the same synthetic scenes with the real LeRobotDataset writer, one worker:
- baseline: LeRobot 0.6.1 defaults (PNG per frame, libsvtav1 at save_episode);
- fast: streaming encoding (no PNG) with libx264 ultrafast crf 18 (converters/rh20t/video.py).
Frames/s counts dataset frames over the whole `convert` wall time (reading, decoding, writing).
PSNR compares decoded dataset frames with the source frames they came from.

    python -m bench.converter [--scenes 3] [--frames 60] [--size 640x360]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from converters.rh20t.convert import convert
from converters.rh20t.reader import decode_frames, read_color_timestamps
from converters.rh20t.video import psnr_db
from lerobot_kepler.features import IMAGE, SOURCE_TIMESTAMP_MS


def _make_scenes(src: Path, scenes: int, frames: int, size: tuple[int, int]) -> None:
    from converters.rh20t.synth import SceneSpec, generate_scene

    for k in range(scenes):
        generate_scene(src, SceneSpec(cfg=1, task=1, user=1, scene=k + 1, n_frames=frames, image_size=size, seed=k))


def _psnr(src: Path, root: Path, step: int = 7) -> float:
    """PSNR of every `step`-th dataset frame against the source frame with the same timestamp."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("local/bench", root=root, video_backend="pyav")
    sidecar = pd.read_parquet(root / "meta/rh20t_episodes.parquet").set_index("episode_index")
    size = tuple(dataset.meta.features[IMAGE]["shape"][1::-1])
    sources, got, want = {}, [], []
    for i in range(0, len(dataset), step):
        item = dataset[i]
        row = sidecar.loc[int(item["episode_index"])]
        cam = next(src.rglob(row.scene_folder)) / f"cam_{row.camera_serial}"
        if cam not in sources:
            sources[cam] = (read_color_timestamps(cam / "timestamps.npy"), decode_frames(cam / "color.mp4", size)[0])
        ticks, frames = sources[cam]
        k = int(np.searchsorted(ticks, int(item[SOURCE_TIMESTAMP_MS])))
        got.append((item[IMAGE].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
        want.append(frames[k])
    return psnr_db(np.stack(got), np.stack(want))


def _timed_convert(src: Path, out: Path, encoder: str) -> tuple[float, int]:
    start = time.perf_counter()
    report = convert(src, out, encoder=encoder)
    seconds = time.perf_counter() - start
    return seconds, sum(s.get("frames", 0) for s in report["scenes"])


def run(scenes: int = 3, frames: int = 60, size: tuple[int, int] = (640, 360)) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_rh20t_") as tmp:
        tmp = Path(tmp)
        _make_scenes(tmp / "src", scenes, frames, size)
        convert(tmp / "src", tmp / "warmup", configs=[1], encoder="fast")  # imports, codec init
        fast_s, fast_frames = _timed_convert(tmp / "src", tmp / "fast", "fast")
        base_s, base_frames = _timed_convert(tmp / "src", tmp / "baseline", "baseline")
        assert fast_frames == base_frames > 0
        fast_root, base_root = tmp / "fast/rh20t_cfg1", tmp / "baseline/rh20t_cfg1"
        result = {
            "fast_fps": fast_frames / fast_s,
            "baseline_fps": base_frames / base_s,
            "speedup": base_s / fast_s,
            "psnr_db": _psnr(tmp / "src", fast_root),
            "baseline_psnr_db": _psnr(tmp / "src", base_root),
            "frames": fast_frames,
            "scenes": scenes,
            "image_size": list(size),
            "fast_seconds": fast_s,
            "baseline_seconds": base_s,
            "fast_video_mb": sum(p.stat().st_size for p in (fast_root / "videos").rglob("*.mp4")) / 1e6,
            "baseline_video_mb": sum(p.stat().st_size for p in (base_root / "videos").rglob("*.mp4")) / 1e6,
            "fast_encoder": "streaming, libx264 ultrafast crf 18 g 2",
            "baseline_encoder": "LeRobot 0.6.1 default: PNG frames, libsvtav1 preset 12 crf 30 g 2",
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=3)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", default="640x360", help="WxH of the synthetic camera frames")
    args = parser.parse_args()
    w, h = (int(v) for v in args.size.lower().split("x"))
    print(json.dumps(run(args.scenes, args.frames, (w, h)), indent=1))


if __name__ == "__main__":
    main()
