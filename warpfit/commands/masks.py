"""``warpfit masks CAPTURE [--out CAPTURE/masks]``: silhouettes by background subtraction, written as PNGs."""

from __future__ import annotations

import argparse


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("masks", help="make masks/ from images/ + background/ (background subtraction)",
                       description="For a capture with images/<cam>/<frame>.jpg|png and background/<cam>.jpg|png "
                                   "(and no masks/), subtract each camera's empty-scene plate (shadow-robust "
                                   "chromaticity difference, morphology, largest component, holes filled) and write "
                                   "masks/<cam>/<frame>.png (8-bit, 255 = person), each file atomically.")
    p.add_argument("capture", help="capture folder")
    p.add_argument("--out", default=None, help="output folder (default: CAPTURE/masks)")
    p.add_argument("--frames", default=None, help="frames to process, e.g. 0:10 or 3,5,7 (default: all)")
    p.add_argument("--threshold", type=float, default=24.0,
                   help="chromaticity difference (x255) above which a pixel is person (default 24)")
    p.add_argument("--overwrite", action="store_true", help="replace existing mask files")
    return p


def _parse_frames(text):
    from ..errors import InputError

    if text is None:
        return None
    try:
        if ":" in text:
            a, b = text.split(":", 1)
            return list(range(int(a or 0), int(b)))
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"argument '--frames': expected START:STOP or a comma list of frame numbers but got {text!r}") from None


def run(args) -> int:
    import sys
    from pathlib import Path

    from ..capture.folder import Capture, background_subtract, read_image_file
    from ..errors import InputError
    from ..fileio import write_png

    root = Path(args.capture)
    if (root / "masks").is_dir() and args.out is None:
        raise InputError(f"{root / 'masks'}: already exists; pass --out to write the subtracted masks elsewhere")
    cap = Capture.open(root, frames=_parse_frames(args.frames))
    if cap.source != "background":
        raise InputError(f"{root}: needs images/ and background/ for background subtraction")
    out = Path(args.out) if args.out else root / "masks"
    written = skipped = 0
    for frame in cap.frames:
        for cam, path in zip(cap.cameras, cap.mask_paths(frame)):
            dst = out / cam.name / f"{frame:06d}.png"
            if dst.exists() and not args.overwrite:
                skipped += 1
                continue
            img = read_image_file(path)
            plate = read_image_file(cap.background_path(cam.name))
            mask = background_subtract(img, plate, chroma_threshold=args.threshold)
            if mask.shape != (cam.height, cam.width):
                raise InputError(f"{path}: camera '{cam.name}' expects {cam.width}x{cam.height} "
                                 f"but the image is {mask.shape[1]}x{mask.shape[0]}")
            write_png(dst, mask * 255)
            written += 1
    print(f"warpfit masks: wrote {written} mask(s) to {out}" + (f", kept {skipped} existing" if skipped else ""),
          file=sys.stderr)
    return 0
