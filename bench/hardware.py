"""The machine a benchmark ran on, and its own measured peak: every results JSON carries both, so each
throughput can be read as a fraction of what this hardware can do (`fraction_of_peak`).

Not a bench itself (no `run()`): `bench.run` records `describe()` and `peaks()` once per run.
"""

from __future__ import annotations

import os
import platform
import re
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

# torch is imported inside each measurement: the benches' --help (bench.run, bench.kernel_paths) loads none of it.

# The environment variables that hold torch's CPU kernel libraries to AVX2 on any x86 CPU (aten, oneDNN, MKL,
# fbgemm): bench/kernel_paths.py's avx2 path, which bench/avx2.sh exports.
AVX2_CAPS = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2",
             "FBGEMM_ENABLE_INSTRUCTIONS": "AVX2"}
ISA_CAPS = tuple(AVX2_CAPS)  # recorded by describe() when set
FLAG_PATTERN = re.compile(r"^(avx2|avx512\w*|amx\w*|avx_vnni\w*|fma|f16c)$")
GEMM_SIZE = 2048


def cpu_model() -> str:
    info = Path("/proc/cpuinfo")
    found = re.findall(r"^model name\s*:\s*(.+)$", info.read_text(), re.M) if info.is_file() else []
    return found[0].strip() if found else (platform.processor() or platform.machine())


def cpu_flags() -> list[str]:
    """The vector-unit flags that decide which kernels run (avx2, avx512*, amx*, avx_vnni, fma, f16c)."""
    info = Path("/proc/cpuinfo")
    if not info.is_file():
        return []
    flags = re.search(r"^flags\s*:\s*(.+)$", info.read_text(), re.M)
    return sorted(f for f in (flags.group(1).split() if flags else []) if FLAG_PATTERN.match(f))


def describe() -> dict:
    import torch

    return {"cpu_model": cpu_model(), "cpu_flags": cpu_flags(), "cpus": os.cpu_count(), "threads": torch.get_num_threads(),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "isa_caps": {k: os.environ[k] for k in ISA_CAPS if k in os.environ}, "platform": platform.platform(),
            "torch": torch.__version__, "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def _best_ops_per_s(call, ops: float, repeats: int, device: str = "cpu") -> float:
    """`ops` / the best of `repeats` + 1 calls, in G per second: the first warms up the kernel and its caches
    (and packs an int8 weight), so the best is a later one. CUDA is synchronised around each call."""
    import torch

    best = float("inf")
    for _ in range(repeats + 1):
        if device == "cuda":
            torch.cuda.synchronize()
        tic = time.perf_counter()
        call()
        if device == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - tic)
    return ops / best / 1e9


def gemm_gflops(dtype: torch.dtype, device: str = "cpu", size: int = GEMM_SIZE, repeats: int = 5) -> float:
    """Best-of-`repeats` rate of one [size, size] @ [size, size] matmul in `dtype`: 2 size^3 FLOP per call."""
    import torch

    a, b = (torch.randn(size, size, device=device).to(dtype) for _ in range(2))
    return _best_ops_per_s(lambda: a @ b, 2 * size**3, repeats, device)


def int8_gops(size: int = GEMM_SIZE, repeats: int = 5) -> float | None:
    """Best-of-`repeats` rate of the backbone's own int8 kernel (`Int8Linear`: dynamic activation quantization,
    int8 GEMM, fp32 out) on a [size, size] input and weight, in 2 size^3 operations per call; None without
    a quantized engine. The ceiling of `backbone_precision="int8"`, as the fp32 GEMM is fp32's."""
    import torch

    from lerobot_kepler.model.backbone import Int8Linear, int8_engine

    if int8_engine() is None:
        return None
    linear, x = Int8Linear(torch.nn.Linear(size, size)), torch.randn(size, size)
    with torch.no_grad():
        return _best_ops_per_s(lambda: linear(x), 2 * size**3, repeats)


def peaks() -> dict:
    """fp32 GEMM GFLOP/s on the CPU always; bf16 where it is native; the int8 linear's rate; the same
    fp32 / bf16 figures on the GPU when there is one."""
    import torch

    from lerobot_kepler.model.backbone import cpu_native_bf16, native_bf16

    cpu_bf16 = cpu_native_bf16()
    int8 = int8_gops()
    out = {"cpu_fp32_gflops": round(gemm_gflops(torch.float32), 1),
           "cpu_bf16_gflops": round(gemm_gflops(torch.bfloat16), 1) if cpu_bf16 else None,
           "cpu_int8_gops": None if int8 is None else round(int8, 1), "gemm_size": GEMM_SIZE}
    if torch.cuda.is_available():
        out["gpu_fp32_gflops"] = round(gemm_gflops(torch.float32, "cuda", 8192), 1)
        out["gpu_bf16_gflops"] = round(gemm_gflops(torch.bfloat16, "cuda", 8192), 1) if native_bf16() else None
    return out


def fraction_of_peak(items_per_s: float, flop_per_item: float, peak_gflops: float | None) -> float | None:
    return None if not peak_gflops else round(items_per_s * flop_per_item / (peak_gflops * 1e9), 3)


def forward_flop(fn, *args) -> float:
    """FLOPs of one call, counted by torch's own FlopCounterMode (matmuls and convolutions)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter, torch.no_grad():
        fn(*args)
    return float(counter.get_total_flops())
