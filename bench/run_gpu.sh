#!/usr/bin/env bash
# Runs ON the GPU machine (device tool, call 2; see ../shared/gpu/README.md): unpack warp, install warpfit
# (editable, offline), run the CUDA tests and the benchmark suite. Logs and JSON land in $OUT.
#   usage: bash bench/run_gpu.sh [tests|bench|all] [extra pytest args...]
set -uo pipefail
what=${1:-all}; shift || true
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
if [ ! -d "$HOME/wsite/warp" ]; then bash .w2/unpack.sh || exit 3; fi
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl 2>/dev/null
export PYTHONPATH=$HOME/wsite:/tmp/site PYTHONUNBUFFERED=1
# warpfit.kernels is kernels/ only through the package mapping of an install: in this bare copy, link it instead
[ -e warpfit/kernels ] || ln -s ../kernels warpfit/kernels
export PYTHONPATH=$PYTHONPATH:$PWD
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
if [ "$what" = tests ] || [ "$what" = all ]; then
  WARPFIT_TEST_DEVICES=cuda timeout 300 python3 -m pytest -q -p no:cacheprovider "$@" 2>&1 | tee "$OUT/tests_cuda.log" | tail -25
fi
if [ "$what" = bench ] || [ "$what" = all ]; then
  timeout 400 python3 -m bench --device cuda --json "$OUT/bench_cuda.json" 2>&1 | tee "$OUT/bench_cuda.log" | tail -40
fi
