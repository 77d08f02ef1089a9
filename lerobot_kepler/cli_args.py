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


# --- One parser for every tool: help that shows defaults and choices, one list form, old spellings aliased ---


def _shown(value) -> str:
    """A default as a user types it: a list space-separated, a tuple of sizes as WxH."""
    if isinstance(value, (list, tuple)):
        return " ".join(map(str, value)) if value else "none"
    return str(value)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """ArgumentDefaultsHelpFormatter's rule on a raw description: each option's help ends with its default
    (unless None or False, or the help already names it) and with its choices where a metavar hides them."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if text is argparse.SUPPRESS:
            return text
        if action.choices is not None and action.metavar is not None and "choices" not in text:
            text += f" (choices: {', '.join(map(str, action.choices))})"
        default = action.default
        # `is`, not `in`: a default of 0 equals False and is shown
        if not any(default is skip for skip in (None, False, argparse.SUPPRESS)) and not isinstance(action, argparse._HelpAction) \
                and "%(default)" not in text and "default" not in text:
            text += f" (default: {_shown(default)})".replace("%", "%%")
        return text


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser with `HelpFormatter` and `deprecate` (an old spelling that still works for
    one release and warns naming the new one). Subcommands' parsers are of this class too."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self._required_by_alias: list[tuple[argparse.Action, str]] = []

    def deprecate(self, old: str, new: str) -> argparse.Action:
        """Accept `old` as a deprecated spelling of the option `new` (already added): the same values and dest,
        and one warning line `prog: warning: OLD is deprecated, use NEW` on stderr."""
        target = next(a for a in self._actions if new in a.option_strings)
        if target.required:  # either spelling satisfies it: checked after parsing
            target.required = False
            self._required_by_alias.append((target, old))
        return self.add_argument(old, action=_Renamed, target=target, dest=target.dest, nargs=target.nargs, choices=target.choices,
                                 default=argparse.SUPPRESS, metavar=target.metavar, help=f"deprecated spelling of {new}")

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        missing = [t.option_strings[0] for t, _ in self._required_by_alias if getattr(namespace, t.dest, None) is None]
        if missing:
            self.error(f"the following arguments are required: {', '.join(missing)}")
        return namespace, extras


def warn_deprecated(prog: str, message: str) -> None:
    print(f"{prog}: warning: {message}", file=sys.stderr)


class _Renamed(argparse.Action):
    """An old spelling: warns, then does what the new option's action does."""

    def __init__(self, option_strings, dest, target: argparse.Action, **kwargs):
        super().__init__(option_strings, dest, **kwargs)
        self.target = target

    def __call__(self, parser, namespace, values, option_string=None):
        warn_deprecated(parser.prog, f"{option_string} is deprecated, use {self.target.option_strings[0]}")
        if self.target.type is not None and not isinstance(self.target, ListAction):
            convert = self.target.type
            try:
                values = [convert(v) for v in values] if isinstance(values, list) else convert(values)
            except (argparse.ArgumentTypeError, TypeError, ValueError) as err:
                raise argparse.ArgumentError(self, str(err)) from None
        self.target(parser, namespace, values, self.target.option_strings[0])


class ListAction(argparse.Action):
    """A list option, its values space-separated (nargs "+" or "*"). `item_type` converts each value (after
    the split below). Older forms keep working for one release, with a warning: a comma-separated value
    (only where `commas=True`: values that may hold a comma, e.g. NAME=FEATURE:i,j, are never split), and
    the option repeated (its values are joined)."""

    def __init__(self, option_strings, dest, item_type: Callable | None = None, commas: bool = False, nargs="+", **kwargs):
        super().__init__(option_strings, dest, nargs=nargs, **kwargs)
        self.item_type, self.commas = item_type, commas
        self._made: list | None = None  # the list this action last stored: its identity tells a repeat apart

    def __call__(self, parser, namespace, values, option_string=None):
        flag = option_string or self.option_strings[0]
        if self.commas and any("," in v for v in values):
            given, values = " ".join(values), _split(values)
            if not values:
                raise argparse.ArgumentError(self, f"names no value, got {given!r}")
            warn_deprecated(parser.prog, f"comma-separated {self.option_strings[0]} is deprecated, give the values "
                                         f"space-separated: {self.option_strings[0]} {' '.join(values)}")
        if self.item_type is not None:
            try:
                values = [self.item_type(v) for v in values]
            except (argparse.ArgumentTypeError, TypeError, ValueError) as err:
                raise argparse.ArgumentError(self, str(err)) from None
        current = getattr(namespace, self.dest, None)
        if current is not None and current is self._made:
            warn_deprecated(parser.prog, f"repeating {flag} is deprecated, give every value after one {self.option_strings[0]}")
            values = [*current, *values]
        self._made = list(values)
        setattr(namespace, self.dest, self._made)


