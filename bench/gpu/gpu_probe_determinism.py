"""Are CUDA fits repeatable? The same capture fitted several times in one process, with Warp's default atomics
and with Warp's deterministic mode (``DeterministicMode.RUN_TO_RUN``) set on every warpfit kernel module: per
mode, the largest difference between runs of the fitted vertices, shape and final Eq. 5 (of every frame, with
``--frames N``: a walk fitted as a tracked sequence), whether the runs are bit-identical, the first pipeline
stage whose result differs, and the median time of a fit. A warm-up fit per mode builds its kernels first.
Writes ``$OUT/determinism.json``.

The fit's path has no floating-point atomics, so the default mode is expected to repeat to the bit; the
deterministic mode is kept as the comparison.

    python3 bench/gpu/gpu_probe_determinism.py --device cuda:0 --runs 3 [--modes default] [--frames 8]
    python3 bench/gpu/gpu_probe_determinism.py --device cpu --size 96 --cameras 4 --runs 2 --modes default
        # here: bit-identical; a fit takes minutes on a 2-core CPU (escape rounds at this size), and the
        # deterministic mode first builds every kernel module again
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)


def set_kernel_determinism(enabled: bool) -> None:
    """Warp's deterministic atomics (RUN_TO_RUN) on, or Warp's default, for every warpfit kernel module (a
    module whose setting changes is built again)."""
    import importlib
    import pkgutil

    import warpfit.kernels as kernels
    from warpfit.runtime import warp

    wp = warp()
    mode = wp.DeterministicMode.RUN_TO_RUN if enabled else wp.DeterministicMode.NOT_GUARANTEED
    for info in pkgutil.iter_modules(kernels.__path__):
        mod = importlib.import_module(f"{kernels.__name__}.{info.name}")
        if wp.get_module_options(mod).get("deterministic") != mode:
            wp.set_module_options({"deterministic": mode}, module=mod)


def fit_runs(cap, device: str, runs: int, deterministic: bool) -> dict:
    import warpfit
    from warpfit.pipeline import final_eq5

    set_kernel_determinism(deterministic)
    opts = dict(device=device, progress=False, evaluate=False)
    warpfit.fit(cap, None, **opts)  # warm-up: this mode's kernels built and loaded
    out, times, stages = [], [], []
    for _ in range(runs):
        t = time.perf_counter()
        rs = warpfit.fit(cap, None, **opts)  # every frame of the capture (a sequence: tracked)
        times.append(time.perf_counter() - t)
        out.append((np.stack([np.asarray(r.vertices) for r in rs]), np.stack([np.asarray(r.shape) for r in rs]),
                    sum(final_eq5(r.metrics.get("objective") or {}) for r in rs)))
        stages.append(stage_record(rs[0]))
    v0, s0, e0 = out[0]
    dv = max(float(np.abs(v - v0).max()) for v, _, _ in out)
    ds = max(float(np.abs(s - s0).max()) for _, s, _ in out)
    de = max(abs(float(e) - float(e0)) for _, _, e in out)
    same = all(np.array_equal(v, v0) and np.array_equal(s, s0) and e == e0 for v, s, e in out)
    return {"deterministic": deterministic, "runs": runs, "bit_identical": same, "max_vertex_diff_m": dv,
            "max_shape_diff": ds, "max_eq5_diff": de, "eq5": [float(e) for _, _, e in out],
            "median_fit_s": float(np.median(times)), "fit_s": times,
            "first_difference": first_difference(stages), "stages": stages}


def stage_record(r) -> dict:
    """What each stage of a fit left, to find the first one whose result changes between runs: the hull mesh
    (vertex count, sum), the first skeleton-based IK choice, each stage's Eq. 5."""
    hv = np.asarray(r.hull_vertices, np.float64)
    rec = {"hull": [int(hv.shape[0]), float(hv.sum())]}
    sk = getattr(r, "hull_skeleton", None)
    if isinstance(sk, dict) and sk:
        rec["skeleton"] = float(sum(np.asarray(v, np.float64).sum() for v in sk.values()))
    obj = r.metrics.get("objective") or {}
    for name in ("ik", "pose", "shape", "refine"):
        if name in obj:
            rec[name] = float(obj[name].get("eq5", float("nan")))
    return rec


def first_difference(stages) -> str | None:
    """The first stage (in pipeline order) whose record differs between runs, None if none."""
    for key in ("hull", "skeleton", "ik", "pose", "shape", "refine"):
        if any(s.get(key) != stages[0].get(key) for s in stages):
            return key
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--size", type=int, default=1004)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1001)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--frames", type=int, default=1,
                    help="> 1: a walk of this many frames, fitted as a sequence (tracking, the shape window)")
    ap.add_argument("--modes", choices=("both", "default", "deterministic"), default="both")
    ap.add_argument("--json", default=None, help="output path (default: $OUT/determinism.json)")
    a = ap.parse_args()
    from bench import _common
    from warpfit.synth import make_capture

    cap = make_capture(seed=a.seed, cameras=a.cameras, size=a.size, frames=a.frames,
                       motion="walk" if a.frames > 1 else "static", device=a.device)
    rows = []
    ap_modes = {"both": (False, True), "default": (False,), "deterministic": (True,)}[a.modes]
    for det in ap_modes:
        row = fit_runs(cap, a.device, max(a.runs, 2), det)
        rows.append(row)
        print(f"deterministic={det!s:5s}  bit-identical={row['bit_identical']!s:5s}  "
              f"max |dv| {row['max_vertex_diff_m']:.3g} m  max |dshape| {row['max_shape_diff']:.3g}  "
              f"max |dEq5| {row['max_eq5_diff']:.3g}  fit {row['median_fit_s']:.2f} s  first difference: "
              f"{row['first_difference']}", flush=True)
    path = a.json or os.path.join(os.environ.get("OUT", "."), "determinism.json")
    with open(path, "w") as f:
        json.dump({"metadata": _common.metadata(a.device), "device": a.device, "size": a.size, "cameras": a.cameras, "seed": a.seed, "frames": a.frames,
                   "rows": rows}, f, indent=1)
    print("wrote", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
