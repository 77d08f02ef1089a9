"""RH20T converter against LeRobot's default writer path: frames/s, video MB and PSNR, side by side.

Four sets of synthetic RH20T scenes (kepler_fixtures.rh20t_synth; CORPORA holds each one's generation
parameters, which the result records), each converted in this one process (after a warm-up
conversion, so imports and codec set-up are paid before any timing), one worker:
- short: many short scenes (24 x 50 frames, 320x180): per-scene and per-episode fixed costs dominate;
- camera: camera-like scenes (3 x 200 frames, 640x360): the synthetic render plus a static texture
  and per-frame sensor noise (`camera_like`), the content a real camera's encoder has to carry;
- camera_moving: a finer texture that pans about 1.5 px a frame (a camera that moves, so every block
  changes from frame to frame), plus the same sensor noise;
- camera_varied: content the others do not hold, to check that the video settings were not fitted to
  them: its own seed, a coarser and stronger texture drifting the other way, twice the sensor noise,
  and 150-250 frames a scene.
The reference is the straightforward path (`straightforward`): scene by scene, decode, `add_frame`,
`save_episode` with LeRobot 0.6.1's defaults (a PNG per frame, libsvtav1 crf 30 preset 12 at
`save_episode`), through the converter's own reader, so values are the same. The figure is
`convert()` with its default encoder. `convert(encoder=...)` with the other settings (`baseline`:
LeRobot's default encoder behind the converter's prefetching writer; `av1`) is recorded beside them.
The reference and the default run 2-3 times, interleaved, and each keeps its fastest run (the
machine is shared). Frames/s counts dataset frames over the whole wall time (planning, reading, decoding,
writing); PSNR compares decoded dataset frames with the source frames they came from. A last conversion
of the short set runs under cProfile (`profile`: its cost centres' seconds and fractions of the wall
time). The result records the CPU (lscpu's model name and avx512* / amx* flags, and its kind: the goals
depend on it, SVT-AV1 having AVX-512 kernels x264 lacks) and the load average before and after.

    python -m bench.converter [--quick] [--out PATH]   # full run: writes bench/results/converter.json
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from lerobot_kepler.cli_args import ArgumentParser

REFERENCE = "straightforward"
DEFAULT = "fast"
# name: how the corpus is generated. scenes; frames: per scene (an int, or [lo, hi] drawn per scene from `seed`);
# size (W, H); texture: None (the synthetic render as is) or the camera-like overlay: Gaussian octaves
# [[grain px, grey levels], ...] panned `pan` px per frame (x, y), plus per-frame sensor noise of sigma `noise`
# grey levels; seed: of the scenes and their overlay; runs: of the reference and of the default; others: False
# skips the other encoder settings' runs (the bench's time stays under a quarter of an hour)
CORPORA = {
    "short": {"scenes": 24, "frames": 50, "size": (320, 180), "texture": None, "seed": 0,
              "runs": 3},  # short runs are the noisier ones on a shared machine
    "camera": {"scenes": 3, "frames": 200, "size": (640, 360), "seed": 0, "runs": 2,
               "texture": {"octaves": [[2, 6.0], [8, 8.0], [32, 10.0]], "pan": [0.0, 0.0], "noise": 3.0}},
    "camera_moving": {"scenes": 3, "frames": 200, "size": (640, 360), "seed": 0, "runs": 2,
                      "texture": {"octaves": [[1, 5.0], [3, 8.0], [12, 10.0]], "pan": [1.5, 0.5], "noise": 3.0}},
    # content the other three do not hold: its own seed, a coarser and stronger texture drifting slowly the
    # other way, twice the sensor noise, and scene lengths that vary (as RH20T's do)
    "camera_varied": {"scenes": 4, "frames": [150, 250], "size": (640, 360), "seed": 1009, "runs": 2, "others": False,
                      "texture": {"octaves": [[3, 9.0], [12, 12.0], [48, 14.0]], "pan": [-0.6, 0.3], "noise": 6.0}},
}
TARGETS = {"short": 2.0, "camera": 5.0, "camera_moving": 5.0, "camera_varied": 5.0}
MAX_SIZE_RATIO = 1.5


def scene_lengths(corpus: dict) -> list[int]:
    """Frames of each scene of a corpus: `frames`, or drawn uniformly from [lo, hi] with the corpus's seed."""
    frames = corpus["frames"]
    if isinstance(frames, int):
        return [frames] * corpus["scenes"]
    return np.random.default_rng(corpus["seed"]).integers(frames[0], frames[1] + 1, corpus["scenes"]).tolist()


