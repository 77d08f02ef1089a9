"""The cross-modal predictors of eq. (2): heads h_k and the EMA target, shared by training and the monitor.

    L_pred,k = || h_k(z^(\\k)) - sg[target_k] ||^2 / d       (per sample; `prediction_error`)

- h_k (`predictor_head`): per-modality MLP from the latent with modality k hidden to k's target embedding.
- target_k (`modality_targets`), `mode="encoder"` (eq. (2) as written): the EMA fuser's latent with only
  k visible; `mode="projection"`: the mean of the EMA copy of k's projected tokens (Figure "training
  objective" caption).

- `TargetMoments`: running per-channel mean / variance of each target over training. Objectives with
  batch-standardised targets (`target_norm="batch"`) train h_k to predict (target_k - mean) / std; the
  monitor needs the same statistics to score a single frame, and with them every error is in one
  unit, the fraction of the target's variance left unexplained (`Predictors.error`), whatever the
  objective.

They live below training and evaluation because they travel with a trained encoder: the trainer
saves the heads, the EMA target fuser and the target moments beside `model.safetensors` as
`monitor.safetensors` + `monitor.json` (`save_predictors`), and the invalid-state monitor loads them
strictly (`load_predictors`) to score a frame by its own cross-modal prediction error.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import save_file
from torch import nn

from lerobot_kepler.model import hub
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.fuser import Context, KeplerFuser
from lerobot_kepler.spec.latents import MODALITIES, present

PREDICTORS_WEIGHTS = "monitor.safetensors"
PREDICTORS_CONFIG = "monitor.json"
PREDICTORS_FORMAT = "kepler-predictors"
PREDICTORS_VERSION = 2  # 2: target moments and target_norm (a version-1 file loads with unit moments)
TARGET_MODES = ("encoder", "projection")
TARGET_NORMS = ("none", "batch")
MOMENTS_MIN_MOMENTUM = 0.01  # running moments: cumulative average for the first 100 updates, then EMA 0.99
BASE_MODALITIES = present(scene=False)  # what every encoder has: v, m, e
# EMA target of modality k under the eq. (2) reading: only k visible.
TARGET_HIDES = {k: tuple(o for o in MODALITIES if o != k) for k in MODALITIES}


def predictor_head(dim: int, hidden_mult: int) -> nn.Module:
    """h_k: the per-modality MLP that maps z^(\\k) [B, d] to modality k's target embedding [B, d]."""
    return nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, hidden_mult * dim), nn.GELU(), nn.Linear(hidden_mult * dim, dim))


