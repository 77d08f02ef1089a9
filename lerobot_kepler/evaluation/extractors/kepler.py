"""`kepler:DIR`, `vo:DIR`, `shuffled:DIR`: a trained Kepler encoder's latents z_v, z and z_state.

DIR is an encoder folder or a folder of them (training seeds, `encoder_dirs`): one extractor per seed,
its outputs suffixed "#<seed>". The weight-shuffled control permutes the entries of every fuser tensor
(`shuffle_weights`), keeping each tensor's values but none of what training put where.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from lerobot_kepler.model.configuration_kepler import CONFIG_NAME
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.spec.latents import Z_V

from .base import SEED_SEP, Extractor, backbone_key


def encoder_dirs(path: str | Path) -> list[Path]:
    """An encoder folder -> [it]; a folder of encoder folders (seeds) -> them, sorted."""
    path = Path(path)
    if (path / CONFIG_NAME).is_file():
        return [path]
    seeds = sorted(p for p in path.iterdir() if (p / CONFIG_NAME).is_file()) if path.is_dir() else []
    if not seeds:
        raise FileNotFoundError(f"{path}: no {CONFIG_NAME} here or in its subfolders (not a Kepler encoder)")
    return seeds


class KeplerLatents(Extractor):
    """A trained Kepler encoder: z_v, z (all modalities visible) and the state-only latent z_state
    (vision hidden). `vision_only=True` keeps only z_v (the control encoder, generic datasets)."""

    def __init__(self, directory: str | Path, name: str = "kepler", vision_only: bool = False, seed: int = 0,
                 shuffled: bool = False):
        self.directory = Path(directory)
        self.encoder = KeplerEncoder.from_pretrained(self.directory).eval()
        if shuffled:
            shuffle_weights(self.encoder.fuser, seed)
        self.backbone = self.encoder.backbone
        self.vision_only, self.suffix = vision_only, f"{SEED_SEP}{seed}"
        self.latent_names = {"z_v": f"{name}.z_v"} if vision_only else {
            "z_v": f"{name}.z_v", "z": f"{name}.z", "z_hide_v": f"{name}.z_state"}
        self.outputs = tuple(n + self.suffix for n in self.latent_names.values())
        digest = hashlib.sha256((self.directory / "model.safetensors").read_bytes()).hexdigest()[:16]
        # The backbone's key too: the same weights at another backbone precision (fp32, bf16, int8, or
        # "auto" resolved on another CPU) give other tokens, so other latents.
        self.cache_key = (f"kepler-{digest}-{backbone_key(self.backbone)[:12]}-{'v' if vision_only else 'all'}"
                          + (f"-shuffled{seed}" if shuffled else ""))

    @torch.no_grad()
    def __call__(self, tokens, images, packet):
        if packet is None:  # no state streams in this dataset: only z_v exists
            z_v = self.encoder.encode({"vision_tokens": tokens}, hide=Z_V)
            return {self.latent_names["z_v"] + self.suffix: z_v}
        latents = self.encoder.latents({**packet, "vision_tokens": tokens})
        return {name + self.suffix: latents[key] for key, name in self.latent_names.items()}


@torch.no_grad()
def shuffle_weights(module: torch.nn.Module, seed: int) -> torch.nn.Module:
    """Permute the entries of every parameter tensor of `module` in place (one seeded permutation per
    tensor): the weight-shuffled control keeps each tensor's values, so its scale, but none of what
    training put where."""
    gen = torch.Generator().manual_seed(seed)
    for p in module.parameters():
        p.copy_(p.flatten()[torch.randperm(p.numel(), generator=gen)].view_as(p))
    return module
