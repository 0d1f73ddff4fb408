"""A frame's output files (docs/FORMATS.md): written atomically, params.json last (the frame's completion marker)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .. import fileio
from ..errors import InputError
from ..hull.frame_skeletons import skeleton_joints
from ..hull.skeleton import skeleton_to_json
from .detail_file import REST_OFFSETS, read_rest_offsets, write_rest_offsets
from .lock import RunLock
from .render import body_picture
from .report import overlay
from .run_record import RUN_RECORD, capture_fingerprint, check_run_record, clear_unwritten

__all__ = ["CALIBRATION_REFINED", "CAMERAS_REFINED", "FRAME_FILES", "REST_OFFSETS", "RUN_RECORD", "capture_fingerprint",
           "check_out_folder", "frame_complete", "jsonable_joints", "params_record", "skeleton_doc", "sweep_temp_files",
           "read_rest_offsets", "write_frame", "write_refined_cameras", "write_rest_offsets"]

FRAME_FILES = ("visual_hull.ply", "hull_skeleton.json", "body.ply", "joints.json", "params.json")
_TEMP_FILE = re.compile(r"^\..+\.tmp$")  # fileio.atomic_write's temporary names


def jsonable_joints(joints: dict) -> dict:
    """name -> (3,) array -> name -> [x, y, z] floats (JSON)."""
    return {k: [float(x) for x in np.asarray(v, np.float64).reshape(3)] for k, v in joints.items()}


def skeleton_doc(skel) -> dict:
    """hull_skeleton.json content: canonical joints (+ "_meta" for a :class:`~warpfit.hull.skeleton.SkeletonResult`)."""
    try:
        return skeleton_to_json(skel)
    except (AttributeError, KeyError, TypeError):  # a bare joints dict
        return jsonable_joints(skeleton_joints(skel))


def write_frame(out: Path, record, capture, opts, device=None) -> None:
    """OUT/<frame>/... of a :class:`~warpfit.pipeline.records.FrameRecord` except params.json (the caller writes
    it last: the frame's completion marker)."""
    result, views = record.result, record.views
    d = Path(out) / result.folder
    d.mkdir(parents=True, exist_ok=True)
    marker = d / "params.json"
    if marker.exists():  # rewriting a frame: it is not complete until its new params.json lands
        marker.unlink()
    fileio.write_ply(d / "visual_hull.ply", result.hull_vertices, result.hull_faces)
    fileio.write_json(d / "hull_skeleton.json", record.skeleton_doc)
    fileio.write_ply(d / "body.ply", result.vertices, result.faces)
    fileio.write_json(d / "joints.json", jsonable_joints(result.joints))
    write_rest_offsets(d, getattr(result, "rest_offsets", None))
    if opts.body_image:
        up = getattr(capture, "up", None)
        fileio.write_png(d / "body.png", body_picture(result.vertices, result.faces, result.joints,
                                                      (0.0, 0.0, 1.0) if up is None else up, device=device))
    if opts.overlays:
        for k, cam in enumerate(views.cameras):
            img = capture.image(result.frame, cam.name) if getattr(capture, "has_images", False) else None
            h, w = cam.height, cam.width
            if img is not None:
                img = img[..., ::-1]  # BGR (OpenCV) -> RGB
                if img.shape[:2] != (h, w):  # the fit ran on downsampled masks (option work_size)
                    import cv2

                    img = cv2.resize(np.ascontiguousarray(img), (w, h), interpolation=cv2.INTER_AREA)
            fileio.write_png(d / "overlay" / f"{cam.name}.png",
                             overlay(views.masks[k, :h, :w], record.fitted[k, :h, :w], img,
                                     max_size=int(opts.overlay_size)))
    clear_unwritten(d, [c.name for c in views.cameras], bool(opts.overlays), bool(opts.body_image))


def params_record(result, meta: dict) -> dict:
    """params.json of a frame: everything needed to rebuild its FrameResult (floats at full precision)."""
    return {
        "frame": int(result.frame),
        "shape": [float(x) for x in np.ravel(result.shape)],
        "pose": np.asarray(result.pose, np.float64).tolist(),
        "translation": [float(x) for x in np.ravel(result.translation)],
        "objective": result.metrics["objective"],
        "iou": result.metrics["iou"],
        "mean_iou": result.metrics["mean_iou"],
        "timings_s": result.metrics["timings_s"],
        "total_s": result.metrics["total_s"],
        "tracking": result.metrics["tracking"],
        "ground_truth": result.metrics["ground_truth"],
        "warnings": result.metrics.get("warnings", []),
        "hull_iou": result.metrics.get("hull_iou"),
        "quality_flags": result.metrics.get("quality_flags", []),
        **({"rest_offsets": REST_OFFSETS} if getattr(result, "rest_offsets", None) is not None else {}),
        **meta,
    }


def frame_complete(d: Path) -> bool:
    return all((Path(d) / name).is_file() for name in FRAME_FILES)


SYSTEM_FOLDERS = ("/proc", "/sys", "/dev")
FRAME_BYTES = 1_000_000  # a frame's meshes, joints, params and body.png (a 128-voxel hull), at least
OVERLAY_BYTES = 300_000  # one camera's overlay PNG at the default 1004 px, at least


def _first_existing(p: Path) -> Path:
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_out_folder(out, capture, *, frames=None, resume: bool = False, overlays: bool = True,
                     lock: RunLock | None = None) -> Path:
    """The output folder, checked before any work and made: a non-empty path, not inside the capture's inputs,
    not a file nor under one, not a system folder, writable, with room for the run's files (an estimate from
    ``frames`` and the cameras); then locked for the run with ``lock`` (:mod:`warpfit.output.lock`; the caller
    releases it); then its run record checked and written (:func:`~warpfit.output.run_record.check_run_record`:
    resume refuses another capture's results, a rerun clears them). Raises OutputError / InputError naming
    --out and the fix."""
    import errno
    import os
    import shutil
    import tempfile

    from ..errors import OutputError

    if str(out).strip() == "":
        raise OutputError("--out is an empty path: give the output folder (e.g. --out results)")
    out = Path(out).expanduser().resolve()
    root = getattr(capture, "root", None)
    if root is not None:
        for sub in ("masks", "images", "background", "gt"):
            protected = (Path(root) / sub).resolve()
            if out == protected or protected in out.parents:
                raise InputError(f"--out {out} lies inside the capture's {sub}/ folder ({protected}): "
                                 "choose an output folder outside the capture's inputs")
    for system in SYSTEM_FOLDERS:
        if out == Path(system) or Path(system) in out.parents:
            raise OutputError(f"--out {out} lies in the system folder {system}: choose an ordinary folder")
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file, expected a folder")
    base = _first_existing(out)
    if not base.is_dir():
        raise OutputError(f"--out {out} lies under the file {base}: choose a folder that is not under a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".warpfit-probe.", suffix=".tmp") as probe:
            probe.write(b"warpfit")
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as exc:
        name = errno.errorcode.get(exc.errno or 0, "")
        why = {"EROFS": "is on a read-only file system", "EACCES": "is not writable (permission denied)",
               "EPERM": "is not writable (operation not permitted)", "ENOSPC": "is on a full disk",
               "EDQUOT": "is over its disk quota"}.get(name, f"cannot be written ({exc.strerror or exc})")
        raise OutputError(f"--out {out} {why}: choose another output folder") from None
    n_frames = len(frames) if frames is not None else len(getattr(capture, "frames", []) or [])
    n_cams = len(getattr(capture, "cameras", []) or [])
    need = n_frames * (FRAME_BYTES + (OVERLAY_BYTES * n_cams if overlays else 0))
    free = shutil.disk_usage(out).free
    if need > free:
        raise OutputError(f"--out {out}: {free / 1e6:.0f} MB free but {n_frames} frame(s) need about "
                          f"{need / 1e6:.0f} MB: free some space, choose another folder or fewer --frames")
    if lock is not None:
        lock.acquire(out)
    try:
        check_run_record(out, capture, resume)
    except BaseException:
        if lock is not None:
            lock.release()
        raise
    return out


def sweep_temp_files(out: Path) -> int:
    """Remove the temporary files an interrupted run left in ``out`` (``.NAME.XXXX.tmp`` of
    :func:`warpfit.fileio.atomic_write`) in OUT/, OUT/<frame>/ and OUT/<frame>/overlay/. Returns the count."""
    out = Path(out)
    if not out.is_dir():
        return 0
    removed = 0
    folders = [out] + [d for d in out.iterdir() if d.is_dir() and re.fullmatch(r"\d{6}", d.name)]
    folders += [d / "overlay" for d in folders[1:] if (d / "overlay").is_dir()]
    for d in folders:
        for f in d.iterdir():
            if f.is_file() and _TEMP_FILE.match(f.name):
                try:
                    f.unlink()
                    removed += 1
                except OSError:
                    pass
    return removed


CAMERAS_REFINED = "cameras_refined.json"  # the refined calibration in warpfit's format (option refine_cameras)
CALIBRATION_REFINED = "calibration_refined"  # ... and in the capture's own format, in this folder


def write_refined_cameras(out: Path, cameras, capture) -> list:
    """The refined calibration beside the results: OUT/cameras_refined.json (cameras.json's format, the capture's
    up kept) and, when the capture's calibration file is of another format with a writer, the same file name in
    OUT/calibration_refined/ (FORMATS.md). cameras: the run's cameras (full size, corrected). Returns the paths
    written; a format without a writer (Qualisys) gets cameras_refined.json alone."""
    from ..capture.calibration import FORMAT_NAMES, format_of, write_calibration
    from ..capture.calibration.warpfit_json import save_cameras_json

    out = Path(out)
    up = getattr(capture, "up", None)
    save_cameras_json(out / CAMERAS_REFINED, cameras, up=up)
    written = [out / CAMERAS_REFINED]
    source = getattr(capture, "calibration", None)
    if source is None:
        return written
    fmt, _ = format_of(Path(source))
    if fmt == "json" or fmt not in FORMAT_NAMES:
        return written
    folder = out / CALIBRATION_REFINED
    folder.mkdir(exist_ok=True)
    return written + [Path(p) for p in write_calibration(folder / Path(source).name, cameras, fmt, up=up)]
