"""``warpfit check CAPTURE [--json [PATH]]``: which camera disagrees with the others, and what to fix."""

from __future__ import annotations

import argparse

from . import add_capture_options, capture_options


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("check", help="check every camera against the others (exit 1 when one looks wrong)",
                       description="Per camera: the calibration's own figures (principal point, the person in "
                                   "view, pixel aspect) and, with masks, how well its silhouette and the hull of "
                                   "the other cameras agree, pooled over a few frames: ok, suspect or bad, the "
                                   "figure, and what to fix. Exit 0 when every camera is ok, 1 when one is "
                                   "suspect or bad, 2 on bad input (with --json the error comes as JSON too).")
    p.add_argument("capture", help="capture folder (a calibration, masks/ or videos/ + background/; FORMATS.md)")
    p.add_argument("--json", nargs="?", const="-", default=None, metavar="PATH",
                   help="write the JSON report to PATH (or stdout with no PATH)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--frames", default=None,
                       help="frames to check: '3', '0:10', '0,2,5' (default: 3 spread over the capture)")
    which.add_argument("--frame", type=int, default=None, help="check this one frame")
    p.add_argument("--cameras", default=None, help="comma-separated camera names to check (default: all)")
    p.add_argument("--person-px", type=int, default=None, metavar="N",
                   help="working scale: masks downsampled so the person is about N pixels tall (default 240; "
                        "more is finer and slower)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 (default: CUDA when present)")
    add_capture_options(p)
    return p


def default_frames(frames, count: int) -> list:
    """``count`` frames spread evenly over ``frames`` (all of them when there are no more)."""
    frames = list(frames)
    if len(frames) <= count:
        return frames
    import numpy as np

    return [frames[int(i)] for i in np.unique(np.round(np.linspace(0, len(frames) - 1, count)).astype(int))]


def _report(args):
    from ..capture.folder import Capture
    from ..capture.frames import parse_frames
    from ..errors import InputError
    from ..hull.camera_check import MAX_FRAMES, PERSON_PX, check_cameras
    from ..validate import check_positive_int

    names = None if args.cameras is None else [c.strip() for c in args.cameras.split(",") if c.strip()]
    if args.cameras is not None and not names:
        raise InputError("argument '--cameras' expects comma-separated camera names but got none")
    person_px = PERSON_PX if args.person_px is None else check_positive_int("--person-px", args.person_px, 4096)
    cap = Capture.open(args.capture, cameras=names, **capture_options(args))
    if args.frame is not None:
        if args.frame not in set(cap.frames):
            raise InputError(f"argument '--frame': frame {args.frame} is not in the capture")
        frames = [args.frame]
    elif args.frames is not None:
        frames = parse_frames(args.frames, cap.frames)
    else:
        frames = default_frames(cap.frames, MAX_FRAMES)
    masks = [cap.masks(f) for f in frames] if frames else None
    return check_cameras(cap.cameras, masks, device=args.device, person_px=person_px,
                         frames=frames if frames else None)


def _emit(text: str) -> None:
    """Print to stdout; a reader that went away (``| head``) ends the output quietly."""
    import os
    import sys

    try:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        # the interpreter flushes stdout again at exit: point it at /dev/null so that flush cannot fail
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def _write(path, data) -> None:
    from ..errors import InputError
    from ..fileio import write_json

    try:
        write_json(path, data)
    except OSError as exc:
        raise InputError(f"argument '--json': cannot write {path}: {exc.strerror or exc}") from None


def _check_destination(path) -> None:
    """``--json PATH`` checked before the check runs: its folder (made if missing) must take a file."""
    import os
    from pathlib import Path

    from ..errors import InputError

    p = Path(path).expanduser().resolve()
    if str(path).strip() == "" or p.is_dir():
        raise InputError(f"argument '--json': {path!r} is not a file name: give e.g. --json report.json")
    base = p.parent
    while not base.exists() and base != base.parent:
        base = base.parent
    if any(base == Path(s) or Path(s) in base.parents for s in ("/proc", "/sys", "/dev")) or not base.is_dir() \
            or not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"argument '--json': cannot write {p} ({base} is not a writable folder): choose another "
                         f"path")


def run(args) -> int:
    import json
    import sys

    from ..errors import WarpfitError
    from ..hull.camera_check import format_table

    if args.json not in (None, "-"):
        _check_destination(args.json)  # before the check runs: one line, exit 2 (warpfit.cli)
    if args.json is None:
        result = _report(args)  # errors: one line on stderr, exit 2 (warpfit.cli)
        _emit(format_table(result))
        return 0 if result["ok"] else 1
    try:
        result = _report(args)
    except WarpfitError as exc:
        message = " ".join(str(exc).split())
        error = {"ok": False, "status": "error", "error": {"type": type(exc).__name__, "message": message}}
        print(f"warpfit: error: {message}", file=sys.stderr)
        if args.json == "-":
            _emit(json.dumps(error, indent=2))
        else:
            try:
                _write(args.json, error)
            except WarpfitError as second:
                print(f"warpfit: error: {second}", file=sys.stderr)
        return 2
    if args.json == "-":
        _emit(json.dumps(result, indent=2))
    else:
        _write(args.json, result)
        _emit(format_table(result))
    return 0 if result["ok"] else 1
