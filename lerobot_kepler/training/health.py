"""Per-epoch latent health on held-out rows, written into train_log.jsonl by the trainer.

A loss curve says little about the exported latent (paper, "Training loss"), and a collapse of z_v
is invisible in it, so every epoch logs, on held-out rows:

- `rankme_backbone_heldout`: RankMe of the mean-pooled backbone tokens (the input's own rank: a
  random-init ViT gives about 3, so a low z_v rank can be the backbone's, not the objective's);
- `rankme_z_heldout`, `rankme_z_v_heldout`: RankMe of the fused z and of the exported z_v;
- `r2_z_v_motor_heldout`: ridge R^2 (StandardScaler + Ridge(alpha=10), the paper's probe) of z_v on
  the motor stream (the valid sin/cos/gripper channels of the packet, all robots pooled), fit on up to
  `rows` train rows; a quick monitor, not the per-robot probe of kepler-probe;
- `r2_z_v_scene_heldout` (a run with a scene only): the same probe of z_v on the present scene entries
  (object and goal positions), what the scene modality asks z_v to carry;
- `spread_<name>`: mean over channels of the per-channel std over rows, for z, z_v and each EMA
  target (`target_v`, `target_m`, `target_e`, over the rows that have the modality): a target
  with no spread makes its prediction term trivially small.

A z_v RankMe below `WARN_FRACTION` of d logs a warning.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
from sklearn.metrics import r2_score

from lerobot_kepler.spec.latents import Z_V
from lerobot_kepler.metrics import rankme, ridge_probe
from lerobot_kepler.model.predictors import pooled_modality
from lerobot_kepler.training.data import CachedRows
from lerobot_kepler.training.objective import batch_streams

logger = logging.getLogger(__name__)

WARN_FRACTION = 0.10


def sample_rows(rows: np.ndarray, limit: int, seed: int) -> np.ndarray:
    """At most `limit` of `rows`, a seeded sorted random subset (all of them when fewer)."""
    if len(rows) <= limit:
        return rows
    return np.sort(np.random.default_rng([seed, 1]).choice(rows, limit, replace=False))


def motor_targets(rows: CachedRows, index: np.ndarray) -> np.ndarray:
    """[N, 24] motor stream with invalid channels zeroed (the real one, also for the vision-only controls)."""
    motor, mask = rows.fields["motor"][index][:, 0], rows.fields["motor_mask"][index]
    return (motor * mask).reshape(len(index), -1).astype(np.float64)


def scene_targets(rows: CachedRows, index: np.ndarray) -> np.ndarray:
    """[N, S] scene vector with absent entries zeroed (constant columns are left out by `ridge_r2`)."""
    return (rows.fields["scene"][index] * rows.fields["scene_mask"][index]).astype(np.float64)


@torch.no_grad()
def latents(objective, rows: CachedRows, index: np.ndarray, device, state_masked: bool, with_targets: bool) -> dict[str, np.ndarray]:
    """z, z_v, mean-pooled backbone tokens and (optionally) the EMA targets of `index`, as [N, .] arrays."""
    fuser = objective.fuser
    was_training = fuser.training
    fuser.eval()
    out: dict[str, list] = {}
    for chunk in np.array_split(index, max(1, len(index) // 256)):
        batch = rows.batch(chunk, device, state_masked)
        ctx = fuser.embed(*batch_streams(batch))
        found = {"z": fuser(ctx), "z_v": fuser(ctx, hide=Z_V), "backbone": batch["vision_tokens"].mean(1)}
        if with_targets:
            for k, target in objective.targets(batch).items():
                found[f"target_{k}"] = target
                found[f"has_{k}"] = pooled_modality(ctx, k)[1]
        for name, value in found.items():
            out.setdefault(name, []).append(value.cpu() if value.dtype == torch.bool else value.float().cpu())
    fuser.train(was_training)
    return {k: torch.cat(v).numpy() for k, v in out.items()}


def spread(x: np.ndarray) -> float:
    return float(x.std(0).mean()) if len(x) > 1 else float("nan")


def ridge_r2(x_fit, y_fit, x_eval, y_eval) -> float:
    """Held-out R^2 of the paper's ridge probe over the target columns that vary on both sides."""
    keep = (y_fit.std(0) > 1e-8) & (y_eval.std(0) > 1e-8)
    if not keep.any():
        return float("nan")
    probe = ridge_probe().fit(x_fit, y_fit[:, keep])
    return float(r2_score(y_eval[:, keep], probe.predict(x_eval)))


def heldout_health(objective, rows: CachedRows, train: np.ndarray, heldout: np.ndarray, device, state_masked: bool) -> dict:
    """The per-epoch health entries (module docstring); {} without at least two held-out rows."""
    if len(heldout) < 2:
        return {}
    with_targets = hasattr(objective, "target_fuser")
    held = latents(objective, rows, heldout, device, state_masked, with_targets)
    fit = latents(objective, rows, train, device, state_masked, False)
    out = {"rankme_backbone_heldout": rankme(held["backbone"]), "rankme_z_heldout": rankme(held["z"]),
           "rankme_z_v_heldout": rankme(held["z_v"]),
           "r2_z_v_motor_heldout": ridge_r2(fit["z_v"], motor_targets(rows, train), held["z_v"], motor_targets(rows, heldout)),
           "spread_z": spread(held["z"]), "spread_z_v": spread(held["z_v"])}
    if "scene" in rows.fields:
        out["r2_z_v_scene_heldout"] = ridge_r2(fit["z_v"], scene_targets(rows, train), held["z_v"], scene_targets(rows, heldout))
    if with_targets:
        for k in objective.fuser.modalities:
            out[f"spread_target_{k}"] = spread(held[f"target_{k}"][held[f"has_{k}"]])
    dim = held["z_v"].shape[1]
    if out["rankme_z_v_heldout"] < WARN_FRACTION * dim:
        logger.warning("z_v is collapsing: held-out RankMe %.1f < %.0f%% of d=%d (backbone tokens: %.1f)",
                       out["rankme_z_v_heldout"], 100 * WARN_FRACTION, dim, out["rankme_backbone_heldout"])
    return out