def _split(values: list[str]) -> list[str]:
    return [part.strip() for v in values for part in v.split(",") if part.strip()]


def add_list(parser: argparse.ArgumentParser, *flags: str, item_type: Callable | None = None, commas: bool = False,
             **kwargs) -> argparse.Action:
    """A list option (`ListAction`): `parser.add_argument(*flags, action=ListAction, ...)`."""
    return parser.add_argument(*flags, action=ListAction, item_type=item_type, commas=commas, **kwargs)


# --- The options several tools take, defined once: one spelling, one meaning (tests/docs/test_parsers.py) ---

PRECISIONS = ("auto", "bf16", "fp32")  # configuration_pretrain.PRECISIONS and kepler-train's step precision
BACKBONE_PRECISIONS = ("auto", "bf16", "fp32", "int8")  # backbone.resolve_backbone_precision's names
EXECUTORS = ("local", "slurm", "ray")  # the datatrove executors lerobot_kepler.data.executors builds


def add_executor_args(parser: argparse.ArgumentParser, shards_help: str, cluster_example: str, executor_help: str) -> None:
    """--executor / --shards / --cluster of the tools that run shards as datatrove tasks (kepler-cache, the
    RH20T converter); --tasks is the old spelling of --shards."""
    add_executor(parser, executor_help)
    add_shards(parser, shards_help)
    add_cluster(parser, cluster_example)


def add_device(parser: argparse.ArgumentParser, default: str | None = "cpu", what: str = "the model") -> argparse.Action:
    return parser.add_argument("--device", default=default, metavar="DEVICE",
                               help=f"torch device {what} runs on: cpu, cuda, cuda:N, mps")


def add_precision(parser: argparse.ArgumentParser, what: str = "training step precision") -> argparse.Action:
    return parser.add_argument("--precision", choices=PRECISIONS, default="auto",
                               help=f"{what}: auto = bf16 autocast where the hardware multiplies bf16 natively, else fp32")


def add_backbone_precision(parser: argparse.ArgumentParser) -> argparse.Action:
    """KeplerEncoderConfig.backbone_precision of the backbone a tool builds (None: the config's own, "auto")."""
    return parser.add_argument("--backbone-precision", choices=BACKBONE_PRECISIONS, default=None,
                               help="frozen backbone precision: auto (the config default: bf16 where native, else fp32), "
                                    "bf16, fp32, or int8 (dynamic int8 linears, for CPUs without native bf16)")


def add_shards(parser: argparse.ArgumentParser, help: str, **kwargs) -> argparse.Action:
    """--shards: how many datatrove tasks (shards) the work is cut into; --tasks is its old spelling."""
    action = parser.add_argument("--shards", type=positive_int, help=help, **kwargs)
    parser.deprecate("--tasks", "--shards")
    return action


def add_cluster(parser: argparse.ArgumentParser, example: str, help: str | None = None) -> argparse.Action:
    """--cluster: the executor's settings as JSON; `help` in place of the text built from `example`."""
    return parser.add_argument("--cluster", type=json_object, metavar="JSON",
                               help=help or f"executor settings as JSON, e.g. {example} or {{\"address\": \"auto\"}} (keys: partition, "
                                            "time, cpus_per_task, gpus_per_task, mem_per_cpu_gb, address, ...)")


def add_executor(parser: argparse.ArgumentParser, help: str = "datatrove executor", **kwargs) -> argparse.Action:
    """--executor: which datatrove executor runs the shards (EXECUTORS); `kwargs` e.g. a default."""
    return parser.add_argument("--executor", choices=EXECUTORS, help=help, **kwargs)


# Each shared flag's one definition, by flag (tests/docs/test_parsers.py builds each one and compares every
# tool's option of that spelling with it: same type, nargs, choices, action and default).
SHARED_FLAGS: dict[str, Callable[[argparse.ArgumentParser], object]] = {
    "--device": add_device,
    "--precision": add_precision,
    "--backbone-precision": add_backbone_precision,
    "--shards": lambda p: add_shards(p, "shards"),
    "--cluster": lambda p: add_cluster(p, "{}"),
    "--executor": add_executor,
    **{flag: (lambda f: lambda p: add_backbone_args(p, (f,)))(flag) for flag in BACKBONE_FLAGS},
}
