"""OUT/warpfit-run.json, the output folder's provenance: the capture its results come from, the cameras, and
fingerprints of its calibration, frames and frame files. Resume refuses another capture's (or another camera
set's) results; a rerun that is not a resume clears the results of another capture or camera set first, so a
folder never mixes two, and the summary, report and motion files of the run before (rebuilt at the run's end).
Frame folders of other frames of the same capture and cameras stay (several ``--frames`` runs, ``warpfit merge``)."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import warnings
from pathlib import Path

import numpy as np

from .. import fileio
from ..errors import InputError
from .motion.sequence import FILE_NAMES as MOTION_FILES

RUN_RECORD = "warpfit-run.json"  # no dot: dot files are leftovers
RUN_FILES = ("summary.json", "report.html", "sequence.json", *MOTION_FILES.values())  # rebuilt at a run's end
FRAME_OUTPUTS = ("visual_hull.ply", "hull_skeleton.json", "body.ply", "joints.json", "params.json", "body.png",
                 "rest_offsets.npy")
WORK_FOLDERS = (".chunks", ".seeds")  # warpfit.pipeline.distributed's
_FRAME_DIR = re.compile(r"^\d{6}$")
_TEMP = re.compile(r"^\..+\.tmp$")
SAMPLE_BYTES = 1 << 20  # the first frame file of each camera is hashed up to this many bytes


def _calibration_hash(capture):
    h = hashlib.sha256()
    for c in sorted(capture.cameras, key=lambda c: c.name):
        h.update(c.name.encode())
        h.update(np.asarray([c.width, c.height], np.int64).tobytes())
        for a in (c.K, c.R, c.t, getattr(c, "dist", np.zeros(5))):
            h.update(np.round(np.asarray(a, np.float64), 9).tobytes())
    return h


def calibration_fingerprint(capture) -> str:
    """A hash of the cameras' calibration (names, sizes, K, R, t, distortion)."""
    return _calibration_hash(capture).hexdigest()[:32]


def capture_fingerprint(capture) -> str:
    """A hash of a capture's calibration (as :func:`calibration_fingerprint`) and frame list."""
    h = _calibration_hash(capture)
    h.update(np.asarray(list(capture.frames), np.int64).tobytes())
    return h.hexdigest()[:32]


def media_fingerprint(capture) -> str | None:
    """A hash of a capture folder's frame files: every file's size and the first file of each camera (a video's
    size and frame count); None for a capture held in memory."""
    files = getattr(capture, "_files", None)
    if getattr(capture, "root", None) is None or not isinstance(files, dict):
        return None
    h = hashlib.sha256()
    videos = getattr(capture, "_videos", {}) or {}
    try:
        for c in sorted(capture.cameras, key=lambda c: c.name):
            h.update(c.name.encode())
            per = files.get(c.name) or {}
            paths = [per[f] for f in capture.frames if f in per]
            h.update(np.asarray([Path(p).stat().st_size for p in paths], np.int64).tobytes())
            if paths:
                with open(paths[0], "rb") as fh:
                    h.update(fh.read(SAMPLE_BYTES))
            elif c.name in videos:
                v = videos[c.name]
                h.update(np.asarray([Path(v.path).stat().st_size, v.count], np.int64).tobytes())
    except OSError:
        return None
    return h.hexdigest()[:32]


def new_record(capture) -> dict:
    root = getattr(capture, "root", None)
    return {"capture": str(Path(root).resolve()) if root is not None else "<memory>",
            "fingerprint": capture_fingerprint(capture), "calibration": calibration_fingerprint(capture),
            "media": media_fingerprint(capture), "cameras": [c.name for c in capture.cameras]}


def _read(path: Path) -> dict:
    try:
        old = json.loads(path.read_text())
        if not isinstance(old, dict) or not isinstance(old["fingerprint"], str):
            raise TypeError
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        raise InputError(f"{path}: unreadable run record: delete it (and the results it describes) or use "
                         f"another --out") from None
    return old


