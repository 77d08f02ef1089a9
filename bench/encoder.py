"""Encoder speed at the paper's sizes, each figure beside its reference, side by side in one run.

ViT-B/16 (random init: speed does not depend on the weights) -> 196 x 768 tokens, fuser d=256, M=8, L=2,
8 heads, on real frames decoded from a small converted synthetic corpus (made here, camera-like 320x180).

1. backbone: `FrozenViTBackbone` at default settings (backbone_precision="auto", preprocessing included)
   vs timm's plain fp32 `forward_features` on the same weights and the same preprocessed frames, with the
   relative Frobenius token error of the default against fp32 (worst frame). Also pure bf16 (the whole ViT
   cast), the variant the default improves on in error; the opt-in `backbone_compile=True` (its first
   call's compile time recorded); the default against timm fp32 at kepler-cache / kepler-probe's batch
   of 32; and the same pair on one thread in CPU seconds, a ratio that other processes' load on shared
   cores barely moves. A profile of one batch splits its time by operator kind (what limits it). The opt-in
   int8 backbone (dynamic int8 linears, for CPUs without native bf16) against timm fp32 in img/s, in 1-thread
   CPU seconds and in token error; the default and timm fp32 as fractions of the machine's measured GEMM peak.
2. extraction: frames/s of `iter_frames` + backbone over the converted dataset (decoding overlapped on a
   background thread) vs the backbone alone on already-decoded frames, same batch size (target >= 90%).
3. fuser: its share of the z_v frame time (target <= 3%) and the trainable parameter count.
Timings interleave the variants and keep each one's best repeat (the median is recorded beside it).
"""

from __future__ import annotations

import copy
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bench import hardware

from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.data.datasets import load_dataset
from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.spec.latents import Z_V

BATCH = 8
USER_BATCH = 32  # kepler-cache / kepler-probe --batch-size default
REPEATS = 5
SCENES, FRAMES, SIZE = 2, 48, (320, 180)


def _time(fn, *args) -> float:
    started = time.perf_counter()
    fn(*args)
    return time.perf_counter() - started


def corpus(folder: Path, scenes: int = SCENES, frames: int = FRAMES, size: tuple[int, int] = SIZE) -> Path:
    """A converted synthetic cfg1 corpus (robot scenes only) under `folder`; returns its rh20t_cfg1 dataset."""
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import generate_corpus

    generate_corpus(folder / "src", 0, configs=[1], scenes_per_config=scenes, frames_per_scene=frames,
                    image_size=size, human_per_config=0, progress=False)
    convert(folder / "src", folder / "out", workers=1)
    return folder / "out" / "rh20t_cfg1"


def _rel_error(tokens: torch.Tensor, reference: torch.Tensor) -> float:
    """Worst per-frame relative Frobenius error of [B, N, D] tokens."""
    return float((torch.linalg.matrix_norm(tokens - reference) / torch.linalg.matrix_norm(reference)).max())


def _extraction(root: Path, backbone, batch: int) -> dict:
    """End-to-end frames/s (decode + backbone) vs backbone-only frames/s on the same decoded frames."""
    data = load_dataset(root)
    args = (root, data.video_keys[0], data.episode_index, data.columns["timestamp"])
    decoded = [frames for _, frames in iter_frames(*args, batch_size=batch, fps=data.fps, prefetch=0)]
    frames = sum(len(f) for f in decoded)
    backbone_s, end_to_end_s = [], []
    for _ in range(2):
        backbone_s.append(sum(_time(backbone, torch.from_numpy(f)) for f in decoded))
        end_to_end_s.append(_time(lambda: [backbone(torch.from_numpy(f)) for _, f in iter_frames(*args, batch_size=batch, fps=data.fps)]))
    decode_s = _time(lambda: list(iter_frames(*args, batch_size=batch, fps=data.fps, prefetch=0)))
    backbone_rate, end_to_end_rate = frames / min(backbone_s), frames / min(end_to_end_s)
    return {"frames": frames, "batch": batch, "decode_only_frames_per_s": round(frames / decode_s, 1),
            "backbone_only_frames_per_s": round(backbone_rate, 2), "end_to_end_frames_per_s": round(end_to_end_rate, 2),
            "end_to_end_share_of_backbone_rate": round(end_to_end_rate / backbone_rate, 3), "target_share": 0.9}


