"""Checkpoint files of a Kepler encoder: config.json + model.safetensors + a model card README.md (card.py).

Saving, pushing and the card go through `huggingface_hub.PyTorchModelHubMixin` (KeplerEncoder); this module
holds what the project adds to it.

Resolution of a name (`local_or_hub`, the one rule shared by the encoder, the policy plugin and the backbone):
a string that exists on disk is a path; one that looks like a path (starts with `.`, `/` or `~`, or has more
than one `/`) but does not exist is a "not found" error naming it; only then is it a Hugging Face hub repo id,
downloaded with `huggingface_hub` (honours HF_ENDPOINT, revision, the cache).
Loading is strict: missing or unexpected keys and wrong shapes are errors that name the file.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from lerobot_kepler.model.configuration_kepler import CONFIG_NAME, KeplerEncoderConfig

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


def check_same_config(given, config) -> None:
    """`save_pretrained(config=...)`: the mixin's argument may only repeat the encoder's own config (a
    KeplerEncoderConfig or its dict, as the mixin hands it on to push_to_hub), since config.json is written
    from the encoder and alone determines the model."""
    if isinstance(given, dict):
        given = KeplerEncoderConfig.from_dict(given, source="save_pretrained(config=...)")
    if given != config:
        raise ValueError("save_pretrained(config=...): differs from the encoder's own config, which config.json records; "
                         "build the encoder from that config instead")


def renamed_argument(kwargs: dict, old: str, new: str, value, method: str):
    """`value` of argument `new`, or (for one release) of its former name `old` popped from `kwargs` with a
    FutureWarning; both given, or neither, is a TypeError naming them."""
    if old not in kwargs:
        if value is None:
            raise TypeError(f"{method}() missing required argument: '{new}'")
        return value
    if value is not None:
        raise TypeError(f"{method}() got both '{new}' and its former name '{old}'")
    warnings.warn(f"{method}({old}=...) is deprecated and will be removed in the next release; use {new}=...",
                  FutureWarning, stacklevel=3)
    return kwargs.pop(old)
