#!/usr/bin/env bash
# ON the GPU machine, call 2 of the warp carry (../shared/gpu/README.md): why a frame's host-side stages are
# slower on a GPU host than on the 2-core development machine. Steps (STEPS, default "tests frames profile"),
# each under its own limit, logs in $OUT:
#   tests:   the CUDA tests of the objective;
#   frames:  a frame (bench_frame's seed 1001, 8 x 1004) once per FRAMES entry (default "pools one_thread"):
#            pools = the host's thread pools as they are, one_thread = OMP/OpenBLAS/MKL and OpenCV at one
#            thread, blas1 / omp1 / cv1 = only that one at one thread, tpc = BLAS
#            at one thread through threadpoolctl at run time (its wheel in .whl/);
#   profile: gpu_probe_fit.py --profile (cProfile of a fit on CUDA: where the host time goes), one run.
# Session 17 (H200 host): pools 2.77, ..., one_thread 2.07, pools again 2.16 s: the first process on a fresh
# machine is slow; put a pools run first and last (bench/RESULTS.md).
# TESTS_S, FRAME_S, PROFILE_S: the limits (seconds). Compare the frame lines of host_frame.log.
set -uo pipefail
source "$(dirname "$0")/gpu_env.sh"
quiet() { grep -v '^Module \|^Warp '; }
steps=" ${STEPS:-tests frames profile} "
if [[ $steps == *" tests "* ]]; then
echo "== tests (objective, cuda)"
WARPFIT_TEST_DEVICES=cuda timeout "${TESTS_S:-150}" python3 -m pytest -q -p no:cacheprovider -k cuda \
  tests/test_objective.py > "$OUT/tests_objective_cuda.log" 2>&1; tail -n 4 "$OUT/tests_objective_cuda.log"
fi
frame() {  # $1: label; the rest: environment assignments
  local label=$1; shift
  env "$@" timeout "${FRAME_S:-150}" python3 -c "
import os, time, numpy as np
if os.environ.get('CV1'):
    import cv2; cv2.setNumThreads(1)
if os.environ.get('TPC'):  # BLAS at one thread from inside the process (threadpoolctl), after numpy's import
    from threadpoolctl import threadpool_limits; threadpool_limits(1, user_api='blas')
import warpfit
from warpfit.synth import make_capture
cap = make_capture(seed=1001, cameras=8, size=1004, frames=1, device='cuda:0')
warpfit.fit(cap, None, device='cuda:0', progress=False, evaluate=False)  # warm-up: compile, caches
ts = []
for _ in range(2):
    t = time.perf_counter(); r = warpfit.fit(cap, None, device='cuda:0', progress=False, evaluate=False)[0]
    ts.append((time.perf_counter() - t, r.metrics['timings_s']))
best = min(ts, key=lambda x: x[0])
print('$label', 'total %.2f s' % best[0], {k: round(v, 3) for k, v in best[1].items()})
" 2>&1 | quiet | tail -n 1 | tee -a "$OUT/host_frame.log"
}
if [[ $steps == *" frames "* ]]; then
for v in ${FRAMES:-pools one_thread}; do
  echo "== frame: $v"
  case $v in
    pools) frame pools ;;
    one_thread) frame one_thread OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 CV1=1 ;;
    blas1) frame blas1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 ;;
    omp1) frame omp1 OMP_NUM_THREADS=1 ;;
    cv1) frame cv1 CV1=1 ;;
    tpc) frame tpc TPC=1 ;;
    *) echo "unknown frame variant $v" ;;
  esac
done
fi
[[ $steps == *" profile "* ]] || exit 0
echo "== profile"
OUT="$OUT" timeout "${PROFILE_S:-200}" python3 bench/gpu_probe_fit.py --device cuda:0 --runs 1 --profile 2>&1 | quiet \
  > "$OUT/fit_profile.log"; tail -n 5 "$OUT/fit_profile.log"