# operator kinds of a ViT forward, by profiler event name (first match wins)
KINDS = {"linear": ("addmm", "linear_pointwise", "aten::mm"), "attention": ("scaled_dot_product",), "gelu": ("gelu",),
         "layer_norm": ("layer_norm",), "add": ("aten::add",), "cast/copy": ("copy_",), "patch_conv": ("convolution",),
         "preprocess": ("upsample", "aten::sub", "aten::div")}


def _profile_ms(fn) -> dict:
    """Self CPU ms of one call of `fn` by operator kind (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    split = dict.fromkeys([*KINDS, "other"], 0.0)
    for event in prof.key_averages():
        kind = next((k for k, names in KINDS.items() if any(n in event.key for n in names)), "other")
        split[kind] += event.self_cpu_time_total / 1e3
    return {k: round(v, 1) for k, v in split.items()}


def _interleaved(fns: dict, repeats: int, clock=time.perf_counter) -> dict:
    """name -> seconds of each repeat, the variants run in turn within every repeat."""
    timings = {k: [] for k in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            started = clock()
            fn()
            timings[name].append(clock() - started)
    return timings


def _one_thread_cpu_s(fns: dict, repeats: int) -> dict:
    """Like `_interleaved` on one intra-op thread, timed in this thread's CPU seconds: the ratio other
    processes' load on shared cores barely moves (their time slices are not counted)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _interleaved(fns, repeats, clock=time.thread_time)
    finally:
        torch.set_num_threads(threads)


@torch.no_grad()
def _ratio(a: float, b: float) -> float | None:
    """a / b to 2 places; None where b is 0 (the default runs fp32 where bf16 is not native: its error is 0)."""
    return round(a / b, 2) if b else None


def _fraction(rate: float, flop_per_image: float, peak: dict, precision: str) -> float | None:
    """Throughput as a fraction of this machine's peak in the precision it multiplies in (int8: the rate of
    the backbone's own int8 linear on a square GEMM, `hardware.int8_gops`)."""
    key = {"bf16": "cpu_bf16_gflops", "int8": "cpu_int8_gops"}.get(precision, "cpu_fp32_gflops")
    return hardware.fraction_of_peak(rate, flop_per_image, peak.get(key))


