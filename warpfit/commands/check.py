"""``warpfit check CAPTURE [--json]``: per-camera sanity report (leave-one-out hull IoU)."""

from __future__ import annotations

import argparse

from . import add_capture_options, capture_options


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("check", help="check every camera against the others (exit 1 when one looks wrong)",
                       description="Per camera: size, principal point, viewing direction, capture volume in view; "
                                   "with masks, the IoU of its mask with the hull carved from the other cameras. "
                                   "Exit 0 when all cameras look consistent, 1 when one looks wrong, 2 on bad input.")
    p.add_argument("capture", help="capture folder")
    p.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                   help="write the JSON report to PATH (or stdout with no PATH)")
    p.add_argument("--frame", type=int, default=None, help="frame to check (default: the first)")
    p.add_argument("--resolution", type=int, default=96, help="hull resolution of the leave-one-out carves")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: CUDA when present)")
    add_capture_options(p)
    return p


def run(args) -> int:
    import json
    import sys

    from ..hull.camera_check import check_cameras, format_table
    from ..capture.folder import Capture
    from ..errors import InputError

    cap = Capture.open(args.capture, **capture_options(args))
    masks = None
    if cap.frames:
        frame = cap.frames[0] if args.frame is None else args.frame
        if frame not in cap.frames:
            raise InputError(f"argument '--frame': frame {frame} is not in the capture")
        masks = cap.masks(frame)
    result = check_cameras(cap.cameras, masks, resolution=args.resolution, device=args.device)
    if args.json == "-":
        print(json.dumps(result, indent=2))
    else:
        print(format_table(result))
        if args.json:
            import os
            import tempfile

            folder = os.path.dirname(os.path.abspath(args.json))
            fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=folder)
            with os.fdopen(fd, "w") as fh:
                json.dump(result, fh, indent=2)
            os.replace(tmp, args.json)
    sys.stdout.flush()
    return 0 if result["ok"] else 1
