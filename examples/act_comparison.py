"""ACT on images (its own ResNet) vs ACT on the Kepler z_v vector, same steps, same held-out episodes.

    .venv/bin/python -m examples.act_comparison --dataset demo_out/lerobot/rh20t_cfg1 \
        --encoder demo_out/train/pretrained_model --out /tmp/act_comparison --steps 300

Both runs use LeRobot's `lerobot-train --policy.type=act` with the same small ACT (CPU-sized) and the
same `observation.state` (ACT 0.6.1 indexes observation.state in every forward, so it cannot train
without it); the converter's other streams are removed, so the only input that differs is the camera's:
  (a) `images`: the camera frames through ACT's ResNet-18, trained from scratch: torchvision's ImageNet
      weights cannot be downloaded here (`--policy.pretrained_backbone_weights=null`), and the backbone
      learns at the main rate (`--policy.optimizer_lr_backbone` = `--policy.optimizer_lr`), since the
      1e-5 default is meant for a pretrained ResNet;
  (b) `kepler_z_v`: `kepler-encode-dataset --drop-cameras` output, z_v as observation.environment_state.
Episodes are split by `lerobot_kepler.data.datasets.load_dataset` (the probes' group split). Reported:
held-out L1 of the first predicted action against the recorded one (and a floor: the training-mean
action), training samples/s between the first and the last step, and bytes read per step (the training
process's read() bytes from /proc, and the stored bytes of the rows a step samples).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lerobot_kepler.cli_args import ArgumentParser, positive_int

if TYPE_CHECKING:
    from lerobot.datasets import LeRobotDataset

# Only light modules above: torch and LeRobot load where the comparison runs, so --help answers at once.

ENV = "observation.environment_state"
LR = 1e-4
ACT_ARGS = ["--policy.dim_model=128", "--policy.n_heads=4", "--policy.dim_feedforward=512", "--policy.n_encoder_layers=2",
            "--policy.n_decoder_layers=1", "--policy.chunk_size=10", "--policy.n_action_steps=10",
            "--policy.pretrained_backbone_weights=null", f"--policy.optimizer_lr={LR}", f"--policy.optimizer_lr_backbone={LR}"]


def _open(root: Path, episodes=None) -> LeRobotDataset:
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(f"local/{root.name}", root=root, episodes=episodes, video_backend="pyav")


def prepare_inputs(source: Path, encoder: str, out: Path) -> dict[str, Path]:
    """{"images": camera + state + action, "kepler_z_v": z_v + state + action}, written with LeRobot's dataset_tools."""
    from lerobot.datasets.dataset_tools import remove_feature

    from lerobot_kepler.encode_dataset import encode_dataset

    src = _open(source)
    state_like = [k for k, spec in src.features.items()
                  if k.startswith("observation.") and spec["dtype"] != "video" and k != "observation.state"]
    images = out / "inputs" / "images"
    if not images.exists():
        remove_feature(src, state_like, output_dir=images, repo_id="local/images")
    encoded, latent = out / "inputs" / "encoded", out / "inputs" / "kepler_z_v"
    if not encoded.exists():
        encode_dataset(source, encoder, encoded, drop_cameras=True)
    if not latent.exists():
        remove_feature(_open(encoded), state_like, output_dir=latent, repo_id="local/kepler_z_v")
    return {"images": images, "kepler_z_v": latent}


def _rchar(pid: int) -> int:
    for line in Path(f"/proc/{pid}/io").read_text().splitlines():
        if line.startswith("rchar:"):
            return int(line.split()[1])
    raise RuntimeError(f"/proc/{pid}/io has no rchar")


