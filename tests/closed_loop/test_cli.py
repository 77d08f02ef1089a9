"""`kepler-closed-loop` refuses a bad option in one line before any work, and its `--help` loads neither
the simulator nor torch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from lerobot_kepler.closed_loop.cli import PROG, main

HEAVY = ("torch", "metaworld", "mujoco", "lerobot", "converters")


def test_bad_policy_name_is_one_clear_error(tmp_path, capsys):
    assert main(["--task", "reach-v3", "--demos", "2", "--train-steps", "1", "--eval-episodes", "1", "--out", str(tmp_path),
                 "--policies", "act_magic"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{PROG}: error:") and "--policies" in err[0] and "act_magic" in err[0]
    assert not any(tmp_path.iterdir())  # refused before any stage wrote


def test_help_imports_nothing_heavy():
    code = ("import sys\nfrom lerobot_kepler.closed_loop.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            f"print(sorted({{m.split('.')[0] for m in sys.modules}} & {set(HEAVY)!r}))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "--eval-episodes" in done.stdout and done.stdout.strip().splitlines()[-1] == "[]"


def test_the_console_script_is_installed():
    done = subprocess.run([str(Path(sys.executable).with_name(PROG)), "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.startswith(f"usage: {PROG}"), done.stderr[-2000:]
