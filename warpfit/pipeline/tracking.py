"""A later frame of a sequence: the pose fitted from the previous frame's, the shape held; re-initialised from
the frame's own skeleton (and the whole first-frame pipeline) when tracking is lost."""

from __future__ import annotations

import warnings

import numpy as np

from ..body.params import BodyParams
from ..capture.views import Views
from ..errors import WarpfitError
from ..fitting import optimize, skeleton_ik
from ..hull.frame_skeletons import resolve_skeleton, skeletons_for_frame
from .first_frame import FirstFrameFit
from .options import FitOptions
from .records import final_eq5
from .timer import StageTimer

# a tracked frame's pose fit: outline and correspondences frozen for rounds of up to TRACK_RESELECT iterations
# (as a first frame's optimiser phases), up to TRACK_ITERS at full size: reselected at every evaluation, it stopped early
TRACK_RESELECT, TRACK_ITERS = 25, {1: 60}
# a re-initialisation replaces the tracked fit only below this x its Eq. 5: on noisy masks a few per cent of
# Eq. 5 is noise, and a free shape explains noise better than the right body does
REINIT_GAIN = 0.9
# per-joint change (radians of axis-angle) between two frames above which that joint is not extrapolated:
# axis-angle differences stop being rotation rates near the pi wrap and for large motions
PREDICT_MAX_STEP = 0.5
# the lost test's second reference: the median over the last RECENT_FRAMES frames; a tracked fit is lost only when
# it also fell SUDDEN_DROP x reinit_drop below them (a slow drift of the IoU through a sequence is the model's fit
# of other poses, not a loss: the Pose2Sim demo at 60 fps drifted 0.92 -> 0.89 and tripped the first-frame test
# three times in 60 frames, each re-initialisation losing to the tracked fit)
RECENT_FRAMES, SUDDEN_DROP = 5, 0.5


def track_options(opts: FitOptions) -> dict:
    """fit_frame keywords of a tracked frame: it starts next to the answer, so the absolute ftol test and no
    evaluation cap; option track_options on top."""
    return {"normalize": False, "eval_factor": None, "reselect_every": TRACK_RESELECT, "max_iter": dict(TRACK_ITERS),
            **opts.track_options}


def _pose_fit(model, views, start, kwargs, device):
    return optimize.fit_frame(model, views, init=tuple(start), phases=("pose",), device=device, **kwargs)


def lost_threshold(ref_iou: float, drop: float, hull_iou=None, ref_hull_iou=None, recent=None) -> float:
    """The mean IoU below which a tracked fit is lost: the sequence's first mean IoU ``ref_iou`` less ``drop``,
    and less what the masks lost since: the fall of the visual hull's own mean IoU (``hull_iou`` this frame,
    ``ref_hull_iou`` at the reference frame; None: not known). Masks that got worse (a shadow, a missing part,
    a camera out of sync) lower the hull's IoU as much as a right fit's, so they do not count as a loss.

    recent: None or [(mean IoU, hull mean IoU or None), ...] of the frames just before (the last RECENT_FRAMES):
    then the fit must also lie SUDDEN_DROP x ``drop`` below their medians (the same hull allowance), so only a
    sudden fall counts; the lower of the two thresholds is returned."""
    first = float(ref_iou) - float(drop) - _hull_fall(ref_hull_iou, hull_iou)
    if not recent:
        return first
    ious = [float(i) for i, _ in recent]
    hulls = [float(h) for _, h in recent if h is not None]
    ref_hull = float(np.median(hulls)) if len(hulls) == len(ious) else None
    sudden = float(np.median(ious)) - SUDDEN_DROP * float(drop) - _hull_fall(ref_hull, hull_iou)
    return min(first, sudden)


def _hull_fall(ref_hull_iou, hull_iou) -> float:
    if hull_iou is None or ref_hull_iou is None:
        return 0.0
    return max(0.0, float(ref_hull_iou) - float(hull_iou))


