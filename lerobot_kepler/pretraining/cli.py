"""`kepler-pretrain-backbone`: LeJEPA-pretrain a timm ViT on the frames of LeRobot datasets (train groups only).

    kepler-pretrain-backbone --dataset out/rh20t --out runs/vitb16_lejepa                  # ViT-B/16, 224 px
    kepler-pretrain-backbone --dataset DATA --out runs/tiny --tiny --epochs 10             # minutes on a CPU
    kepler-pretrain-backbone --dataset DATA --out runs/cont --backbone vit_small_patch14_reg4_dinov2 \\
        --backbone-weights ./dinov2_small --image-size 224                                 # continued from weights

OUT gets model.safetensors + config.json (timm's hub layout) + README.md, usable as they are:
`kepler-train --backbone NAME --backbone-weights OUT`, `KeplerEncoderConfig(backbone=NAME, backbone_weights=OUT)`,
`timm.create_model("local-dir:OUT", pretrained=True)`. A killed run resumes from OUT/checkpoint.
Multi-process: `accelerate launch --num_processes N -m lerobot_kepler.pretraining.cli ...`.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import fields

from typing import TYPE_CHECKING

from lerobot_kepler.cli_args import (ArgumentParser, add_backbone_args, add_list, add_precision, existing_path,
                                     non_negative_int, positive_float, positive_int, run_cli)

if TYPE_CHECKING:
    from lerobot_kepler.pretraining.configuration_pretrain import PretrainConfig

# Only light modules above: PretrainConfig (torch via the loss constants, timm in its checks) loads after parsing.

PROG = "kepler-pretrain-backbone"
logger = logging.getLogger(PROG)


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description=__doc__)
    add_list(p, "--dataset", required=True, metavar="PATH", item_type=existing_path,
             help="LeRobot dataset folder(s) or folder(s) of them")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (a timm hub folder when done)")
    add_backbone_args(p, ("--backbone", "--backbone-weights", "--backbone-kwargs"),
                      backbone_help="timm ViT name, tags included (default vit_base_patch16_224)")
    p.deprecate("--model-kwargs", "--backbone-kwargs")
    p.add_argument("--tiny", action="store_true", help="PretrainConfig.tiny(): a 4-block vit_tiny at 64 px")
    p.add_argument("--epochs", type=non_negative_int, help="passes over the train frames (default 100; --tiny 10)")
    p.add_argument("--batch-size", type=positive_int, help="global batch size")
    p.add_argument("--image-size", type=positive_int, help="global view size; the encoder's image_size must match")
    p.add_argument("--local-size", type=positive_int, help="local view size (default 96/224 of --image-size)")
    p.add_argument("--seed", type=non_negative_int, help="seed of the initialisation, the frame order and the crops")
    p.add_argument("--lr", type=positive_float, help="peak AdamW lr (default 2e-3 * batch / 256)")
    p.add_argument("--weight-decay", type=float, help="AdamW weight decay")
    p.add_argument("--warmup-epochs", type=float, help="epochs of linear learning-rate warmup")
    p.add_argument("--global-views", type=positive_int, dest="num_global", help="global views per frame")
    p.add_argument("--local-views", type=non_negative_int, dest="num_local", help="local views per frame")
    p.add_argument("--lam", type=float, help="LeJEPA's lambda (weight of SIGReg)")
    p.add_argument("--proj-dim", type=positive_int, help="projector output width")
    p.add_argument("--proj-hidden", type=positive_int, help="projector hidden width")
    add_list(p, "--video-keys", metavar="KEY", help="cameras to read (default: all)")
    p.add_argument("--max-frames", type=positive_int, help="evenly spaced subset of the train frames")
    p.add_argument("--rankme-frames", type=positive_int, help="held-out frames embedded for the per-epoch RankMe")
    add_precision(p)
    p.add_argument("--checkpoint-every", type=positive_int, help="steps between checkpoints (always at each epoch end)")
    p.add_argument("--no-resume", action="store_true", help="ignore an existing OUT/checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace a finished backbone in OUT")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def parse_args(argv=None) -> PretrainConfig:
    a = build_parser().parse_args(argv)
    from lerobot_kepler.pretraining.configuration_pretrain import PretrainConfig

    given = {f.name: getattr(a, f.name) for f in fields(PretrainConfig) if getattr(a, f.name, None) is not None}
    given.pop("backbone_weights", None)
    if a.backbone_kwargs is not None:
        given["model_kwargs"] = a.backbone_kwargs
    given.update(datasets=a.dataset, out=a.out, backbone_weights=a.backbone_weights, resume=not a.no_resume,
                 overwrite=a.overwrite, progress=not a.no_progress)
    return PretrainConfig.tiny(**given) if a.tiny else PretrainConfig(**given)


def main(argv=None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", force=True)
    out = []

    def work():
        # A typo stops in argparse, before timm loads; the config's checks (image size vs patch) run before any frame loads.
        cfg = parse_args(argv)
        from lerobot_kepler.data.datasets import find_datasets
        from lerobot_kepler.data.outputs import main_writer_lock, refuse_inside

        find_datasets(cfg.datasets)  # a folder without datasets is named as such, before the check below
        refuse_inside(cfg.out, "--out", {"--dataset": cfg.datasets})
        out.append(cfg.out)
        from lerobot_kepler.pretraining.trainer import pretrain_backbone

        with main_writer_lock(cfg.out, PROG):  # one writer per output folder
            folder = pretrain_backbone(cfg)
        logger.info("backbone written to %s", folder)

    def resume() -> str:
        from lerobot_kepler.engine.checkpoint import resume_point

        return resume_point(out[0]) if out else ""

    return run_cli(PROG, work, resume)


if __name__ == "__main__":
    raise SystemExit(main())
