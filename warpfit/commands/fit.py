"""``warpfit fit CAPTURE --out OUT``: fit the body model to every selected frame; write meshes, joints,
parameters, overlays, summary.json and report.html (FORMATS.md)."""

from __future__ import annotations

import argparse

from . import add_capture_options, capture_options


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("fit", help="fit the body model to the silhouettes (OUT/<frame>/..., report.html)",
                       description="Fit the PCA body model to the calibrated silhouettes of each selected frame: "
                                   "visual hull -> hull skeleton -> pose init -> shape fit -> pose + shape "
                                   "refinement. Later frames track from the previous one with one shape for the "
                                   "sequence; a frame where tracking is lost is fitted again from scratch "
                                   "(--independent fits each frame on its own).")
    p.add_argument("capture", nargs="+", help="capture folder (a calibration, masks/ or videos/ + background/; "
                                              "FORMATS.md); several: one subject's captures, fitted on Dask with "
                                              "one shape, into OUT/<capture folder name>/ each")
    p.add_argument("--out", required=True, help="output folder (must not lie inside the capture's masks/)")
    p.add_argument("--frames", default=None,
                   help="frames: '3', '0:10', '0:100:10', '0,2,5' (default: all; video frame numbers for videos)")
    p.add_argument("--cameras", default=None, help="comma-separated camera names to use (default: all)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: CUDA when present)")
    p.add_argument("--resume", action="store_true", help="skip frames whose output folder is complete")
    p.add_argument("--independent", action="store_true",
                   help="fit every frame on its own (shape and pose), as the paper does, instead of tracking")
    p.add_argument("--hull-resolution", type=int, default=None, help="voxels along the hull box's longest side")
    p.add_argument("--work-size", type=int, default=None, metavar="PX",
                   help="fit on masks downsampled until every image's longest side is at most PX pixels "
                        "(default 1400: full HD is fitted at half size; 0: full size)")
    p.add_argument("--escape", choices=("auto", "always", "never"), default=None,
                   help="restart a first frame out of a wrong basin (arms at rest or swung, trunk turned, legs "
                        "relabelled): auto (default) when its mean IoU is below --escape-iou; never saves the time "
                        "on noisy masks (20-40 s a first frame on a CPU)")
    p.add_argument("--escape-iou", type=float, default=None, help="the auto restart threshold (default 0.98)")
    p.add_argument("--shape-frames", type=int, default=None, metavar="N",
                   help="fit the sequence's shape to its first N frames together before tracking the rest "
                        "(default 6; 0 or 1: the first frame's shape)")
    p.add_argument("--shape-stride", type=int, default=None, metavar="S",
                   help="... taking every S-th frame for them (frames 0, S, 2S, ...; default 1), for captures "
                        "whose consecutive frames barely differ (on 100 fps walks 2-4 measured no better than 1)")
    p.add_argument("--shape-from", default=None, metavar="FILE",
                   help="the subject's shape from an earlier fit (its output folder or summary.json, or a frame's "
                        "params.json), held fixed: only the pose is fitted, no shape window")
    p.add_argument("--shape-components", type=int, default=None, metavar="N",
                   help="fit the body model's first N shape components (default 20; 'warpfit model info' shows how "
                        "many the model holds)")
    p.add_argument("--refine-cameras", nargs="?", const="auto", default=None, metavar="auto|all|CAMS",
                   help="fit small extrinsic corrections (<= 3 deg, <= 10 cm) of cameras with the first frame's body "
                        "and hold them for the later frames; writes OUT/cameras_refined.json: auto (no value) the "
                        "cameras the camera check flags, every camera when it flags none; all; or 'cam01,cam03'")
    p.add_argument("--refine-frames", type=int, default=None, metavar="N",
                   help="... then refit the corrections over N frames spread over the frames fitted, each with "
                        "its own pose (default 1: the first frame alone): a moving person tells a camera's rotation "
                        "from its sideways translation a little better, at many times the refinement's time")
    p.add_argument("--detail", nargs="?", type=float, const=True, default=None, metavar="WEIGHT",
                   help="the detail layer after the first frame (on by default): smooth offsets (<= 3 cm) along the "
                        "body's normals for what the shape space cannot explain, kept for the whole sequence; "
                        "WEIGHT: its prior (default 3e-4; larger is stiffer; 0 turns the layer off); skipped where "
                        "the masks disagree with each other (the visual hull's IoU < 0.98 in a view); "
                        "OUT/<frame>/rest_offsets.npy")
    p.add_argument("--hull-skeleton", choices=("first", "all"), default=None,
                   help="first (default): a tracked frame's hull skeleton is extracted only when tracking is lost; "
                        "all: on every frame, for OUT/<frame>/hull_skeleton.json (about 1 s a frame)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="fit on N local Dask worker processes (pip install 'warpfit[dask]'; with --device cuda the "
                        "default is one per visible GPU)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="fit on an existing Dask cluster, e.g. tcp://host:8786 (README: Slurm with dask-jobqueue)")
    p.add_argument("--chunk", type=int, default=None, metavar="N",
                   help="split each sequence into chunks of N frames fitted on Dask after the shape window, each "
                        "started from a tracked fit of the frame before it (warpfit.pipeline.distributed)")
    p.add_argument("--spine-stride", default=None, metavar="K|auto",
                   help="with --chunk: start the chunks of a capture in parallel from a serial spine of tracked fits "
                        "of every K-th frame (auto: the frame rate / 25) instead of each from the last frame of the "
                        "one before (the default: every frame as one run fits it; captures in parallel)")
    add_capture_options(p)
    return p


def print_table(results, file=None) -> None:
    """A short per-frame table: IoU, Eq. 5 after the last stage, time (and ground-truth error if known)."""
    import sys

    from ..pipeline import final_eq5

    file = file or sys.stdout
    gt = any(r.metrics.get("ground_truth") for r in results)
    head = f"{'frame':>6} {'mean IoU':>8} {'min IoU':>7} {'Eq.5':>9} {'time s':>7}"
    if gt:
        head += f" {'surf mm':>7} {'p95 mm':>7} {'joint mm':>8}"
    print(head, file=file)
    for r in results:
        m = r.metrics
        last = final_eq5(m.get("objective") or {})
        last = float("nan") if last is None else last
        t = m.get("total_s")
        line = (f"{r.frame:>6d} {m['mean_iou']:>8.4f} {min(m['iou'].values()):>7.4f} {last:>9.4g} "
                f"{(t if t is not None else float('nan')):>7.2f}" + (" (resumed)" if m.get("resumed") else ""))
        g = m.get("ground_truth")
        if gt and g:
            line += (f" {g.get('surface_mean_mm', float('nan')):>7.2f} {g.get('surface_p95_mm', float('nan')):>7.2f}"
                     f" {g.get('joint_mean_mm', float('nan')):>8.1f}")
        print(line, file=file)


def run(args) -> int:
    import os

    from ..pipeline import fit

    options = {}
    if args.hull_resolution is not None:
        options["hull_resolution"] = args.hull_resolution
    if args.work_size is not None:
        options["work_size"] = None if args.work_size == 0 else args.work_size
    if args.escape is not None:
        options["escape"] = {"auto": "auto", "always": True, "never": False}[args.escape]
    for name in ("escape_iou", "shape_frames", "shape_stride", "shape_components", "refine_cameras",
                 "refine_frames", "detail", "hull_skeleton"):
        if getattr(args, name) is not None:  # flags named as their options: given ones only
            options[name] = getattr(args, name)
    if args.shape_from is not None:  # read by fit() once the body model is loaded
        options["shape"] = args.shape_from
    if (args.workers is not None or args.scheduler is not None or args.chunk is not None
            or args.spine_stride is not None or len(args.capture) > 1):
        return run_distributed(args, options)
    results = fit(args.capture[0], args.frames, cameras=args.cameras, device=args.device, out=args.out,
                  resume=args.resume, independent=args.independent, progress=not args.no_progress,
                  **capture_options(args), **options)
    print_table(results)
    print(f"report: {os.path.join(os.path.abspath(args.out), 'report.html')}")
    return 0


def _stride(value):
    """--spine-stride as fit_distributed takes it: a whole number, "auto", or the text (refused there)."""
    return int(value) if value is not None and value.strip().isdigit() else value


def run_distributed(args, options) -> int:
    """``warpfit fit`` on Dask (warpfit.pipeline.distributed): one line per finished piece on stderr."""
    import os

    from ..pipeline.distributed import fit_distributed

    outs = fit_distributed(args.capture, args.frames, out=args.out, workers=args.workers, scheduler=args.scheduler,
                           chunk=args.chunk, spine_stride=_stride(args.spine_stride), cameras=args.cameras,
                           device=args.device, resume=args.resume, independent=args.independent,
                           progress=not args.no_progress,
                           capture_options=capture_options(args), **options)
    for out in outs:
        print(f"report: {os.path.join(os.path.abspath(out), 'report.html')}")
    return 0