def track_frame(model, views: Views, state: BodyParams, opts: FitOptions, device=None, *, frame: int,
                ref_iou=None, predicted=None, skeleton=None, grid=None, up=None, hull_iou=None, ref_hull_iou=None,
                rest_offsets=None, recent=None):
    """Fit the pose of one tracked frame from ``state`` (the previous frame's parameters).

    ref_iou: the sequence's first mean IoU; a fit below :func:`lost_threshold` (``opts.reinit_drop`` below it,
    less the fall of the hull's mean IoU from ``ref_hull_iou`` to this frame's ``hull_iou``, and suddenly below the
    ``recent`` frames' IoUs; hull_iou may be a function returning it, called only then) is lost, and is
    fitted again from ``skeleton`` (this frame's hull skeleton, or None) with the sequence's shape and (option
    reinit_full) by the whole first-frame pipeline; the lowest Eq. 5 is kept, a re-initialisation only below
    REINIT_GAIN x the tracked one's. predicted: None or a second start (:func:`predict_state`), fitted instead
    when it explains the silhouettes better at the coarsest level. grid: the frame's VoxelGrid (the whole
    pipeline's skeletons). rest_offsets: None or the sequence's detail layer (V, 3), the pose fitted with it.
    Returns (fit with .shape/.pose/.translation/.eq5, metrics["objective"] entries).
    """
    kwargs = {**track_options(opts), "rest_offsets": rest_offsets}
    first_kwargs = dict(kwargs)
    if predicted is not None:
        first_kwargs["alternatives"] = [predicted]
    res = _pose_fit(model, views, state, first_kwargs, device)
    obj = optimize.phase_objectives(getattr(res, "history", []), {"pose": "track"})
    if predicted is not None:
        obj["track"]["start"] = "predicted" if getattr(res, "start", 0) == 1 else "previous"
    best, best_obj = res, obj
    if callable(hull_iou):  # a pending measurement (its host part in a worker): wait for it only now
        hull_iou = hull_iou()
    threshold = None if ref_iou is None else lost_threshold(ref_iou, opts.reinit_drop, hull_iou, ref_hull_iou, recent)
    lost = threshold is not None and float(np.mean(res.iou)) < threshold
    if lost:  # a tracked frame's skeleton may still be extracted in the worker
        skeleton = resolve_skeleton(skeleton, frame)
    if skeleton is None or not lost:
        return best, best_obj
    # tracking lost (fast motion, a bad frame): start again from this frame's own skeleton with the sequence's
    # shape, and keep whichever explains the silhouettes better (by REINIT_GAIN)
    p0, _ = skeleton_ik.skeleton_ik(model, skeleton, views, shape=state[0], fit_shape=opts.shape is None,
                                    device=device)
    res2 = _pose_fit(model, views, (state[0], p0[1], p0[2]), kwargs, device)
    e_tracked = float(res.eq5)
    tried = {"eq5_tracked": e_tracked, "eq5_skeleton": float(res2.eq5), "eq5_full": None}
    if res2.eq5 < REINIT_GAIN * e_tracked:
        track2 = optimize.phase_objectives(getattr(res2, "history", []), {"pose": "track"})["track"]
        best, best_obj = res2, {"track": {**track2, "reinitialised": True}}
    recovered = best is res2 and float(np.mean(res2.iou)) >= threshold
    if not recovered and (opts.reinit_full is True or (opts.reinit_full == "auto" and opts.shape is None)):
        # the whole first-frame pipeline, shape included: after a poor first frame the sequence's shape is part
        # of what went wrong; this frame's masks, hull and skeleton as they are (the re-carved one too). Bounded:
        # only when the skeleton's start did not recover, and without the restart search (escape), which alone
        # can cost more than the rest of the pipeline
        try:
            skels = skeletons_for_frame(grid, views, recarve=opts.skeleton_recarve, up=up, device=device,
                                        min_views=opts.hull_min_views, tolerance=opts.hull_tolerance, first=True,
                                        tracked_skeleton=skeleton)
            full = FirstFrameFit(model, views, opts.replace(escape=False), device, up).run(skels,
                                                                                           StageTimer(None, frame))
            e = final_eq5(full.objective)
        except WarpfitError as exc:  # e.g. an optimiser failure: keep the tracked fit
            warnings.warn(f"frame {frame:06d}: full re-initialisation failed ({exc})", stacklevel=3)
            e = None
        tried["eq5_full"] = e
        if e is not None and e < min(float(best.eq5), REINIT_GAIN * e_tracked):
            best = _Fit(*full.params, eq5=e)
            best_obj = {"track": {**(full.objective.get("refine") or {}), "eq5": e, "reinitialised": "full"}}
    best_obj["track"]["lost"] = tried  # what the re-initialisations reached (kept or not)
    return best, best_obj


class _Fit:
    """A fit's parameters and Eq. 5 (the whole pipeline's result, kept in place of a tracked one)."""

    def __init__(self, shape, pose, translation, *, eq5):
        self.shape, self.pose, self.translation, self.eq5 = shape, pose, translation, eq5


def predict_state(history, frame):
    """Constant-velocity prediction of the body at ``frame`` from the last two tracked frames.

    history: [(frame, (shape (S,), pose (J, 3), translation (3,))), ...] (the last two used). Returns (shape,
    pose, translation) with pose and translation extrapolated linearly in the frame number (the shape kept), or
    None when there are fewer than two frames or the frames are not evenly spaced (a gap, a restart).
    Joints whose axis-angle moved more than ``PREDICT_MAX_STEP`` rad keep their last value."""
    if len(history) < 2:
        return None
    (f0, (_, p0, t0)), (f1, (a1, p1, t1)) = history[-2], history[-1]
    if not f1 - f0 > 0 or frame - f1 != f1 - f0:
        return None
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    dp = p1 - p0
    dp[np.linalg.norm(dp, axis=1) > PREDICT_MAX_STEP] = 0.0
    t1 = np.asarray(t1, np.float64)
    return BodyParams(np.asarray(a1, np.float64).copy(), p1 + dp, t1 + (t1 - np.asarray(t0, np.float64)))
