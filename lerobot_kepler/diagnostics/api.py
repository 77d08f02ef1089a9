"""`diagnose(encoder, dataset, out)`: every diagnostic of a trained encoder on one LeRobot dataset.

Writes OUT/attention.png, OUT/patch_pca.png, OUT/pca_gripper.png (when the robot has a schema and a
state column), OUT/decodes.png and OUT/decoder.json (PSNR/SSIM of the z_v and state-only decoders
against their shuffled-latent controls on held-out rows). Works on converted datasets and on any
LeRobot dataset with a camera; the state-dependent parts need a robot with a Kepler schema.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_kepler.plotting import plt
from lerobot_kepler.data.datasets import load_dataset
from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.diagnostics.decoder import DECODE_SIZE, decoder_probe, small_frames
from lerobot_kepler.diagnostics.figures import attention_figure, patch_pca_figure
from lerobot_kepler.evaluation.figures import pca_figure
from lerobot_kepler.evaluation.scoring import RobotRows
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.monitor.data import packets, state_columns
from lerobot_kepler.monitor.run import video_key
from lerobot_kepler.monitor.surprise import encoder_folder
from lerobot_kepler.spec.latents import Z_V

OUTPUTS = ("attention.png", "patch_pca.png", "pca_gripper.png", "decodes.png", "decoder.json")
ZV_FEATURE = "kepler.z_v"


def _figure_rows(held_out: np.ndarray, n: int) -> np.ndarray:
    rows = np.flatnonzero(held_out) if held_out.any() else np.arange(len(held_out))
    return rows[np.linspace(0, len(rows) - 1, min(n, len(rows))).round().astype(int)]


@torch.no_grad()
def _collect(encoder: KeplerEncoder, data, columns, picks: np.ndarray, progress: bool):
    """Over all rows: z_v [N, d], state-only latent [N, d] (None without state), gripper symlog [N] (or None),
    32x32 frames [N, 3, S, S]; and the full-resolution frames of `picks`."""
    n = len(data)
    z_v, z_state, gripper = np.zeros((n, encoder.config.dim), np.float32), None, None
    if columns is not None:
        z_state, gripper = np.zeros_like(z_v), np.zeros(n, np.float32)
    small = torch.zeros(n, 3, DECODE_SIZE, DECODE_SIZE)
    full = {}
    frames = iter_frames(data.root, video_key(data), data.episode_index, data.columns["timestamp"], fps=data.fps)
    with tqdm(total=n, desc=f"diagnose {data.name}", unit="frame", disable=not progress) as bar:
        for rows, images in frames:
            tokens = encoder.backbone(torch.as_tensor(images).to(encoder.device))
            if columns is None:
                z_v[rows] = encoder.encode({"vision_tokens": tokens}, hide=Z_V).cpu().numpy()
            else:
                packet = packets(columns, rows, data.robot)
                latents = encoder.latents({"vision_tokens": tokens, **packet})
                z_v[rows], z_state[rows] = latents["z_v"].cpu().numpy(), latents["z_hide_v"].cpu().numpy()
                gripper[rows] = packet["motor"][:, 0, -1, 0].numpy()  # symlog gripper width (mm), the motor grid's last row
            small[rows] = small_frames(images)
            full.update({int(r): images[i] for i, r in enumerate(rows) if r in set(picks.tolist())})
            bar.update(len(rows))
    return z_v, z_state, gripper, small, np.stack([full[int(r)] for r in picks])


def _decodes_figure(path: Path, probes: dict, n: int = 8) -> Path:
    first = next(iter(probes.values()))
    pick = np.linspace(0, len(first["target"]) - 1, min(n, len(first["target"]))).round().astype(int)
    columns = [("held-out frame", first["target"])] + [(f"decoded from {k}", p["decoded"]) for k, p in probes.items()]
    columns.append((f"shuffled-latent control ({next(iter(probes))})", first["control_decoded"]))
    fig, axes = plt.subplots(len(pick), len(columns), figsize=(1.7 * len(columns), 1.6 * len(pick) + 1.0), squeeze=False)
    for i, row in enumerate(pick):
        for j, (title, images) in enumerate(columns):
            axes[i][j].imshow(images[row])
            axes[i][j].axis("off")
            if i == 0:
                axes[i][j].set_title(title, fontsize=7)
    scores = "; ".join(f"{k}: PSNR {p['psnr']:.2f} dB / SSIM {p['ssim']:.3f} (shuffled control {p['control']['psnr']:.2f} / "
                       f"{p['control']['ssim']:.3f})" for k, p in probes.items())
    fig.text(0.01, 0.005, f"Deterministic conv decoder (diagnostics.decoder) trained with MSE on frozen latents of train rows, "
             f"{DECODE_SIZE}x{DECODE_SIZE} px; held-out groups shown. Control: the same decoder trained on latents shuffled "
             f"across rows. {scores}.", fontsize=6, wrap=True, va="bottom")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def diagnose(encoder: str | Path, dataset: str | Path, out: str | Path, frames: int = 4, linear_head: str | Path | None = None,
             decoder_epochs: int = 80, overwrite: bool = False, progress: bool = True) -> dict:
    """Write every diagnostic PNG (module docstring); returns {"files": [...], "decoder": {...}}."""
    out = Path(out)
    if not overwrite and any((out / name).exists() for name in OUTPUTS):
        raise FileExistsError(f"{out}: holds diagnostics already; pass overwrite=True (--overwrite) to replace them")
    model = KeplerEncoder.from_pretrained(encoder_folder(encoder)).eval()
    data = load_dataset(dataset)
    columns = state_columns(data) if data.robot is not None and "observation.state" in data.columns else None
    picks = _figure_rows(data.held_out, frames)
    z_v, z_state, gripper, small, shown = _collect(model, data, columns, picks, progress)
    out.mkdir(parents=True, exist_ok=True)
    files = [attention_figure(out / "attention.png", model, shown), patch_pca_figure(out / "patch_pca.png", model, shown, linear_head)]
    if gripper is not None:
        rows = RobotRows(robot=data.robot.name, dof=data.robot.dof, features={ZV_FEATURE: [z_v]}, targets={"motor": gripper[:, None]},
                         held_out=data.held_out, group=data.group, scene=data.scene, frame_index=data.frame_index, gripper=gripper)
        files.append(pca_figure(out / "pca_gripper.png", {data.robot.name: rows}, ZV_FEATURE))
    latents = {"z_v": z_v} if z_state is None else {"z_v": z_v, "state-only latent": z_state}
    probes = {k: decoder_probe(z, small, data.held_out, decoder_epochs) for k, z in latents.items()}
    files.append(_decodes_figure(out / "decodes.png", probes))
    summary = {k: {m: p[m] for m in ("psnr", "ssim", "control", "n_train", "n_held_out")} for k, p in probes.items()}
    (out / "decoder.json").write_text(json.dumps(summary, indent=2) + "\n")
    return {"files": [str(f) for f in files if f is not None], "decoder": summary}
