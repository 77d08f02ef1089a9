"""The training objective (Section "Training objective"): eq. (2) plus per-modality and joint SIGReg.

    L = w_pred * sum_k L_pred,k + w_sig * (sum_k SIGReg(u_k) + SIGReg(z)),   k in {v, m, e[, s]}
    L_pred,k = mean over samples with modality k of || h_k(z^(\\k)) - sg[target_k] ||^2 / d

- z^(\\k): the fused latent with modality k hidden (eq. (8)); h_k: per-modality MLP predictor head.
- target_k, `target="encoder"` (eq. (2) as written: sg[f̄(x_k)]): the EMA encoder's fused latent with
  only modality k visible. `target="projection"` (the reading of the Figure "training objective"
  caption, "an EMA copy of that modality's projection"): the mean over k's valid tokens of the EMA
  copy of k's projection T_k (eq. (4)).
- u_k: modality k's embedding before fusion, the mean of its valid projected tokens T_k [B, d].
- The ee terms use only samples with a valid ee row: robots without a force sensor (Franka) have an
  all-False ee mask (lerobot_kepler.spec.packet), as do frames whose high-rate window is empty. The ee
  (and motor) SIGReg runs only when the global batch holds at least `min_sigreg_samples` of them.
- The squared error is averaged over the d channels (MSE, as the Figure caption writes it).
- The scene s (object and goal positions, an encoder with `scene_dim > 0` only) is one more masked
  modality, with the same terms as m and e: hidden in z^(\\s) and in z_v, its EMA target predicted by
  h_s, its SIGReg on samples that have it. Where the dataset has no scene the encoder has none, and every
  term is the one of the three-modality objective.

Named settings (`ObjectiveConfig.named`, `kepler-train --objective`), see `OBJECTIVES`:
- `paper`: the above, exactly.
- `export_terms`: z_v = z^(\\{m,e}) (the exported latent) is one more online mask variant, and
  h_m(z_v), h_e(z_v) predict the motor and ee targets: the paper's point (ii), "keep z_v informative
  of body state despite dropping x_m, x_e", as a loss term instead of a hope.
- `subsets`: I-JEPA-style, each sample hides `subset_draws` distinct non-empty proper subsets S of
  {v, m, e} (z_v is S = {m, e}); h_k(z^(\\S)) predicts every k in S.

One step shares work across the hide-variants: the context is projected once (`fuser.embed`) and
all latents are one batched attention with per-row masks (`fuser.pool` with [V, B, N] masks),
likewise the EMA targets. `reference.py` is the straightforward version of `paper`.

Under torch.distributed every term equals its value on the global batch: SIGReg all-reduces its
statistics (sigreg.py), masked means divide by the global count (`_masked_mean`) and batch-standardised
targets use global moments (`_moments`).
The running target moments (`TargetMoments`, updated in training mode) are saved with the heads.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass, fields

import torch
import torch.distributed as dist
from torch import nn

from lerobot_kepler.model.fuser import Context, KeplerFuser
from lerobot_kepler.model.predictors import (BASE_MODALITIES, Predictors, TargetMoments, make_heads, modality_targets, pooled_modality,
                                             prediction_error, standardise)
from lerobot_kepler.training.ema import ema_update, make_target, momentum_at
from lerobot_kepler.losses.sigreg import SlicedEppsPulley, global_count
from lerobot_kepler.spec.latents import ONLINE, Z_V, variants


def proper_subsets(modalities: tuple[str, ...]) -> list[tuple[str, ...]]:
    """The non-empty proper subsets of `modalities` (the `subsets` hidden sets), smallest first."""
    return [s for n in range(1, len(modalities)) for s in itertools.combinations(modalities, n)]


# The `subsets` hidden sets of an encoder without a scene: the 6 non-empty proper subsets of {v, m, e}
# (with a scene, the 14 of {v, m, e, s}: `proper_subsets`).
SUBSETS = proper_subsets(BASE_MODALITIES)

# Named objectives: ObjectiveConfig field overrides. Where the paper is silent the choice is ours,
# each made by a measurement (see docs/training.md "Objectives" and ObjectiveConfig's docstring).
# Measured (7-config synthetic corpus, 5 scenes x 50 frames, tiny random ViT, d=64, batch 32,
# held-out ridge R^2 of z_v on motor vs the same fuser with its weights shuffled, epoch 8):
#   paper                                   0.005 vs -0.216, z_v RankMe 4.9 / 64
#   export_terms alone (8 ep, batch 64)    -0.091 vs -0.136, RankMe 2.8 (its terms fall to 0.008: the
#                                            EMA targets carry nothing to predict, target RankMe 2-3)
#   export_terms + batch targets + SIGReg(z_v) 0.115 vs -0.148, RankMe 4.4  -> the `export_terms` setting
# `subsets` takes the same two settings (batch targets; SIGReg on all its latents, which include the
# online copies of the EMA-target latents); it was measured for 2 epochs only (R^2 -0.109, RankMe 2.8).
OBJECTIVES = {
    "paper": {},
    "export_terms": {"export_terms": True, "target_norm": "batch", "sigreg_latents": "z+z_v"},
    "subsets": {"hidden_sets": "subsets", "target_norm": "batch", "sigreg_latents": "all"},
}
# The default is `export_terms`, the variant that measures best on z_v, the latent the package exports.
# Demo corpus, the demo's self-pretrained backbone and recipe (20 epochs of batch 64), 3 seeds
# (examples/objective_comparison.py -> examples/results/objective_comparison.json; README "Objectives";
# held-out ridge, robot mean, paired cluster bootstrap of the seed mean):
#   z_v motor R^2: export_terms 0.522, subsets 0.407 (1 seed), paper 0.330, vision-only control 0.317;
#   export_terms - paper +0.192 [+0.129, +0.257]; against its own weight-shuffled copy export_terms
#   +0.202 [+0.105, +0.296] (random-init backbone: +0.515), paper +0.041 [-0.076, +0.143].
# Its heads predict batch-standardised targets; the running target moments saved with them
# (predictors.TargetMoments) let the monitor score one frame in the same units.
DEFAULT_OBJECTIVE = "export_terms"
# What the joint SIGReg sees: "z" (the paper), "z+z_v" (also the exported latent), "all" (every online
# latent of the step, averaged into one term: with `subsets` these include the online copies of the
# only-k-visible latents that serve as EMA targets, which no term of the paper regularises).
SIGREG_LATENTS = ("z", "z+z_v", "all")


@dataclass
class ObjectiveConfig:
    """Loss settings. Sources of the defaults:
    - target "encoder": eq. (2) as written ("projection": the Figure "training objective" caption).
    - pred_weight 0.95, sigreg_weight 0.05: LeJEPA's (1 - lambda) * prediction + lambda * SIGReg with
      lambda = 0.05 (LeJEPA's range 0.02-0.05; the Kepler paper gives no weights).
    - num_slices 256: LeJEPA reference code (256 or 1024).
    - EMA 0.996 -> 1.0, cosine over training: DINO / stable-pretraining (I-JEPA: linear).
    - head_hidden_mult 1: MLP heads d -> d -> d keep the trainable total near the paper's ~2M at d=256.
    - min_sigreg_samples 16: the paper says "enough" force-sensored samples without a number.
    - export_terms / hidden_sets / target_norm / sigreg_export: off in `paper` (module docstring).
      target_norm "batch": each target channel standardised over the batch's samples that have k,
      so a prediction term is the fraction of the target's variance left unexplained (a target with
      a large constant part otherwise makes every prediction trivially cheap). sigreg_latents: see
      SIGREG_LATENTS (the paper regularises only u_k and z).
    """

    name: str = "paper"
    target: str = "encoder"
    pred_weight: float = 0.95
    sigreg_weight: float = 0.05
    num_slices: int = 256
    min_sigreg_samples: int = 16
    ema_start: float = 0.996
    ema_end: float = 1.0
    ema_schedule: str = "cosine"
    head_hidden_mult: int = 1
    export_terms: bool = False
    hidden_sets: str = "single"
    subset_draws: int = 3
    target_norm: str = "none"
    sigreg_latents: str = "z"
    # False: the joint-SIGReg ablation (paper, Appendix "Secondary ablations": "removing the joint-SIGReg
    # term"): SIGReg(z) leaves the loss (it is still logged, detached, to show where z drifts without it);
    # the per-modality terms and any further latents of `sigreg_latents` (z_v, ...) stay.
    joint_sigreg: bool = True

    def __post_init__(self):
        if self.target not in ("encoder", "projection"):
            raise ValueError(f"ObjectiveConfig.target must be 'encoder' or 'projection', got {self.target!r}")
        if self.hidden_sets not in ("single", "subsets"):
            raise ValueError(f"ObjectiveConfig.hidden_sets must be 'single' or 'subsets', got {self.hidden_sets!r}")
        if self.target_norm not in ("none", "batch"):
            raise ValueError(f"ObjectiveConfig.target_norm must be 'none' or 'batch', got {self.target_norm!r}")
        if self.sigreg_latents not in SIGREG_LATENTS:
            raise ValueError(f"ObjectiveConfig.sigreg_latents must be one of {SIGREG_LATENTS}, got {self.sigreg_latents!r}")
        if not 1 <= self.subset_draws <= len(SUBSETS):
            raise ValueError(f"ObjectiveConfig.subset_draws must be in 1..{len(SUBSETS)}, got {self.subset_draws}")

    @classmethod
    def named(cls, name: str, **overrides) -> ObjectiveConfig:
        """The named objective `name` (a key of OBJECTIVES) with field overrides."""
        if name not in OBJECTIVES:
            raise ValueError(f"unknown objective {name!r}; choose from {sorted(OBJECTIVES)}")
        known = {f.name for f in fields(cls)}
        if unknown := sorted(set(overrides) - known):
            raise ValueError(f"unknown ObjectiveConfig fields {unknown}")
        return cls(**{**OBJECTIVES[name], **overrides, "name": name})

    @property
    def online_export(self) -> bool:
        """Whether z_v is one of the online mask variants."""
        return self.export_terms or self.sigreg_latents != "z"

    def to_dict(self) -> dict:
        return asdict(self)


def _world_size() -> int:
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def _all_reduce(t: torch.Tensor) -> torch.Tensor:
    if _world_size() > 1:
        dist.all_reduce(t)
    return t


def _masked_mean(values: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, int]:
    """Mean of values[valid] over the global batch, written so that DDP's averaging of the ranks'
    gradients gives the gradient of the global mean: world_size * local sum / global count."""
    count = global_count(int(valid.sum()), values.device)
    if count == 0:
        return values.sum() * 0.0, 0
    return values[valid].sum() * (_world_size() / count), count


@torch.no_grad()
def _moments(target: torch.Tensor, present: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Global-batch count [1], per-channel mean and variance [d] of target [B, d] over the present rows."""
    w = present.to(target.dtype)[:, None]
    moments = _all_reduce(torch.cat([w.sum(0), (target * w).sum(0), (target.square() * w).sum(0)]))
    d = target.shape[1]
    n, s1, s2 = moments[:1], moments[1 : d + 1], moments[d + 1 :]
    mean = s1 / n.clamp(min=1.0)
    return n, mean, (s2 / n.clamp(min=1.0) - mean.square()).clamp(min=0.0)


