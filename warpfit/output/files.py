"""A frame's output files (docs/FORMATS.md): written atomically, params.json last (the frame's completion marker)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .. import fileio
from ..errors import InputError
from ..hull.frame_skeletons import skeleton_joints
from ..hull.skeleton import skeleton_to_json
from .render import body_picture
from .report import overlay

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
    if opts.body_image:
        up = getattr(capture, "up", None)
        fileio.write_png(d / "body.png", body_picture(result.vertices, result.faces, result.joints,
                                                      (0.0, 0.0, 1.0) if up is None else up, device=device))
    if opts.overlays:
        for k, cam in enumerate(views.cameras):
            img = capture.image(result.frame, cam.name) if getattr(capture, "has_images", False) else None
            if img is not None:
                img = img[..., ::-1]  # BGR (OpenCV) -> RGB
            h, w = cam.height, cam.width
            fileio.write_png(d / "overlay" / f"{cam.name}.png",
                             overlay(views.masks[k, :h, :w], record.fitted[k, :h, :w], img,
                                     max_size=int(opts.overlay_size)))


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
        **meta,
    }


def frame_complete(d: Path) -> bool:
    return all((Path(d) / name).is_file() for name in FRAME_FILES)


def check_out_folder(out, capture) -> Path:
    """Refuse an output folder inside the capture's inputs (it would mix results into them) or that is a file."""
    out = Path(out).resolve()
    root = getattr(capture, "root", None)
    if root is not None:
        for sub in ("masks", "images", "background", "gt"):
            protected = (Path(root) / sub).resolve()
            if out == protected or protected in out.parents:
                raise InputError(f"--out {out} lies inside the capture's {sub}/ folder ({protected}): "
                                 "choose an output folder outside the capture's inputs")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, expected a folder")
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