def _differs(old: dict, new: dict, key: str) -> bool:
    """Whether a fingerprint recorded in both differs (a record without it: not known to differ)."""
    return old.get(key) is not None and new.get(key) is not None and old[key] != new[key]


def check_run_record(out: Path, capture, resume: bool) -> None:
    """Refuse to resume from another capture's (or camera set's) results; otherwise clear them; then record this
    capture in OUT/warpfit-run.json; a run that is not a resume clears the summary, report and motion files."""
    new = new_record(capture)
    path = out / RUN_RECORD
    old = _read(path) if path.is_file() else None
    if old is not None and resume:
        if old.get("cameras") is not None and set(old["cameras"]) != set(new["cameras"]):
            raise InputError(f"--out {out}: holds the results of cameras {', '.join(old.get('cameras') or [])} but "
                             f"this run uses {', '.join(new['cameras'])}: rerun without --resume (the old results "
                             f"are replaced) or use another --out")
        if old["fingerprint"] != new["fingerprint"] or _differs(old, new, "media"):
            raise InputError(f"--out {out}: holds the results of another capture ({old.get('capture')!r}, its "
                             f"calibration, frames or frame files differ): rerun without --resume or use another "
                             f"--out")
    if not resume:
        if old is not None:
            other = (set(old.get("cameras") or new["cameras"]) != set(new["cameras"])
                     or _differs(old, new, "calibration")
                     or (old.get("capture") != new["capture"] and _differs(old, new, "media")))
            stale = _frame_folders(out) if other else []
            why = "another capture or camera set"
        else:
            stale = [d for d in _frame_folders(out) if _cameras_of(d) not in (None, set(new["cameras"]))]
            why = "another camera set"
        if stale:
            for d in stale:
                clear_frame(d)
            for name in WORK_FOLDERS:
                shutil.rmtree(out / name, ignore_errors=True)
            warnings.warn(f"--out {out}: cleared the {len(stale)} frame folder(s) of {why} (this run replaces "
                          f"them)", stacklevel=4)
        for name in RUN_FILES:  # the frames are fitted again: the summary, report and motion files are rebuilt
            (out / name).unlink(missing_ok=True)
    fileio.write_json(path, new)


def _frame_folders(out: Path) -> list[Path]:
    return sorted(d for d in out.iterdir() if d.is_dir() and _FRAME_DIR.match(d.name))


def _cameras_of(d: Path):
    """The cameras a frame folder's params.json was fitted with (None: no readable params.json)."""
    try:
        cams = json.loads((d / "params.json").read_text()).get("cameras")
    except (OSError, ValueError, AttributeError, RecursionError):
        return None
    return set(map(str, cams)) if isinstance(cams, list) else None


def clear_frame(d: Path) -> None:
    """Remove a frame folder's warpfit outputs (and their temporaries); the folder goes when nothing else is in it."""
    for name in FRAME_OUTPUTS:
        (d / name).unlink(missing_ok=True)
    for sub in (d / "overlay", d):
        if sub.is_dir():
            for f in sub.iterdir():
                if f.is_file() and (_TEMP.match(f.name) or (sub.name == "overlay" and f.suffix == ".png")):
                    f.unlink(missing_ok=True)
    for sub in (d / "overlay", d):
        try:
            sub.rmdir()
        except OSError:  # not empty (a file of the user's) or absent
            pass


def clear_unwritten(d: Path, cameras, overlays: bool, body_image: bool) -> None:
    """A frame folder being rewritten: the overlays of cameras this run does not use (or all of them without
    overlays) and body.png without one."""
    keep = {f"{c}.png" for c in cameras} if overlays else set()
    ov = d / "overlay"
    if ov.is_dir():
        for f in ov.iterdir():
            if f.is_file() and f.suffix == ".png" and f.name not in keep:
                f.unlink(missing_ok=True)
        try:
            ov.rmdir()
        except OSError:
            pass
    if not body_image:
        (d / "body.png").unlink(missing_ok=True)
