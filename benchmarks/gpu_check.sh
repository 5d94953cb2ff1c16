#!/usr/bin/env bash
# The GPU check (issue 32): bench.speed on the device, standard-profile updates/s of fdvl and idve_code with 5 seeds
# in one process, the projected hours of the paper profile's Table 2; JSON under results/speed/. About 5-8 minutes
# on a GPU (budget: 8). Runs unchanged on the CPU:
#     benchmarks/gpu_check.sh                       # --device cuda
#     benchmarks/gpu_check.sh --device cpu --updates 5 --warm 1 --speed-seconds 0.1 --speed-ks 1 --results /tmp/check
# Every argument goes to benchmarks/gpu_check.py (--help lists them).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python
exec "$PY" benchmarks/gpu_check.py "$@"
