"""``warpfit export OUT --format glb,bvh,trc,npz``: the motion files of an existing output folder (FORMATS.md,
"Motion files"), as ``warpfit fit`` writes them at the end of a run."""

from __future__ import annotations

import argparse


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("export", help="write the fitted motion as motion.glb, motion.bvh, joints.trc, sequence.npz",
                       description="Write the motion of an output folder of 'warpfit fit' (its frames' params.json) "
                                   "as a skinned glTF (motion.glb), BVH (motion.bvh), OpenSim TRC (joints.trc) and "
                                   "one sequence file (sequence.npz + sequence.json), into that folder.")
    p.add_argument("out", metavar="OUT", help="the --out folder of warpfit fit")
    p.add_argument("--format", default="glb,bvh,trc,npz",
                   help="comma-separated formats: glb, bvh, trc, npz (default: all four)")
    p.add_argument("--frames", default=None,
                   help="frames: '3', '0:10', '0,2,5' (default: those of OUT/summary.json, else every frame folder)")
    p.add_argument("--fps", type=float, default=None,
                   help="the capture's frame rate (default: as recorded by the fit in OUT/sequence.json; unknown: "
                        "a nominal 25 fps, and the files say so)")
    p.add_argument("--up", default=None, metavar="AXIS",
                   help="the capture's up direction: +z, -y, ... or X,Y,Z (default: the one the fit recorded in "
                        "params.json, else +z)")
    return p


def run(args) -> int:
    from pathlib import Path

    from ..body.model import BodyModel
    from ..capture.frames import parse_frames
    from ..errors import InputError
    from ..output import motion

    out = Path(args.out)
    if not out.is_dir():
        raise InputError(f"{out}: no such output folder (expected the --out folder of warpfit fit)")
    formats = [f.strip().lower() for f in str(args.format).split(",") if f.strip()]
    if not formats:
        raise InputError(f"--format: no format given (formats: {', '.join(motion.FORMATS)})")
    bad = [f for f in formats if f not in motion.FORMATS]
    if bad:
        raise InputError(f"--format: unknown format {bad[0]!r} (formats: {', '.join(motion.FORMATS)})")
    frames = motion.folder_frames(out)
    if args.frames is not None:
        frames = parse_frames(args.frames, frames)
    stored = motion.stored_settings(out)
    fps = stored.get("fps") if args.fps is None else args.fps
    up = None if args.up is None else _vector(args.up)
    seq = motion.read_motion(out, BodyModel.load(), frames, fps=fps, up=up)
    paths = motion.write_motion(out, seq, formats)
    rate = f"{seq.fps:g} fps" + ("" if seq.fps_known else " (nominal: the capture's frame rate is unknown; --fps)")
    print(f"{seq.count} frames ({seq.frames[0]:06d}..{seq.frames[-1]:06d}), {rate}")
    for f, path in paths.items():
        print(f"{f}: {path}" + (f" + {path.with_suffix('.json')}" if f == "npz" else ""))
    return 0


def _vector(text: str):
    """--up: an axis ("+z", "-y", ...) or three comma-separated numbers."""
    from ..errors import InputError

    t = text.strip().lower()
    if len(t) == 2 and t[0] in "+-" and t[1] in "xyz":
        v = [0.0, 0.0, 0.0]
        v["xyz".index(t[1])] = 1.0 if t[0] == "+" else -1.0
        return v
    try:
        values = [float(x) for x in t.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        raise InputError(f"--up expects an axis like +z or three comma-separated numbers like 0,0,1 but got {text!r}")
    return values
