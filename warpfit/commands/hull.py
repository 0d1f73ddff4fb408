"""``warpfit hull CAPTURE --out OUT``: carve and mesh the visual hull of each frame."""

from __future__ import annotations

import argparse

from . import add_capture_options, capture_options


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("hull", help="carve the visual hull of each frame (OUT/<frame>/visual_hull.ply)",
                       description="Carve the visual hull of each selected frame from the masks and write "
                                   "OUT/<frame>/visual_hull.ply (binary PLY, metres, world frame).")
    p.add_argument("capture", help="capture folder (a calibration, masks/ or videos/ + background/; FORMATS.md)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frames", default=None, help="frames: '3', '0:10', '0,2,5' (default: all)")
    p.add_argument("--resolution", type=int, default=256, help="voxels along the hull box's longest axis")
    p.add_argument("--tolerance", type=int, default=0, help="keep voxels missed by at most this many cameras")
    p.add_argument("--smooth", type=int, default=0, help="Taubin smoothing iterations of the mesh")
    p.add_argument("--conservative", action="store_true",
                   help="keep every voxel whose footprint touches a silhouette (contains all the masks show, "
                        "~1 voxel fatter) instead of testing voxel centres")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: CUDA when present)")
    add_capture_options(p)
    return p


def run(args) -> int:
    import os
    import sys
    import time

    from ..capture.folder import Capture
    from ..capture.frames import parse_frames
    from ..hull.carve import carve_hull, hull_mesh, write_mesh_ply

    cap = Capture.open(args.capture, **capture_options(args))
    frames = parse_frames(args.frames, cap.frames)
    for frame in frames:
        t0 = time.perf_counter()
        grid = carve_hull(cap, frame, resolution=args.resolution, tolerance=args.tolerance, device=args.device,
                          conservative=args.conservative)
        mesh = hull_mesh(grid, smooth=args.smooth, device=args.device)
        folder = os.path.join(args.out, f"{frame:06d}")
        write_mesh_ply(os.path.join(folder, "visual_hull.ply"), mesh)
        from ..errors import WarpfitError
        from ..hull.skeleton import extract_skeleton, write_hull_skeleton

        try:  # a hull without a recognisable body keeps its mesh; the skeleton is skipped with a warning
            # masks + cameras: a hull too coarse for the limbs is carved again around the body (as warpfit fit does)
            skel = extract_skeleton(grid, up=(0.0, 0.0, 1.0) if cap.up is None else cap.up, device=args.device,
                                    masks=cap.masks(frame), cameras=cap.cameras, tolerance=args.tolerance)
            write_hull_skeleton(os.path.join(folder, "hull_skeleton.json"), skel)
        except WarpfitError as exc:
            print(f"warpfit: warning: frame {frame:06d}: no hull skeleton: {exc}", file=sys.stderr)
        print(f"frame {frame:06d}: {grid.dims[0]}x{grid.dims[1]}x{grid.dims[2]} voxels of {grid.voxel_size * 1000:.1f} mm, "
              f"volume {grid.volume * 1000:.1f} L, {len(mesh.faces)} faces, {time.perf_counter() - t0:.2f} s"
              + (f" (skipped empty masks: {', '.join(grid.skipped)})" if grid.skipped else ""))
    return 0
