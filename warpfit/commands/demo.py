"""``warpfit demo``: synthesise an 8-camera capture with ground truth, fit it, print the error, point at the
report. The README's first command: it runs on a fresh install, on the CPU, in a few minutes."""

from __future__ import annotations

import argparse


def add_parser(subparsers):
    p = subparsers.add_parser(
        "demo", help="synthesise a capture, fit it, print the error against its ground truth",
        description="Synthesise a calibrated multi-camera capture of a random body of the model (warpfit synth), "
                    "fit it (warpfit fit) and print the error against the known ground truth: symmetric "
                    "surface distance (mean, 95th percentile), mean joint error, mean silhouette IoU. "
                    "Writes DIR/capture (the input) and DIR/fit (meshes, a picture of the body, overlays, "
                    "report.html).")
    p.add_argument("--out", default="warpfit-demo", help="output folder (default ./warpfit-demo)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: CUDA when present)")
    p.add_argument("--seed", type=int, default=0, help="random body, pose and cameras (default 0)")
    p.add_argument("--size", type=int, default=1004, help="image width = height in pixels (default 1004)")
    p.add_argument("--cameras", type=int, default=8, help="number of cameras (default 8)")
    p.add_argument("--noise", default="none", choices=["none", "realistic"], help="mask noise (default none)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def run(args) -> int:
    import os
    import sys
    import time

    from ..errors import InputError
    from ..pipeline import fit
    from ..synth import synthesize
    from .fit import print_table

    out = os.path.abspath(args.out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError(f"--out {out} is a file, expected a folder")
    capture = os.path.join(out, "capture")
    result = os.path.join(out, "fit")
    t0 = time.perf_counter()
    print(f"demo: synthesising {args.cameras} cameras x {args.size} px (seed {args.seed}) -> {capture}",
          file=sys.stderr)
    synthesize(capture, cameras=args.cameras, size=args.size, frames=1, seed=args.seed, noise=args.noise,
               device=args.device, overwrite=True, progress=not args.no_progress)
    t1 = time.perf_counter()
    print("demo: fitting (visual hull, skeleton, pose init, shape fit, refinement)", file=sys.stderr)
    results = fit(capture, device=args.device, out=result, progress=not args.no_progress)
    t2 = time.perf_counter()
    print_table(results)
    print_errors(results[0])
    print(f"time: synthesis {t1 - t0:.1f} s, fit {t2 - t1:.1f} s (stages {results[0].metrics['total_s']:.1f} s)")
    print(f"fitted body: {os.path.join(result, results[0].folder, 'body.png')}")
    print(f"report: {os.path.join(result, 'report.html')}")
    return 0


def print_errors(r) -> None:
    """The fit's error against the synthetic ground truth, one line."""
    g = r.metrics.get("ground_truth") or {}
    print(f"error against the ground truth: surface distance mean {g.get('surface_mean_mm', float('nan')):.2f} mm, "
          f"95th percentile {g.get('surface_p95_mm', float('nan')):.2f} mm "
          f"(bare visual hull: {g.get('hull_surface_mean_mm', float('nan')):.2f} mm); "
          f"joints mean {g.get('joint_mean_mm', float('nan')):.1f} mm; "
          f"silhouette IoU mean {r.metrics['mean_iou']:.4f}")
