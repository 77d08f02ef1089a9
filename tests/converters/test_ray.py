"""The Ray executor on a real local Ray cluster: tests/converters/ray_cluster.py, run in a pytest process of its own.

In full `make test` runs, and only there, the first Ray task sometimes never finished: inside the Ray worker the
thread of datatrove's rank pool that watches its processes spun at full CPU (load 120 on 2 cores). The executor's
actors now run their ranks without that pool (lerobot_kepler/data/executors.py). Should a run hang anyway, it
runs as a user's command does, in a fresh interpreter, under a wall-clock limit that turns the hang into a
failure showing the run's output, and every process it started, Ray's daemons and workers in their own sessions
included, is ended with it (tests/converters/bounded.py): one left spinning most likely held CI's output open
past its limit."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from .bounded import run_bounded

HERE = Path(__file__).resolve().parent
LIMIT_SECONDS = 900


@pytest.mark.slow
def test_the_ray_cluster_runs_pass_in_a_fresh_process():
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "--timeout=600", str(HERE / "ray_cluster.py")]
    code, out = run_bounded(cmd, LIMIT_SECONDS, cwd=HERE.parents[1])
    if code is None:
        pytest.fail(f"the Ray cluster tests did not finish within {LIMIT_SECONDS} s:\n{out[-4000:]}")
    assert code == 0, out[-4000:]
    summary = out.strip().splitlines()[-1]
    if "passed" not in summary:  # the cluster could not start here: ray_cluster.py says why
        pytest.skip(next(line for line in out.splitlines() if line.startswith("SKIPPED")))
    assert "3 passed" in summary, out[-4000:]
