"""``warpfit cameras CAPTURE [--export FILE]``: show a capture's calibration, or write it in another format."""

from __future__ import annotations

import argparse

from . import add_capture_options

FORMATS = ("json", "easymocap", "toml", "aist", "panoptic")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("cameras", help="show the calibration, or convert it (--export cameras.json|intri.yml|calib.toml)",
                       description="Read the calibration of a capture folder (found by name, or --calibration) or a "
                                   "calibration file, print one line per camera, and with --export write it in "
                                   "another format: cameras.json (metres), intri.yml + extri.yml (EasyMocap), "
                                   "*.toml (Pose2Sim / Anipose, metres), calibration_*.json (CMU Panoptic, cm), "
                                   "setting*.json (AIST++, cm). In a capture folder the cameras take the names of "
                                   "their mask folders or videos and, with --resized, the size of their images.")
    p.add_argument("capture", help="capture folder or calibration file")
    p.add_argument("--export", default=None, metavar="FILE", help="write the cameras to FILE (format from its name)")
    p.add_argument("--format", default=None, choices=FORMATS, help="format of --export (default: from the name)")
    add_capture_options(p)
    return p


def run(args) -> int:
    import sys
    from pathlib import Path

    from ..capture.calibration import describe, read_calibration, write_calibration
    from ..capture.folder import calibrated_cameras
    from ..errors import InputError

    src = Path(args.capture)
    if not src.exists():
        raise InputError(f"{src}: capture folder or calibration file does not exist")
    if src.is_dir():
        cams, meta, _ = calibrated_cameras(src, calibration=args.calibration, units=args.units, resized=args.resized)
    else:
        if args.calibration is not None:
            raise InputError(f"argument '--calibration': {src} is already a calibration file: give one of the two")
        if args.resized is not None:
            raise InputError("argument '--resized' needs a capture folder (the images' size comes from it)")
        cams, meta = read_calibration(src, units=args.units)
    print(f"{meta['source']}: {len(cams)} camera(s), {meta['format']}, translations in {meta['units']}")
    for line in describe(cams):
        print("  " + line)
    if args.export:
        written = write_calibration(args.export, cams, args.format, up=meta.get("up"))
        print(f"wrote {', '.join(str(p) for p in written)}", file=sys.stderr)
    return 0
