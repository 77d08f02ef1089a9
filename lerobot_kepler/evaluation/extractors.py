"""Feature extractors: frozen features of every row of a dataset, streamed and cached to disk.

Named options (`parse_features` reads the CLI form, comma-separated):

| spec | feature names | what |
|------|---------------|------|
| `kepler:DIR` | `kepler.z_v`, `kepler.z`, `kepler.z_state` | Kepler encoder: vision-only z_v (motor + ee hidden, the exported embedding), full-context z, state-only latent (vision hidden) |
| `vo:DIR` | `vo.z_v` | the vision-only control encoder z_v^vo (a Kepler encoder trained with state masked) |
| `shuffled:DIR` | `shuffled.z_v`, ... | the weight-shuffled control: the encoder in DIR with the entries of every fuser tensor permuted (seeded), so each tensor keeps its trained scale and distribution but none of its structure; name it after its encoder (`kepler_shuffled=shuffled:DIR`) to pair the two in `objective` |
| `pixels` / `pixels:S` | `pixels` | raw pixels: the frame area-averaged to S x S (default 24), RGB in [0, 1], flattened channel-major to [3*S*S]; the floor every report shows (can any read-out at all reach the targets under this split?) |
| `ptvit` | `ptvit` | PT-ViT: mean-pooled frozen patch tokens of the backbone |
| `pca256` | `pca256` | PCA-256 of PT-ViT, fit on train rows only (derived in `experiments`, not extracted) |
| `linhead:FILE` | `linhead` | "ViT + finetuned linear head": PT-ViT through a trained 768->256 projection (`linear_head.py`) |
| `linhead` | `linhead` | the same, trained first on the train rows of the probed datasets (saved to OUT/linhead.safetensors) |
| `NAME=...` | `NAME.*` | any of the above under another name (e.g. `spec_ur5=kepler:DIR`) |

`DIR` is an encoder folder (config.json + model.safetensors) or a folder of them (training
seeds); every feature is then a list with one [N, D] array per seed. Python callers may also pass
a `CallableFeature` wrapping any function of images. Each extractor carries a report `label` saying
where its backbone came from (`backbone_label`: "random-init ViT" when KeplerEncoderConfig.backbone_weights
is None, never "pretrained"). Extraction decodes each dataset once and runs
each distinct backbone once per batch (features sharing a backbone share its patch tokens).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as nnf
from tqdm.auto import tqdm

from lerobot_kepler.cli_args import DEFAULT_BACKBONE_ARCH, backbone_fields
from lerobot_kepler.spec import features as kf
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import CONFIG_NAME, KeplerEncoderConfig
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.spec.packet import build_packet

from lerobot_kepler.data.datasets import ProbeDataset
from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.spec.latents import Z_V
from .extractor import Extractor, backbone_key
from .targets import is_converted

PACKET_COLUMNS = (kf.STATE, kf.JOINT_VELOCITY, kf.EE_WINDOW, kf.EE_WINDOW_MASK, kf.SOURCE_TIMESTAMP_MS)
SEED_SEP = "#"  # "kepler.z_v#2" = feature kepler.z_v of the encoder of training seed 2
PIXELS_SIZE = 24
PRETRAIN_TAG = "kepler_lejepa"  # pretrained_cfg.tag of a kepler-pretrain-backbone export (pretraining/export.py)


def by_seed(features: dict[str, np.ndarray]) -> dict[str, list[np.ndarray]]:
    """{"kepler.z_v#0": a, "kepler.z_v#1": b, "ptvit": c} -> {"kepler.z_v": [a, b], "ptvit": [c]}."""
    grouped: dict[str, list] = {}
    for key in sorted(features, key=lambda k: (k.split(SEED_SEP)[0], int(k.split(SEED_SEP)[1]) if SEED_SEP in k else 0)):
        grouped.setdefault(key.split(SEED_SEP)[0], []).append(features[key])
    return grouped


def encoder_dirs(path: str | Path) -> list[Path]:
    """An encoder folder -> [it]; a folder of encoder folders (seeds) -> them, sorted."""
    path = Path(path)
    if (path / CONFIG_NAME).is_file():
        return [path]
    seeds = sorted(p for p in path.iterdir() if (p / CONFIG_NAME).is_file()) if path.is_dir() else []
    if not seeds:
        raise FileNotFoundError(f"{path}: no {CONFIG_NAME} here or in its subfolders (not a Kepler encoder)")
    return seeds


def backbone_label(config: KeplerEncoderConfig) -> str:
    """Where a backbone's weights came from, for report labels: "random-init ViT" (no weights),
    "self-pretrained LeJEPA ViT (<folder>)" (a kepler-pretrain-backbone export), else the weights' name."""
    weights = config.backbone_weights
    if weights is None:
        return "random-init ViT"
    folder = Path(weights)
    card = folder / CONFIG_NAME if folder.is_dir() else folder.with_name(CONFIG_NAME)
    try:
        tag = json.loads(card.read_text()).get("pretrained_cfg", {}).get("tag")
    except (OSError, ValueError, AttributeError):
        tag = None
    return f"self-pretrained LeJEPA ViT ({folder.name})" if tag == PRETRAIN_TAG else f"ViT weights {weights}"


