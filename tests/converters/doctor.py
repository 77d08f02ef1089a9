"""`lerobot-doctor check` on a recorded simulator dataset, as an outside user runs it: its JSON verdict.

lerobot-doctor 0.2.0's `anomalies` check crashes (TypeError in checks/anomalies.py) on a 2-D feature with a
row constant over the whole dataset: the ee window's padding rows, or an all-zero F/T part (see
tests/converters/test_outside_judges.py). So a recording is checked with every other check.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

CHECKS_BUT_ANOMALIES = "metadata,temporal,actions,videos,statistics,episodes,consistency,training,portability,per_episode"


def doctor_verdict(root: Path) -> dict:
    """Run `lerobot-doctor check ROOT --json` with CHECKS_BUT_ANOMALIES; asserts it ran, returns its verdict."""
    doctor = shutil.which("lerobot-doctor") or str(Path(sys.executable).with_name("lerobot-doctor"))
    done = subprocess.run([doctor, "check", str(root), "--json", "--checks", CHECKS_BUT_ANOMALIES],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


def failing(verdict: dict) -> list[str]:
    return [c["name"] for c in verdict["checks"] if c["severity"] == "FAIL"]
