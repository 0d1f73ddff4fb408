#!/usr/bin/env bash
# ON the GPU machine (device tool, call 2 of the warp carry; see ../shared/gpu/README.md), from the repository
# root: the benchmark suite, the probes and the CUDA tests, each under its own limit; logs and JSON in $OUT
# (the device tool brings back at most 8 files).
#   usage: bash bench/gpu/run_gpu.sh [bench] [probes] [tests]      (default: bench tests)
# ONLY: families for python -m bench --only (default all); PROBES: gpu_probe_<name>.py to run (default
# "determinism fit"); PROBE_ARGS_<name>: extra arguments of one probe; TESTS: pytest paths (default tests);
# PYTEST_ARGS (default "-k cuda": the CUDA cases of the device fixture); BENCH_S, PROBE_S, TESTS_S: the limits
# in seconds.
set -uo pipefail
steps=" ${*:-bench tests} "
here=$(dirname "$0")
source "$here/gpu_env.sh"
quiet() { grep -v '^Module \|^Warp '; }
if [[ $steps == *" bench "* ]]; then
  only=${ONLY:-skin,raster,distance,carve,fit_iter,frame}
  echo "== bench ($only)"
  timeout "${BENCH_S:-400}" python3 -m bench --device cuda --only "$only" --json "$OUT/bench_cuda.json" 2>&1 | quiet \
    > "$OUT/bench_cuda.log"
  tail -n 45 "$OUT/bench_cuda.log"
fi
if [[ $steps == *" probes "* ]]; then
  for p in ${PROBES:-determinism fit}; do
    echo "== probe $p" | tee -a "$OUT/probes.log"
    args_var="PROBE_ARGS_$p"  # e.g. PROBE_ARGS_fit="--runs 1"
    timeout "${PROBE_S:-200}" python3 "$here/gpu_probe_$p.py" --device cuda:0 ${!args_var:-} 2>&1 | quiet \
      > "/tmp/probe_$p.log"
    cat "/tmp/probe_$p.log" >> "$OUT/probes.log"; tail -n 25 "/tmp/probe_$p.log"
  done
fi
if [[ $steps == *" tests "* ]]; then
  echo "== tests"
  WARPFIT_TEST_DEVICES=cuda timeout "${TESTS_S:-300}" python3 -m pytest -q -p no:cacheprovider ${PYTEST_ARGS:--k cuda} ${TESTS:-tests} \
    > "$OUT/tests_cuda.log" 2>&1
  tail -n 12 "$OUT/tests_cuda.log"
fi
