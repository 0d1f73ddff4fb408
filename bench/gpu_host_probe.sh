#!/usr/bin/env bash
# ON the GPU machine, call 2 of the warp carry (../shared/gpu/README.md): why a frame's host-side stages are
# slower on a GPU host than on the 2-core development machine (session 16: masks 0.23 / skeleton 1.03 / IK 1.55 s
# on an H200's host against 0.085 / 0.45 / 1.09 s here). In order, each under its own limit, logs in $OUT:
#   1. the CUDA tests of the objective (the hand-written projection adjoint has not run on CUDA yet);
#   2. a frame (bench_frame's seed 1001, 8 x 1004) with the host's thread pools as they are, then with one thread
#      (OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 and OpenCV's cv2.setNumThreads(1));
#   3. gpu_probe_fit.py --profile (cProfile of a fit on CUDA: where the host time goes), one run.
# TESTS_S, FRAME_S, PROFILE_S: the limits (seconds). Compare the two frame lines of host_frame.log.
set -uo pipefail
source "$(dirname "$0")/gpu_env.sh"
quiet() { grep -v '^Module \|^Warp '; }
echo "== tests (objective, cuda)"
WARPFIT_TEST_DEVICES=cuda timeout "${TESTS_S:-150}" python3 -m pytest -q -p no:cacheprovider -k cuda \
  tests/test_objective.py > "$OUT/tests_objective_cuda.log" 2>&1; tail -n 4 "$OUT/tests_objective_cuda.log"
frame() {  # $1: label; the rest: environment assignments
  local label=$1; shift
  env "$@" timeout "${FRAME_S:-150}" python3 -c "
import os, time, numpy as np
if os.environ.get('ONE_THREAD'):
    import cv2; cv2.setNumThreads(1)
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
echo "== frame, thread pools as they are / one thread"
frame pools
frame one_thread OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 ONE_THREAD=1
echo "== profile"
OUT="$OUT" timeout "${PROFILE_S:-200}" python3 bench/gpu_probe_fit.py --device cuda:0 --runs 1 --profile 2>&1 | quiet \
  > "$OUT/fit_profile.log"; tail -n 5 "$OUT/fit_profile.log"
