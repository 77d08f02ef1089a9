"""`make demo`: the whole pipeline on a bundled synthetic RH20T sample, everything under demo_out/.

1. generate synthetic RH20T scenes (all 7 configurations, traps on)      -> demo_out/rh20t/
2. convert them to LeRobotDataset v3                                      -> demo_out/lerobot/
3. contact sheet of converted frames with their state                     -> demo_out/contact_sheet.png
4. save an untrained encoder, reload it with from_pretrained, encode      -> demo_out/encoder/
5. pretrain a small ViT with LeJEPA on the train groups' frames           -> demo_out/backbone/
6. train the Kepler encoder and the vision-only control on its tokens,    -> demo_out/train/, demo_out/train_vo/ (tokens: demo_out/feature_cache/)
   matched: same objective, epochs, seed, batch, backbone; only the state differs
7. probe report: raw pixels, PT-ViT random-init and self-pretrained,      -> demo_out/report/
   PCA-64, Kepler z_v, its weight-shuffled copy, vision-only control;
   paired bootstrap of the two PT-ViTs and of z_v against every row
   + the README's demo tables rendered from results.json                -> demo_out/report/readme_section.md
8. gallery: monitor ROC (vs the untrained encoder), attention, patch PCA,  -> demo_out/gallery/
   z_v PCA by gripper, decodes (lerobot_kepler.diagnostics.gallery)

No pretrained weights can be downloaded here, so the backbone is pretrained on the demo corpus itself
(train groups only); the README shows how to point every step at real weights.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from lerobot_kepler.cli_args import ArgumentParser, positive_int

# Only light modules above: each step imports what it runs (torch, LeRobot), so --help answers at once.

SEED = 0
# 14 robot scenes per configuration, each its own (cfg, task, user) group: with seed 0 the split gives each
# configuration 2-8 test, 1-3 validation and 5-10 train groups (tests/examples/test_demo_corpus.py). Two fixed cameras per scene:
# the converter reads one, the second is the fallback the camera traps need.
SCENES_PER_CONFIG, FRAMES, FIXED_CAMERAS = 14, 36, 2
PRETRAIN_LOCAL_VIEWS = 2


def _step(title: str):
    print(f"\n== {title}", flush=True)
    return time.time()


def summary_table(report: dict) -> str:
    from converters.rh20t.convert import summary

    rows = ["| cfg | scenes | converted | episodes | frames | skipped (reason: n) |", "|---|---|---|---|---|---|"]
    for cfg, row in summary(report).items():
        skipped = ", ".join(f"{reason}: {n}" for reason, n in row["skipped"].items()) or "-"
        rows.append(f"| {cfg} | {row['scenes']} | {row['converted']} | {row['episodes']} | {row['frames']} | {skipped} |")
    return "\n".join(rows)


def encoder_round_trip(lerobot_root: Path, folder: Path) -> None:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_kepler import KeplerEncoder, KeplerEncoderConfig
    from lerobot_kepler.data.datasets import find_datasets
    from lerobot_kepler.spec import features as kf

    encoder = KeplerEncoder(KeplerEncoderConfig.tiny(dim=256)).eval()
    encoder.save_pretrained(folder)
    reloaded = KeplerEncoder.from_pretrained(folder)
    dataset_root = find_datasets([lerobot_root])[0]
    dataset = LeRobotDataset(dataset_root.name, root=dataset_root, video_backend="pyav")
    frames = torch.stack([dataset[i][kf.IMAGE] for i in range(min(16, len(dataset)))])
    z_saved, z_reloaded = encoder.encode_images(frames), reloaded.encode_images(frames)
    same = torch.equal(z_saved, z_reloaded)
    print(f"encoder saved to {folder} ({encoder.num_trainable_parameters():,} trainable parameters)")
    print(f"z_v of {len(frames)} frames of {dataset_root.name}: {tuple(z_reloaded.shape)}; reloaded == saved: {same}")
    if not same:
        raise RuntimeError("reloaded encoder disagrees with the saved one")


def pretrain_demo_backbone(lerobot_root: Path, folder: Path, epochs: int, max_frames: int):
    """LeJEPA on the train groups' frames (lerobot_kepler.pretraining); returns its PretrainConfig."""
    from lerobot_kepler.pretraining import PretrainConfig, pretrain_backbone

    shutil.rmtree(folder, ignore_errors=True)
    # Fewer local views than LeJEPA's (losses/lejepa.py) keep the step affordable on 2 CPU cores.
    cfg = PretrainConfig.tiny(datasets=[str(lerobot_root)], out=str(folder), epochs=epochs, max_frames=max_frames,
                              num_local=PRETRAIN_LOCAL_VIEWS, seed=SEED)
    pretrain_backbone(cfg)
    return cfg


