#!/usr/bin/env bash
# Runs ON the GPU machine (device tool, call 2; see ../shared/gpu/README.md): unpack warp, install warpfit
# (editable, offline), run the CUDA tests and the benchmark suite. Logs and JSON land in $OUT.
#   usage: bash bench/run_gpu.sh [tests|bench|all] [extra pytest args...]
set -uo pipefail
what=${1:-all}; shift || true
source "$(dirname "$0")/gpu_env.sh"
if [ "$what" = tests ] || [ "$what" = all ]; then
  WARPFIT_TEST_DEVICES=cuda timeout 300 python3 -m pytest -q -p no:cacheprovider "$@" 2>&1 | tee "$OUT/tests_cuda.log" | tail -25
fi
if [ "$what" = bench ] || [ "$what" = all ]; then
  timeout 400 python3 -m bench --device cuda --json "$OUT/bench_cuda.json" 2>&1 | tee "$OUT/bench_cuda.log" | tail -40
fi