def camera_like(scene_dir: Path, seed: int, texture: dict) -> None:
    """Rewrite each camera's color.mp4 of a synthetic scene as camera-like footage: a texture (Gaussian
    noise octaves) over the render, shifted by the texture's pan every frame, and independent sensor
    noise (sigma `noise` levels) in every frame. Same frame count and timestamps."""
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
        vx, vy = texture["pan"]
        pad_h, pad_w = h + int(np.ceil(abs(vy) * len(frames))), w + int(np.ceil(abs(vx) * len(frames)))  # room to pan
        canvas = np.zeros((pad_h, pad_w, 3))
        for grain, level in texture["octaves"]:
            coarse = rng.normal(0.0, level, size=(-(-pad_h // grain), -(-pad_w // grain), 3))
            canvas += coarse.repeat(grain, axis=0).repeat(grain, axis=1)[:pad_h, :pad_w]
        noisy = []
        for t, f in enumerate(frames):
            y = int(vy * t) % (pad_h - h + 1)  # a negative pan starts from the far edge
            x = int(vx * t) % (pad_w - w + 1)
            noise = rng.normal(0.0, texture["noise"], size=f.shape)
            noisy.append(np.clip(f + canvas[y:y + h, x:x + w] + noise, 0, 255).astype(np.uint8))
        write_mp4(mp4, noisy, fps)


def make_scenes(src: Path, corpus: dict) -> None:
    from kepler_fixtures.rh20t_synth import SceneSpec, generate_scene
    from kepler_fixtures.rh20t_synth.scene import EXTERNAL_SERIALS

    # Camera-like sets keep two fixed cameras (texture and noise cost generation time); short sets
    # keep the default cameras, so planning probes as many as a real scene has.
    texture = corpus["texture"]
    cameras = EXTERNAL_SERIALS[1][:2] if texture else None
    for k, frames in enumerate(scene_lengths(corpus)):
        seed = corpus["seed"] + k
        folder = generate_scene(src, SceneSpec(cfg=1, task=1, user=1, scene=k + 1, n_frames=frames,
                                               image_size=tuple(corpus["size"]), seed=seed, cameras=cameras))
        if texture:
            camera_like(folder, seed=seed, texture=texture)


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
    """One timed conversion of `src` (encoder: a setting of converters.rh20t.video.ENCODERS, or REFERENCE) and its figures
    (the converter's: with each scene's video CRF where its setting chooses one)."""
    import pandas as pd

    from converters.rh20t.convert import convert

    start = time.perf_counter()
    report = None
    if encoder == REFERENCE:
        cameras = straightforward(src, out)
    else:
        report = convert(src, out, encoder=encoder)
    seconds = time.perf_counter() - start
    root = out / "rh20t_cfg1"
    if encoder != REFERENCE:
        sidecar = pd.read_parquet(root / "meta/rh20t_episodes.parquet")
        cameras = [next(src.rglob(r.scene_folder)) / f"cam_{r.camera_serial}" for r in sidecar.itertuples()]
    frames = json.loads((root / "meta/info.json").read_text())["total_frames"]
    result = {"encoder": encoder, "seconds": round(seconds, 3), "frames": frames,
              "frames_per_s": round(frames / seconds, 1),
              "video_mb": round(sum(p.stat().st_size for p in (root / "videos").rglob("*.mp4")) / 1e6, 3),
              "psnr_db": round(psnr(root, cameras), 2)}
    crfs = [s["video_crf"] for s in (report or {}).get("scenes", []) if "video_crf" in s]
    if crfs:
        result["video_crf"] = crfs
    return result


def run_set(tmp: Path, name: str, corpus: dict) -> dict:
    from converters.rh20t.video import ENCODERS

    src = tmp / name / "src"
    started = time.perf_counter()
    make_scenes(src, corpus)
    generated = time.perf_counter() - started
    runs: dict[str, list[dict]] = {}
    order = [REFERENCE, DEFAULT] * corpus["runs"]  # interleaved: a load spike hits both
    order += [e for e in ENCODERS if e != DEFAULT and (corpus["texture"] or e == "baseline") and corpus.get("others", True)]
    for i, encoder in enumerate(order):
        runs.setdefault(encoder, []).append(timed_convert(src, tmp / name / f"out{i}", encoder))
    best = {e: min(r, key=lambda x: x["seconds"]) for e, r in runs.items()}
    ref, fig = best[REFERENCE], best[DEFAULT]
    assert ref["frames"] == fig["frames"] > 0
    lengths = scene_lengths(corpus)
    return {
        "scenes": corpus["scenes"], "frames_per_scene": corpus["frames"], "image_size": list(corpus["size"]),
        "camera_like": corpus["texture"], "generation": {**corpus, "size": list(corpus["size"]), "scene_frames": lengths},
        "frames": fig["frames"], "generate_s": round(generated, 1),
        "reference": ref, "converter": fig,
        "others": {e: r for e, r in best.items() if e not in (REFERENCE, DEFAULT)},
        "all_seconds": {e: [r["seconds"] for r in rs] for e, rs in runs.items()},
        "speedup": round(ref["seconds"] / fig["seconds"], 2),
        "size_ratio": round(fig["video_mb"] / ref["video_mb"], 3),
        "psnr_gain_db": round(fig["psnr_db"] - ref["psnr_db"], 2),
        "target_speedup": TARGETS[name],
    }


# The short path's cost centres, by the function that holds them (cProfile's cumulative seconds: a function's
# time with its callees; the encoder and prefetch threads run beside the main one, so fractions may sum past 1)
PROFILE_STAGES = {
    "write_shard: the whole shard (main thread)": ("dataset_shards.py", "write_shard"),
    "load + CRF probe of each scene (prefetch thread)": ("dataset_shards.py", "_load_or_skip"),
    "CRF probe of each scene (prefetch thread)": ("video.py", "scene_crf"),
    "add_frame: episode buffer, frames to the encoder queue": ("lerobot_dataset.py", "add_frame"),
    "save_episode (per episode)": ("dataset_writer.py", "save_episode"),
    "  per-episode statistics of the non-video features": ("compute_stats.py", "compute_episode_stats"),
    "  parquet rows: datasets.Dataset.from_dict (per-episode fingerprint)": ("arrow_dataset.py", "from_dict"),
    "  parquet write (one ParquetWriter per data file)": ("core.py", "write_table"),
    "  wait for the episode's video and image statistics": ("video_utils.py", "finish_episode"),
    "  episode metadata and stats writes": ("dataset_metadata.py", "save_episode"),
    "encoder thread: x264 encode + image statistics (per episode)": ("streaming.py", "run"),
    "  statistics (get_feature_stats: the images' in the encoder thread, the rest's in save_episode)": (
        "compute_stats.py", "get_feature_stats"),
    "  PyAV encode": ("~", "<method 'encode' of 'av.video.stream.VideoStream' objects>"),
    "  container opens (encoders, probes, the remux's)": ("~", "<av.container.core.open>"),
    "shard finalize: the queued video joins and LeRobot's finalize (once per shard)": ("streaming.py", "finalize"),
    "  video joins (one re-mux per file)": ("video_utils.py", "concatenate_video_files"),
    "merge of the shards and the conversion record (once per configuration)": ("convert.py", "finish_config"),
}


def profile_convert(src: Path, out: Path, top: int = 12) -> dict:
    """`convert` of `src` (default setting) under cProfile: each PROFILE_STAGES stage's cumulative seconds and
    fraction of the wall time, and the `top` functions by own time."""
    import cProfile
    import pstats

    from converters.rh20t.convert import convert

    profiler = cProfile.Profile()
    started = time.perf_counter()
    profiler.enable()
    convert(src, out, encoder=DEFAULT)
    profiler.disable()
    wall = time.perf_counter() - started
    stats = pstats.Stats(profiler).stats  # {(file, line, function): (calls, primitive calls, own s, cumulative s, callers)}

    def cumulative(file: str, function: str) -> tuple[int, float]:
        rows = [v for (f, _, fn), v in stats.items() if fn == function and (file == "~" or f.endswith(file))]
        return sum(r[0] for r in rows), max((r[3] for r in rows), default=0.0)  # recursion: the outermost

    stages = []
    for what, (file, function) in PROFILE_STAGES.items():
        calls, seconds = cumulative(file, function)
        stages.append({"what": what, "function": function, "calls": calls, "seconds": round(seconds, 3),
                       "fraction": round(seconds / wall, 3)})
    own = sorted(stats.items(), key=lambda kv: -kv[1][2])[:top]
    return {"wall_s": round(wall, 3), "stages": stages,
            "top_own_time": [{"function": f"{Path(f).name}:{fn}", "calls": v[0], "seconds": round(v[2], 3),
                              "fraction": round(v[2] / wall, 3)} for (f, _, fn), v in own]}


def cpu() -> dict:
    """lscpu's model name and the avx512* / amx* flags, and the kind of CPU the goals are reported per."""
    import subprocess

    out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    fields = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
    flags = sorted(f for f in fields.get("Flags", "").split() if f.startswith(("avx512", "amx")))
    return {"model": fields.get("Model name", "").strip() or "not reported by lscpu", "flags": flags,
            "kind": cpu_kind(flags)}


CPU_KINDS = ("AMX", "AVX-512 BF16", "AVX2")  # the benchmarks page has a row for each


def cpu_kind(flags: list[str]) -> str:
    """AMX (amx_* flags), AVX-512 BF16 (avx512_bf16 without AMX), AVX-512 (other AVX-512) or AVX2."""
    if any(f.startswith("amx") for f in flags):
        return "AMX"
    if "avx512_bf16" in flags:
        return "AVX-512 BF16"
    return "AVX-512" if any(f.startswith("avx512") for f in flags) else "AVX2"


def figure_row(name: str, r: dict) -> dict:
    """The set's summary row: the converter's frames/s, MB and PSNR beside the reference's."""
    frames = r["frames_per_scene"]
    frames = f"{frames[0]}-{frames[1]}" if isinstance(frames, list) else frames
    texture = r["camera_like"]
    what = (f"{r['scenes']} x {frames} frames, {r['image_size'][0]}x{r['image_size'][1]}"
            + (f", camera-like ({name}: texture pan {texture['pan'][0]}, {texture['pan'][1]} px a frame, sensor noise "
               f"sigma {texture['noise']})" if texture else "")
            + ": converter vs straightforward LeRobot default path")

    def cells(x: dict) -> str:
        return f"{x['frames_per_s']} frames/s, {x['video_mb']} MB, {x['psnr_db']} dB"

    return {"what": what, "figure": cells(r["converter"]), "reference": cells(r["reference"]),
            "ratio": f"{r['speedup']}x speed, {r['size_ratio']}x size, {r['psnr_gain_db']:+} dB"}


def run(quick: bool = False) -> dict:
    from converters.rh20t.video import ENCODER_SETTINGS, quiet_ffmpeg

    quiet_ffmpeg()
    corpora = CORPORA
    if quick:  # a quarter of the scenes and frames, one run each, no other settings
        corpora = {k: {**c, "scenes": max(2, c["scenes"] // 4), "runs": 1, "others": False,
                       "frames": max(20, c["frames"] // 4) if isinstance(c["frames"], int) else [max(20, f // 4) for f in c["frames"]]}
                   for k, c in CORPORA.items()}
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_rh20t_") as tmp:
        tmp = Path(tmp)
        make_scenes(tmp / "warm/src", {"scenes": 1, "frames": 20, "size": (320, 180), "seed": 0,
                                       "texture": CORPORA["camera"]["texture"]})
        for encoder in (REFERENCE, DEFAULT):  # imports, codec initialisation
            timed_convert(tmp / "warm/src", tmp / "warm" / encoder, encoder)
        result = {name: run_set(tmp, name, corpus) for name, corpus in corpora.items()}
        result["profile"] = {"corpus": "short", **profile_convert(tmp / "short/src", tmp / "short/profiled")}
    result["encoders"] = ENCODER_SETTINGS
    result["reference"] = ("straightforward: scene by scene decode, add_frame, save_episode, LeRobot 0.6.1 defaults "
                           "(PNG frames, libsvtav1 preset 12 crf 30 g 2 at save_episode), no overlap, one process")
    result["max_size_ratio"] = MAX_SIZE_RATIO
    result["figures"] = [figure_row(name, result[name]) for name in corpora]
    result["targets_met"] = {f"{name}_speedup": result[name]["speedup"] >= TARGETS[name] for name in corpora}
    for name in (n for n in corpora if corpora[n]["texture"]):  # camera-like content: at most 1.5x the size, no lower PSNR
        result["targets_met"][f"{name}_size"] = result[name]["size_ratio"] <= MAX_SIZE_RATIO
        result["targets_met"][f"{name}_psnr"] = result[name]["psnr_gain_db"] >= 0
    result["cpu"] = cpu()
    result["loadavg"] = {"start": [round(x, 2) for x in load_start], "end": [round(x, 2) for x in os.getloadavg()]}
    result["quick"] = quick
    return result


def main() -> None:
    parser = ArgumentParser(prog="python -m bench.converter", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="a quarter of the scenes and frames, one run each (smoke run)")
    parser.add_argument("--out", type=Path, help="where to write the result (default: bench/results/converter.json, "
                        "none for --quick)")
    args = parser.parse_args()
    out = args.out or (None if args.quick else Path(__file__).parent / "results/converter.json")
    from bench.run import machine

    described, started = machine(), time.time()  # before the conversions load the cores, as bench/run.py does
    result = {**run(args.quick), "machine": described, "wall_s": round(time.time() - started, 1)}
    if out:
        out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
