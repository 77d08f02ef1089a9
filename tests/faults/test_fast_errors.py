"""Every CLI parses its arguments before it imports torch, timm or LeRobot: a typo costs well under 2 s."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from lerobot_kepler.cli_args import USAGE_EXIT

BOUND_S = 2.0  # generous: the light CLIs answer in 0.1-0.4 s on a quiet 2-core machine

CLIS = {
    "kepler-train": "lerobot_kepler.training.cli",
    "kepler-cache": "lerobot_kepler.training.cache.cli",
    "kepler-probe": "lerobot_kepler.evaluation.cli",
    "kepler-monitor": "lerobot_kepler.monitor.cli",
    "kepler-diagnose": "lerobot_kepler.diagnostics.cli",
    "kepler-encode-dataset": "lerobot_kepler.encode_dataset.cli",
    "kepler-pretrain-backbone": "lerobot_kepler.pretraining.cli",
    "kepler-closed-loop": "lerobot_kepler.closed_loop.cli",
    "kepler-convert-rh20t": "converters.rh20t",
    "kepler-record-metaworld": "converters.metaworld",
}
@pytest.mark.parametrize("prog", list(CLIS))
def test_a_mistyped_option_is_an_argparse_error_in_under_two_seconds(prog, refused):
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", CLIS[prog], "--bogus"], capture_output=True, text=True, timeout=120)
    wall = time.monotonic() - start
    line = refused(proc, prog, status=USAGE_EXIT)
    assert "--bogus" in line or "required" in line, line  # subcommand CLIs may name the missing command first
    assert wall < BOUND_S, f"{prog} --bogus took {wall:.2f} s"