def backbone_config(spec: str | None) -> KeplerEncoderConfig:
    """--backbone: a timm model name, or a .safetensors file / hub id of ViT-B/16 weights (kepler-train's rule)."""
    return KeplerEncoderConfig(**backbone_fields(spec, DEFAULT_BACKBONE_ARCH, None))


class RawPixels(Extractor):
    """The frame area-averaged to `size` x `size`, RGB in [0, 1], flattened channel-major [B, 3*size*size]."""

    def __init__(self, name: str = "pixels", size: int = PIXELS_SIZE):
        if size < 1:
            raise ValueError(f"pixels:{size}: the size must be >= 1")
        self.size, self.outputs = size, (name,)
        self.cache_key, self.label = f"pixels-{size}", f"raw pixels ({size}x{size})"

    def __call__(self, tokens, images, packet):
        x = images.permute(0, 3, 1, 2).float() / 255.0
        return {self.outputs[0]: nnf.interpolate(x, size=(self.size, self.size), mode="area").flatten(1)}


class PTViT(Extractor):
    """Mean-pooled frozen patch tokens [B, Dv]; `label` defaults to "PT-ViT (<backbone_label>)"."""

    def __init__(self, backbone: FrozenViTBackbone, name: str = "ptvit", label: str | None = None,
                 config: KeplerEncoderConfig | None = None):
        self.backbone, self.outputs = backbone, (name,)
        self.cache_key = f"{name}-{backbone_key(backbone)[:16]}"
        self.label = label or (f"PT-ViT ({backbone_label(config)})" if config is not None else None)

    def __call__(self, tokens, images, packet):
        return {self.outputs[0]: tokens.mean(1)}


def feature_labels(extractors: list[Extractor], derived=()) -> dict[str, str]:
    """{feature name: report label} for extractors that carry one; derived PCA features of "ptvit"
    are named after it ("PCA-256 of PT-ViT (random-init ViT)")."""
    labels = {ex.outputs[0].split(SEED_SEP)[0]: ex.label for ex in extractors if ex.label}
    for name in derived:
        if isinstance(name, str) and "ptvit" in labels:
            labels[name] = f"PCA-256 of {labels['ptvit']}"
    return labels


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


class CallableFeature(Extractor):
    """Any function images [B, H, W, 3] uint8 tensor -> [B, D] as a feature. Cached only when a
    `version` string is given (it must change whenever the function does)."""

    def __init__(self, name: str, fn, version: str | None = None):
        self.fn, self.outputs = fn, (name,)
        self.cache_key = f"callable-{name}-{version}" if version else ""

    def __call__(self, tokens, images, packet):
        return {self.outputs[0]: self.fn(images)}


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