def run(batch: int = BATCH, repeats: int = REPEATS) -> dict:
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        root = corpus(Path(tmp))
        data = load_dataset(root)
        _, frames = next(iter_frames(root, data.video_keys[0], data.episode_index, data.columns["timestamp"],
                                     batch_size=USER_BATCH, fps=data.fps))
        images = torch.from_numpy(frames[:: len(frames) // batch][:batch])
        user_images = torch.from_numpy(frames)

        encoder = KeplerEncoder(KeplerEncoderConfig()).eval()  # default backbone_precision="auto"
        default = encoder.backbone
        fp32 = FrozenViTBackbone(KeplerEncoderConfig(backbone_precision="fp32"))  # same seed: the same weights
        compiled = FrozenViTBackbone(KeplerEncoderConfig(backbone_compile=True))
        int8 = FrozenViTBackbone(KeplerEncoderConfig(backbone_precision="int8"))  # the opt-in path for CPUs without bf16
        timm_fp32 = fp32.vit  # timm's own model; its plain forward_features is the reference
        pure_bf16 = copy.deepcopy(timm_fp32).to(torch.bfloat16)
        pixels, user_pixels = fp32.preprocess(images), fp32.preprocess(user_images)

        def timm_tokens(x=pixels):
            return timm_fp32.forward_features(x)[:, timm_fp32.num_prefix_tokens :]

        def pure_bf16_tokens():
            return pure_bf16.forward_features(pixels.bfloat16())[:, pure_bf16.num_prefix_tokens :].float()

        reference, tokens = timm_tokens(), default(images)
        compile_s = _time(compiled, images)
        error, pure_error = _rel_error(tokens, reference), _rel_error(pure_bf16_tokens(), reference)
        compiled_error = _rel_error(compiled(images), reference)
        int8_tokens = int8(images)
        int8_error = _rel_error(int8_tokens, reference)
        # one activation scale per batch: a frame's int8 tokens alone vs among the batch (why auto skips int8)
        int8_batch_change = _rel_error(int8_tokens, torch.cat([int8(frame[None]) for frame in images]))
        flop_per_image = hardware.forward_flop(timm_tokens) / batch

        def fuser_only(vision_tokens):
            return encoder.encode({"vision_tokens": vision_tokens}, hide=Z_V)

        fuser_only(tokens)
        timings = _interleaved({"timm_fp32": timm_tokens, "default": lambda: default(images), "pure_bf16": pure_bf16_tokens,
                                "compiled": lambda: compiled(images), "int8": lambda: int8(images), "fuser": lambda: fuser_only(tokens),
                                "z_v": lambda: encoder.encode_images(images)}, repeats)
        user = _interleaved({"timm_fp32": lambda: timm_tokens(user_pixels), "default": lambda: default(user_images)}, 2)
        one = _one_thread_cpu_s({"timm_fp32": timm_tokens, "default": lambda: default(images), "int8": lambda: int8(images)}, 3)
        peak = hardware.peaks()
        profile = {"timm_fp32": _profile_ms(timm_tokens), "default": _profile_ms(lambda: default(images))}
        best = {k: min(v) for k, v in timings.items()}
        median = {k: float(np.median(v)) for k, v in timings.items()}
        rate = {k: batch / v for k, v in best.items()}
        extraction = _extraction(root, default, batch)

    speedup = rate["default"] / rate["timm_fp32"]
    user_speedup = min(user["timm_fp32"]) / min(user["default"])
    return {
        "what": "ViT-B/16 backbone at default precision vs timm plain fp32 forward_features; extraction end to end "
                "vs backbone only; fuser share of z_v time. Real frames from a converted synthetic corpus, CPU",
        "batch": batch,
        "precision": default.precision,
        "figures": [
            {"what": f"backbone img/s, default ({default.precision}) vs timm fp32 forward_features",
             "figure": round(rate["default"], 2), "reference": round(rate["timm_fp32"], 2), "ratio": round(speedup, 2)},
            {"what": "backbone token rel. Frobenius error vs fp32 (worst frame; pure bf16 in reference column)",
             "figure": round(error, 5), "reference": round(pure_error, 5), "ratio": _ratio(error, pure_error)},
            {"what": "backbone img per CPU-s on 1 thread (load-robust), default vs timm fp32 forward_features",
             "figure": round(batch / min(one["default"]), 2), "reference": round(batch / min(one["timm_fp32"]), 2),
             "ratio": round(min(one["timm_fp32"]) / min(one["default"]), 2)},
            {"what": "backbone img/s, opt-in backbone_precision=int8 vs timm fp32 forward_features",
             "figure": round(rate["int8"], 2), "reference": round(rate["timm_fp32"], 2), "ratio": round(rate["int8"] / rate["timm_fp32"], 2)},
            {"what": "backbone img per CPU-s on 1 thread, int8 vs timm fp32 forward_features",
             "figure": round(batch / min(one["int8"]), 2), "reference": round(batch / min(one["timm_fp32"]), 2),
             "ratio": round(min(one["timm_fp32"]) / min(one["int8"]), 2)},
            {"what": "backbone token rel. Frobenius error vs fp32 (worst frame), int8 (default's in reference column)",
             "figure": round(int8_error, 5), "reference": round(error, 5), "ratio": _ratio(int8_error, error)},
            {"what": "int8 tokens of a frame in its batch vs alone, rel. Frobenius change (worst frame), vs its error",
             "figure": round(int8_batch_change, 5), "reference": round(int8_error, 5), "ratio": _ratio(int8_batch_change, int8_error)},
            {"what": "backbone fraction of the measured peak, int8 (int8 linear's rate) vs timm fp32 (fp32 GEMM peak)",
             "figure": _fraction(rate["int8"], flop_per_image, peak, "int8"),
             "reference": _fraction(rate["timm_fp32"], flop_per_image, peak, "fp32"), "ratio": None},
            {"what": "backbone fraction of the measured GEMM peak, default (its precision's peak) vs timm fp32 (fp32 peak)",
             "figure": _fraction(rate["default"], flop_per_image, peak, default.precision),
             "reference": _fraction(rate["timm_fp32"], flop_per_image, peak, "fp32"), "ratio": None},
            {"what": "backbone img/s, opt-in backbone_compile=True vs default",
             "figure": round(rate["compiled"], 2), "reference": round(rate["default"], 2),
             "ratio": round(rate["compiled"] / rate["default"], 2)},
            {"what": "extraction frames/s, iter_frames + backbone vs backbone only",
             "figure": extraction["end_to_end_frames_per_s"], "reference": extraction["backbone_only_frames_per_s"],
             "ratio": extraction["end_to_end_share_of_backbone_rate"]},
        ],
        "backbone": {
            "default_frames_per_s": round(rate["default"], 2), "timm_fp32_frames_per_s": round(rate["timm_fp32"], 2),
            "pure_bf16_frames_per_s": round(rate["pure_bf16"], 2), "speedup_vs_timm_fp32": round(speedup, 2),
            "median_speedup_vs_timm_fp32": round(median["timm_fp32"] / median["default"], 2),
            "target_speedup": 4.0, "token_rel_error": round(error, 5), "pure_bf16_token_rel_error": round(pure_error, 5),
            "target_error": 0.01, "weights": "random init (seed 0)",
            "gflop_per_image": round(flop_per_image / 1e9, 2), "peak": peak,
            "int8": {"frames_per_s": round(rate["int8"], 2), "speedup_vs_timm_fp32": round(rate["int8"] / rate["timm_fp32"], 2),
                     "one_thread_speedup_vs_timm_fp32": round(min(one["timm_fp32"]) / min(one["int8"]), 2),
                     "token_rel_error": round(int8_error, 5), "batch_vs_alone_rel_change": round(int8_batch_change, 5),
                     "fraction_of_int8_peak": _fraction(rate["int8"], flop_per_image, peak, "int8"), "target_speedup_avx2": 1.8},
            "compiled": {"frames_per_s": round(rate["compiled"], 2), "speedup_vs_timm_fp32": round(rate["compiled"] / rate["timm_fp32"], 2),
                         "token_rel_error": round(compiled_error, 5), "first_call_compile_s": round(compile_s, 1)},
            f"batch_{USER_BATCH}": {"default_frames_per_s": round(USER_BATCH / min(user["default"]), 2),
                                    "timm_fp32_frames_per_s": round(USER_BATCH / min(user["timm_fp32"]), 2),
                                    "speedup_vs_timm_fp32": round(user_speedup, 2)},
            "one_thread_cpu": {"default_frames_per_cpu_s": round(batch / min(one["default"]), 2),
                               "timm_fp32_frames_per_cpu_s": round(batch / min(one["timm_fp32"]), 2),
                               "speedup_vs_timm_fp32": round(min(one["timm_fp32"]) / min(one["default"]), 2)},
            "profile_ms_per_batch": profile,
        },
        "extraction": extraction,
        "z_v_frames_per_s": round(rate["z_v"], 2),
        "fuser_ms_per_frame": round(1e3 * best["fuser"] / batch, 3),
        "backbone_ms_per_frame": round(1e3 * best["default"] / batch, 2),
        "fuser_share_of_frame_time": round(best["fuser"] / (best["default"] + best["fuser"]), 4),
        "target_fuser_share": 0.03,
        "trainable_parameters": encoder.num_trainable_parameters(),
        "config": {k: getattr(encoder.config, k) for k in ("backbone", "backbone_precision", "dim", "num_queries", "depth", "heads")},
        "note": "the machine may be shared with other jobs: absolute rates are noisy, ratios come from one run",
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
