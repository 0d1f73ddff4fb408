"""One frame through every stage: masks -> hull -> skeleton -> (first-frame fit | tracking) -> fitted silhouettes.

Stages (timed one by one, names as in ``metrics["timings_s"]``):

``masks``     the frame's silhouettes, cleaned (:func:`warpfit.capture.masks.clean_masks`), cameras with an
              unusable mask left out (:func:`warpfit.validate.check_usable_masks`)
``hull``      the visual hull (:func:`warpfit.hull.visual_hull.carve_hull`); then the mask pieces it does not
              explain are dropped (:func:`warpfit.hull.visual_hull.drop_unsupported_pieces`)
``skeleton``  the template skeleton embedded in the hull (:mod:`warpfit.hull.frame_skeletons`): on a coarse
              first-frame hull (4 cameras) a second one from the hull carved again around the body
``ik`` ``pose`` ``shape`` ``refine`` ``escape``   a first frame (:mod:`warpfit.pipeline.first_frame`)
``track``     a later frame of a sequence (:mod:`warpfit.pipeline.tracking`)
``sequence``  once, after a sequence's first frames (:mod:`warpfit.pipeline.shape_window`)
``outputs``   the frame's files (:mod:`warpfit.output.files`)
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np

from ..body.params import BodyParams
from ..capture.masks import clean_masks, downsample_masks
from ..capture.views import Views
from ..errors import WarpfitError
from ..fitting import detail
from ..hull.frame_skeletons import (
    LazySkeleton,
    resolve_skeleton,
    skeleton_joints,
    skeletons_for_frame,
)
from ..hull.visual_hull import carve_hull, drop_unsupported_pieces
from ..output.files import skeleton_doc
from ..validate import check_usable_masks
from . import quality
from . import refine as camera_stage
from .first_frame import FirstFrameFit
from .fitted import fitted_masks
from .options import FitOptions
from .records import FrameRecord, FrameResult
from .timer import StageTimer
from .tracking import track_frame


def work_factor(cameras, work_size: int | None) -> int:
    """The whole factor the fit's masks are downsampled by: the smallest that brings the longest image side of
    ``cameras`` to at most ``work_size`` pixels (1 for None)."""
    longest = max(max(c.width, c.height) for c in cameras)
    return 1 if work_size is None else max(1, -(-longest // int(work_size)))


def load_views(capture, frame: int, cameras, opts: FitOptions):
    """The frame's views: masks read, downsampled to option work_size (:func:`work_factor`; the cameras scaled
    with them) and cleaned (option clean_masks), cameras whose mask is unusable left out with a warning.
    Returns (Views, warnings)."""
    m = capture.masks(frame)
    factor = work_factor(cameras, opts.work_size)
    if factor > 1:
        m = downsample_masks(m, factor)
        cameras = [c.scaled(factor) for c in cameras]
    if opts.clean_masks:
        m = clean_masks(m)
    keep, warns = check_usable_masks(m, [c.name for c in cameras], where=f"frame {frame:06d}")
    for w in warns:
        warnings.warn(w, stacklevel=4)
    if len(keep) < len(cameras):
        return Views(tuple(cameras[i] for i in keep), m[keep]), warns
    return Views(tuple(cameras), m), warns


def hull_of(views: Views, opts: FitOptions, device=None):
    """The frame's visual hull (VoxelGrid, vertices, faces) and its views with the pieces it does not explain
    dropped (option clean_masks)."""
    grid, v, f = carve_hull(views, resolution=opts.hull_resolution, tolerance=opts.hull_tolerance,
                            min_views=opts.hull_min_views, device=device, restore_missing=opts.hull_restore)
    if opts.clean_masks:
        views = views.with_masks(drop_unsupported_pieces(views, v, f, device))
    return grid, v, f, views


def fit_frame(capture, frame: int, model, cameras, opts: FitOptions, device=None, *, state: BodyParams | None = None,
              bar=None, ref_iou=None, ref_hull_iou=None, predicted=None, refine=None, rest_offsets=None,
              recent=None, refine_frames=()) -> FrameRecord:
    """Run the stages of one frame. state: None (the whole first-frame pipeline) or the previous frame's
    parameters to track from; ref_iou / ref_hull_iou: the sequence's first mean IoU of the fit and of the hull
    (a tracked frame far below what its masks allow is re-initialised: :func:`~warpfit.pipeline.tracking.
    lost_threshold`); recent: the last frames' (mean IoU, hull mean IoU), the lost test's second reference;
    predicted: None or a second tracking start; refine: camera names whose extrinsics a first frame refines
    (:func:`warpfit.pipeline.refine.refine_first`; metrics["objective"]["cameras"]) over refine_frames (the
    run's frames it refits the corrections over; this one alone when empty).
    rest_offsets: a tracked frame's detail layer (V, 3), the sequence's (a first frame fits its own with option
    detail). Cameras with an unusable mask this frame are left out of the record's views."""
    timer = StageTimer(bar, frame)
    views, frame_warnings = timer.run("masks", load_views, capture, frame, cameras, opts)
    grid, hull_v, hull_f, views = timer.run("hull", hull_of, views, opts, device)
    # what the masks allow: the hull's own IoU per view (the lost test's and the quality flags' reference); a
    # tracked frame's host part runs in a worker while the pose is fitted (the lost test waits for it)
    t0 = time.perf_counter()
    hull_iou = quality.hull_ious(views, device, defer=state is not None)
    timer.times["hull"] = timer.times.get("hull", 0.0) + time.perf_counter() - t0  # counted with the hull
    up = getattr(capture, "up", None)

    def skeletons():
        try:
            return skeletons_for_frame(grid, views, recarve=opts.skeleton_recarve, up=up, device=device,
                                       min_views=opts.hull_min_views, tolerance=opts.hull_tolerance,
                                       first=state is None)
        except WarpfitError as exc:
            if state is None:
                raise
            warnings.warn(f"frame {frame:06d}: hull skeleton failed ({exc}); tracking goes on without it",
                          stacklevel=3)
            return [None]

    if state is not None and opts.hull_skeleton == "first":  # extracted only if tracking is lost
        skels = timer.run("skeleton", lambda: [LazySkeleton(lambda: skeletons()[0])])
    else:
        skels = timer.run("skeleton", skeletons)
    skel = skels[0]
    if state is None:
        first = FirstFrameFit(model, views, opts, device, up).run(skels, timer)
        skel, ik_info, objective, params = first.skeleton, first.ik_info, first.objective, first.params
        if refine:  # option refine_cameras: corrections fitted with this body, held for the frames after it
            params, views, objective["cameras"] = timer.run_extra("cameras", camera_stage.refine_first, capture,
                                                                  frame, model, cameras, views, params, refine,
                                                                  opts, device, fit=fit_frame, frames=refine_frames)
            t0 = time.perf_counter()  # what the masks allow in the corrected rig (the later frames' reference)
            hull_iou = quality.hull_ious(views, device)
            timer.times["hull"] = timer.times.get("hull", 0.0) + time.perf_counter() - t0
    else:
        res, objective = timer.run("track", track_frame, model, views, state, opts, device, frame=frame,
                                   ref_iou=ref_iou, predicted=predicted, skeleton=skel, grid=grid, up=up,
                                   hull_iou=hull_iou.mean,
                                   ref_hull_iou=ref_hull_iou, rest_offsets=rest_offsets, recent=recent)
        params, ik_info = BodyParams.of(res), None
        t0 = time.perf_counter()  # the hull IoU's host part ran in a worker meanwhile: the wait counts with it
        hull_iou = hull_iou.get()
        timer.times["hull"] = timer.times.get("hull", 0.0) + time.perf_counter() - t0
        t0 = time.perf_counter()  # the skeleton's host part ran in a worker meanwhile: the wait counts with it
        skel = resolve_skeleton(skel, frame, extract=opts.hull_skeleton == "all")
        timer.times["skeleton"] = timer.times.get("skeleton", 0.0) + time.perf_counter() - t0

    if state is None:  # option detail: a first frame's detail layer, the pose and shape held; skipped (the
        rest_offsets = None  # reason in its record) where the hull says the masks disagree with each other
        if opts.detail:
            rest_offsets, objective["detail"] = timer.run_extra("detail", detail.fit_views, model, views, params,
                                                                weight=opts.detail, device=device,
                                                                hull_iou=hull_iou)
    body = model.forward(shape=params.shape, pose=params.pose, translation=params.translation,
                         rest_offsets=rest_offsets)
    fitted, ious = fitted_masks(body, model, views, device)
    iou_of = {name: float(v) for name, v in zip(views.names, ious)}
    hull_joints, doc = {}, {"error": "no skeleton (extraction failed on this frame)"}
    if isinstance(skels[0], LazySkeleton) and not skels[0].started:
        doc = {"_meta": {"extracted": False, "reason": "a tracked frame: its hull skeleton is extracted only when "
                         "tracking is lost (option hull_skeleton='all' extracts every frame's)"}}
    if skel is not None:
        skel = _labelled_like_the_fit(skel, body, ik_info)
        hull_joints, doc = skeleton_joints(skel), skeleton_doc(skel)
    result = FrameResult(
        frame=int(frame), vertices=np.asarray(body.vertices, np.float64), faces=np.asarray(model.faces),
        joints={k: np.asarray(v, np.float64) for k, v in body.canonical_joints.items()},
        shape=params.shape, pose=params.pose, translation=params.translation,
        metrics={"objective": objective, "iou": iou_of,
                 "mean_iou": float(np.mean(ious)), "timings_s": timer.times, "total_s": None,
                 "tracking": state is not None, "ground_truth": None, "resumed": False, "warnings": frame_warnings,
                 "hull_iou": hull_iou},  # the quality flags are taken on the final fit (pipeline.run _Run.complete)
        hull_vertices=hull_v, hull_faces=hull_f, hull_skeleton=hull_joints, rest_offsets=rest_offsets,
    )
    return FrameRecord(result, views, fitted, doc, timer)


def _labelled_like_the_fit(skel, body, ik_info):
    """The skeleton with the candidate labelling written out: a first frame's the IK chose (ik_info), a tracked
    frame's the one nearest the fitted body's joints (left stays left through a sequence)."""
    chosen = getattr(skel, "chosen", None)
    candidates = getattr(skel, "candidates", None)
    if ik_info is not None:
        pick = ik_info["candidate"]
    else:
        cands = list(candidates or [skeleton_joints(skel)])
        fitted_j = body.canonical_joints
        pick = int(np.argmin([np.mean([np.linalg.norm(np.asarray(c[n]) - fitted_j[n]) for n in fitted_j if n in c]
                                      or [np.inf]) for c in cands]))
    if chosen is None or not candidates or pick == chosen:
        return skel
    cand = candidates[pick]
    return dataclasses.replace(skel, chosen=pick, chosen_by="silhouette" if ik_info is not None else "tracking",
                               points=cand, joints={n: cand[n] for n in skel.joints})
