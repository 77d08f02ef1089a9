"""`diagnose(encoder, dataset, out)`: every diagnostic of a trained encoder on one LeRobot dataset.

Writes OUT/attention.png, OUT/patch_pca.png, OUT/pca_gripper.png (when the robot has a schema and a
state column), OUT/decodes.png and OUT/decoder.json (PSNR/SSIM of the z_v and state-only decoders
against their shuffled-latent controls on held-out rows), OUT/diagnostics.json + diagnostics.md (the
register checks of diagnostics.registers on up to 96 held-out frames of 12 scenes, and the patch-PCA
adjacent-patch sharpness of each feature space on the shown frames), and OUT/training_loss.png when
the encoder folder has its train_log.jsonl (diagnostics.loss_curve). Works on converted datasets and on any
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
from lerobot_kepler.diagnostics.attention import grid_shape
from lerobot_kepler.diagnostics.figures import attention_figure, patch_pca_figure
from lerobot_kepler.diagnostics.loss_curve import find_log, loss_figure
from lerobot_kepler.diagnostics.patch_pca import feature_spaces, patch_sharpness
from lerobot_kepler.diagnostics.registers import attention_and_norms, pick_frames, register_stats
from lerobot_kepler.evaluation.figures import pca_figure
from lerobot_kepler.evaluation.scoring import RobotRows
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.monitor.state_columns import packets, state_columns
from lerobot_kepler.monitor.score_rows import video_key
from lerobot_kepler.monitor.surprise import encoder_folder
from lerobot_kepler.spec.latents import Z_V

OUTPUTS = ("attention.png", "patch_pca.png", "pca_gripper.png", "decodes.png", "decoder.json", "diagnostics.json", "diagnostics.md",
           "training_loss.png")
ZV_FEATURE = "kepler.z_v"


def _figure_rows(held_out: np.ndarray, n: int) -> np.ndarray:
    rows = np.flatnonzero(held_out) if held_out.any() else np.arange(len(held_out))
    return rows[np.linspace(0, len(rows) - 1, min(n, len(rows))).round().astype(int)]


@torch.no_grad()
def _collect(encoder: KeplerEncoder, data, columns, picks: np.ndarray, register_rows: np.ndarray, progress: bool):
    """Over all rows: z_v [N, d], state-only latent [N, d] (None without state), gripper symlog [N] (or None),
    32x32 frames [N, 3, S, S]; the full-resolution frames of `picks`; and {row: (attention, token norms)
    [N_v] each} of `register_rows`."""
    n = len(data)
    z_v, z_state, gripper = np.zeros((n, encoder.config.dim), np.float32), None, None
    if columns is not None:
        z_state, gripper = np.zeros_like(z_v), np.zeros(n, np.float32)
    small = torch.zeros(n, 3, DECODE_SIZE, DECODE_SIZE)
    full, registers, wanted = {}, {}, set(register_rows.tolist())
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
            if local := [i for i, r in enumerate(rows) if int(r) in wanted]:
                attention, norms = attention_and_norms(encoder, tokens[local])
                registers.update({int(rows[i]): (a, n) for i, a, n in zip(local, attention, norms)})
            full.update({int(r): images[i] for i, r in enumerate(rows) if r in set(picks.tolist())})
            bar.update(len(rows))
    return z_v, z_state, gripper, small, np.stack([full[int(r)] for r in picks]), registers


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


def diagnostics_markdown(stats: dict) -> str:
    """diagnostics.json as two small tables (register checks, patch sharpness)."""
    reg = stats["registers"]
    lines = [f"# Diagnostics\n\nRegister checks (diagnostics.registers) on {reg['n_frames']} held-out frames of {reg['n_scenes']} scenes "
             f"({reg['n_patches']} patches):\n", "| check | value | reference |", "|---|---|---|",
             f"| Spearman(attention, token norm), mean over frames | {reg['spearman_attention_norm']:.3f} | 0 = unrelated |",
             f"| top-{reg['top_k']} overlap, attention vs token norm | {reg['top_k_overlap']:.3f} | chance {reg['top_k_chance']:.3f} |",
             f"| attention correlation, frames of one scene | {reg['attention_corr_within_scene']:.3f} | |",
             f"| attention correlation, frames of different scenes | {reg['attention_corr_across_scenes']:.3f} | |",
             f"| token-norm correlation, frames of different scenes | {reg['norm_corr_across_scenes']:.3f} | |",
             "\nPatch-PCA adjacent-patch sharpness (mean distance of adjacent patches in the normalised PCA image; "
             "diagnostics.patch_pca.adjacent_sharpness):\n", "| feature space | sharpness |", "|---|---|"]
    lines += [f"| {name} | {value:.3f} |" for name, value in stats["patch_sharpness"].items()]
    return "\n".join(lines) + "\n"


def diagnose(encoder: str | Path, dataset: str | Path, out: str | Path, frames: int = 4, linear_head: str | Path | None = None,
             decoder_epochs: int = 80, overwrite: bool = False, progress: bool = True, train_logs: dict | None = None) -> dict:
    """Write every diagnostic PNG (module docstring); returns {"files": [...], "decoder": {...}}.
    train_logs: {run label: train_log.jsonl} for the loss figure (e.g. one per training seed; default the
    encoder's own log when its folder has one)."""
    out = Path(out)
    if not overwrite and any((out / name).exists() for name in OUTPUTS):
        raise FileExistsError(f"{out}: holds diagnostics already; pass overwrite=True (--overwrite) to replace them")
    model = KeplerEncoder.from_pretrained(encoder_folder(encoder)).eval()
    data = load_dataset(dataset)
    columns = state_columns(data) if data.robot is not None and "observation.state" in data.columns else None
    picks = _figure_rows(data.held_out, frames)
    register_rows = pick_frames(data.held_out if data.held_out.any() else ~data.held_out, data.scene)
    z_v, z_state, gripper, small, shown, registers = _collect(model, data, columns, picks, register_rows, progress)
    out.mkdir(parents=True, exist_ok=True)
    files = [attention_figure(out / "attention.png", model, shown), patch_pca_figure(out / "patch_pca.png", model, shown, linear_head)]
    rows_seen = np.array(sorted(registers))
    stats = {"registers": register_stats(np.stack([registers[r][0] for r in rows_seen]), np.stack([registers[r][1] for r in rows_seen]),
                                         data.scene[rows_seen], np.full(len(rows_seen), data.name)),
             "patch_sharpness": patch_sharpness(feature_spaces(model, torch.as_tensor(shown), linear_head), grid_shape(model))}
    logs = train_logs or ({"this encoder": log} if (log := find_log(encoder)) else {})
    if logs:
        curves = loss_figure(out / "training_loss.png", logs)
        stats["training_loss"] = {label: {"log": str(logs[label]), "epochs": len(c["epoch"]), "first": c["loss"][0], "last": c["loss"][-1]}
                                  for label, c in curves.items()}
        files.append(out / "training_loss.png")
    (out / "diagnostics.json").write_text(json.dumps(stats, indent=2) + "\n")
    (out / "diagnostics.md").write_text(diagnostics_markdown(stats))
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
