"""Option ``refine_cameras`` in a run: which cameras, the corrected cameras held after the first frame, the files.

The corrections are fitted once, with the run's first fitted frame (:func:`refine_first`, called by
:func:`warpfit.pipeline.frame.fit_frame`): with its body first, then over option refine_frames frames spread over
the run's frames (each fitted on its own with the corrected cameras, then all refitted together with the
corrections); every later frame (the shape window's, tracked or independent ones) is fitted with the corrected
cameras.
"""

from __future__ import annotations

import shutil
import time
import warnings
from pathlib import Path

import numpy as np

from ..body.params import BodyParams
from ..capture.calibration.warpfit_json import read_cameras_json
from ..capture.views import Views
from ..errors import InputError, WarpfitError
from ..fitting import camera_refine
from ..fitting.camera_refine import apply_corrections
from ..hull.camera_check import check_cameras
from ..output import files


def check_names(opts, capture, start=None) -> None:
    """Camera names given to option refine_cameras, each one of the capture's cameras, and a run that has its
    first frame (before any work)."""
    mode = opts.refine_cameras
    if mode is not False and start is not None:
        raise InputError("fit: option 'refine_cameras' refines with the run's first frame, but this run starts from "
                         "a neighbouring frame's fit (start=, as a Dask chunk does): refine in a run of its own (no "
                         "--workers / --chunk), then fit with its OUT/cameras_refined.json as --calibration")
    if mode in (False, "auto", "all"):
        return
    names = [c.name for c in capture.cameras]
    unknown = [n for n in mode if n not in names]
    if unknown:
        raise InputError(f"fit: option 'refine_cameras' names {', '.join(unknown)}, not among the cameras "
                         f"({', '.join(names)}): give names from that list, 'auto' or 'all'")


def refine_names(opts, capture, frame: int, device=None):
    """The camera names to refine (a tuple) or None (option off): "all" every camera; "auto" those the camera
    check flags on ``frame``, every camera when it flags none (the prior keeps a good camera's correction at 0);
    names as given, each one of the capture's cameras."""
    mode = opts.refine_cameras
    if mode is False:
        return None
    names = [c.name for c in capture.cameras]
    if mode == "all":
        return tuple(names)
    if mode == "auto":
        flagged = flagged_cameras(capture, frame, device)
        return tuple(flagged) if flagged else tuple(names)
    check_names(opts, capture)
    return tuple(mode)


def spread_frames(frame_list, count: int) -> tuple:
    """``count`` frames spread evenly over the run's frames (the first and the last among them), in order."""
    n = len(frame_list)
    picks = np.unique(np.round(np.linspace(0, n - 1, max(1, min(int(count), n)))).astype(int))
    return tuple(int(frame_list[i]) for i in picks)


def refine_first(capture, frame: int, model, cameras, views: Views, params, names, opts, device=None, *, fit,
                 frames=()):
    """A first frame's camera refinement: the corrections of ``names`` fitted with its body
    (:func:`~warpfit.fitting.camera_refine.refine_frame`); then, when ``frames`` holds others, each of them fitted
    on its own (``fit``: the pipeline's fit_frame) with the corrected cameras and this frame's shape, and the
    corrections fitted again over all of them together, one shape and a pose per frame
    (:func:`~warpfit.fitting.camera_refine.refine_over_frames`): a person moving through the rig tells a camera's
    rotation from its sideways translation, which one frame's silhouettes confuse. cameras: the run's (full size);
    views: this frame's, uncorrected. Returns as refine_frame."""
    fit_shape = opts.shape is None
    params1, views1, record = camera_refine.refine_frame(model, views, params, names, device, fit_shape=fit_shape)
    others = [f for f in frames if f != frame]
    if not others or not record["refined"]:
        return params1, views1, record
    t0 = time.perf_counter()
    corrected = apply_corrections(cameras, record["corrections"])
    quick = opts.replace(shape=np.asarray(params1.shape, np.float64), detail=False, refine_cameras=False)
    base = {c.name: c for c in views.cameras}  # this frame's cameras at the work size, uncorrected
    views_list, params_list, used = [views], [params1], [int(frame)]
    for f in others:
        try:
            rec = fit(capture, f, model, corrected, quick, device)
        except WarpfitError as exc:
            warnings.warn(f"camera refinement: frame {f:06d} left out ({exc})", stacklevel=3)
            continue
        keep = [i for i, n in enumerate(rec.views.names) if n in base]
        views_list.append(Views(tuple(base[rec.views.names[i]] for i in keep), rec.views.masks[keep]))
        params_list.append((rec.result.shape, rec.result.pose, rec.result.translation))
        used.append(int(f))
    if len(used) < 2:
        return params1, views1, record
    r = camera_refine.refine_over_frames(model, views_list, params_list, record["refined"], device=device,
                                         fit_shape=fit_shape, start=record["corrections"])
    record = dict(record, corrections=r.corrections, eq5=r.eq5, frames=used, first_frame=record["corrections"],
                  seconds=record["seconds"] + time.perf_counter() - t0, history=record["history"] + r.history)
    return BodyParams(r.shape, r.pose, r.translation), Views(tuple(r.cameras), views.masks), record


def flagged_cameras(capture, frame: int, device=None) -> list:
    """The cameras the camera check (:func:`~warpfit.hull.camera_check.check_cameras`) finds not ok on one frame
    ([] when it cannot tell)."""
    masks = capture.masks(frame) if callable(capture.masks) else capture.masks[list(capture.frames).index(frame)]
    try:
        result = check_cameras(list(capture.cameras), masks, device=device, clean=True, frames=[frame])
    except WarpfitError:
        return []
    return [name for name, e in result["cameras"].items() if not e["ok"]]


def adopt(cameras, record, out_dir, capture) -> list | None:
    """After a frame: when it refined cameras (metrics["objective"]["cameras"]), the run's cameras (full size)
    with the corrections applied, one line per camera on stderr and the refined calibration written (with an
    output folder); else None."""
    info = (record.result.metrics.get("objective") or {}).get("cameras")
    if not info:
        return None
    corrected = apply_corrections(cameras, info["corrections"])
    for name, c in info["corrections"].items():
        warnings.warn(f"camera '{name}' refined: {c['rotation_deg']:.3f} deg, {c['translation_mm']:.1f} mm "
                      f"(frame {record.result.frame:06d})", stacklevel=3)
    if out_dir is not None:
        paths = files.write_refined_cameras(out_dir, corrected, capture)
        info["files"] = [Path(p).relative_to(out_dir).as_posix() for p in paths]
    return corrected


def start_cameras(out_dir, resume: bool, cameras, names):
    """The run's cameras and the names still to refine, before its first frame: on resume, OUT/cameras_refined.json
    when an earlier run of the folder refined them (not refined again); a run that is not a resume removes an
    earlier run's refined calibration first (it would describe other results)."""
    if out_dir is None:
        return cameras, names
    path = Path(out_dir) / files.CAMERAS_REFINED
    if not resume:
        path.unlink(missing_ok=True)
        shutil.rmtree(Path(out_dir) / files.CALIBRATION_REFINED, ignore_errors=True)
        return cameras, names
    if not names or not path.is_file():
        return cameras, names
    refined = {c.name: c for c in read_cameras_json(path, None)[0]}
    return [refined.get(c.name, c) for c in cameras], None


def summary_lines(corrections: dict) -> list:
    """One line per refined camera for the report."""
    return [f"camera '{n}' refined by {c['rotation_deg']:.3f} deg and {c['translation_mm']:.1f} mm "
            f"({files.CAMERAS_REFINED})" for n, c in corrections.items()]