def train_demo_encoder(lerobot_root: Path, run_dir: Path, epochs: int, backbone: dict, variant: str) -> Path:
    """kepler-train's `train` with the demo's recipe and the default objective; `variant` is the one
    setting the demo's two runs differ in."""
    from lerobot_kepler.training import TrainConfig, train
    from lerobot_kepler.training.objective import DEFAULT_OBJECTIVE, ObjectiveConfig
    from lerobot_kepler.training.trainer import LOG_FILE

    shutil.rmtree(run_dir, ignore_errors=True)
    pretrained = train(TrainConfig(datasets=[lerobot_root], out=run_dir, tiny=True, encoder=backbone, variant=variant,
                                   epochs=epochs, batch_size=64, seed=SEED, cache=str(lerobot_root.parent / "feature_cache"),
                                   objective=ObjectiveConfig.named(DEFAULT_OBJECTIVE)))
    log = [json.loads(line) for line in (run_dir / LOG_FILE).read_text().splitlines() if line.strip()]
    for entry in log[-1:]:
        print("  last epoch: " + "  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in entry.items()))
    return Path(pretrained)


def main(argv: list[str] | None = None) -> None:
    parser = ArgumentParser(prog="python -m examples.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder of every step")
    parser.add_argument("--scenes-per-config", type=positive_int, default=SCENES_PER_CONFIG,
                        help="robot scenes per configuration, each its own (cfg, task, user) group")
    parser.add_argument("--frames", type=positive_int, default=FRAMES, help="camera ticks per camera and scene")
    parser.add_argument("--pretrain-epochs", type=positive_int, default=4, help="kepler-pretrain-backbone epochs")
    parser.add_argument("--pretrain-frames", type=positive_int, default=1024, help="train frames the backbone pretrains on")
    # 20 epochs (540 steps): z_v's held-out RankMe passes 25% of d after about 13 (docs/training.md, "Objectives").
    parser.add_argument("--epochs", type=positive_int, default=20, help="Kepler encoder training epochs")
    args = parser.parse_args(argv)
    from converters.contact_sheet import contact_sheet
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import generate_corpus
    from lerobot_kepler import KeplerEncoderConfig

    out = args.out
    started = time.time()

    t = _step("1. synthetic RH20T sample")
    shutil.rmtree(out / "rh20t", ignore_errors=True)
    scenes = generate_corpus(out / "rh20t", SEED, scenes_per_config=args.scenes_per_config, frames_per_scene=args.frames,
                             fixed_cameras=FIXED_CAMERAS)
    print(f"{len(scenes)} scene folders in {out / 'rh20t'} ({time.time() - t:.0f} s)")

    t = _step("2. convert to LeRobotDataset v3")
    # overwrite: demo_out/lerobot is this demo's own output, rebuilt when its inputs or the converter changed
    report = convert(out / "rh20t", out / "lerobot", workers=2, overwrite=True)
    print(summary_table(report))
    print(f"datasets, splits.csv and conversion_report.json in {out / 'lerobot'} ({time.time() - t:.0f} s)")

    t = _step("3. contact sheet")
    print(f"{contact_sheet(out / 'lerobot', out / 'contact_sheet.png')} ({time.time() - t:.0f} s)")

    t = _step("4. untrained encoder: save_pretrained -> from_pretrained -> encode_images")
    encoder_round_trip(out / "lerobot", out / "encoder")
    print(f"({time.time() - t:.0f} s)")

    t = _step("5. pretrain a small ViT backbone (LeJEPA, train groups of the demo corpus)")
    pretrain = pretrain_demo_backbone(out / "lerobot", out / "backbone", args.pretrain_epochs, args.pretrain_frames)
    backbone = pretrain.kepler_config_fields()
    print(f"backbone: {out / 'backbone'} ({time.time() - t:.0f} s)")

    t = _step("6. feature cache + training: Kepler encoder and the vision-only control, both with the default objective")
    shutil.rmtree(out / "feature_cache", ignore_errors=True)  # the tokens of this run's backbone, shared by both runs
    encoder = train_demo_encoder(out / "lerobot", out / "train", args.epochs, backbone, "fused")
    # The control differs in one factor: state masked in every step (the paper's z_v^vo). The default
    # objective's state terms (h_m, h_e of eq. (2) and h_m(z_v), h_e(z_v)) then have no sample and add 0;
    # nothing replaces them. What applies to vision alone stays: h_v from the empty context, SIGReg on u_v,
    # z and z_v, batch-standardised targets. (A control trained under the `paper` objective would make the
    # "z_v minus control" row mix the objective with the state.)
    control = train_demo_encoder(out / "lerobot", out / "train_vo", args.epochs, backbone, "vision_only")
    print(f"trained encoders: {encoder}, {control} ({time.time() - t:.0f} s)")

    t = _step("7. probe report on held-out (cfg, task, user) groups")
    from examples.demo_report import demo_report

    shutil.rmtree(out / "report", ignore_errors=True)
    random_backbone = KeplerEncoderConfig.tiny(**{**backbone, "backbone_weights": None})
    result = demo_report([out / "lerobot"], encoder, control, random_backbone, out / "report",
                         pretrained_label="self-pretrained LeJEPA, demo corpus")
    print(result["table"])
    pair = result["pair"]
    print(f"PT-ViT self-pretrained minus random-init, motor R² (robot mean): {pair['value']:+.3f} "
          f"[{pair['ci_low']:+.3f}, {pair['ci_high']:+.3f}] 95% paired cluster-bootstrap CI, p={pair['p']:.3g}")
    for name, what in (("shuffled_pair", "its weight-shuffled copy"), ("control_pair", "the matched vision-only control")):
        if rec := result[name]:
            print(f"Kepler z_v minus {what}, motor R² (robot mean): {rec['value']:+.3f} "
                  f"[{rec['ci_low']:+.3f}, {rec['ci_high']:+.3f}] 95% paired cluster-bootstrap CI, p={rec['p']:.3g}")
    (out / "report" / "readme_section.md").write_text(result["readme"])
    print(f"held-out groups per robot: {result['held_out_groups']}; train groups: {result['train_groups']}")
    print(f"report: {out / 'report' / 'report.md'} (+ results.json; README tables: readme_section.md) ({time.time() - t:.0f} s)")

    t = _step("8. gallery: invalid-state monitor ROC, attention, patch PCA, decodes of the trained encoder")
    from lerobot_kepler.diagnostics.gallery import write_gallery

    print(f"{write_gallery(encoder, [out / 'lerobot'], out / 'gallery', diagnose_robot='ur5', progress=False)} ({time.time() - t:.0f} s)")

    print(f"\ndemo finished in {time.time() - started:.0f} s; everything is under {out}/")


if __name__ == "__main__":
    main()
