"""What every command-line tool shares about bad input: argparse types that check before any work, and
`run_cli`, which turns an input error into one line `prog: error: ...` and exit status 2 (argparse's
convention), never a traceback, and Ctrl-C into one line `prog: interrupted; rerun the same command to
resume ...` and exit status 130 (128 + SIGINT, the shell's convention). The backbone flags every tool that
loads a timm ViT takes are defined here once (`add_backbone_args`) and read by one rule (`backbone_fields`).

    parser.add_argument("--epochs", type=positive_int)
    parser.add_argument("--dataset", type=existing_path)
    return run_cli("kepler-train", lambda: train(cfg), resume=lambda: "from epoch 3")

This module imports nothing heavy: every CLI parses its arguments before it imports torch, timm or
LeRobot (inside its work function), so a mistyped option costs well under two seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

# Errors a tool raises about its input (a file, an argument, a refusal to overwrite): reported in one
# line. Anything else is a bug and keeps its traceback.
INPUT_ERRORS = (ValueError, KeyError, OSError)
USAGE_EXIT = 2
INTERRUPTED_EXIT = 130


def _int_at_least(text: str, minimum: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"wants {what} >= {minimum}, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"wants {what} >= {minimum}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (counts: epochs, batch size, workers, fps)."""
    return _int_at_least(text, 1, "an integer")


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0 (seeds, offsets)."""
    return _int_at_least(text, 0, "an integer")


def int_at_least(minimum: int) -> Callable[[str], int]:
    """argparse type factory: an integer >= `minimum` (a frame size, a count with a floor above 1)."""

    def parse(text: str) -> int:
        return _int_at_least(text, minimum, "an integer")

    parse.__name__ = f"int_at_least_{minimum}"  # argparse names the type in its messages
    return parse


def episode_index(text: str) -> int:
    """argparse type: an episode index >= 0 (its range is checked against each dataset's meta/info.json)."""
    return _int_at_least(text, 0, "an episode index")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (learning rates)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"wants a number > 0, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"wants a finite number > 0, got {text!r}")
    return value


def unit_interval(text: str) -> float:
    """argparse type: a number strictly between 0 and 1 (rates, fractions)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"wants a number strictly between 0 and 1, got {text!r}") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"wants a number strictly between 0 and 1, got {text!r}")
    return value


def existing_path(text: str) -> str:
    """argparse type: a file or folder that exists (kept as the string given)."""
    if not Path(text).expanduser().exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file or folder")
    return text


def one_line(err: BaseException) -> str:
    """The message of `err` on one line (a KeyError's message without its repr quotes)."""
    text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
    return " ".join(text.split()) or type(err).__name__


def fail(prog: str, message: str, status: int = USAGE_EXIT) -> int:
    print(f"{prog}: error: {' '.join(str(message).split())}", file=sys.stderr)
    return status


def run_cli(prog: str, work: Callable[[], int | None], resume: Callable[[], str] | None = None) -> int:
    """Run `work()`; an input error becomes `prog: error: <message>` on stderr and exit status 2; Ctrl-C
    becomes `prog: interrupted; rerun the same command to resume <resume()>` and exit status 130."""
    try:
        return work() or 0
    except INPUT_ERRORS as err:
        return fail(prog, one_line(err))
    except KeyboardInterrupt:
        where = ""
        if resume is not None:
            try:
                where = f" {resume()}".rstrip()
            except Exception:  # the hint is a courtesy: never let it hide the interruption
                where = ""
        _close_progress_bars()
        # a new line first: a progress bar (this process's or a worker's) may have left the cursor mid-line
        print(f"\n{prog}: interrupted; rerun the same command to resume{where}", file=sys.stderr)
        return INTERRUPTED_EXIT


def _close_progress_bars() -> None:
    """Close the progress bars an interrupted loop left open, so that none redraws after the last line."""
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ())):
        bar.close()


def check_device(flag: str, name: str) -> str:
    """ValueError unless torch can run on `name` here (cpu, cuda, cuda:N, mps); called after parsing and
    before any loading (it imports torch)."""
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ValueError(f"{flag} {name}: not a torch device (e.g. cpu, cuda, cuda:1, mps)") from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if not count:
            raise ValueError(f"{flag} {name}: no CUDA GPU is visible on this machine (torch.cuda.is_available() is False); "
                             f"use {flag} cpu")
        if device.index is not None and device.index >= count:
            raise ValueError(f"{flag} {name}: this machine has {count} CUDA GPU(s), cuda:0..cuda:{count - 1}")
    elif device.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"{flag} {name}: the MPS backend is not available on this machine; use {flag} cpu")
    elif device.type not in ("cpu", "cuda", "mps"):
        raise ValueError(f"{flag} {name}: unsupported device type {device.type!r} (cpu, cuda, mps)")
    return name


def json_object(text: str) -> dict:
    """argparse type: a JSON object, e.g. '{"depth": 2}'."""
    try:
        value = json.loads(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"wants a JSON object, got {text!r} ({err})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"wants a JSON object, got {text!r}")
    return value


# The backbone flags of every tool that loads a timm ViT, defined once: the same spelling, default and
# meaning in kepler-train, kepler-cache, kepler-pretrain-backbone and kepler-probe.
BACKBONE_FLAGS = ("--backbone", "--backbone-arch", "--backbone-weights", "--backbone-kwargs")
DEFAULT_BACKBONE_ARCH = "vit_base_patch16_224"  # the paper's ViT-B/16 (KeplerEncoderConfig's default backbone)


def add_backbone_args(parser: argparse.ArgumentParser, flags: tuple[str, ...] = BACKBONE_FLAGS,
                      backbone_help: str | None = None) -> None:
    """Add the backbone flags `flags` (a tool's subset of BACKBONE_FLAGS) to `parser`; `backbone_help`: what
    --backbone names in a tool that reads it otherwise than `backbone_fields` does."""
    specs = {
        "--backbone": {"help": backbone_help or "timm name, or backbone weights (.safetensors file, folder, hub repo id)"},
        "--backbone-arch": {"default": DEFAULT_BACKBONE_ARCH, "metavar": "ARCH", "help": "timm architecture of weights given as --backbone"},
        "--backbone-weights": {"metavar": "WEIGHTS", "help": "weights for a timm-name --backbone (.safetensors file, folder, hub repo id)"},
        "--backbone-kwargs": {"type": json_object, "metavar": "JSON", "help": 'timm create_model overrides as JSON, e.g. \'{"depth": 2}\''},
    }
    for flag in flags:
        parser.add_argument(flag, **specs[flag])


def backbone_fields(backbone: str | None, arch: str, weights: str | None) -> dict:
    """--backbone / --backbone-arch / --backbone-weights -> KeplerEncoderConfig fields: a --backbone that
    looks like weights (.safetensors, a path or hub repo id, or an existing file) is weights of `arch`."""
    if backbone is None:
        return {"backbone_weights": weights} if weights else {}
    is_weights = backbone.endswith(".safetensors") or "/" in backbone or Path(backbone).exists()
    if is_weights:
        if weights:
            raise ValueError("give weights either as --backbone or as --backbone-weights, not both")
        return {"backbone": arch, "backbone_weights": backbone}
    return {"backbone": backbone, "backbone_weights": weights}