def subset_attend(ctx: Context, draws: torch.Tensor, modalities: tuple[str, ...] = BASE_MODALITIES) -> tuple[torch.Tensor, torch.Tensor]:
    """Masks for per-sample hidden sets: draws [D, B] indices into proper_subsets(modalities) -> attend
    [D, B, N] (True = may attend) and hidden [D, B, K] (whether modality k is hidden in that row's set)."""
    table = torch.tensor([[k in s for k in modalities] for s in proper_subsets(modalities)])
    hidden = table.to(draws.device)[draws]  # [D, B, K]
    member = torch.zeros(len(modalities), ctx.tokens.shape[1], dtype=torch.bool, device=draws.device)
    for i, k in enumerate(modalities):
        member[i, ctx.slices[k]] = True
    hide_tokens = (hidden.float() @ member.float()) > 0  # [D, B, N]
    return ctx.valid[None] & ~hide_tokens, hidden


class KeplerObjective(nn.Module):
    """Online fuser + predictor heads (trained) and the EMA target fuser (not trained).

    `forward(batch, step)` -> dict of scalar losses with "loss" the total; batch holds
    vision_tokens [B, N_v, D_v], motor [B, 1, 8, 3], motor_mask [B, 8, 3], ee [B, 13, 15], ee_mask [B, 13],
    and for an encoder with a scene, scene [B, S] and scene_mask [B, S] (absent: no sample has a scene).
    """

    def __init__(self, fuser: KeplerFuser, config: ObjectiveConfig):
        super().__init__()
        self.config = config
        self.fuser = fuser
        dim = fuser.config.dim
        self.modalities = fuser.modalities  # v, m, e[, s]
        self.heads = make_heads(dim, config.head_hidden_mult, self.modalities)  # h_k live in lerobot_kepler.model.predictors (they travel with the encoder)
        self.target_fuser = make_target(fuser)
        self.moments = TargetMoments(dim, self.modalities)  # running target moments: they travel with the heads (predictors.py)
        self.sigreg = SlicedEppsPulley(config.num_slices)

    def train(self, mode: bool = True):
        super().train(mode)
        self.target_fuser.eval()
        return self

    def predictors(self) -> Predictors:
        """The heads, EMA target and target moments as the `Predictors` that travel with the encoder."""
        cfg = self.config
        out = Predictors(self.fuser.config, cfg.target, cfg.head_hidden_mult, cfg.target_norm)
        out.heads, out.target_fuser, out.moments = self.heads, self.target_fuser, self.moments
        return out

    @torch.no_grad()
    def targets(self, batch: dict) -> dict[str, torch.Tensor]:
        """sg[target_k] [B, d] for each modality k (stop-gradient: computed without autograd)."""
        return modality_targets(self.target_fuser, batch_streams(batch), self.config.target)

    def online_latents(self, ctx: Context, step: int) -> tuple[dict[str, torch.Tensor], dict]:
        """All online latents of one step from one batched attention: {z, v, m, e[, s][, z_v]} each [B, d]
        (v = z^(\\v), ...), and for `subsets` the drawn latents [D, B, d] with their hidden sets."""
        cfg = self.config
        hides = variants(ONLINE, self.modalities) if cfg.hidden_sets == "single" else {"z": ()}
        if cfg.online_export:
            hides["z_v"] = Z_V
        attend = torch.stack([self.fuser.attend_mask(ctx, hide) for hide in hides.values()])
        drawn = {}
        if cfg.hidden_sets == "subsets":
            b = ctx.tokens.shape[0]
            gen = torch.Generator().manual_seed(int(step) * 1009 + (dist.get_rank() if _world_size() > 1 else 0))
            n_sets = len(proper_subsets(self.modalities))
            draws = torch.rand(b, n_sets, generator=gen).argsort(1)[:, : cfg.subset_draws].T.to(ctx.tokens.device)
            sub_attend, drawn["hidden"] = subset_attend(ctx, draws, self.modalities)
            attend = torch.cat([attend, sub_attend])
        pooled = self.fuser.pool(ctx.tokens, attend)
        latents = dict(zip(hides, pooled[: len(hides)].unbind(0)))
        if drawn:
            drawn["latents"], drawn["attend"] = pooled[len(hides):], attend[len(hides):]
        return latents, drawn

    def forward(self, batch: dict, step: int) -> dict[str, torch.Tensor]:
        ctx = self.fuser.embed(*batch_streams(batch))
        latents, drawn = self.online_latents(ctx, step)
        return self.combine(ctx, latents, self.targets(batch), step, drawn)

    def combine(self, ctx: Context, latents: dict, targets: dict, step: int, drawn: dict | None = None) -> dict[str, torch.Tensor]:
        """The loss terms from the context, the online latents (`online_latents`) and the targets."""
        cfg = self.config
        terms: dict[str, torch.Tensor] = {}
        total = 0.0
        for k in self.modalities:
            pooled, present = pooled_modality(ctx, k)
            n, mean, var = _moments(targets[k], present)
            if self.training:  # the moments the monitor scores with (predictors.TargetMoments)
                self.moments.update(k, mean, var, n)
            target = standardise(targets[k], mean, var) if cfg.target_norm == "batch" else targets[k]
            if cfg.hidden_sets == "single":
                error = prediction_error(self.heads[k], latents[k], target)  # eq. (2), per sample
                terms[f"pred_{k}"], count = _masked_mean(error, present)
            else:  # every drawn set that hides k, on samples with k and with something left to see
                i = self.modalities.index(k)
                sees = drawn["attend"].any(-1)  # [D, B]: any valid token visible
                error = torch.stack([prediction_error(self.heads[k], z, target) for z in drawn["latents"]])
                terms[f"pred_{k}"], _ = _masked_mean(error, drawn["hidden"][..., i] & present & sees)
                count = global_count(int(present.sum()), pooled.device)
            total = total + cfg.pred_weight * terms[f"pred_{k}"]
            if cfg.export_terms and k != "v":  # h_k(z_v): state (and scene) from pixels alone
                terms[f"pred_{k}_zv"], _ = _masked_mean(prediction_error(self.heads[k], latents["z_v"], target), present)
                total = total + cfg.pred_weight * terms[f"pred_{k}_zv"]
            if k == "v" or count >= cfg.min_sigreg_samples:
                terms[f"sigreg_{k}"] = self.sigreg(pooled, step, valid=present)
            else:  # too few samples for a meaningful test: the term is skipped this step
                terms[f"sigreg_{k}"] = pooled.sum() * 0.0
            total = total + cfg.sigreg_weight * terms[f"sigreg_{k}"]
        terms["sigreg_z"] = self.sigreg(latents["z"], step)
        if cfg.joint_sigreg:
            total = total + cfg.sigreg_weight * terms["sigreg_z"]
        else:
            terms["sigreg_z"] = terms["sigreg_z"].detach()
        if cfg.sigreg_latents != "z":
            extra = [self.sigreg(latents["z_v"], step)]
            if cfg.sigreg_latents == "all":
                extra += [self.sigreg(latents[k], step) for k in self.modalities if k in latents]
                if drawn:
                    sees = drawn["attend"].any(-1)
                    extra += [self.sigreg(z, step, valid=ok) for z, ok in zip(drawn["latents"], sees) if ok.any()]
            terms["sigreg_latents"] = torch.stack(extra).mean()
            total = total + cfg.sigreg_weight * terms["sigreg_latents"]
        terms["loss"] = total
        return terms

    @torch.no_grad()
    def update_target(self, step: int, total_steps: int) -> float:
        """EMA step after the optimizer step; returns the momentum used."""
        cfg = self.config
        momentum = momentum_at(step, total_steps, cfg.ema_start, cfg.ema_end, cfg.ema_schedule)
        ema_update(self.target_fuser, self.fuser, momentum)
        return momentum


def batch_streams(batch: dict) -> tuple[torch.Tensor, ...]:
    """`KeplerFuser.embed`'s inputs from a batch: the five packet streams, and the scene where it has one."""
    streams = (batch["vision_tokens"], batch["motor"], batch["motor_mask"], batch["ee"], batch["ee_mask"])
    return (*streams, batch["scene"], batch["scene_mask"]) if "scene" in batch else streams
