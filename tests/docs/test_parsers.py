"""Every tool's parser, read option by option: help on every option with its default and choices shown, one
meaning per spelling across the tools (the shared flags as lerobot_kepler.cli_args defines them), lists
space-separated, the old spellings accepted with a warning, and `--help` that imports no torch, LeRobot or
video library.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from importlib.metadata import entry_points

import pytest

from lerobot_kepler import cli_args
from lerobot_kepler.cli_args import SHARED_FLAGS, ListAction, _Renamed, _shown

from .pages import ROOT
from .tools import TOOLS, parser_of, parsers

HEAVY = ("torch", "lerobot", "cv2", "av")
# Help that points the reader at source code instead of saying what it means: a file or a CONSTANT of a module.
SOURCE_POINTER = re.compile(r"\b[\w/]+\.py\b|\b[a-z_]+\.[A-Z][A-Z_]{2,}\b|\bsee [\w.]+\b")


@pytest.fixture(scope="module")
def tool_parsers() -> dict[str, argparse.ArgumentParser]:
    """{"kepler-train": parser, "kepler-monitor score": subparser, ...}, each tool's parser read once."""
    found = {}
    for tool in TOOLS:
        found.update(parsers(parser_of(tool), tool))
    return found


def options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options of `parser` a user types (no help, positional or subcommand actions)."""
    return [a for a in parser._actions if a.option_strings and not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]


PATHS = {None, "str", "Path", "existing_path"}  # a path or text to the user, however the parser keeps it


def signature(action: argparse.Action) -> dict:
    """What an option means to its parser: its action, value type, count and choices."""
    item = action.item_type if isinstance(action, ListAction) else action.type
    name = getattr(item, "__name__", item)
    return {"action": type(action).__name__, "type": "path or text" if name in PATHS else name, "nargs": action.nargs,
            "choices": tuple(action.choices) if action.choices is not None else None}


def test_every_console_script_of_this_package_is_a_listed_tool():
    modules = {module for module, _ in TOOLS.values()}
    for ep in entry_points(group="console_scripts"):
        module = ep.value.split(":")[0].removesuffix(".__main__")
        if module.startswith(("lerobot_kepler", "converters", "kepler_fixtures")):
            assert ep.name in TOOLS and TOOLS[ep.name][0] == module, f"{ep.name} ({ep.value}): not in tests/docs/tools.py TOOLS"
    assert len(modules) == len(TOOLS)


def test_every_option_has_help_that_shows_its_default_and_choices(tool_parsers):
    failures = []
    for tool, parser in tool_parsers.items():
        if not issubclass(parser.formatter_class, cli_args.HelpFormatter):
            failures.append(f"{tool}: its parser does not use cli_args.HelpFormatter (defaults would not show)")
            continue
        formatter = parser._get_formatter()
        for action in options(parser):
            flag = action.option_strings[-1]
            if not (action.help or "").strip() or action.help is argparse.SUPPRESS:
                failures.append(f"{tool} {flag}: no help")
                continue
            shown = formatter._format_action_invocation(action) + " " + formatter._expand_help(action)
            shows_default = not any(action.default is skip for skip in (None, False, argparse.SUPPRESS))  # 0 is shown
            if shows_default and _shown(action.default) not in shown:
                failures.append(f"{tool} {flag}: default {action.default!r} not in its help: {shown!r}")
            missing = [c for c in action.choices or () if str(c) not in shown]
            if missing:
                failures.append(f"{tool} {flag}: choices {missing} not in its help: {shown!r}")
            if SOURCE_POINTER.search(action.help):
                failures.append(f"{tool} {flag}: help points at source code: {action.help!r}")
    assert not failures, "\n".join(failures)


def test_the_help_says_each_default_once(tool_parsers):
    doubled = [f"{tool} {a.option_strings[-1]}: {text!r}" for tool, parser in tool_parsers.items() for a in options(parser)
               if len(re.findall(r"\bdefault\b", text := parser._get_formatter()._expand_help(a))) > 1]
    assert not doubled, "\n".join(doubled)


# Spellings whose value type differs between tools by design, with why.
TYPE_DIFFERS = {
    # A single dataset (one folder's diagnostics, one dataset encoded, one sheet) against folders of them.
    "--dataset": "one folder in kepler-diagnose, kepler-encode-dataset and some examples, folders elsewhere",
    # The robosuite recorder checks its counts itself so that a bad count is one line, like a bad arm name.
    "--episodes": "kepler-record-robosuite checks its counts after parsing",
    "--size": "kepler-record-robosuite checks its counts after parsing",
    # The converter's --workers are shard writers (>= 1); in kepler-cache and the pipeline datatrove's -1 means all.
    "--workers": "-1 (all at once) is datatrove's, the converter's workers are processes",
    # kepler-encode-dataset checks its counts in make_plan, so a bad one is one line like its other refusals.
    "--batch-size": "kepler-encode-dataset checks its counts in make_plan",
    "--shard-rows": "kepler-encode-dataset checks its counts in make_plan",
    # kepler-pretrain-backbone accepts 0 epochs (a checkpoint without steps); kepler-train needs one.
    "--epochs": "0 is a valid pretraining length",
    # The synthetic corpus's camera frames are WxH; a backbone's input is square (one side).
    "--image-size": "WxH of a generated camera frame, the side of a backbone's square input",
}


def test_a_spelling_means_the_same_in_every_tool(tool_parsers):
    seen: dict[str, tuple[str, dict]] = {}
    failures = []
    for tool, parser in tool_parsers.items():
        for action in options(parser):
            if isinstance(action, _Renamed):
                continue
            sig = signature(action)
            for flag in action.option_strings:
                if flag not in seen:
                    seen[flag] = (tool, sig)
                    continue
                first, expected = seen[flag]
                compare = [k for k in sig if sig[k] != expected[k] and not (flag in TYPE_DIFFERS and k in ("type", "nargs", "action"))]
                if compare:
                    failures.append(f"{flag}: {tool} {[(k, sig[k]) for k in compare]} but {first} "
                                    f"{[(k, expected[k]) for k in compare]}")
    assert not failures, "\n".join(failures)


def test_the_shared_flags_are_the_ones_cli_args_defines(tool_parsers):
    failures = []
    for flag, define in SHARED_FLAGS.items():
        reference = cli_args.ArgumentParser(prog="reference")
        define(reference)
        (expected,) = [a for a in reference._actions if flag in a.option_strings]
        users = 0
        for tool, parser in tool_parsers.items():
            for action in options(parser):
                if flag in action.option_strings and not isinstance(action, _Renamed):
                    users += 1
                    if signature(action) != signature(expected):
                        failures.append(f"{tool} {flag}: {signature(action)}, cli_args defines {signature(expected)}")
        assert users, f"{flag}: no tool takes it, yet cli_args.SHARED_FLAGS lists it"
    assert not failures, "\n".join(failures)


def test_lists_are_space_separated(tool_parsers):
    failures = []
    for tool, parser in tool_parsers.items():
        for action in options(parser):
            flag = action.option_strings[-1]
            if isinstance(action, _Renamed):
                continue
            if isinstance(action, (argparse._AppendAction, argparse._ExtendAction)):
                failures.append(f"{tool} {flag}: repeated (action={type(action).__name__}); use nargs='+' (cli_args.add_list)")
            if re.search(r"comma-separated|repeatable", action.help or ""):
                failures.append(f"{tool} {flag}: help says its values are {action.help!r}; lists are space-separated")
            if isinstance(action, ListAction) and action.nargs not in ("+", "*"):
                failures.append(f"{tool} {flag}: ListAction with nargs={action.nargs!r}")
    assert not failures, "\n".join(failures)


# (tool, argv the tool requires, old spelling's argv, new spelling's argv, dest): each old spelling parses to
# what the new one gives and warns in one line naming the new flag.
OLD_SPELLINGS = [
    ("kepler-probe", ["--dataset", "D", "--features", "ptvit", "--out", "O"], ["--cache-dir", "C"], ["--cache", "C"], "cache"),
    ("kepler-probe", ["--dataset", "D", "--features", "ptvit", "--out", "O"], ["--target", "a=ptvit:0,1", "--target", "b=ptvit:2"],
     ["--probe-target", "a=ptvit:0,1", "b=ptvit:2"], "probe_target"),
    ("kepler-probe", ["--dataset", "D", "--out", "O"], ["--features", "kepler:R,ptvit,pca64"], ["--features", "kepler:R", "ptvit", "pca64"],
     "features"),
    ("kepler-probe", ["--dataset", "D", "--features", "ptvit", "--out", "O"], ["--experiments", "main,force"],
     ["--experiments", "main", "force"], "experiments"),
    ("kepler-pretrain-backbone", ["--dataset", ".", "--out", "O"], ["--model-kwargs", '{"depth": 2}'],
     ["--backbone-kwargs", '{"depth": 2}'], "backbone_kwargs"),
    ("kepler-cache", ["--dataset", "D", "--cache", "C", "--executor", "local"], ["--tasks", "4"], ["--shards", "4"], "shards"),
    ("kepler-convert-rh20t", ["--src", "S", "--out", "O"], ["--tasks", "4"], ["--shards", "4"], "shards"),
    ("kepler-convert-rh20t", ["--src", "S", "--out", "O"], ["--encoder", "av1"], ["--video-codec", "av1"], "video_codec"),
    ("kepler-convert-rh20t", ["--src", "S", "--out", "O"], ["--configs", "1,3"], ["--configs", "1", "3"], "configs"),
    ("converters.rh20t.pipeline", ["--src", "S", "--out", "O"], ["--tasks", "4"], ["--shards", "4"], "shards"),
    ("converters.rh20t.pipeline", ["--src", "S", "--out", "O", "--shards", "2"], ["--encoder", "baseline"],
     ["--video-codec", "baseline"], "video_codec"),
    ("kepler-synth-rh20t", ["--out", "O"], ["--configs", "1,3"], ["--configs", "1", "3"], "configs"),
    ("kepler-synth-rh20t", ["--out", "O"], ["--traps", "gap,nan"], ["--traps", "gap", "nan"], "traps"),
    ("kepler-closed-loop", ["--eval-episodes", "1", "--out", "O"], ["--task", "reach-v3", "--task", "push-v3"],
     ["--task", "reach-v3", "push-v3"], "task"),
    ("kepler-record-metaworld", ["--episodes", "1", "--out", "O"], ["--task", "reach-v3", "--task", "push-v3"],
     ["--task", "reach-v3", "push-v3"], "task"),
    ("kepler-monitor score", ["score", "--encoder", "E", "--dataset", "D", "--out", "O"], ["--episodes", "3", "7"],
     ["--episode-index", "3", "7"], "episode_index"),
    ("examples.shuffled_gap", ["--out", "O"], ["--dataset", "A", "--dataset", "B"], ["--dataset", "A", "B"], "dataset"),
    ("examples.shuffled_gap", ["--dataset", "A", "--out", "O"], ["--cells", "base,noaug"], ["--cells", "base", "noaug"], "cells"),
    ("examples.objective_comparison", [], ["--roles", "kepler,vo"], ["--roles", "kepler", "vo"], "roles"),
    ("examples.objective_comparison", [], ["--baselines", "ptvit,pca64"], ["--baselines", "ptvit", "pca64"], "baselines"),
]


@pytest.mark.parametrize("tool, base, old, new, dest", OLD_SPELLINGS, ids=[f"{t} {o[0]}" for t, _, o, *_ in OLD_SPELLINGS])
def test_an_old_spelling_still_parses_and_warns_naming_the_new_one(tool, base, old, new, dest, capsys):
    parser = parser_of(tool.split()[0])
    capsys.readouterr()
    new_value = getattr(parser.parse_args([*base, *new]), dest)
    assert capsys.readouterr().err == "", f"{tool} {new[0]}: the new spelling warns"
    old_value = getattr(parser.parse_args([*base, *old]), dest)
    assert old_value == new_value, f"{tool} {old[0]}: parses to {old_value!r}, {new[0]} to {new_value!r}"
    warnings = [line for line in capsys.readouterr().err.splitlines() if line]
    assert warnings and all(": warning: " in line and "deprecated" in line for line in warnings), f"{tool} {old[0]}: {warnings}"
    assert any(new[0] in line for line in warnings), f"{tool} {old[0]}: the warning does not name {new[0]}: {warnings}"


def test_a_comma_only_list_is_refused_naming_the_option(capsys):
    with pytest.raises(SystemExit):
        parser_of("kepler-probe").parse_args(["--dataset", "D", "--out", "O", "--features", ","])
    assert "argument --features: names no value, got ','" in capsys.readouterr().err


def test_a_required_option_is_required_under_either_spelling(capsys):
    parser = parser_of("converters.rh20t.pipeline")
    assert parser.parse_args(["--src", "S", "--out", "O", "--tasks", "2"]).shards == 2
    with pytest.raises(SystemExit):
        parser.parse_args(["--src", "S", "--out", "O"])
    assert "the following arguments are required: --shards" in capsys.readouterr().err


# A fresh interpreter per tool: run its --help as `python -m` does, then report the heavy modules it loaded.
_PROBE = """
import json, runpy, sys, time
sys.path.insert(0, ".")
sys.argv = [{tool!r}, *{sub!r}, "--help"]
start = time.perf_counter()
try:
    runpy.run_module({module!r}, run_name="__main__", alter_sys=True)
