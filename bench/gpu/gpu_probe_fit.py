"""Same capture, same code, two devices: does a frame fit the same? (run it on the CPU and on CUDA).

Synthesises seed 1001 (8 cameras, 1004 px, as bench/frame.py), fits it twice on ``--device`` and prints, per run,
a checksum of the masks, the objective record per stage (smooth E, exact Eq. 5, IoU, IK assignment) and the
final ground-truth errors, as one JSON line each; writes $OUT/fit_probe_<device>.json.
``python3 bench/gpu/gpu_probe_fit.py --device cuda:0 [--runs 2] [--size 1004] [--profile]``
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if _ROOT not in sys.path:  # run as a script: make ``bench`` and ``warpfit`` importable
    sys.path.insert(0, _ROOT)


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.round(6).tolist() if x.size <= 64 else f"array{x.shape}"
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x if isinstance(x, (int, float, str, bool, type(None))) else repr(x)[:80]


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--size", type=int, default=1004)
    p.add_argument("--seed", type=int, default=1001)
    p.add_argument("--profile", action="store_true",
                   help="cProfile the last run (no ground truth) and write the host-side hot spots to "
                        "$OUT/fit_profile_<device>.txt")
    a = p.parse_args(argv)
    import warpfit
    from bench import _common
    from warpfit.synth import make_capture

    cap = make_capture(seed=a.seed, cameras=8, size=a.size, frames=1, device=a.device)
    masks = np.asarray(cap.masks[0])
    digest = hashlib.sha1(np.ascontiguousarray(masks).tobytes()).hexdigest()[:12]
    rows = []
    for run in range(a.runs):
        r = warpfit.fit(cap, None, device=a.device, progress=False, evaluate=True)[0]
        m = r.metrics
        row = {"device": a.device, "run": run, "masks_sha1": digest, "mask_pixels": int(masks.sum()),
               "mean_iou": m["mean_iou"], "ground_truth": _plain(m.get("ground_truth")),
               "objective": _plain(m.get("objective")), "shape": np.round(r.shape, 4).tolist()}
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = os.environ.get("OUT", ".")
    tag = a.device.replace(":", "")
    with open(os.path.join(out, f"fit_probe_{tag}.json"), "w") as f:
        json.dump({"metadata": _common.metadata(a.device), "rows": rows}, f, indent=1)
    if a.profile:
        _profile(cap, a.device, os.path.join(out, f"fit_profile_{tag}.txt"))


def _profile(cap, device, path):
    """One more fit (kernels compiled, no ground truth) under cProfile: stage timings, then the top functions
    by cumulative and by own time, so a host-bound frame shows where the host spends it."""
    import cProfile
    import io
    import pstats
    import time

    import warpfit

    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    r = warpfit.fit(cap, None, device=device, progress=False, evaluate=False)[0]
    prof.disable()
    wall = time.perf_counter() - t0
    buf = io.StringIO()
    buf.write(f"frame wall {wall:.3f} s (under cProfile)\nstages {json.dumps(r.metrics['timings_s'])}\n")
    st = pstats.Stats(prof, stream=buf)
    st.sort_stats("cumulative").print_stats(45)
    st.sort_stats("tottime").print_stats(35)
    text = buf.getvalue().replace(_ROOT + "/", "")
    with open(path, "w") as f:
        f.write(text)
    print(f"profile: frame {wall:.2f} s under cProfile, stages {r.metrics['timings_s']}; wrote {path}", flush=True)


if __name__ == "__main__":
    main()
