"""Where a backbone's weights come from, and loading them through timm's own pretrained path.

Sources (`KeplerEncoderConfig.backbone_weights`, resolved by `hub.local_or_hub`): a local .safetensors file; a
folder holding model.safetensors (a timm hub folder's config.json, as `timm.models.save_for_hf` writes
it, also gives the architecture and its `model_args`); or a hub repo id holding the same. Without
`backbone_weights`, a timm pretrained tag (`vit_base_patch16_224.augreg2_in21k_ft_in1k`) means the
weights of that tag's hub repo, and an `hf-hub:owner/name` model name the weights of that repo.

The file goes to `timm.create_model(name, pretrained=True, pretrained_cfg_overlay=dict(file=...))`,
so timm's checkpoint filter does every layout conversion (classifier heads, DINOv2 / I-JEPA / SigLIP
keys, register tokens, patch and position-embedding resampling); this module holds no key tables.
Only safetensors files are read (never a pickle).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import timm
from safetensors import safe_open
from timm.models import get_pretrained_cfg
from timm.models._registry import split_model_name_tag
from torch import nn

from lerobot_kepler.model import hub

WEIGHTS_NAME = "model.safetensors"
TIMM_CONFIG = "config.json"
HF_PREFIX = "hf-hub:"
# model_args that describe the saved checkpoint's head and input size, not the architecture we build.
_NOT_ARCHITECTURE = ("num_classes", "img_size", "pretrained_cfg", "pretrained_cfg_overlay")


def _resolve(source: str) -> tuple[Path, Path | None]:
    """Weights source -> (local .safetensors file, local timm config.json or None)."""
    where = hub.local_or_hub(source.removeprefix(HF_PREFIX), "backbone weights file or folder")
    if isinstance(where, Path):
        if where.is_dir():
            if not (where / WEIGHTS_NAME).is_file():
                raise FileNotFoundError(f"{where}: no {WEIGHTS_NAME} in this backbone weights folder")
            config = where / TIMM_CONFIG
            return where / WEIGHTS_NAME, config if config.is_file() else None
        if where.suffix != ".safetensors":
            raise ValueError(f"{where}: backbone weights must be a .safetensors file (pickled checkpoints are not loaded)")
        return where, None
    from huggingface_hub import hf_hub_download
    from huggingface_hub.errors import EntryNotFoundError

    file = Path(hub.download(where, "backbone weights", hf_hub_download, where, WEIGHTS_NAME))
    try:
        config = Path(hub.download(where, "backbone config", hf_hub_download, where, TIMM_CONFIG))
    except hub.HubError as err:
        if not isinstance(err.__cause__, EntryNotFoundError):
            raise
        config = None
    return file, config


def resolve_weights_file(source: str) -> Path:
    """A local .safetensors file, a local folder holding model.safetensors, or a hub repo id -> local file."""
    return _resolve(source)[0]


def _timm_config(path: Path | None) -> dict | None:
    """A timm hub config.json (`architecture`, `model_args`, ...) or None (absent, or another kind of config)."""
    if path is None:
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read the backbone's config.json ({err})") from err
    return data if isinstance(data, dict) and "architecture" in data else None


def _head_classes(file: Path, name: str) -> int:
    """Classes of the classifier head the file carries (0 = none), named by timm's pretrained cfg.

    The model is built with that many classes so that timm loads strictly (it relaxes strictness when
    it has to drop a head), and the head is removed after loading."""
    cfg = get_pretrained_cfg(name)
    classifier = (cfg.classifier if cfg is not None else None) or "head"
    classifier = classifier[0] if isinstance(classifier, (list, tuple)) else classifier
    try:
        with safe_open(str(file), framework="pt") as handle:
            key = f"{classifier}.weight"
            return handle.get_slice(key).get_shape()[0] if key in handle.keys() else 0
    except Exception as err:  # safetensors raises its own error types for corrupt files
        raise ValueError(f"{file}: not a readable safetensors file ({err})") from err


def _mismatch_summary(err: Exception, keys: int = 5) -> str:
    """torch's multi-line strict-load error -> one line with the first few keys of each kind."""
    parts = []
    for line in str(err).splitlines()[1:] or [str(err)]:
        line = line.strip()
        if "key(s) in state_dict" in line:
            label, _, rest = line.partition(":")
            names = re.findall(r'"([^"]+)"', rest)
            parts.append(f"{label.split(' key')[0].lower()} {names[:keys]}{f' (+{len(names) - keys})' if len(names) > keys else ''}")
        elif line.startswith("size mismatch"):
            shapes = re.findall(r"torch\.Size\(\[([^\]]*)\]\)", line)
            key = line.split(" for ", 1)[1].split(":")[0]
            parts.append(f"{key}: file [{shapes[0]}] vs model [{shapes[1]}]" if len(shapes) == 2 else line)
        elif line:
            parts.append(line)
    sizes = [p for p in parts if " vs model " in p]
    return "; ".join([p for p in parts if " vs model " not in p] + sizes[:3])


def create_pretrained(config) -> nn.Module | None:
    """The timm ViT of `config` (num_classes=0, at config.image_size) with its weights, or None when the
    config names no weights (random init is the caller's, seeded).

    Normalises `config` in place so that it alone rebuilds the architecture without any download
    (self-contained checkpoints): an `hf-hub:` name becomes its architecture + `backbone_weights` = the
    repo, and the checkpoint's `model_args` fill `backbone_kwargs` (explicit kwargs win)."""
    name, source = config.backbone, config.backbone_weights
    if name.startswith(HF_PREFIX):
        source = source or name
    elif source is None:
        tag = split_model_name_tag(name)[1]
        if not tag:
            return None
        pretrained = get_pretrained_cfg(name)
        if pretrained is None or not pretrained.hf_hub_id:
            raise ValueError(f"{name}: timm knows no hub weights for this tag; pass backbone_weights (a .safetensors file, folder or repo)")
        source = pretrained.hf_hub_id
    file, config_path = _resolve(source)
    saved = _timm_config(config_path)
    kwargs = dict(config.backbone_kwargs)
    if saved is not None:
        architecture = saved["architecture"]
        if name.startswith(HF_PREFIX):
            name = architecture
        elif split_model_name_tag(name)[0] != architecture:
            raise ValueError(f"{config_path}: holds a {architecture} backbone, but backbone is {name}")
        model_args = {k: v for k, v in saved.get("model_args", {}).items() if k not in _NOT_ARCHITECTURE}
        kwargs = {**model_args, **kwargs}
    elif name.startswith(HF_PREFIX):
        raise ValueError(f"{source}: an {HF_PREFIX} backbone needs a timm config.json (architecture) in the repo")
    classes = _head_classes(file, name)
    try:
        vit = timm.create_model(name, pretrained=True, pretrained_cfg_overlay=dict(file=str(file), num_classes=classes),
                                num_classes=classes, img_size=config.image_size, **kwargs)
    except (RuntimeError, KeyError, AssertionError) as err:
        raise ValueError(f"{file}{'' if str(source) in str(file) else f' ({source})'}: backbone weights do not fit "
                         f"timm model {name} {kwargs}: {_mismatch_summary(err)}") from err
    if classes:
        vit.reset_classifier(0)
    config.backbone, config.backbone_kwargs = name, kwargs
    if config.backbone_weights is None and not split_model_name_tag(name)[1]:  # was an hf-hub: name
        config.backbone_weights = str(source).removeprefix(HF_PREFIX)
    return vit
