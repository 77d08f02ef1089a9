"""Encoder speed: z_v throughput against the frozen backbone alone, at the paper's sizes.

ViT-B/16 (random weights: speed does not depend on them) -> 196 x 768 tokens, fuser d=256, M=8, L=2,
8 heads. The backbone and the fuser are timed on the same batches, interleaved, and the fuser's share
of the per-frame time is reported (target: at most 3%), with the trainable parameter count.
"""

from __future__ import annotations

import time

import torch

from lerobot_kepler import KeplerConfig, KeplerEncoder

BATCH = 8
REPEATS = 4


def _time(fn, *args) -> float:
    started = time.perf_counter()
    fn(*args)
    return time.perf_counter() - started


@torch.no_grad()
def run(batch: int = BATCH, repeats: int = REPEATS) -> dict:
    torch.manual_seed(0)
    encoder = KeplerEncoder(KeplerConfig()).eval()
    images = torch.randint(0, 256, (batch, 3, 224, 224), dtype=torch.uint8)
    tokens = encoder.backbone(images)  # warm-up, and the cached tokens the fuser timing uses

    def fuser_only(vision_tokens):
        return encoder.encode({"vision_tokens": vision_tokens}, hide=("m", "e"))

    fuser_only(tokens)
    backbone_s, fuser_s, end_to_end_s = [], [], []
    for _ in range(repeats):
        backbone_s.append(_time(encoder.backbone, images))
        fuser_s.append(_time(fuser_only, tokens))
        end_to_end_s.append(_time(encoder.encode_images, images))
    backbone, fuser, total = min(backbone_s), min(fuser_s), min(end_to_end_s)
    return {
        "what": "z_v (encode_images) vs frozen ViT-B/16 backbone alone, same batches, CPU",
        "batch": batch,
        "backbone_frames_per_s": round(batch / backbone, 2),
        "z_v_frames_per_s": round(batch / total, 2),
        "fuser_ms_per_frame": round(1e3 * fuser / batch, 3),
        "backbone_ms_per_frame": round(1e3 * backbone / batch, 2),
        "fuser_share_of_frame_time": round(fuser / (backbone + fuser), 4),
        "target_fuser_share": 0.03,
        "trainable_parameters": encoder.num_trainable_parameters(),
        "config": {k: getattr(encoder.config, k) for k in ("backbone", "dim", "num_queries", "depth", "heads")},
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