def parse_features(text: str, backbone: str | None = None) -> tuple[list[Extractor], list[str]]:
    """CLI --features -> (extractors, derived names: "pca256", or ("linhead-train", name, backbone)
    for a head still to train); see module docstring.

    PT-ViT (and so PCA-256) uses the first Kepler encoder's frozen backbone when one is given,
    else `backbone` (a timm name or weights)."""
    from .linear_head import LinearHeadFeature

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
        elif kind in ("ptvit", "pca256", "linhead"):
            others.append((name or kind, kind, arg))
        else:
            raise ValueError(f"feature {raw!r}: unknown kind {kind!r} (kepler, vo, shuffled, pixels, ptvit, pca256, linhead)")
    extractors = list(kepler) + pixels
    if others:
        config = kepler[0].encoder.config if kepler else backbone_config(backbone)
        shared = kepler[0].backbone if kepler else FrozenViTBackbone(config)
        if any(kind in ("ptvit", "pca256") for _, kind, _ in others):
            extractors.append(PTViT(shared, config=config))  # PCA-256 is derived from the PT-ViT features
        for name, kind, arg in others:
            if kind == "pca256":
                derived.append(name)
            elif kind == "linhead" and arg:
                extractors.append(LinearHeadFeature(shared, arg, name))
            elif kind == "linhead":
                derived.append(("linhead-train", name, shared))
    return extractors, derived


def dataset_fingerprint(data: ProbeDataset) -> str:
    info = (data.root / "meta" / "info.json").read_text()
    return hashlib.sha256(json.dumps([str(data.root.resolve()), info, len(data)]).encode()).hexdigest()[:16]


def _packet(data: ProbeDataset, rows: np.ndarray, device) -> dict | None:
    if not is_converted(data) or not all(c in data.columns for c in PACKET_COLUMNS):
        return None
    frame = {c: torch.as_tensor(data.columns[c][rows]) for c in PACKET_COLUMNS}
    packet = build_packet(frame, data.robot)
    return {k: v.to(device) for k, v in packet.items()}


def extract(data: ProbeDataset, extractors: list[Extractor], cache_dir: str | Path | None = None,
            batch_size: int = 32, device: str = "cpu") -> dict[str, np.ndarray]:
    """Every output of every extractor over all rows of `data` -> {name: [N, D] float32}.

    Frames are decoded once (`frames.iter_frames`); results are cached as
    <cache_dir>/<dataset fingerprint>/<extractor cache_key>.npz."""
    folder = Path(cache_dir) / dataset_fingerprint(data) if cache_dir else None
    result, todo = {}, []
    for ex in extractors:
        cached = folder / f"{ex.cache_key}.npz" if folder and ex.cache_key else None
        if cached and cached.is_file():
            with np.load(cached) as npz:  # stored by output position: names may differ between runs
                result.update({name: npz[f"out{i}"] for i, name in enumerate(ex.outputs)})
        else:
            todo.append((ex, cached))
    if not todo:
        return result
    if not data.video_keys:
        raise ValueError(f"{data.root}: dataset has no video feature to extract image features from")
    video_key = kf.IMAGE if kf.IMAGE in data.video_keys else data.video_keys[0]
    parts: dict[str, list] = {name: [] for ex, _ in todo for name in ex.outputs}
    order = []
    with tqdm(total=len(data), desc=f"features {data.name}", unit="frame") as bar:
        for rows, frames in iter_frames(data.root, video_key, data.episode_index, data.columns["timestamp"],
                                        batch_size=batch_size, fps=data.fps):
            images = torch.as_tensor(frames)
            packet = _packet(data, rows, device)
            tokens_by_backbone: dict[str, torch.Tensor] = {}
            for ex, _ in todo:
                tokens = None
                if ex.backbone is not None:
                    key = backbone_key(ex.backbone)
                    if key not in tokens_by_backbone:
                        tokens_by_backbone[key] = ex.backbone.to(device)(images.to(device))
                    tokens = tokens_by_backbone[key]
                with torch.no_grad():
                    for name, value in ex(tokens, images, packet).items():
                        parts[name].append(torch.as_tensor(value).float().cpu().numpy())
            order.append(rows)
            bar.update(len(rows))
    inverse = np.argsort(np.concatenate(order))
    for ex, cached in todo:
        arrays = {name: np.concatenate(parts[name])[inverse] for name in ex.outputs}
        result.update(arrays)
        if cached:
            cached.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cached, **{f"out{i}": arrays[name] for i, name in enumerate(ex.outputs)})
    return result
