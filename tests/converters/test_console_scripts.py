"""The converters' console scripts run the same `main` as their `python -m` spelling: `kepler-convert-rh20t` is
`python -m converters.rh20t` and `kepler-record-metaworld` is `python -m converters.metaworld`, and both spellings
name the console script in their messages (the docs use the console scripts)."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest

SCRIPTS = {"kepler-convert-rh20t": "converters.rh20t", "kepler-record-metaworld": "converters.metaworld"}


@pytest.mark.parametrize(("prog", "module"), SCRIPTS.items())
def test_the_console_script_is_the_python_m_entry_point(prog, module):
    (entry,) = entry_points(group="console_scripts", name=prog)
    assert entry.value == f"{module}.__main__:main"
    script = subprocess.run([str(Path(sys.executable).with_name(prog)), "--help"], capture_output=True, text=True, timeout=120)
    as_module = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
    assert script.returncode == 0 == as_module.returncode, (script.stderr[-2000:], as_module.stderr[-2000:])
    assert script.stdout.startswith(f"usage: {prog} ")
    assert script.stdout == as_module.stdout


@pytest.mark.parametrize("prog", SCRIPTS)
def test_the_console_script_refuses_a_mistyped_option_in_one_line_naming_itself(prog):
    done = subprocess.run([str(Path(sys.executable).with_name(prog)), "--bogus"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith(f"{prog}: error: "), done.stderr[-2000:]
