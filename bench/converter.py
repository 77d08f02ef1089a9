"""RH20T converter against LeRobot's default writer path: frames/s, video MB and PSNR, side by side.

Two sets of synthetic RH20T scenes (kepler_fixtures.rh20t_synth), each converted in this one process
(after a warm-up conversion, so imports and codec set-up are paid before any timing), one worker:
- short: many short scenes (24 x 50 frames, 320x180): per-scene and per-episode fixed costs dominate;
- camera: camera-like scenes (3 x 200 frames, 640x360): the synthetic render plus a static texture
  and per-frame sensor noise (`camera_like`), the content a real camera's encoder has to carry;
- camera_moving: a second textured corpus of the same size: a finer texture that pans about 1.5 px a
  frame (a camera that moves, so every block changes from frame to frame), plus the same sensor noise.
The reference is the straightforward path (`straightforward`): scene by scene, decode, `add_frame`,
`save_episode` with LeRobot 0.6.1's defaults (a PNG per frame, libsvtav1 crf 30 preset 12 at
`save_episode`), through the converter's own reader, so values are the same. The figure is
`convert()` with its default encoder. `convert(encoder=...)` with the other settings (`baseline`:
LeRobot's default encoder behind the converter's prefetching writer; `av1`) is recorded beside them.
The reference and the default run 2-3 times, interleaved, and each keeps its fastest run (the
machine is shared). Frames/s counts dataset frames over the whole wall time (planning, reading, decoding,
writing); PSNR compares decoded dataset frames with the source frames they came from.

    python -m bench.converter [--quick]
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
from lerobot_kepler.cli_args import ArgumentParser

REFERENCE = "straightforward"
DEFAULT = "fast"
SETS = {  # name: (scenes, frames per scene, (W, H), camera-like texture or None, runs of the reference and the default)
    "short": (24, 50, (320, 180), None, 3),  # short runs are the noisier ones on a shared machine
    "camera": (3, 200, (640, 360), "static", 2),
    "camera_moving": (3, 200, (640, 360), "moving", 2),
}
TARGETS = {"short": 2.0, "camera": 5.0, "camera_moving": 5.0}
TEXTURES = {  # name: ((grain px, grey levels) octaves, pan in px per frame (x, y))
    "static": (((2, 6.0), (8, 8.0), (32, 10.0)), (0.0, 0.0)),
    "moving": (((1, 5.0), (3, 8.0), (12, 10.0)), (1.5, 0.5)),
}
MAX_SIZE_RATIO = 1.5


def camera_like(scene_dir: Path, seed: int, texture: str = "static") -> None:
    """Rewrite each camera's color.mp4 of a synthetic scene as camera-like footage: a texture (Gaussian
    noise octaves, TEXTURES[texture]) over the render, shifted by the texture's pan every frame, and
    independent sensor noise (sigma 3 levels) in every frame. Same frame count and timestamps."""
    import av

    from converters.rh20t.reader import decode_frames
    from kepler_fixtures.rh20t_synth.render import write_mp4

    rng = np.random.default_rng(seed)
    for mp4 in sorted(Path(scene_dir).glob("cam_*/color.mp4")):
        with av.open(str(mp4)) as container:
            stream = container.streams.video[0]
            fps, size = float(stream.average_rate), (stream.width, stream.height)
        frames, _ = decode_frames(mp4, size)
        h, w = frames.shape[1:3]
        octaves, (vx, vy) = TEXTURES[texture]
        pad_h, pad_w = h + int(np.ceil(vy * len(frames))), w + int(np.ceil(vx * len(frames)))  # room to pan
        canvas = np.zeros((pad_h, pad_w, 3))
        for grain, level in octaves:
            coarse = rng.normal(0.0, level, size=(-(-pad_h // grain), -(-pad_w // grain), 3))
            canvas += coarse.repeat(grain, axis=0).repeat(grain, axis=1)[:pad_h, :pad_w]
        noisy = []
        for t, f in enumerate(frames):
            y, x = int(vy * t), int(vx * t)
            noisy.append(np.clip(f + canvas[y:y + h, x:x + w] + rng.normal(0.0, 3.0, size=f.shape), 0, 255).astype(np.uint8))
        write_mp4(mp4, noisy, fps)


def make_scenes(src: Path, scenes: int, frames: int, size: tuple[int, int], camera: str | None) -> None:
    from kepler_fixtures.rh20t_synth import SceneSpec, generate_scene
    from kepler_fixtures.rh20t_synth.scene import EXTERNAL_SERIALS

    # Camera-like sets keep two fixed cameras (texture and noise cost generation time); short sets
    # keep the default cameras, so planning probes as many as a real scene has.
    cameras = EXTERNAL_SERIALS[1][:2] if camera else None
    for k in range(scenes):
        folder = generate_scene(src, SceneSpec(cfg=1, task=1, user=1, scene=k + 1, n_frames=frames,
                                               image_size=size, seed=k, cameras=cameras))
        if camera:
            camera_like(folder, seed=k, texture=camera)


def psnr(root: Path, cameras: list[Path], samples: int = 30) -> float:
    """PSNR of `samples` evenly spread dataset frames against the source frames with their timestamps.
    cameras[e]: the source camera folder of episode e."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from converters.rh20t.reader import decode_frames, read_color_timestamps
    from converters.rh20t.video import psnr_db
    from lerobot_kepler.spec.features import IMAGE, SOURCE_TIMESTAMP_MS

    dataset = LeRobotDataset("local/bench", root=root, video_backend="pyav")
    size = tuple(dataset.meta.features[IMAGE]["shape"][1::-1])
    sources, got, want = {}, [], []
    for i in np.unique(np.linspace(0, len(dataset) - 1, samples).round().astype(int)):
        item = dataset[int(i)]
        cam = cameras[int(item["episode_index"])]
        if cam not in sources:
            sources[cam] = (read_color_timestamps(cam / "timestamps.npy"), decode_frames(cam / "color.mp4", size)[0])
        ticks, frames = sources[cam]
        got.append((item[IMAGE].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
        want.append(frames[int(np.searchsorted(ticks, int(item[SOURCE_TIMESTAMP_MS])))])
    return psnr_db(np.stack(got), np.stack(want))


def straightforward(src: Path, out: Path) -> list[Path]:
    """The reference path: scene by scene, decode, `add_frame`, `save_episode`, LeRobot's default
    encoder, no overlap. Returns each episode's source camera folder."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from converters.rh20t.configs import CONFIGS
    from converters.rh20t.convert import plan_all
    from converters.rh20t.scenes import dataset_size, load_scene
    from converters.rh20t.dataset_shards import episode_frames, task_string
    from lerobot_kepler.spec.features import converted_features

    (cfg, plans), = plan_all(src, None).items()
    size = dataset_size(plans)
    dataset = LeRobotDataset.create(f"local/rh20t_cfg{cfg}", 10, converted_features(size[1], size[0]),
                                    root=out / f"rh20t_cfg{cfg}", robot_type=CONFIGS[cfg].robot_type, video_backend="pyav")
    cameras = []
    for plan in plans:
        scene = load_scene(plan, size)
        for episode in scene.episodes:
            for frame in episode_frames(episode, scene.frames, task_string(plan)):
                dataset.add_frame(frame)
            dataset.save_episode()
            cameras.append(Path(plan.path) / f"cam_{scene.camera}")
    dataset.finalize()
    return cameras


def timed_convert(src: Path, out: Path, encoder: str) -> dict:
    """One timed conversion of `src` (encoder: a `--encoder` setting, or REFERENCE) and its figures."""
    import pandas as pd

    from converters.rh20t.convert import convert

    start = time.perf_counter()
    if encoder == REFERENCE:
        cameras = straightforward(src, out)
    else:
        convert(src, out, encoder=encoder)
    seconds = time.perf_counter() - start
    root = out / "rh20t_cfg1"
    if encoder != REFERENCE:
        sidecar = pd.read_parquet(root / "meta/rh20t_episodes.parquet")
        cameras = [next(src.rglob(r.scene_folder)) / f"cam_{r.camera_serial}" for r in sidecar.itertuples()]
    frames = json.loads((root / "meta/info.json").read_text())["total_frames"]
    return {"encoder": encoder, "seconds": round(seconds, 3), "frames": frames,
            "frames_per_s": round(frames / seconds, 1),
            "video_mb": round(sum(p.stat().st_size for p in (root / "videos").rglob("*.mp4")) / 1e6, 3),
            "psnr_db": round(psnr(root, cameras), 2)}


def run_set(tmp: Path, name: str, scenes: int, frames: int, size: tuple[int, int], camera: str | None,
            repeats: int) -> dict:
    from converters.rh20t.video import ENCODERS

    src = tmp / name / "src"
    started = time.perf_counter()
    make_scenes(src, scenes, frames, size, camera)
    generated = time.perf_counter() - started
    runs: dict[str, list[dict]] = {}
    order = [REFERENCE, DEFAULT] * repeats  # interleaved: a load spike hits both
    order += [e for e in ENCODERS if e != DEFAULT and (camera or e == "baseline")]
    for i, encoder in enumerate(order):
        runs.setdefault(encoder, []).append(timed_convert(src, tmp / name / f"out{i}", encoder))
    best = {e: min(r, key=lambda x: x["seconds"]) for e, r in runs.items()}
    ref, fig = best[REFERENCE], best[DEFAULT]
    assert ref["frames"] == fig["frames"] > 0
    return {
        "scenes": scenes, "frames_per_scene": frames, "image_size": list(size), "camera_like": camera,
        "frames": fig["frames"], "generate_s": round(generated, 1),
        "reference": ref, "converter": fig,
        "others": {e: r for e, r in best.items() if e not in (REFERENCE, DEFAULT)},
        "all_seconds": {e: [r["seconds"] for r in rs] for e, rs in runs.items()},
        "speedup": round(ref["seconds"] / fig["seconds"], 2),
        "size_ratio": round(fig["video_mb"] / ref["video_mb"], 3),
        "psnr_gain_db": round(fig["psnr_db"] - ref["psnr_db"], 2),
        "target_speedup": TARGETS[name],
    }


def figure_row(name: str, r: dict) -> dict:
    """The set's summary row: the converter's frames/s, MB and PSNR beside the reference's."""
    what = (f"{r['scenes']} x {r['frames_per_scene']} frames, {r['image_size'][0]}x{r['image_size'][1]}"
            f"{', camera-like (' + r['camera_like'] + ' texture)' if r['camera_like'] else ''}: converter vs straightforward LeRobot default path")

    def cells(x: dict) -> str:
        return f"{x['frames_per_s']} frames/s, {x['video_mb']} MB, {x['psnr_db']} dB"

    return {"what": what, "figure": cells(r["converter"]), "reference": cells(r["reference"]),
            "ratio": f"{r['speedup']}x speed, {r['size_ratio']}x size, {r['psnr_gain_db']:+} dB"}


def run(quick: bool = False) -> dict:
    from converters.rh20t.video import ENCODER_SETTINGS, quiet_ffmpeg

    quiet_ffmpeg()
    sets = {k: (max(2, v[0] // 4), max(20, v[1] // 4), v[2], v[3], 1) for k, v in SETS.items()} if quick else SETS
    with tempfile.TemporaryDirectory(prefix="bench_rh20t_") as tmp:
        tmp = Path(tmp)
        make_scenes(tmp / "warm/src", 1, 20, (320, 180), "static")
        for encoder in (REFERENCE, DEFAULT):  # imports, codec initialisation
            timed_convert(tmp / "warm/src", tmp / "warm" / encoder, encoder)
        result = {name: run_set(tmp, name, *spec) for name, spec in sets.items()}
    result["encoders"] = ENCODER_SETTINGS
    result["reference"] = ("straightforward: scene by scene decode, add_frame, save_episode, LeRobot 0.6.1 defaults "
                           "(PNG frames, libsvtav1 preset 12 crf 30 g 2 at save_episode), no overlap, one process")
    result["max_size_ratio"] = MAX_SIZE_RATIO
    result["figures"] = [figure_row(name, result[name]) for name in sets]
    result["targets_met"] = {f"{name}_speedup": result[name]["speedup"] >= TARGETS[name] for name in sets}
    for name in (n for n in sets if SETS[n][3]):  # camera-like content: at most 1.5x the size, no lower PSNR
        result["targets_met"][f"{name}_size"] = result[name]["size_ratio"] <= MAX_SIZE_RATIO
        result["targets_met"][f"{name}_psnr"] = result[name]["psnr_gain_db"] >= 0
    return result


def main() -> None:
    parser = ArgumentParser(prog="python -m bench.converter", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="a quarter of the scenes and frames (smoke run)")
    print(json.dumps(run(parser.parse_args().quick), indent=1))


if __name__ == "__main__":
    main()
