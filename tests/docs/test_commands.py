"""Every shell command in the READMEs and the docs pages names a tool that runs, with options that tool has.

The fenced `bash` blocks are read line by line (continuations joined, comments dropped). Each line's tool is a
console script, a `python -m` module, a `python FILE.py` script (also behind `accelerate launch` and
`torchrun`), a Makefile target or a shell script of the repository; every tool's `--help` (and its
subcommand's, for `kepler-monitor calibrate`) runs in one process (tests/docs/help_runner.py) and must exit 0,
and for this repository's tools every `--option` a page passes must appear in that help.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from .pages import PAGES, ROOT

FENCE = re.compile(r"^```(?:bash|sh|shell)\n(.*?)^```", re.M | re.S)
OURS = ("lerobot_kepler", "converters", "kepler_fixtures", "examples", "bench")  # whose help lists every option
SKIP = {"cd", "pip", "git", "ray", "export", "open"}  # not tools of this repository


def command_lines(text: str) -> list[str]:
    """The commands of a page's shell blocks: continuation lines joined, blank and comment lines dropped."""
    lines = []
    for block in FENCE.findall(text):
        for line in block.replace("\\\n", " ").splitlines():
            if line.strip() and not line.lstrip().startswith("#"):
                lines.append(line.strip())
    return lines


def tool_of(line: str) -> tuple[str, str, list[str], list[str]] | None:
    """(kind, target, subcommand, options) of one command line, or None for a command that is not a tool."""
    tokens = [t.strip("[]") for t in shlex.split(line, comments=True)]
    while tokens and re.fullmatch(r"[A-Z_]+=\S*", tokens[0]):  # VAR=value prefixes
        tokens = tokens[1:]
    head = Path(tokens[0]).name if tokens else None  # `.venv/bin/kepler-train` is `kepler-train`
    if head is None or head in SKIP:
        return None
    if head in ("accelerate", "torchrun"):  # the launcher runs `-m MODULE` or `$(which SCRIPT)`
        if "-m" in tokens:
            rest = tokens[tokens.index("-m"):]
            return "module", rest[1], [], options(rest[2:])
        which = next(i for i, t in enumerate(tokens) if t == "$(which")
        return "script", tokens[which + 1].rstrip(")"), [], options(tokens[which + 2:])
    if head.startswith("python"):
        if tokens[1] == "-m":
            return "module", tokens[2], [], options(tokens[3:])
        return "path", tokens[1], [], options(tokens[2:])
    if head in ("make", "bash"):
        return head, tokens[1], [], []
    sub = [tokens[1]] if len(tokens) > 1 and re.fullmatch(r"[a-z]+", tokens[1]) else []
    return "script", head, sub, options(tokens[1 + len(sub):])


def options(tokens: list[str]) -> list[str]:
    return [t.split("=")[0] for t in tokens if t.startswith("--")]


def documented() -> list[tuple[str, str, tuple[str, ...], tuple[str, ...], str]]:
    """(kind, target, subcommand, options, where) of every documented command, in page order."""
    found = []
    for page in PAGES:
        for line in command_lines(page.read_text()):
            if (tool := tool_of(line)) is not None:
                kind, target, sub, opts = tool
                found.append((kind, target, tuple(sub), tuple(opts), f"{page.relative_to(ROOT)}: {line[:90]}"))
    return found


def test_command_lines_join_continuations_and_drop_comments():
    text = "x\n```bash\n# a comment\nkepler-train --dataset D \\\n    --out O   # trailing\n\nmake demo\n```\n```python\nnot_shell()\n```\n"
    assert command_lines(text) == ["kepler-train --dataset D      --out O   # trailing", "make demo"]


def test_each_kind_of_command_line_names_its_tool_and_options():
    assert tool_of("kepler-monitor score --encoder E --dataset D [--episode-index 3 7] [--stream]") == (
        "script", "kepler-monitor", ["score"], ["--encoder", "--dataset", "--episode-index", "--stream"])
    assert tool_of(".venv/bin/python -m converters.rh20t --src S --out O  # note") == ("module", "converters.rh20t", [], ["--src", "--out"])
    assert tool_of("python examples/objective_comparison.py") == ("path", "examples/objective_comparison.py", [], [])
    assert tool_of("torchrun --nproc_per_node N $(which kepler-cache) --dataset D --cache C") == ("script", "kepler-cache", [], ["--dataset", "--cache"])
    assert tool_of("accelerate launch --num_processes 4 -m lerobot_kepler.training.cli --dataset D") == (
        "module", "lerobot_kepler.training.cli", [], ["--dataset"])
    assert tool_of("lerobot-train --policy.type=kepler --steps=200") == ("script", "lerobot-train", [], ["--policy.type", "--steps"])
    assert tool_of("make docs") == ("make", "docs", [], [])
    assert tool_of(".venv/bin/lerobot-eval --env.type=kepler_metaworld") == ("script", "lerobot-eval", [], ["--env.type"])
    assert tool_of("pip install -e .") is None and tool_of(".venv/bin/pip install -e .") is None


COMMANDS = documented()


def test_the_pages_document_a_command_for_every_console_script_of_this_package():
    ours = {ep.name for ep in entry_points(group="console_scripts") if ep.value.split(":")[0].startswith(OURS)}
    named = {target for kind, target, *_ in COMMANDS if kind == "script"}
    assert ours - named == set(), f"console scripts without a documented command: {sorted(ours - named)}"


def test_make_targets_and_shell_scripts_exist():
    phony = re.search(r"^\.PHONY:(.*)$", (ROOT / "Makefile").read_text(), re.M)[1].split()
    for kind, target, _, _, where in COMMANDS:
        if kind == "make":
            assert target in phony, where
        if kind == "bash":
            assert (ROOT / target).is_file(), where


@pytest.mark.timeout(600)
def test_every_documented_tool_answers_help_and_has_the_options_the_pages_pass():
    calls, seen = [], {}
    for kind, target, sub, _, _ in COMMANDS:
        if kind in ("script", "module", "path") and (kind, target, sub) not in seen:
            prog = target if kind == "script" else "python"
            seen[(kind, target, sub)] = len(calls)
            calls.append({"kind": kind, "target": str(ROOT / target) if kind == "path" else target, "argv": [prog, *sub, "--help"]})
    calls.sort(key=lambda c: c["target"].startswith("lerobot-"))  # LeRobot's own tools last: they import every policy
    order = {(c["kind"], c["target"], tuple(c["argv"][1:-1])): i for i, c in enumerate(calls)}
    proc = subprocess.run([sys.executable, str(ROOT / "tests/docs/help_runner.py")], input=json.dumps(calls), cwd=ROOT,
                          capture_output=True, text=True, timeout=540)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout)
    failures = []
    for kind, target, sub, opts, where in COMMANDS:
        if kind not in ("script", "module", "path"):
            continue
        key = (kind, str(ROOT / target) if kind == "path" else target, sub)
        result = results[order[key]]
        if result["code"] != 0:
            failures.append(f"{where}\n  --help exited {result['code']}: {result['output'][-500:]}")
            continue
        module = target if kind != "script" else next(iter(entry_points(group="console_scripts", name=target))).value
        if module.replace("/", ".").startswith(OURS):
            missing = [o for o in opts if not re.search(re.escape(o) + r"\b", result["output"])]
            if missing:
                failures.append(f"{where}\n  options not in its --help: {missing}")
    assert not failures, "\n".join(failures)
