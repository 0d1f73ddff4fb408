#!/usr/bin/env bash
# ON the GPU machine, call 2 of the two-chunk warp carry (../shared/gpu/README.md): the probes, the suite
# (ONLY=families; PROBE_ARGS_<probe> adds arguments to one probe) and the CUDA tests, each under its own
# limit; logs and JSON in $OUT (7 files: the device tool brings back at most 8).
set -uo pipefail
source "$(dirname "$0")/gpu_env.sh"
quiet() { grep -v '^Module \|^Warp '; }
for p in ${PROBES:-objective fit}; do
  echo "== probe $p" | tee -a "$OUT/probes.log"
  args_var="PROBE_ARGS_$p"  # e.g. PROBE_ARGS_fit="--runs 1"
  timeout "${PROBE_S:-60}" python3 bench/gpu_probe_$p.py --device cuda:0 ${!args_var:-} 2>&1 | quiet > /tmp/probe_$p.log
  cat /tmp/probe_$p.log >> "$OUT/probes.log"; tail -n 25 /tmp/probe_$p.log
done
only=${ONLY:-skin,raster,distance,carve,fit_iter,frame}
echo "== suite ($only)"; timeout "${SUITE_S:-200}" python3 -m bench --device cuda --only $only --json "$OUT/bench_cuda.json" 2>&1 | quiet > "$OUT/bench_cuda.log"
tail -n 45 "$OUT/bench_cuda.log"
echo "== tests"; WARPFIT_TEST_DEVICES=cuda timeout "${TESTS_S:-100}" python3 -m pytest -q -p no:cacheprovider -k cuda ${TESTS:-tests} > "$OUT/tests_cuda.log" 2>&1
tail -n 12 "$OUT/tests_cuda.log"
