"""`kepler-diagnose`: attention overlays, patch-feature PCA, z_v PCA by gripper width and latent decodes.

    kepler-diagnose --encoder runs/kev01 --dataset out/rh20t/rh20t_cfg3 --out diag/ur5
    kepler-diagnose --encoder ENC --dataset ANY_LEROBOT_DATASET --out OUT --linear-head linhead.safetensors

--encoder: a kepler-train output folder or its pretrained_model/. Each PNG states its recipe in its caption.
"""

from __future__ import annotations

import argparse
import json

from lerobot_kepler.cli_args import ArgumentParser, add_list, existing_path, positive_int, run_cli

# Only light modules above: the diagnostics (torch, matplotlib, LeRobot) are imported once the arguments parse.
PROG = "kepler-diagnose"


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description=__doc__)
    p.add_argument("--encoder", required=True, type=existing_path, help="kepler-train output folder or its pretrained_model/")
    p.add_argument("--dataset", required=True, type=existing_path, help="one LeRobot dataset folder")
    p.add_argument("--out", required=True, help="output folder for the PNGs and diagnostics.json")
    p.add_argument("--frames", type=positive_int, default=4, help="frames shown in the attention and patch-PCA figures")
    p.add_argument("--linear-head", type=existing_path, help="linear-head baseline weights (safetensors {weight, bias}) for the patch PCA")
    p.add_argument("--decoder-epochs", type=positive_int, default=80, help="epochs of the latent decoder's training")
    add_list(p, "--train-logs", metavar="LABEL=PATH",
                   help="train_log.jsonl files for the training-loss figure (default: the encoder folder's own)")
    p.add_argument("--overwrite", action="store_true", help="replace the diagnostics already in --out")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)

    def work() -> None:
        from lerobot_kepler.data.outputs import refuse_inside
        from lerobot_kepler.diagnostics.api import diagnose

        refuse_inside(args.out, "--out", {"--dataset": [args.dataset], "--encoder": [args.encoder]})
        train_logs = dict(x.split("=", 1) for x in args.train_logs) if args.train_logs else None
        result = diagnose(args.encoder, args.dataset, args.out, args.frames, args.linear_head, args.decoder_epochs, args.overwrite,
                          train_logs=train_logs)
        print(json.dumps(result, indent=2))

    return run_cli(PROG, work)


if __name__ == "__main__":
    raise SystemExit(main())
