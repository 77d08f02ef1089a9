"""`python -m examples.closed_loop` is the `kepler-closed-loop` command (the same options, the same help)."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_the_example_runs_the_package_command():
    script = subprocess.run([sys.executable, "-m", "examples.closed_loop", "--help"], cwd=REPO, capture_output=True, text=True, timeout=120)
    tool = subprocess.run([str(Path(sys.executable).with_name("kepler-closed-loop")), "--help"], capture_output=True, text=True, timeout=120)
    assert script.returncode == tool.returncode == 0, script.stderr[-2000:] + tool.stderr[-2000:]
    assert script.stdout == tool.stdout and "--eval-episodes" in script.stdout

