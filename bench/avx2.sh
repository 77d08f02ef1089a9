#!/usr/bin/env bash
# The benches with torch's CPU kernels held to AVX2 (no AVX-512, AMX or VNNI-512), on any x86 CPU:
# aten (ATEN_CPU_CAPABILITY), oneDNN, MKL and fbgemm each run the code path an AVX2-only machine runs.
# The clock, caches and memory stay this machine's, so it shows which kernels a figure rests on,
# not an AVX2 machine's figure. Results go to bench/results/avx2_kernels/ (each JSON lists the caps).
#   bash bench/avx2.sh [bench ...]        e.g. bash bench/avx2.sh encoder training
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
# the caps are bench/kernel_paths.py's "avx2" path (the one list of them)
export $("$PY" -m bench.kernel_paths --env avx2)
exec "$PY" -m bench.run --results bench/results/avx2_kernels "$@"
