"""The GPU figures in one short run (`bash bench/gpu.sh`): what a GPU machine must measure, prepared so
that a single call is enough. On a machine without a GPU, `--dry-run` runs the same stages at toy sizes on
the CPU (tests/bench/test_gpu.py), so the script is known to work before GPU time is spent on it.

Stages, each figure beside its reference in the same run:
1. machine: GPU name, CPU model, measured fp32 / bf16 GEMM peaks (bench/hardware.py);
2. backbone: images/s of `FrozenViTBackbone` (default precision: bf16 on sm80+) against timm's fp32
   `forward_features` on the same weights, and as a fraction of the bf16 peak;
3. cache pass: frames/s end to end (decode + backbone + write) of `cache_features` on a converted synthetic
   corpus, with the decode share (decode-only time over end-to-end time);
4. training: samples/s of a short `kepler-train` run (the trainer's own log) on that cache;
5. pretraining: samples/s of a short `kepler-pretrain-backbone` run on the same corpus.
Writes <out>/gpu.json.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

from bench import hardware
from lerobot_kepler.cli_args import ArgumentParser

# torch, timm and LeRobot are imported where each figure is measured: --help loads none of them.

FULL = {"batch": 64, "repeats": 5, "scenes": 4, "frames": 96, "size": (320, 180), "backbone": {}, "epochs": 2, "tiny": False}
DRY = {"batch": 2, "repeats": 1, "scenes": 6, "frames": 12, "size": (96, 64), "backbone": {"backbone_kwargs": {"depth": 1}},
       "epochs": 1, "tiny": True}


def _best_s(fn, repeats: int, device: str) -> float:
    import torch

    fn()  # warm-up: kernels, autotuning, caches
    best = float("inf")
    for _ in range(repeats):
        if device == "cuda":
            torch.cuda.synchronize()
        tic = time.perf_counter()
        fn()
        if device == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - tic)
    return best


def backbone_figures(sizes: dict, device: str, peak: dict) -> dict:
    import torch

    from lerobot_kepler import KeplerEncoderConfig
    from lerobot_kepler.model.backbone import FrozenViTBackbone

    config = (KeplerEncoderConfig.tiny if sizes["tiny"] else KeplerEncoderConfig)(**sizes["backbone"])
    default = FrozenViTBackbone(config).to(device)
    vit = FrozenViTBackbone(dataclasses.replace(config, backbone_precision="fp32")).vit.to(device)  # same seed, same weights
    images = torch.randint(0, 256, (sizes["batch"], 3, config.image_size, config.image_size), dtype=torch.uint8, device=device)
    pixels = default.preprocess(images)
    with torch.no_grad():
        timm_s = _best_s(lambda: vit.forward_features(pixels), sizes["repeats"], device)
        default_s = _best_s(lambda: default(images), sizes["repeats"], device)
        flop = hardware.forward_flop(vit.forward_features, pixels) / sizes["batch"]
    rate = {"default": sizes["batch"] / default_s, "timm_fp32": sizes["batch"] / timm_s}
    prefix = "gpu" if device == "cuda" else "cpu"
    return {"precision": default.precision, "images_per_s": round(rate["default"], 2),
            "timm_fp32_images_per_s": round(rate["timm_fp32"], 2), "speedup_vs_timm_fp32": round(rate["default"] / rate["timm_fp32"], 2),
            "gflop_per_image": round(flop / 1e9, 3),
            "fraction_of_bf16_peak": hardware.fraction_of_peak(rate["default"], flop, peak.get(f"{prefix}_bf16_gflops")),
            "timm_fraction_of_fp32_peak": hardware.fraction_of_peak(rate["timm_fp32"], flop, peak.get(f"{prefix}_fp32_gflops"))}


def cache_figures(root: Path, cache: Path, sizes: dict, device: str) -> dict:
    import torch

    from lerobot_kepler import KeplerEncoderConfig
    from lerobot_kepler.data.datasets import find_datasets, load_dataset
    from lerobot_kepler.data.frames import iter_frames
    from lerobot_kepler.model.backbone import FrozenViTBackbone
    from lerobot_kepler.training.cache import cache_features

    config = (KeplerEncoderConfig.tiny if sizes["tiny"] else KeplerEncoderConfig)(**sizes["backbone"])
    backbone = FrozenViTBackbone(config).to(device)
    frames = 0
    tic = time.perf_counter()
    for dataset in find_datasets([root]):
        data = load_dataset(dataset)
        frames += sum(len(f) for _, f in iter_frames(dataset, data.video_keys[0], data.episode_index, data.columns["timestamp"],
                                                      batch_size=32, fps=data.fps, prefetch=0))
    decode_s = time.perf_counter() - tic
    tic = time.perf_counter()
    cache_features([root], cache, backbone, progress=False)
    if device == "cuda":
        torch.cuda.synchronize()
    total_s = time.perf_counter() - tic
    return {"frames": frames, "end_to_end_frames_per_s": round(frames / total_s, 2),
            "decode_only_frames_per_s": round(frames / decode_s, 2), "decode_share": round(decode_s / total_s, 3)}


def training_figures(root: Path, cache: Path, out: Path, sizes: dict) -> dict:
    from lerobot_kepler.pretraining import PretrainConfig, pretrain_backbone
    from lerobot_kepler.training import TrainConfig, train

    train(TrainConfig(datasets=[str(root)], out=str(out / "train"), cache=str(cache), epochs=sizes["epochs"], tiny=sizes["tiny"],
                      encoder=dict(sizes["backbone"]), batch_size=sizes["batch"] * 4, progress=False))
    log = [json.loads(line) for line in (out / "train" / "train_log.jsonl").read_text().splitlines()]
    kwargs = {"model_kwargs": {"depth": 1, "patch_size": 8}, "image_size": 32, "proj_hidden": 32} if sizes["tiny"] else {}
    backbone = "vit_tiny_patch16_224" if sizes["tiny"] else "vit_base_patch16_224"
    pretrain_backbone(PretrainConfig(datasets=[str(root)], out=str(out / "pretrain"), backbone=backbone, epochs=sizes["epochs"],
                                     batch_size=sizes["batch"] * 2, progress=False, **kwargs))
    pre = [json.loads(line) for line in (out / "pretrain" / "pretrain_log.jsonl").read_text().splitlines()][1:]
    return {"train_samples_per_s": round(max(e["samples_per_s"] for e in log), 1), "train_epochs": len(log),
            "pretrain_samples_per_s": round(max(e["samples_per_s"] for e in pre), 1), "pretrain_backbone": backbone}


def main(argv: list[str] | None = None) -> int:
    p = ArgumentParser(prog="bench/gpu.sh", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(Path(__file__).parent / "results"), help="folder for gpu.json")
    p.add_argument("--dry-run", action="store_true", help="toy sizes on the CPU: checks the script, measures nothing of use")
    a = p.parse_args(argv)
    import torch

    from bench.encoder import corpus

    if not a.dry_run and not torch.cuda.is_available():
        p.error("no CUDA device here; pass --dry-run to check the script on the CPU")
    sizes, device = (DRY, "cpu") if a.dry_run else (FULL, "cuda")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"machine": {**hardware.describe(), "peak": hardware.peaks()}, "dry_run": a.dry_run, "device": device}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        result["backbone"] = backbone_figures(sizes, device, result["machine"]["peak"])
        root = corpus(tmp, sizes["scenes"], sizes["frames"], sizes["size"]).parent  # the folder of datasets
        result["cache_pass"] = cache_figures(root, tmp / "cache", sizes, device)
        result["training"] = training_figures(root, tmp / "cache", tmp, sizes)
    (out / "gpu.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
