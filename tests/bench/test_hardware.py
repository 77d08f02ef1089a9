"""bench/avx2.sh holds torch's kernels to AVX2 on any x86 CPU (the caps of bench/kernel_paths.py's avx2 path), and
every results JSON says so (hardware.describe)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench.kernel_paths import PATHS

ROOT = Path(__file__).resolve().parents[2]


def test_the_avx2_script_caps_every_kernel_library_and_the_description_records_it():
    assert 'export $("$PY" -m bench.kernel_paths --env avx2)' in (ROOT / "bench/avx2.sh").read_text()
    words = subprocess.run([sys.executable, "-m", "bench.kernel_paths", "--env", "avx2"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    caps = dict(word.split("=", 1) for word in words)
    code = ("import json; from bench import hardware; "
            "peak = hardware.peaks(); "
            "print(json.dumps({**hardware.describe(), 'bf16_peak': peak['cpu_bf16_gflops'], 'int8_peak': peak['cpu_int8_gops']}))")
    got = json.loads(subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, **caps},
                                    capture_output=True, text=True, check=True).stdout)
    assert got["isa_caps"] == caps == PATHS["avx2"] and set(caps) == {"ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA",
                                                     "MKL_ENABLE_INSTRUCTIONS", "FBGEMM_ENABLE_INSTRUCTIONS"}
    if got["torch_cpu_capability"] != "AVX2":
        pytest.skip(f"this CPU's kernels cannot be held to AVX2 (capability {got['torch_cpu_capability']})")
    assert got["bf16_peak"] is None  # no bf16 GEMM peak is measured where bf16 is not native to the kernels
    assert got["int8_peak"] > 0  # the int8 backbone's ceiling is: its own linear's rate


def test_an_unknown_bench_name_is_one_line_before_any_bench_runs(tmp_path):
    done = subprocess.run([sys.executable, "-m", "bench.run", "--results", str(tmp_path), "encodr"], cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 2 and done.stderr.strip().splitlines()[-1].startswith(
        "python -m bench.run: error: unknown bench ['encodr']")
    assert not any(tmp_path.iterdir())
