#!/usr/bin/env bash
# ON the GPU machine, call 2 of the warp carry (../shared/gpu/README.md): time the pba variants
# (gpu_profile_pba.sh, no ncu), make the fastest exact one the default in this copy (adopt_pba_variant.py; the
# edit comes back as adopt.diff), then `python -m bench --only distance` and the CUDA distance tests on it.
# VARIANTS (gpu_profile_pba.sh) narrows the probe's variant list.
# Here afterwards: python3 bench/adopt_pba_variant.py <files_at>/pba_probe.json makes the same edit.
# FRAME_S > 0 also times a whole frame and the tracked walk (python -m bench --only frame) on the winner.
set -uo pipefail
source "$(dirname "$0")/gpu_env.sh"
quiet() { grep -v '^Module \|^Warp '; }
cp kernels/distance.py /tmp/kernels_distance.py; cp warpfit/ops/distance.py /tmp/ops_distance.py
PROBE_S=${PROBE_S:-280} NCU=0 bash bench/gpu_profile_pba.sh
echo "== adopt"; python3 bench/adopt_pba_variant.py "$OUT/pba_probe.json" 2>&1 | tee "$OUT/adopt.txt"
{ diff -u /tmp/kernels_distance.py kernels/distance.py; diff -u /tmp/ops_distance.py warpfit/ops/distance.py; } > "$OUT/adopt.diff"
echo "== bench"; timeout "${BENCH_S:-100}" python3 -m bench --device cuda --only distance --json "$OUT/bench_distance.json" \
  2>&1 | quiet > "$OUT/bench_distance.log"; tail -n 16 "$OUT/bench_distance.log"
echo "== tests"; WARPFIT_TEST_DEVICES=cuda timeout "${TESTS_S:-150}" python3 -m pytest -q -p no:cacheprovider \
  tests/test_distance.py > "$OUT/tests_distance_cuda.log" 2>&1; tail -n 4 "$OUT/tests_distance_cuda.log"
if [ "${FRAME_S:-0}" -gt 0 ]; then
  echo "== frame"; timeout "$FRAME_S" python3 -m bench --device cuda --only frame --json "$OUT/bench_frame.json" \
    2>&1 | quiet > "$OUT/bench_frame.log"; tail -n 14 "$OUT/bench_frame.log"
fi
