"""The CLI form of the named options (`--features`, comma-separated) -> extractors.

`feature_entries` checks the names alone (no file is read), so `kepler-probe` refuses a duplicate before
anything loads; `with_controls` adds the controls a Kepler encoder is read against; `parse_features`
builds the extractors, one backbone shared by every feature that reads it.
"""

from __future__ import annotations

from lerobot_kepler.model.backbone import FrozenViTBackbone

from .base import Extractor
from .kepler import KeplerLatents, encoder_dirs
from .linear_head import LinearHeadFeature
from .pca import check_width, pca_width
from .pixels import PIXELS_SIZE, RawPixels
from .ptvit import PTViT, backbone_config


def feature_entries(text: str) -> list[tuple[str, str, str, str]]:
    """CLI --features -> [(entry, NAME or "", kind, argument)]; a ValueError when two entries would give
    features of one name (`pixels,pixels`, `a=kepler:DIR,a=pixels`): each would overwrite the other's
    columns and cache. Checks names only (no file is read), so it runs before any loading."""
    entries, seen = [], {}
    for raw in filter(None, (t.strip() for t in text.split(","))):
        name, _, body = raw.partition("=") if "=" in raw.split(":")[0] else ("", "", raw)
        kind, _, arg = body.partition(":")
        key = name or kind
        if key in seen:
            raise ValueError(f"--features: feature name {key!r} is given twice ({seen[key]!r} and {raw!r}); "
                             f"name one of them with NAME=..., e.g. {key}_2={body}")
        seen[key] = raw
        entries.append((raw, name, kind, arg))
    return entries


def with_controls(text: str) -> str:
    """--features plus the controls every learning claim is read against, where they are missing: the
    first unnamed Kepler encoder's weight-shuffled copy (`shuffled:DIR`) and the raw-pixel floor
    (`pixels`). Unchanged when no unnamed `kepler:DIR` is given."""
    entries = feature_entries(text)
    kepler = [arg for _, name, kind, arg in entries if kind == "kepler" and not name]
    if not kepler:
        return text
    kinds = {kind for _, _, kind, _ in entries}
    names = {name or kind for _, name, kind, _ in entries}  # a NAME=... may already use a control's name
    extra = ([f"shuffled:{kepler[0]}"] if not {"shuffled"} & (kinds | names) else []) + \
        (["pixels"] if not {"pixels"} & (kinds | names) else [])
    return ",".join([text, *extra]) if extra else text


def parse_features(text: str, backbone: str | None = None) -> tuple[list[Extractor], list[tuple]]:
    """CLI --features -> (extractors, derived: (name, "pca<d>") for a PCA of PT-ViT, or
    ("linhead-train", name, backbone) for a head still to train); see the package docstring.

    PT-ViT (and so PCA-d) uses the first Kepler encoder's frozen backbone when one is given, else
    `backbone` (a timm name or weights). A PCA at least as wide as that backbone is refused here."""
    kepler, pixels, others, derived = [], [], [], []
    for raw, name, kind, arg in feature_entries(text):
        if kind in ("kepler", "vo", "shuffled"):
            if not arg:
                raise ValueError(f"feature {raw!r}: needs a directory ({kind}:DIR)")
            kepler += [KeplerLatents(d, name or kind, vision_only=kind == "vo", seed=s, shuffled=kind == "shuffled")
                       for s, d in enumerate(encoder_dirs(arg))]
        elif kind == "pixels":
            if arg and not arg.isdigit():
                raise ValueError(f"feature {raw!r}: pixels takes a size, e.g. pixels:24")
            pixels.append(RawPixels(name or kind, int(arg) if arg else PIXELS_SIZE))
        elif kind in ("ptvit", "linhead") or pca_width(kind):
            others.append((name or kind, kind, arg, raw))
        else:
            raise ValueError(f"feature {raw!r}: unknown kind {kind!r} (kepler, vo, shuffled, pixels, ptvit, pca<d> e.g. pca64, linhead)")
    extractors = list(kepler) + pixels
    if others:
        config = kepler[0].encoder.config if kepler else backbone_config(backbone)
        shared = kepler[0].backbone if kepler else FrozenViTBackbone(config)
        if any(kind == "ptvit" or pca_width(kind) for _, kind, _, _ in others):
            extractors.append(PTViT(shared, config=config))  # PCA-d is derived from the PT-ViT features
        for name, kind, arg, raw in others:
            if pca_width(kind):
                check_width(raw, pca_width(kind), shared.vision_dim)
                derived.append((name, kind))
            elif kind == "linhead" and arg:
                extractors.append(LinearHeadFeature(shared, arg, name))
            elif kind == "linhead":
                derived.append(("linhead-train", name, shared))
    return extractors, derived
