"""The extractor interface, below both `extractors` (the named options) and `linear_head` (one of them),
so that neither imports the other's module for it."""

from __future__ import annotations

import weakref

from lerobot_kepler.model.backbone import FrozenViTBackbone


class Extractor:
    """One extractor: `outputs` feature names, a `backbone` whose patch tokens it reads (or None),
    `cache_key`, and `__call__(tokens [B, Nv, Dv] | None, images [B, H, W, 3] uint8, packet | None)`
    -> {output name: [B, D] float32}."""

    backbone: FrozenViTBackbone | None = None
    outputs: tuple[str, ...] = ()
    cache_key: str = ""
    label: str | None = None  # the report's name for the (first) output; None = the report's default


_BACKBONE_KEYS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def backbone_key(backbone: FrozenViTBackbone) -> str:
    """Backbones with equal weights share one forward pass per batch (hash computed once each)."""
    if backbone not in _BACKBONE_KEYS:
        _BACKBONE_KEYS[backbone] = backbone.weights_hash()
    return _BACKBONE_KEYS[backbone]
