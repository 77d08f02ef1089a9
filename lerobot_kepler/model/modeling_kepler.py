"""`KeplerEncoder`: frozen ViT backbone + cross-attention fuser, with the pretrained-model API.

    encoder = KeplerEncoder.from_pretrained("user/kepler-encoder")   # or a local folder
    z_v = encoder.encode_images(images)                               # [B, 3, H, W] -> [B, d]
    tokens = encoder.encode_tokens(images)                            # [B, M, d]; tokens.mean(1) == z_v
    z = encoder.encode(packet)                                        # all modalities
    encoder.save_pretrained("out/")                                   # config.json, model.safetensors, README.md
    encoder.push_to_hub("user/kepler-encoder")                        # the same files, uploaded (huggingface_hub)

A packet (see `lerobot_kepler.spec.packet`) holds `rgb` images or `vision_tokens` [B, N_v, D_v] (precomputed
patch tokens, e.g. from a feature cache) and optionally motor / motor_mask / ee / ee_mask, and scene /
scene_mask (read by an encoder with `scene_dim > 0` only); an absent state or scene stream enters as
invalid tokens.
"""

from __future__ import annotations

from collections.abc import Iterable
from contextlib import contextmanager
from pathlib import Path

import torch
import torch.nn.functional as F
from einops import rearrange
from huggingface_hub import ModelCard, PyTorchModelHubMixin
from torch import nn

from lerobot_kepler.model import card, hub
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.fuser import Context, KeplerFuser
from lerobot_kepler.spec.images import as_image_batch
from lerobot_kepler.spec.latents import HIDDEN, Z_V, variants

BACKBONE_PREFIX = "backbone."