def train(root: Path, episodes: list[int], run_dir: Path, steps: int, batch_size: int) -> dict:
    """Run lerobot-train; time and count read() bytes from its first logged training step to its checkpoint."""
    command = [str(Path(sys.executable).with_name("lerobot-train")), "--policy.type=act", *ACT_ARGS,
               f"--dataset.repo_id=local/{root.name}", f"--dataset.root={root}", "--dataset.video_backend=pyav",
               f"--dataset.episodes={json.dumps(episodes)}", f"--steps={steps}", f"--batch_size={batch_size}",
               "--num_workers=0", f"--save_freq={steps}", f"--log_freq={max(1, steps // 10)}", "--env_eval_freq=0",
               f"--output_dir={run_dir}", "--policy.push_to_hub=false", "--policy.device=cpu", "--wandb.enable=false", "--seed=0"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    start = end = None
    log = []
    for line in proc.stdout:
        log.append(line)
        if start is None and "Start offline training" in line:
            start = (time.monotonic(), _rchar(proc.pid))
        elif end is None and "Checkpoint policy after step" in line:
            end = (time.monotonic(), _rchar(proc.pid))
    if proc.wait() != 0 or start is None or end is None:
        raise RuntimeError(f"lerobot-train failed on {root}:\n{''.join(log[-40:])}")
    seconds = end[0] - start[0]
    return {"train_seconds": seconds, "samples_per_s": steps * batch_size / seconds,
            "read_bytes_per_step": (end[1] - start[1]) / steps, "checkpoint": str(run_dir / "checkpoints" / "last" / "pretrained_model")}


def stored_bytes_per_sample(root: Path) -> float:
    """Bytes on disk per row of what LeRobot's __getitem__ reads: the data parquet plus the video files."""
    meta = _open(root).meta
    files = list((root / "data").rglob("*.parquet")) + list((root / "videos").rglob("*.mp4"))
    return sum(f.stat().st_size for f in files) / meta.total_frames


def held_out_l1(checkpoint: str, root: Path, episodes: list[int]) -> tuple[float, np.ndarray]:
    """Mean |first predicted action - recorded action| over the held-out rows; also the recorded actions."""
    import torch
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    policy = ACTPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=checkpoint)
    errors, actions = [], []
    with torch.no_grad():
        for batch in torch.utils.data.DataLoader(_open(root, episodes), batch_size=32):
            truth = batch["action"]
            observation = {k: v for k, v in batch.items() if k.startswith("observation.")}
            predicted = post(policy.predict_action_chunk(pre(observation))[:, 0])
            errors.append((predicted - truth).abs().mean(-1))
            actions.append(truth.numpy())
    return float(torch.cat(errors).mean()), np.concatenate(actions)


def compare(source: Path, encoder: str, out: Path, steps: int, batch_size: int) -> dict:
    from lerobot_kepler.data.datasets import load_dataset

    split = load_dataset(source)
    held = sorted({int(e) for e in split.episode_index[split.held_out]})
    train_eps = sorted({int(e) for e in split.episode_index[~split.held_out]})
    inputs = prepare_inputs(source, encoder, out)
    rows = {}
    for name, root in inputs.items():
        result = train(root, train_eps, out / "runs" / name, steps, batch_size)
        result["held_out_action_l1"], held_actions = held_out_l1(result["checkpoint"], root, held)
        result["stored_bytes_per_step"] = stored_bytes_per_sample(root) * batch_size
        rows[name] = result
    train_actions = split.columns["action"][~split.held_out]
    floor = float(np.abs(held_actions - train_actions.mean(0)).mean())
    return {"dataset": str(source), "encoder": encoder, "steps": steps, "batch_size": batch_size,
            "train_episodes": train_eps, "held_out_episodes": held, "split": split.split_source,
            "mean_action_floor_l1": floor, "runs": rows}


def markdown(result: dict) -> str:
    lines = [f"ACT, {result['steps']} steps x batch {result['batch_size']}, {len(result['train_episodes'])} train / "
             f"{len(result['held_out_episodes'])} held-out episodes of `{Path(result['dataset']).name}`.", "",
             "| input | held-out action L1 | train samples/s | read() bytes / step | stored bytes / step |",
             "|---|---|---|---|---|"]
    for name, row in result["runs"].items():
        lines.append(f"| {name} | {row['held_out_action_l1']:.4f} | {row['samples_per_s']:.1f} | "
                     f"{row['read_bytes_per_step']:,.0f} | {row['stored_bytes_per_step']:,.0f} |")
    lines.append(f"| floor: training-mean action | {result['mean_action_floor_l1']:.4f} | - | - | - |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m examples.act_comparison", description=__doc__.split("\n")[0])
    p.add_argument("--dataset", required=True, type=Path, help="a converted LeRobot dataset (e.g. demo_out/lerobot/rh20t_cfg1)")
    p.add_argument("--encoder", required=True, help="Kepler encoder folder or hub repo id")
    p.add_argument("--out", required=True, type=Path, help="output folder (both runs, results.json)")
    p.add_argument("--steps", type=positive_int, default=300, help="training steps of each ACT policy")
    p.add_argument("--batch-size", type=positive_int, default=8, help="training batch size")
    args = p.parse_args(argv)
    result = compare(args.dataset, args.encoder, args.out, args.steps, args.batch_size)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "act_comparison.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "act_comparison.md").write_text(markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
