"""The subcommands of ``warpfit`` (one module each) and the capture options several of them share."""

from __future__ import annotations

import re


def add_capture_options(p, *, masks: bool = True) -> None:
    """``--calibration``, ``--units``, ``--resized``: how a capture folder's calibration is read; ``--up``: the
    world's up axis; ``--masks`` (unless ``masks=False``): how masks are made from colour frames (FORMATS.md)."""
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="calibration file (default: found in the capture by name, FORMATS.md): cameras.json, "
                        "intri.yml, *.qca.txt, calibration.toml / Calib*.toml, calibration_*.json, setting*.json")
    p.add_argument("--units", default=None, choices=("m", "cm", "mm"),
                   help="unit of the calibration's translations when the file does not say it "
                        "(default: detected for TOML, the format's own unit otherwise)")
    p.add_argument("--resized", default=None, choices=("letterbox", "scale"),
                   help="how the images were resized after calibration, when their size differs from the "
                        "calibration's: letterbox (scaled to fit, padded evenly) or scale (each axis scaled)")
    # "--up -z": argparse takes a value starting with "-" for an option unless it looks like a negative number
    p._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.\d+$|^-[xyzXYZ]$")
    p.add_argument("--up", default=None, choices=("+z", "-z", "+y", "-y", "+x", "-x"),
                   help="the world's up axis in the calibration's frame (default: the calibration's, else found "
                        "from the cameras' orientations and positions; the output says which)")
    if masks:
        p.add_argument("--masks", default=None, choices=("auto", "segment", "plate", "median"),
                       help="how masks are made when the capture has colour frames: segment (person segmentation, "
                            "pip install 'warpfit[segment]'), plate (subtract background/<cam>.png), median "
                            "(subtract a per-camera temporal-median plate); default auto: masks/ when present, "
                            "else plate with background/, else segment when installed, else median")


def capture_options(args) -> dict:
    """The keywords of :meth:`warpfit.capture.folder.Capture.open` given on the command line."""
    return {"calibration": args.calibration, "units": args.units, "resized": args.resized, "up": args.up,
            "masks": getattr(args, "masks", None)}
