"""Checkpoint files of a Kepler encoder: config.json + model.safetensors + a model card README.md.

Resolution of a name (`local_or_hub`, the one rule shared by the encoder, the policy plugin and the backbone):
a string that exists on disk is a path; one that looks like a path (starts with `.`, `/` or `~`, or has more
than one `/`) but does not exist is a "not found" error naming it; only then is it a Hugging Face hub repo id,
downloaded with `huggingface_hub` (honours HF_ENDPOINT, revision, the cache).
Loading is strict: missing or unexpected keys and wrong shapes are errors that name the file.
"""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from lerobot_kepler.model.configuration_kepler import CONFIG_NAME

WEIGHTS_NAME = "model.safetensors"
CARD_NAME = "README.md"
CHECKPOINT_FILES = [CONFIG_NAME, WEIGHTS_NAME, CARD_NAME]


def local_or_hub(name_or_path: str | Path, what: str = "file or folder") -> Path | str:
    """The one rule for local paths and hub ids: an existing path -> Path; a path-like missing one -> error; else repo id.

    Path-like: starts with `.`, `/` or `~`, or has more than one `/` (a hub id is `owner/name`). `what` names
    the thing in the error, e.g. "encoder folder".
    """
    text = str(name_or_path)
    path = Path(text).expanduser()
    if path.exists():
        return path
    if isinstance(name_or_path, Path) or text.startswith((".", "/", "~")) or text.count("/") > 1 or not text:
        raise FileNotFoundError(f"{text}: no such {what}")
    return text


class HubError(OSError):
    """A hub download failed; the message names the repo id (what a local path would have named)."""


def download(repo_id: str, what: str, fetch, *args, **kwargs):
    """`fetch(*args, **kwargs)` (a huggingface_hub download); any hub or connection failure becomes one
    HubError line naming `repo_id`, the endpoint and the reason, instead of a long traceback."""
    try:
        return fetch(*args, **kwargs)
    except Exception as err:
        module = type(err).__module__.split(".")[0]
        if not isinstance(err, OSError) and module not in ("huggingface_hub", "httpx", "requests", "urllib3"):
            raise
        from huggingface_hub import constants

        reason = (str(err).strip().splitlines() or [""])[0]
        raise HubError(f"{repo_id}: cannot get this {what} from the hub at {constants.ENDPOINT} "
                       f"({type(err).__name__}: {reason}); if it is a local folder, check the path") from err


def resolve_checkpoint(name_or_path: str | Path, revision: str | None = None, **hub_kwargs) -> Path:
    """Local folder or hub repo id -> local folder holding config.json and model.safetensors."""
    source = local_or_hub(name_or_path, "encoder folder")
    if isinstance(source, Path):
        if not source.is_dir():
            raise FileNotFoundError(f"{source}: not an encoder folder (expected a folder with {CONFIG_NAME} and {WEIGHTS_NAME})")
        folder = source
    else:
        from huggingface_hub import snapshot_download

        folder = Path(download(source, "encoder", snapshot_download, source, revision=revision,
                               allow_patterns=CHECKPOINT_FILES, **hub_kwargs))
    for required in (CONFIG_NAME, WEIGHTS_NAME):
        if not (folder / required).is_file():
            raise FileNotFoundError(f"{folder}: encoder checkpoint has no {required}")
    return folder


def has_prefix(path: Path, prefix: str) -> bool:
    """Whether the safetensors file at `path` holds any key starting with `prefix` (reads the header only)."""
    try:
        with safe_open(str(path), framework="pt") as handle:
            return any(key.startswith(prefix) for key in handle.keys())
    except Exception as err:  # safetensors raises its own error types for corrupt files
        raise ValueError(f"{path}: not a readable safetensors file ({err})") from err


def save_weights(module: nn.Module, folder: Path, skip_prefixes: tuple[str, ...] = ()) -> Path:
    state = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items() if not k.startswith(skip_prefixes)}
    path = folder / WEIGHTS_NAME
    save_file(state, str(path), metadata={"format": "pt"})
    return path


def load_weights_strict(module: nn.Module, path: Path, skip_prefixes: tuple[str, ...] = ()) -> None:
    """Load a safetensors state dict into `module`; any mismatch is a ValueError naming `path`."""
    try:
        state = load_file(str(path))
    except Exception as err:  # safetensors raises its own error types for corrupt files
        raise ValueError(f"{path}: not a readable safetensors file ({err})") from err
    expected = {k: v for k, v in module.state_dict().items() if not k.startswith(skip_prefixes)}
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = [(k, tuple(state[k].shape), tuple(expected[k].shape)) for k in sorted(set(expected) & set(state)) if state[k].shape != expected[k].shape]
    problems = []
    if missing:
        problems.append(f"missing keys {missing[:8]}{' ...' if len(missing) > 8 else ''}")
    if unexpected:
        problems.append(f"unexpected keys {unexpected[:8]}{' ...' if len(unexpected) > 8 else ''}")
    if wrong:
        problems.append("wrong shapes " + ", ".join(f"{k}: file {a} vs model {b}" for k, a, b in wrong[:8]))
    if problems:
        raise ValueError(f"{path}: checkpoint does not match the config: " + "; ".join(problems))
    with torch.no_grad():
        module.load_state_dict(state, strict=False)


def write_model_card(folder: Path, config_dict: dict, trainable: int, self_contained: bool) -> Path:
    lines = [
        "---",
        "library_name: lerobot-kepler",
        "tags: [robotics, lerobot, kepler-encoder, multimodal]",
        "---",
        "# Kepler encoder",
        "",
        "Multimodal robot encoder (frozen ViT patch tokens + 8x3 motor grid + 13x15 end-effector block, fused by",
        "M learned queries) from lerobot-kepler. Load it with:",
        "",
        "```python",
        "from lerobot_kepler import KeplerEncoder",
        "encoder = KeplerEncoder.from_pretrained(\"<this repo or folder>\")",
        "z_v = encoder.encode_images(images)  # [B, 3, H, W] uint8 or float in [0, 1] -> [B, d]",
        "```",
        "",
        f"- backbone: `{config_dict['backbone']}` (weights {'included' if self_contained else 'from ' + str(config_dict['backbone_weights'])})",
        f"- d={config_dict['dim']}, M={config_dict['num_queries']} queries, L={config_dict['depth']} blocks, {config_dict['heads']} heads",
        f"- trainable (fuser) parameters: {trainable:,}",
        "",
    ]
    path = folder / CARD_NAME
    path.write_text("\n".join(lines))
    return path
