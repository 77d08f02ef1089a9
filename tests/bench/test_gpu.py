"""The prepared GPU script runs end to end: its CPU dry run writes every figure the GPU run reports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_gpu_script_dry_run_writes_every_stage(tmp_path):
    proc = subprocess.run(["bash", "bench/gpu.sh", "--dry-run", "--out", str(tmp_path)], cwd=ROOT, capture_output=True,
                          text=True, env={"PY": sys.executable, "PATH": "/usr/bin:/bin"}, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "gpu.json").read_text())
    assert result["dry_run"] and result["device"] == "cpu" and result["machine"]["cpu_model"]
    assert result["machine"]["peak"]["cpu_fp32_gflops"] > 0
    assert result["backbone"]["images_per_s"] > 0 and result["backbone"]["timm_fp32_images_per_s"] > 0
    cache = result["cache_pass"]
    assert cache["frames"] > 0 and 0 < cache["decode_share"] <= 1.5 and cache["end_to_end_frames_per_s"] > 0
    assert result["training"]["train_samples_per_s"] > 0 and result["training"]["pretrain_samples_per_s"] > 0


def test_without_a_gpu_the_real_run_refuses_in_one_line(tmp_path):
    proc = subprocess.run(["bash", "bench/gpu.sh", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                          env={"PY": sys.executable, "PATH": "/usr/bin:/bin", "CUDA_VISIBLE_DEVICES": ""}, timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines()[-1].endswith("pass --dry-run to check the script on the CPU")
    assert not (tmp_path / "gpu.json").exists()
