"""`KeplerEncoder`: frozen ViT backbone + cross-attention fuser, with the pretrained-model API.

    encoder = KeplerEncoder.from_pretrained("user/kepler-encoder")   # or a local folder
    z_v = encoder.encode_images(images)                               # [B, 3, H, W] -> [B, d]
    tokens = encoder.encode_tokens(images)                            # [B, M, d]; tokens.mean(1) == z_v
    z = encoder.encode(packet)                                        # all modalities
    encoder.save_pretrained("out/")                                   # config.json, model.safetensors, README.md

A packet (see `lerobot_kepler.spec.packet`) holds `rgb` images or `vision_tokens` [B, N_v, D_v] (precomputed
patch tokens, e.g. from a feature cache) and optionally motor / motor_mask / ee / ee_mask, and scene /
scene_mask (read by an encoder with `scene_dim > 0` only); an absent state or scene stream enters as
invalid tokens.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from collections.abc import Iterable

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from lerobot_kepler.model import hub
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.fuser import Context, KeplerFuser
from lerobot_kepler.spec.images import as_image_batch
from lerobot_kepler.spec.latents import HIDDEN, Z_V, variants

BACKBONE_PREFIX = "backbone."


class KeplerEncoder(nn.Module):
    def __init__(self, config: KeplerEncoderConfig, load_backbone_weights: bool = True):
        super().__init__()
        self.backbone = FrozenViTBackbone(config, load_weights=load_backbone_weights)
        if config.vision_dim is None:
            config.vision_dim = self.backbone.vision_dim
        elif config.vision_dim != self.backbone.vision_dim:
            raise ValueError(f"config.vision_dim={config.vision_dim} but backbone {config.backbone} gives {self.backbone.vision_dim}")
        self.config = config
        self.fuser = KeplerFuser(config)

    # ---- tokens ---------------------------------------------------------------------------------
    def vision_tokens(self, packet: dict) -> torch.Tensor:
        """Patch tokens [B, N_v, D_v] from `vision_tokens` if cached, else from `rgb` through the backbone."""
        if "vision_tokens" in packet:
            return packet["vision_tokens"].to(self.device, torch.float32)
        if "rgb" in packet:
            return self.backbone(packet["rgb"])
        raise KeyError("packet needs 'rgb' (images) or 'vision_tokens' (patch tokens)")

    def context(self, packet: dict) -> Context:
        """Projected token set of eq. (5); absent motor / ee / scene streams enter as fully invalid tokens."""
        vision = self.vision_tokens(packet)
        b, dev, cfg = vision.shape[0], vision.device, self.config
        motor = packet.get("motor", torch.zeros(b, cfg.motor_rows, cfg.motor_channels, device=dev))
        motor_mask = packet.get("motor_mask", torch.zeros(b, cfg.motor_rows, cfg.motor_channels, dtype=torch.bool, device=dev))
        ee = packet.get("ee", torch.zeros(b, cfg.ee_rows, cfg.ee_channels, device=dev))
        ee_mask = packet.get("ee_mask", torch.zeros(b, cfg.ee_rows, dtype=torch.bool, device=dev))
        return self.fuser.embed(vision, motor.to(dev, torch.float32), motor_mask.to(dev), ee.to(dev, torch.float32), ee_mask.to(dev),
                                packet.get("scene"), packet.get("scene_mask"))

    # ---- latents --------------------------------------------------------------------------------
    def encode(self, packet: dict, hide: Iterable[str] = ()) -> torch.Tensor:
        """z = Fuse(C, M_hide(S)) [B, d] for S = `hide` (eq. (8)); hide=Z_V gives z_v."""
        return self.fuser(self.context(packet), hide=set(hide))

    forward = encode

    def encode_images(self, images) -> torch.Tensor:
        """Vision-only latent z_v [B, d] (eq. (1)) of images, any B, H, W (torch or numpy):

        - [B, 3, H, W] or [B, H, W, 3] is a batch; a 3-D array is ONE image, [3, H, W] or [H, W, 3]
          (a stack of grayscale frames must be made RGB first);
        - uint8 is 0..255; float must lie in [0, 1], anything else is an error (pass uint8 or divide
          by 255); non-finite pixels are an error; an empty batch gives [0, d].
        Images smaller than one backbone patch are refused (internal callers that upsample small crops on
        purpose, such as the linear-head baseline, call the backbone directly).
        The contract lives in `lerobot_kepler.spec.images.as_image_batch`."""
        pixels = as_image_batch(images, patch=self.backbone.patch_size)
        if len(pixels) == 0:
            return torch.zeros(0, self.config.dim, device=self.device)
        return self.encode({"rgb": pixels}, hide=Z_V)

    def encode_tokens(self, images, patch_grid: int | None = None):
        """The vision-only pass's M query outputs before the pool, [B, M, d]: z_v is their mean over M
        (eq. (7)), so `encode_tokens(x).mean(1)` is `encode_images(x)`. Same image contract as
        `encode_images`.

        With `patch_grid=k` also the backbone's patch tokens (before W_v) average-pooled to a k x k grid,
        [B, k*k, D_v] row-major, as a second value (the backbone resizes every frame to its input size, so
        the patch grid, and k's upper bound, is the backbone's)."""
        pixels = as_image_batch(images, patch=self.backbone.patch_size)
        b = len(pixels)
        vision = self.backbone(pixels) if b else torch.zeros(0, 0, self.config.vision_dim, device=self.device)
        if b:
            ctx = self.context({"vision_tokens": vision})
            queries = self.fuser.attend(ctx.tokens, self.fuser.attend_mask(ctx, Z_V))
        else:
            queries = torch.zeros(0, self.config.num_queries, self.config.dim, device=self.device)
        if not patch_grid:
            return queries
        return queries, pooled_patch_grid(vision, self.backbone.vit.patch_embed.grid_size, patch_grid)

    def latents(self, packet: dict) -> dict[str, torch.Tensor]:
        """z, z^(\\k) for each modality k the encoder has (v, m, e[, s]), and z_v (eq. (8)), each [B, d],
        from one shared context."""
        ctx = self.context(packet)
        table = variants(HIDDEN, self.fuser.modalities)
        attend = torch.stack([self.fuser.attend_mask(ctx, hide) for hide in table.values()])
        fused = self.fuser.pool(ctx.tokens, attend)
        return dict(zip(table, fused.unbind(0)))

    # ---- bookkeeping ----------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.fuser.queries.device

    def num_trainable_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    # ---- pretrained-model API -------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path, include_backbone: bool = True) -> Path:
        """Write config.json, model.safetensors and README.md. Self-contained by default; with
        include_backbone=False the file holds only the fuser and loading takes the backbone from
        `config.backbone_weights` (which must then be set)."""
        if not include_backbone and not self.config.backbone_weights:
            raise ValueError("include_backbone=False needs config.backbone_weights: a random backbone must travel with the checkpoint")
        folder = Path(directory)
        folder.mkdir(parents=True, exist_ok=True)
        self.config.save(folder)
        hub.save_weights(self, folder, skip_prefixes=() if include_backbone else (BACKBONE_PREFIX,))
        hub.write_model_card(folder, self.config.to_dict(), self.num_trainable_parameters(), include_backbone)
        return folder

    @classmethod
    def from_pretrained(cls, name_or_path: str | Path, revision: str | None = None, map_location: str = "cpu", **hub_kwargs) -> KeplerEncoder:
        """Load from a local folder or a hub repo id (optionally at `revision`); strict about keys and shapes."""
        folder = hub.resolve_checkpoint(name_or_path, revision=revision, **hub_kwargs)
        config = KeplerEncoderConfig.load(folder)
        weights = folder / hub.WEIGHTS_NAME
        self_contained = hub.has_prefix(weights, BACKBONE_PREFIX)
        if not self_contained and not config.backbone_weights:
            raise ValueError(f"{weights}: holds no backbone weights and {folder / 'config.json'} names no backbone_weights")
        model = cls(config, load_backbone_weights=not self_contained)
        hub.load_weights_strict(model, weights, skip_prefixes=() if self_contained else (BACKBONE_PREFIX,))
        return model.to(map_location).eval()

    def push_to_hub(self, repo_id: str, private: bool | None = None, commit_message: str = "Upload Kepler encoder", **hub_kwargs) -> str:
        """Save to a temporary folder and upload it as `repo_id`; returns the commit URL."""
        from huggingface_hub import HfApi

        api = HfApi(**hub_kwargs)
        api.create_repo(repo_id, private=private, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            self.save_pretrained(tmp)
            return str(api.upload_folder(repo_id=repo_id, folder_path=tmp, commit_message=commit_message))


def pooled_patch_grid(vision: torch.Tensor, grid_size: tuple[int, int], k: int) -> torch.Tensor:
    """Patch tokens [B, rows*cols, D_v] on a `grid_size` = (rows, cols) grid -> their k x k average pool [B, k*k, D_v]."""
    rows, cols = grid_size
    if k < 1 or k > min(rows, cols):
        raise ValueError(f"patch_grid={k}: must be between 1 and the frame's patch grid {rows}x{cols}")
    if vision.shape[0] == 0:
        return vision.new_zeros(0, k * k, vision.shape[-1])
    grid = rearrange(vision, "b (h w) c -> b c h w", h=rows, w=cols)
    return rearrange(F.adaptive_avg_pool2d(grid, k), "b c h w -> b (h w) c")
