"""``warpfit masks CAPTURE [--out CAPTURE/masks]``: silhouettes by background subtraction, written as PNGs."""

from __future__ import annotations

import argparse

from . import add_capture_options, capture_options


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("masks", help="make masks/ from images/ or videos/ + background/ (background subtraction)",
                       description="For a capture with images/<cam>/<frame>.jpg|png or videos/<cam>.mp4 and "
                                   "background/<cam>.jpg|png (and no masks/), subtract each camera's empty-scene "
                                   "plate (shadow-robust chromaticity difference, morphology, largest component, "
                                   "holes filled) and write masks/<cam>/<frame>.png (8-bit, 255 = person), each "
                                   "file atomically.")
    p.add_argument("capture", help="capture folder")
    p.add_argument("--out", default=None, help="output folder (default: CAPTURE/masks)")
    p.add_argument("--frames", default=None,
                   help="frames to process, e.g. 0:10, 0:100:10 or 3,5,7 (default: all; video frame numbers)")
    p.add_argument("--threshold", type=float, default=24.0,
                   help="chromaticity difference (x255) above which a pixel is person (default 24)")
    p.add_argument("--overwrite", action="store_true", help="replace existing mask files")
    add_capture_options(p)
    return p


def run(args) -> int:
    import sys
    from pathlib import Path

    from ..capture.folder import Capture, background_subtract
    from ..capture.frames import parse_frames
    from ..errors import InputError
    from ..fileio import write_png

    root = Path(args.capture)
    if (root / "masks").is_dir() and args.out is None:
        raise InputError(f"{root / 'masks'}: already exists; pass --out to write the subtracted masks elsewhere")
    cap = Capture.open(root, **capture_options(args))
    if cap.source != "background":
        raise InputError(f"{root}: needs images/ or videos/, and background/, for background subtraction")
    frames = parse_frames(args.frames, cap.frames)
    out = Path(args.out) if args.out else root / "masks"
    written = skipped = 0
    for frame in frames:
        for cam in cap.cameras:
            dst = out / cam.name / f"{frame:06d}.png"
            if dst.exists() and not args.overwrite:
                skipped += 1
                continue
            img = cap.image(frame, cam.name)
            mask = background_subtract(img, cap.background_image(cam.name), chroma_threshold=args.threshold)
            if mask.shape != (cam.height, cam.width):
                raise InputError(f"camera '{cam.name}' frame {frame}: expects {cam.width}x{cam.height} "
                                 f"but the image is {mask.shape[1]}x{mask.shape[0]}")
            write_png(dst, mask * 255)
            written += 1
    print(f"warpfit masks: wrote {written} mask(s) to {out}" + (f", kept {skipped} existing" if skipped else ""),
          file=sys.stderr)
    return 0