except SystemExit as stop:
    code = stop.code
else:
    code = 0
seconds = time.perf_counter() - start
sys.stdout = sys.__stdout__
print("\\n" + json.dumps({{"code": code, "seconds": seconds, "heavy": sorted(m for m in {heavy!r} if m in sys.modules)}}))
"""


@pytest.mark.timeout(600)
def test_help_of_every_tool_imports_no_torch_lerobot_or_video_library(capsys):
    rows, failures = [], []
    for tool, (module, sub) in TOOLS.items():
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _PROBE.format(tool=tool, sub=sub, module=module, heavy=HEAVY)],
                              cwd=ROOT, capture_output=True, text=True, timeout=120)
        wall = time.perf_counter() - start
        try:
            report = json.loads(proc.stdout.strip().splitlines()[-1])
        except (IndexError, ValueError):
            failures.append(f"{tool}: --help gave no report (exit {proc.returncode}): {proc.stderr[-500:]}")
            continue
        rows.append(f"{tool:36s} {wall:6.2f} s wall ({report['seconds']:.2f} s in the tool)  {' '.join(report['heavy'])}")
        if report["code"] not in (0, None):
            failures.append(f"{tool}: --help exited {report['code']}: {proc.stderr[-500:]}")
        if report["heavy"]:
            failures.append(f"{tool}: --help imports {report['heavy']} (import them inside main(), after parse_args)")
    with capsys.disabled():
        print("\n--help wall time per tool (fresh interpreter):\n" + "\n".join(rows))
    assert not failures, "\n".join(failures)
