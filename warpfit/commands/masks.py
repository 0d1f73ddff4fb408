"""``warpfit masks CAPTURE [--method segment|plate|median] [--out CAPTURE/masks]``: silhouettes made from the
colour frames, written as PNGs, with a contact sheet per camera to judge them."""

from __future__ import annotations

import argparse

from . import add_capture_options, capture_options


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("masks", help="make masks/ from images/ or videos/ (segmentation or plate subtraction)",
                       description="For a capture with images/<cam>/<frame>.jpg|png or videos/<cam>.mp4, make each "
                                   "camera's silhouettes and write masks/<cam>/<frame>.png (8-bit, 255 = person), "
                                   "each file atomically, and masks/contact_<cam>.png: the masks over a few frames. "
                                   "Methods: segment (person segmentation, pip install 'warpfit[segment]'), plate "
                                   "(subtract background/<cam>.png: shadow-robust chromaticity difference), median "
                                   "(subtract a per-camera temporal-median plate of the frames where the person "
                                   "moved; written as plate_<cam>.png). Then a clean-up that knows the person: "
                                   "largest piece, pieces next to it, hands and feet, small holes.")
    p.add_argument("capture", help="capture folder")
    p.add_argument("--method", default=None, choices=("segment", "plate", "median"),
                   help="how (default: plate when background/ exists, else segment when installed, else median)")
    p.add_argument("--out", default=None, help="output folder (default: CAPTURE/masks)")
    p.add_argument("--frames", default=None,
                   help="frames to process, e.g. 0:10, 0:100:10 or 3,5,7 (default: all; video frame numbers)")
    p.add_argument("--threshold", type=float, default=24.0,
                   help="plate and median: chromaticity difference (x255) above which a pixel is person (default 24)")
    p.add_argument("--overwrite", action="store_true", help="replace existing mask files")
    p.add_argument("--sheet-frames", type=int, default=5, metavar="N",
                   help="frames on each camera's contact sheet (default 5; 0: no sheets)")
    add_capture_options(p, masks=False)
    return p


def default_method(root) -> tuple[str, str]:
    """(method, why) when ``--method`` is not given."""
    from ..capture import segmentation

    if (root / "background").is_dir():
        return "plate", "background/ has plates"
    ok, why = segmentation.available()
    return ("segment", why) if ok else ("median", f"no background/ plates and {why}")


def run(args) -> int:
    import sys
    from pathlib import Path

    from ..capture.folder import Capture, background_subtract
    from ..capture.frames import parse_frames
    from ..capture.plates import subtract_plate
    from ..capture.sheets import sheet_frames, write_contact_sheets
    from ..errors import InputError
    from ..fileio import write_png

    root = Path(args.capture)
    if (root / "masks").is_dir() and args.out is None:
        raise InputError(f"{root / 'masks'}: already exists; pass --out to write the new masks elsewhere")
    if args.sheet_frames < 0:
        raise InputError(f"argument '--sheet-frames' must be 0 or more but got {args.sheet_frames}")
    method, why = (args.method, "--method") if args.method else default_method(root)
    if not root.is_dir():
        raise InputError(f"{root}: capture folder does not exist")
    cap = Capture.open(root, **{**capture_options(args), "masks": method})
    frames = parse_frames(args.frames, cap.frames)
    out = Path(args.out) if args.out else root / "masks"
    print(f"warpfit masks: method {method} ({why}); up {cap.up_source}", file=sys.stderr)
    on_sheet = set(sheet_frames(frames, args.sheet_frames)) if args.sheet_frames else set()
    kept, shares = {}, {}
    written = skipped = 0
    for frame in frames:
        for cam in cap.cameras:
            dst = out / cam.name / f"{frame:06d}.png"
            if dst.exists() and not args.overwrite:
                skipped += 1
                continue
            img = cap.image(frame, cam.name)
            if method == "plate":
                mask = background_subtract(img, cap.background_image(cam.name), chroma_threshold=args.threshold)
            elif method == "median":
                mask = subtract_plate(img, cap.median_plate(cam.name), threshold=args.threshold)
            else:
                mask = cap.mask(frame, cam.name)
            if mask.shape != (cam.height, cam.width):
                raise InputError(f"camera '{cam.name}' frame {frame}: expects {cam.width}x{cam.height} "
                                 f"but the image is {mask.shape[1]}x{mask.shape[0]}")
            write_png(dst, mask * 255)
            written += 1
            shares.setdefault(cam.name, []).append(100.0 * float(mask.mean()))
            if frame in on_sheet:
                kept[(frame, cam.name)] = mask
    print(f"warpfit masks: wrote {written} mask(s) to {out}" + (f", kept {skipped} existing" if skipped else ""),
          file=sys.stderr)
    for name, share in shares.items():
        # one person seen from one camera keeps roughly its size: masks that halve or double are suspect
        lo, hi = min(share), max(share)
        if len(share) > 1 and (lo == 0.0 or hi / lo > 2.0):
            hint = (" (a person who stays in place is part of a median plate: try --method segment)"
                    if method == "median" else "")
            print(f"warpfit: warning: camera '{name}': masks cover {lo:.1f}% to {hi:.1f}% of the image across the "
                  f"frames: look at contact_{name}.png{hint}", file=sys.stderr)
    if method == "median":
        for cam in cap.cameras:
            write_png(out / f"plate_{cam.name}.png", cap.median_plate(cam.name)[..., ::-1])
            used = cap.plate_frames.get(cam.name, [])
            print(f"  plate_{cam.name}.png: median of {len(used)} frames ({', '.join(map(str, used))})",
                  file=sys.stderr)
    if on_sheet:
        out.mkdir(parents=True, exist_ok=True)
        for path in write_contact_sheets(cap, sorted(on_sheet), out, masks=kept, n=args.sheet_frames,
                                         read=lambda f, c: _read_mask(out, f, c)):
            print(f"  contact sheet: {path}", file=sys.stderr)
    return 0


def _read_mask(folder, frame, cam):
    """A mask this command wrote (or kept), read back for a contact sheet."""
    from ..capture.folder import mask_to_binary, read_image_file

    path = folder / cam / f"{frame:06d}.png"
    return mask_to_binary(read_image_file(path, png_only=True), str(path)) if path.is_file() else None
