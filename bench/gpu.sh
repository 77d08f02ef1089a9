#!/usr/bin/env bash
# The GPU figures in one short run (bench/gpu.py): `bash bench/gpu.sh` on a machine with CUDA writes
# bench/results/gpu.json; `bash bench/gpu.sh --dry-run --out DIR` checks the script on a CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
exec "$PY" -m bench.gpu "$@"
