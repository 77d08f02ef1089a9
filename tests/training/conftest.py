"""Helpers for the training tests: launching a script in 2 CPU processes (torch.distributed, gloo)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def run_two_ranks(tmp_path):
    """run_two_ranks(code) runs `code` in 2 fresh Python processes with RANK / WORLD_SIZE / MASTER_*
    set (the env:// rendezvous torchrun and accelerate use); `OUT` in the code is a shared folder."""

    def run(code: str, timeout: float = 120) -> Path:
        out = tmp_path / "ranks"
        out.mkdir(exist_ok=True)
        script = tmp_path / "rank_script.py"
        script.write_text(f"OUT = {str(out)!r}\n" + textwrap.dedent(code))
        port = str(_free_port())
        procs = []
        for rank in range(2):
            env = dict(os.environ, MASTER_ADDR="127.0.0.1", MASTER_PORT=port, RANK=str(rank), LOCAL_RANK=str(rank),
                       WORLD_SIZE="2", LOCAL_WORLD_SIZE="2", OMP_NUM_THREADS="1")
            procs.append(subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, text=True))
        logs = []
        try:
            for proc in procs:
                logs.append(proc.communicate(timeout=timeout)[0])
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
        for proc, log in zip(procs, logs):
            assert proc.returncode == 0, log[-4000:]
        return out

    return run
