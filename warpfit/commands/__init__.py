"""The subcommands of ``warpfit`` (one module each) and the capture options several of them share."""

from __future__ import annotations


def add_capture_options(p) -> None:
    """``--calibration``, ``--units``, ``--resized``: how a capture folder's calibration is read (FORMATS.md)."""
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="calibration file (default: found in the capture by name, FORMATS.md): cameras.json, "
                        "intri.yml, *.qca.txt, calibration.toml / Calib*.toml, calibration_*.json, setting*.json")
    p.add_argument("--units", default=None, choices=("m", "cm", "mm"),
                   help="unit of the calibration's translations when the file does not say it "
                        "(default: detected for TOML, the format's own unit otherwise)")
    p.add_argument("--resized", default=None, choices=("letterbox", "scale"),
                   help="how the images were resized after calibration, when their size differs from the "
                        "calibration's: letterbox (scaled to fit, padded evenly) or scale (each axis scaled)")


def capture_options(args) -> dict:
    """The keywords of :meth:`warpfit.capture.folder.Capture.open` given on the command line."""
    return {"calibration": args.calibration, "units": args.units, "resized": args.resized}