class KeplerEncoder(nn.Module, PyTorchModelHubMixin, **card.MIXIN_CARD):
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

    # ---- pretrained-model API (huggingface_hub.PyTorchModelHubMixin) -----------------------------------
    # The mixin gives save_pretrained / push_to_hub / from_pretrained their hub signatures and the model card;
    # the Kepler parts are `_save_pretrained` (config.json from KeplerEncoderConfig, safetensors with or without
    # the backbone) and `_from_pretrained` (hub.local_or_hub / HubError resolution, strict config and weights).
    def save_pretrained(self, save_directory: str | Path | None = None, *, config: dict | KeplerEncoderConfig | None = None,
                        repo_id: str | None = None, push_to_hub: bool = False, model_card_kwargs: dict | None = None,
                        include_backbone: bool | None = None, **push_to_hub_kwargs) -> Path | str:
        """Write config.json, model.safetensors and README.md (the model card) to `save_directory`; returns it,
        or with push_to_hub=True the commit URL of `repo_id` (default: the folder's name).

        Self-contained by default; with include_backbone=False the file holds only the fuser and loading takes
        the backbone from `config.backbone_weights` (which must then be set). `config`, if given, must be this
        encoder's config (it alone determines the model). An existing README.md is replaced: a card left by an
        earlier save would describe other weights. `directory=` is the deprecated name of `save_directory`."""
        save_directory = hub.renamed_argument(push_to_hub_kwargs, "directory", "save_directory", save_directory, "save_pretrained")
        if config is not None:
            hub.check_same_config(config, self.config)
        folder = Path(save_directory)
        with self._backbone_in_file(include_backbone):
            if push_to_hub:  # the mixin's push saves again, in a temporary folder: it must write the same file
                push_to_hub_kwargs["include_backbone"] = self._include_backbone
            (folder / hub.CARD_NAME).unlink(missing_ok=True)
            pushed = super().save_pretrained(folder, config=config, repo_id=repo_id, push_to_hub=push_to_hub,
                                             model_card_kwargs=model_card_kwargs, **push_to_hub_kwargs)
        return pushed if push_to_hub else folder

    def push_to_hub(self, repo_id: str, *, include_backbone: bool | None = None, **kwargs) -> str:
        """Save to a temporary folder and upload it as `repo_id` (created if missing); returns the commit URL.
        The keywords are `PyTorchModelHubMixin.push_to_hub`'s (commit_message, private, token, branch,
        create_pr, allow/ignore/delete_patterns, model_card_kwargs) plus `include_backbone` (save_pretrained's)."""
        kwargs.setdefault("commit_message", "Upload Kepler encoder")
        kwargs["model_card_kwargs"] = {"repo_id": repo_id, **(kwargs.get("model_card_kwargs") or {})}  # the card's snippet
        with self._backbone_in_file(include_backbone):
            return super().push_to_hub(repo_id, **kwargs)

    @contextmanager
    def _backbone_in_file(self, include: bool | None):
        """`include_backbone` for the saves inside (None: the one in effect, default True); the mixin calls
        `_save_pretrained(folder)` with no options, so the choice travels on the instance."""
        previous = self._include_backbone
        include = previous if include is None else include
        if not include and not self.config.backbone_weights:
            raise ValueError("include_backbone=False needs config.backbone_weights: a random backbone must travel with the checkpoint")
        self.__dict__["_include_backbone"] = include
        try:
            yield
        finally:
            self.__dict__["_include_backbone"] = previous

    @property
    def _include_backbone(self) -> bool:
        return self.__dict__.get("_include_backbone", True)

    def _save_pretrained(self, save_directory: Path) -> None:
        self.config.save(save_directory)
        hub.save_weights(self, save_directory, skip_prefixes=() if self._include_backbone else (BACKBONE_PREFIX,))

    def generate_model_card(self, *args, **kwargs) -> ModelCard:
        """The mixin's card (metadata of `card.MIXIN_CARD`) with this encoder's facts; `model_card_kwargs`
        given to save_pretrained / push_to_hub override the template's fields (e.g. repo_id)."""
        context = card.card_context(self.config, self.num_trainable_parameters(), self._include_backbone)
        model_card = super().generate_model_card(*args, **{**context, **kwargs})
        model_card.data.datasets = self.config.trained_datasets
        return model_card

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path: str | Path | None = None, *, force_download: bool = False,
                        token: str | bool | None = None, cache_dir: str | Path | None = None, local_files_only: bool = False,
                        revision: str | None = None, **model_kwargs) -> KeplerEncoder:
        """Load from a local folder or a hub repo id (optionally at `revision`); strict about keys and shapes.
        `model_kwargs`: map_location (default "cpu"). `name_or_path=` is the deprecated name of the first argument.

        The mixin's own from_pretrained is not used: it reads config.json leniently (unknown fields dropped,
        unreadable JSON unnamed) and sends a mistyped local path to the hub; `_from_pretrained` does both here."""
        name = hub.renamed_argument(model_kwargs, "name_or_path", "pretrained_model_name_or_path",
                                    pretrained_model_name_or_path, "from_pretrained")
        return cls._from_pretrained(model_id=name, revision=revision, cache_dir=cache_dir, force_download=force_download,
                                    local_files_only=local_files_only, token=token, **model_kwargs)

    @classmethod
    def _from_pretrained(cls, *, model_id: str | Path, revision: str | None, cache_dir: str | Path | None, force_download: bool,
                         local_files_only: bool, token: str | bool | None, map_location: str = "cpu", strict: bool = True) -> KeplerEncoder:
        if not strict:
            raise ValueError("strict=False: a Kepler checkpoint loads only when it matches its config.json exactly")
        folder = hub.resolve_checkpoint(model_id, revision=revision, cache_dir=cache_dir, force_download=force_download,
                                        local_files_only=local_files_only, token=token)
        config = KeplerEncoderConfig.load(folder)
        weights = folder / hub.WEIGHTS_NAME
        self_contained = hub.has_prefix(weights, BACKBONE_PREFIX)
        if not self_contained and not config.backbone_weights:
            raise ValueError(f"{weights}: holds no backbone weights and {folder / 'config.json'} names no backbone_weights")
        model = cls(config, load_backbone_weights=not self_contained)
        hub.load_weights_strict(model, weights, skip_prefixes=() if self_contained else (BACKBONE_PREFIX,))
        return model.to(map_location).eval()


def pooled_patch_grid(vision: torch.Tensor, grid_size: tuple[int, int], k: int) -> torch.Tensor:
    """Patch tokens [B, rows*cols, D_v] on a `grid_size` = (rows, cols) grid -> their k x k average pool [B, k*k, D_v]."""
    rows, cols = grid_size
    if k < 1 or k > min(rows, cols):
        raise ValueError(f"patch_grid={k}: must be between 1 and the frame's patch grid {rows}x{cols}")
    if vision.shape[0] == 0:
        return vision.new_zeros(0, k * k, vision.shape[-1])
    grid = rearrange(vision, "b (h w) c -> b c h w", h=rows, w=cols)
    return rearrange(F.adaptive_avg_pool2d(grid, k), "b c h w -> b (h w) c")
