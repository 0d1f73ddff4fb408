"""``warpfit synth OUT``: write a synthetic capture folder with ground truth (FORMATS.md)."""

from __future__ import annotations

import argparse

POSE_KINDS = "apose, arms_down, arm_raised, elbows_bent, stride, crouch"  # = warpfit.body.poses.POSE_KINDS


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("synth", help="write a synthetic capture (random body, camera ring, masks, ground truth)",
                       description="Draw a random body of the model in a random pose, place N cameras on a ring "
                                   "around it (radius 3.5-4.5 m, height 1-2.5 m, the person filling 60-80 % of "
                                   "the image height), rasterize its silhouettes and write a capture folder: "
                                   "cameras.json, intri.yml + extri.yml, masks/<cam>/<frame>.png and "
                                   "gt/<frame>/body.ply, joints.json, params.json. The same seed gives the same "
                                   "files.")
    p.add_argument("out", metavar="OUT", help="output folder (absent or empty, unless --overwrite)")
    p.add_argument("--cameras", type=int, default=8, metavar="N", help="number of cameras, 1-64 (default 8)")
    p.add_argument("--size", type=int, default=1004, metavar="PX",
                   help="image width = height in pixels, 32-4096 (default 1004, as MPI08)")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="number of frames (default 1; 25 with --motion walk)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--noise", default="none", metavar="KIND",
                   help="none (default); 'realistic' imitates background subtraction: 1-2 px erosion/dilation, "
                        "ragged outlines, holes, a floor shadow, a false-positive blob in one camera; or one harder "
                        "error on clean masks: 'shadow' (a floor shadow of drawn size and darkness, the same floor "
                        "region in every view), 'wobble' (outlines moved in and out by 2-4 px), 'holes' (6-14 holes "
                        "of 2.5-8 px), 'blobs' (1-3 false blobs in one view), 'missing' (a limb or the torso gone in "
                        "one or two views), 'hands' (hands and feet under-segmented), 'sync' (one camera 1-2 frames "
                        "off; needs --motion walk), 'calib' (one camera's written calibration turned by 0.4-0.6 deg)")
    p.add_argument("--motion", default="static", metavar="static|walk",
                   help="'walk': a walking sequence at 1.2 m/s (default static: one pose)")
    p.add_argument("--fps", type=float, default=25.0, metavar="HZ",
                   help="frames per second of a walk, 1-1000 (default 25; 100 gives a quarter of the motion "
                        "between frames)")
    p.add_argument("--pose", default=None, metavar="KIND", help=f"pose kind ({POSE_KINDS}; default random)")
    p.add_argument("--body", default="family", metavar="family|offfamily",
                   help="'offfamily': the drawn body deformed beyond the model's shape space (smooth 1-2.5 cm "
                        "patches, belly/breast/upper-back bulges, a bun or ponytail, fingers drawn together); "
                        "the ground truth is the deformed body (default family: the model's own body)")
    p.add_argument("--distortion", action="store_true", help="small lens distortion (k1 +-0.02) on some cameras")
    p.add_argument("--device", default=None, help="where masks are rasterized: cpu, cuda (default: CUDA when present)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace masks/, gt/ and the calibration files of an existing OUT")
    return p


def run(args) -> int:
    import time

    from ..synth import synthesize

    frames = args.frames if args.frames is not None else (25 if args.motion == "walk" else 1)
    t0 = time.perf_counter()
    root = synthesize(args.out, cameras=args.cameras, size=args.size, frames=frames, seed=args.seed,
                      noise=args.noise, motion=args.motion, pose=args.pose, distortion=args.distortion,
                      fps=args.fps, body=args.body, device=args.device, overwrite=args.overwrite, progress=True)
    print(f"synth: wrote {root} ({args.cameras} cameras, {args.size}x{args.size}, {frames} frame(s), "
          f"noise {args.noise}, motion {args.motion}{f' at {args.fps:g} fps' if args.motion == 'walk' else ''}, "
          f"{'off-family body, ' if args.body == 'offfamily' else ''}seed {args.seed}) in "
          f"{time.perf_counter() - t0:.1f} s")
    return 0