def pooled_modality(ctx: Context, k: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean of modality k's valid projected tokens [B, d] and whether the sample has any [B] bool."""
    tokens, valid = ctx.modality(k)
    weight = valid.to(tokens.dtype)[..., None]
    return (tokens * weight).sum(1) / weight.sum(1).clamp(min=1.0), valid.any(1)


@torch.no_grad()
def modality_targets(target_fuser: KeplerFuser, streams: tuple[torch.Tensor, ...], mode: str) -> dict[str, torch.Tensor]:
    """sg[target_k] [B, d] for each modality k of the EMA fuser (v, m, e[, s]); `streams` are
    `KeplerFuser.embed`'s inputs."""
    ctx = target_fuser.embed(*streams)
    modalities = target_fuser.modalities
    if mode == "projection":
        return {k: pooled_modality(ctx, k)[0] for k in modalities}
    attend = torch.stack([target_fuser.attend_mask(ctx, TARGET_HIDES[k]) for k in modalities])
    return dict(zip(modalities, target_fuser.pool(ctx.tokens, attend).unbind(0)))


def prediction_error(head: nn.Module, latent: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Eq. (2) per sample: || h_k(z^(\\k)) - target_k ||^2 / d, [B]."""
    return (head(latent) - target).square().mean(-1)


def make_heads(dim: int, hidden_mult: int, modalities: tuple[str, ...] = BASE_MODALITIES) -> nn.ModuleDict:
    return nn.ModuleDict({k: predictor_head(dim, hidden_mult) for k in modalities})


def standardise(x: torch.Tensor, mean: torch.Tensor, var: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """x [..., d] with each channel centred on `mean` and divided by sqrt(`var`) [d]: a batch-standardised
    target (the objective, from the batch's moments) or a single frame (the monitor, from TargetMoments)."""
    return (x - mean) / (var.clamp(min=0.0).sqrt() + eps)


class TargetMoments(nn.Module):
    """Running per-channel moments of the targets: mean, var [K, d] (one row per modality of `modalities`,
    in that order: K = 3, or 4 with a scene) and the number of updates [K]. An update of row k blends in a batch's moments with weight max(1 / (n + 1),
    MOMENTS_MIN_MOMENTUM): a plain average at first (no bias towards the initial 0 / 1), then an EMA
    that follows the slowly moving EMA target."""

    def __init__(self, dim: int, modalities: tuple[str, ...] = BASE_MODALITIES):
        super().__init__()
        self.modalities = tuple(modalities)
        self.register_buffer("mean", torch.zeros(len(modalities), dim))
        self.register_buffer("var", torch.ones(len(modalities), dim))
        self.register_buffer("count", torch.zeros(len(modalities)))

    @torch.no_grad()
    def update(self, k: str, mean: torch.Tensor, var: torch.Tensor, n: torch.Tensor) -> None:
        """Blend in one batch's moments [d] of target k over n [1] rows (n = 0: no change). Tensor-only,
        so a training step needs no host sync for it."""
        i = self.modalities.index(k)
        seen = (n > 0).to(self.mean.dtype).reshape(())
        w = torch.clamp(1.0 / (self.count[i] + 1.0), min=MOMENTS_MIN_MOMENTUM) * seen
        self.mean[i].lerp_(mean.to(self.mean.dtype), w)
        self.var[i].lerp_(var.to(self.var.dtype), w)
        self.count[i] += seen

    def standardise(self, k: str, x: torch.Tensor) -> torch.Tensor:
        """x [B, d] in units of target k's running std, centred on its running mean."""
        i = self.modalities.index(k)
        return standardise(x, self.mean[i], self.var[i])


class Predictors(nn.Module):
    """The heads h_k, the EMA target fuser and the target moments of one trained encoder (what
    `monitor.safetensors` holds). `target_norm`: "batch" if the heads predict standardised targets."""

    def __init__(self, config: KeplerEncoderConfig, mode: str = "encoder", hidden_mult: int = 1, target_norm: str = "none"):
        super().__init__()
        if mode not in TARGET_MODES:
            raise ValueError(f"predictor target mode must be one of {TARGET_MODES}, got {mode!r}")
        if target_norm not in TARGET_NORMS:
            raise ValueError(f"predictor target_norm must be one of {TARGET_NORMS}, got {target_norm!r}")
        self.mode, self.hidden_mult, self.target_norm = mode, hidden_mult, target_norm
        modalities = present(config.scene_dim > 0)
        self.heads = make_heads(config.dim, hidden_mult, modalities)
        self.target_fuser = KeplerFuser(config)
        self.moments = TargetMoments(config.dim, modalities)

    def error(self, k: str, latent: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """|| h_k(latent) - target_k ||^2 / d in units of target k's variance, [B]: with raw-target heads the
        prediction and the target are both standardised by the running moments (the same difference,
        rescaled per channel); with standardised-target heads only the target is."""
        prediction = self.heads[k](latent)
        if self.target_norm == "none":
            prediction = self.moments.standardise(k, prediction)
        return (prediction - self.moments.standardise(k, target)).square().mean(-1)


def save_predictors(folder: str | Path, predictors: Predictors) -> Path:
    """Write monitor.safetensors (heads.*, target_fuser.*, moments.*) and monitor.json into an encoder folder."""
    folder = Path(folder)
    state = predictors.state_dict()
    save_file({k: v.detach().cpu().contiguous() for k, v in state.items()}, str(folder / PREDICTORS_WEIGHTS), metadata={"format": "pt"})
    meta = {"format": PREDICTORS_FORMAT, "version": PREDICTORS_VERSION, "target": predictors.mode,
            "head_hidden_mult": int(predictors.hidden_mult), "target_norm": predictors.target_norm}
    (folder / PREDICTORS_CONFIG).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return folder / PREDICTORS_WEIGHTS


def load_predictors(folder: str | Path, config: KeplerEncoderConfig) -> Predictors:
    """Strictly load monitor.safetensors + monitor.json of an encoder folder (any mismatch names the file)."""
    folder = Path(folder)
    meta_path, weights = folder / PREDICTORS_CONFIG, folder / PREDICTORS_WEIGHTS
    if not weights.is_file() or not meta_path.is_file():
        raise FileNotFoundError(f"{folder}: no {PREDICTORS_WEIGHTS} + {PREDICTORS_CONFIG} (the predictor heads and EMA "
                                "target); encoders exported by kepler-train write them beside model.safetensors")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{meta_path}: not valid JSON ({err})") from err
    if meta.get("format") != PREDICTORS_FORMAT or meta.get("version") not in (1, PREDICTORS_VERSION):
        raise ValueError(f"{meta_path}: not a {PREDICTORS_FORMAT} v1 or v{PREDICTORS_VERSION} file")
    predictors = Predictors(config, meta["target"], int(meta["head_hidden_mult"]), meta.get("target_norm", "none"))
    hub.load_weights_strict(predictors, weights, skip_prefixes=("moments.",) if meta["version"] == 1 else ())
    return predictors.eval().requires_grad_(False)
