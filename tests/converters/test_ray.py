"""The Ray executor on a real local Ray cluster: tests/converters/ray_cluster.py, run in a pytest process of its own.

In a full `make test`, and only there, the first Ray task never finished: inside the Ray worker the thread of
datatrove's rank pool that watches its processes spun at full CPU (load 120 on 2 cores), which ran CI out of its
90 minutes; run alone, the same tests passed each of the 7 times they were run here. Ray workers take their
driver's sys.path and working directory, and a pytest process a hundred tests in is not the process a user's
command runs in. So the cluster tests run as a user's command does, in a fresh interpreter, under a wall-clock
limit that turns any hang into a failure that shows the run's output."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
LIMIT_SECONDS = 900


@pytest.mark.slow
def test_the_ray_cluster_runs_pass_in_a_fresh_process():
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "--timeout=600", str(HERE / "ray_cluster.py")]
    child = subprocess.Popen(cmd, cwd=HERE.parents[1], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)  # its own group: a hang's Ray processes are ended with it
    try:
        out, _ = child.communicate(timeout=LIMIT_SECONDS)
    except subprocess.TimeoutExpired:
        os.killpg(child.pid, signal.SIGKILL)
        out, _ = child.communicate()
        pytest.fail(f"the Ray cluster tests did not finish within {LIMIT_SECONDS} s:\n{out[-4000:]}")
    assert child.returncode == 0, out[-4000:]
    summary = out.strip().splitlines()[-1]
    if "passed" not in summary:  # the cluster could not start here: ray_cluster.py says why
        pytest.skip(next(line for line in out.splitlines() if line.startswith("SKIPPED")))
    assert "2 passed" in summary, out[-4000:]
