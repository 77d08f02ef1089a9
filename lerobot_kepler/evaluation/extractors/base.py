"""The extractor interface that every named option implements, and the rules for its output names.

An output name is "<feature>" or, for one of several training seeds, "<feature>#<seed>" (`SEED_SEP`);
`by_seed` groups the seeds of one feature and `feature_labels` reads the report label each extractor
carries. `CallableFeature` makes any function of images an extractor (for Python callers).
"""

from __future__ import annotations

import weakref

import numpy as np

from lerobot_kepler.model.backbone import FrozenViTBackbone


class Extractor:
    """One extractor: `outputs` feature names, a `backbone` whose patch tokens it reads (or None),
    `cache_key`, and `__call__(tokens [B, Nv, Dv] | None, images [B, H, W, 3] uint8, packet | None)`
    -> {output name: [B, D] float32}."""

    backbone: FrozenViTBackbone | None = None
    outputs: tuple[str, ...] = ()
    cache_key: str = ""
    label: str | None = None  # the report's name for the (first) output; None = the report's default


SEED_SEP = "#"  # "kepler.z_v#2" = feature kepler.z_v of the encoder of training seed 2

_BACKBONE_KEYS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def backbone_key(backbone: FrozenViTBackbone) -> str:
    """Backbones with equal weights share one forward pass per batch (hash computed once each)."""
    if backbone not in _BACKBONE_KEYS:
        _BACKBONE_KEYS[backbone] = backbone.weights_hash()
    return _BACKBONE_KEYS[backbone]


def by_seed(features: dict[str, np.ndarray]) -> dict[str, list[np.ndarray]]:
    """{"kepler.z_v#0": a, "kepler.z_v#1": b, "ptvit": c} -> {"kepler.z_v": [a, b], "ptvit": [c]}."""
    grouped: dict[str, list] = {}
    for key in sorted(features, key=lambda k: (k.split(SEED_SEP)[0], int(k.split(SEED_SEP)[1]) if SEED_SEP in k else 0)):
        grouped.setdefault(key.split(SEED_SEP)[0], []).append(features[key])
    return grouped


def feature_labels(extractors: list[Extractor], derived=()) -> dict[str, str]:
    """{feature name: report label} for extractors that carry one; derived PCA features of "ptvit"
    ((name, "pca<d>") entries of `parse_features`) are named after it ("PCA-64 of PT-ViT (random-init ViT)")."""
    from .pca import pca_width

    labels = {ex.outputs[0].split(SEED_SEP)[0]: ex.label for ex in extractors if ex.label}
    for entry in derived:
        if len(entry) == 2 and pca_width(entry[1]) and "ptvit" in labels:
            labels[entry[0]] = f"PCA-{pca_width(entry[1])} of {labels['ptvit']}"
    return labels


class CallableFeature(Extractor):
    """Any function images [B, H, W, 3] uint8 tensor -> [B, D] as a feature. Cached only when a
    `version` string is given (it must change whenever the function does)."""

    def __init__(self, name: str, fn, version: str | None = None):
        self.fn, self.outputs = fn, (name,)
        self.cache_key = f"callable-{name}-{version}" if version else ""

    def __call__(self, tokens, images, packet):
        return {self.outputs[0]: self.fn(images)}
