"""Quality flags: when a frame's fit is doubtful, and why.

Pure functions of a frame's result, its views and fitted masks, and the previous frame's result. A flag is
``{"flag": name, "reason": one line}``; a flagged frame is still written and the exit status stays 0:

``iou_below_hull``   a camera's fitted IoU far below the IoU the visual hull itself reaches there
``shape_at_bound``   a shape coefficient at the optimiser's box bound (the shape is pinned, not fitted)
``camera_unexplained`` a camera whose fitted IoU is near 0 (the body explains nothing of that view)
``pose_jump``        a joint rotating more than a threshold between consecutive tracked frames
``camera_drop``      a camera whose fitted IoU fell far more since the sequence's first frame than the other
                     cameras' did (its masks from another frame, out of sync, or wrong)
"""

from __future__ import annotations

import inspect

import numpy as np
from scipy.spatial.transform import Rotation

from ..fitting import optimize
from ..hull.consistency import measure_frame
from ..runtime import worker

# a good fit reaches about the hull's IoU in every view (the share of the mask every camera agrees on); a tenth
# below it leaves a body part or a whole region of the masks unexplained
IOU_BELOW_HULL = 0.10
# the optimiser's shape box (optimize.fit_frame's shape_bound, 3 sigma): a coefficient there is pinned
SHAPE_BOUND_SIGMA = float(inspect.signature(optimize.fit_frame).parameters["shape_bound"].default)
# L-BFGS-B stops exactly on a bound; this much inside it still counts as at the bound (sigma)
SHAPE_BOUND_TOLERANCE = 0.01
# a view where the body covers under a tenth of the union with the mask is not explained by it at all
CAMERA_IOU_NEAR_ZERO = 0.10
# one camera's IoU falling this much more than the median camera's since the first frame: the body cannot
# explain that view any more while it still explains the others (tracking errors move every view)
CAMERA_DROP = 0.10
# walking at 0.25 s between frames turns a knee by up to ~50 deg; more than 60 deg is a flip, not motion
POSE_JUMP_DEG = 60.0


class PendingHullIous:
    """:func:`hull_ious` whose host part (NumPy) runs in a worker thread while the frame is tracked (the device
    part, the carves, ran on the caller's thread: Warp is only ever called from there). :meth:`get` waits."""

    def __init__(self, job):
        self._future = worker("hull-iou").submit(job)

    def get(self) -> dict:
        return self._future.result()

    def mean(self) -> float | None:
        """The mean over the views (None without any)."""
        return mean_over_views(self.get())


def mean_over_views(ious: dict) -> float | None:
    """The mean of {camera: IoU} (None when empty)."""
    return float(np.mean(list(ious.values()))) if ious else None


def hull_ious(views, device=None, *, defer: bool = False):
    """The visual hull's own IoU with each view's observed mask: {camera: IoU}.

    The exact hull of all the views lies inside every camera's cone, so its silhouette in a view lies inside
    that view's mask and its IoU there is the share of the mask it covers
    (:func:`warpfit.hull.consistency.measure_frame`, the calibration check's measurement: the classic voxel
    -centre hull at about 240 px of person height). 1 where every camera agrees (clean synthetic rigs:
    0.996-1.0); lower where the others' cones cut the view's silhouette (a camera off, out of sync, a missing
    part in another view). 0 for every camera when the views carve to nothing. defer=True: a
    :class:`PendingHullIous` (the same values)."""
    cams = list(views.cameras)
    if not np.any(views.masks):
        host_part = (lambda: None)
    else:
        host_part = measure_frame(cams, views.masks, np.ones(len(cams), bool), device=device, defer=True)

    def ious():
        counts = host_part()
        if counts is None:
            return {c.name: 0.0 for c in cams}
        covered = 1.0 - counts.unexplained[-1] / np.maximum(counts.pixels, 1)
        return {c.name: float(v) if n > 0 else 0.0 for c, v, n in zip(cams, covered, counts.pixels)}
    return PendingHullIous(ious) if defer else ious()


def frame_flags(ious: dict, hull_iou: dict, shape, *, shape_fixed: bool = False) -> list:
    """The flags of one frame's fit: ious / hull_iou {camera: IoU} of the fitted body and of the hull with the
    observed masks; shape: its coefficients (sigma); shape_fixed: the shape was given (not fitted)."""
    flags = []
    below = [(c, v, hull_iou[c]) for c, v in ious.items() if c in hull_iou and v < hull_iou[c] - IOU_BELOW_HULL]
    if below:
        flags.append({"flag": "iou_below_hull", "cameras": [c for c, _, _ in below],
                      "reason": "fitted IoU far below the visual hull's in " + ", ".join(
                          f"{c} ({v:.3f} vs {h:.3f})" for c, v, h in below)})
    a = np.asarray(shape, np.float64).ravel()
    pinned = np.flatnonzero(np.abs(a) >= SHAPE_BOUND_SIGMA - SHAPE_BOUND_TOLERANCE)
    if len(pinned) and not shape_fixed:
        flags.append({"flag": "shape_at_bound", "coefficients": [int(i) for i in pinned],
                      "reason": f"shape coefficient(s) at the +-{SHAPE_BOUND_SIGMA:g} sigma bound: " + ", ".join(
                          f"#{i} = {a[i]:+.2f}" for i in pinned)})
    dead = [(c, v) for c, v in ious.items() if v < CAMERA_IOU_NEAR_ZERO]
    if dead:
        flags.append({"flag": "camera_unexplained", "cameras": [c for c, _ in dead],
                      "reason": "the body explains nothing of " + ", ".join(f"{c} (IoU {v:.3f})" for c, v in dead)})
    return flags


def joint_rotation_deg(pose_a, pose_b) -> np.ndarray:
    """The angle (J,) degrees each joint's local rotation turns from pose_a to pose_b ((J, 3) axis-angle)."""
    ra = Rotation.from_rotvec(np.asarray(pose_a, np.float64).reshape(-1, 3))
    rb = Rotation.from_rotvec(np.asarray(pose_b, np.float64).reshape(-1, 3))
    return np.degrees((rb * ra.inv()).magnitude())


def pose_jump_flag(pose, previous_pose, previous_frame: int, joint_names=None) -> dict | None:
    """The pose-jump flag of a tracked frame against the frame before it, or None: a joint turning more than
    POSE_JUMP_DEG between them."""
    turn = joint_rotation_deg(previous_pose, pose)
    j = int(np.argmax(turn))
    if turn[j] <= POSE_JUMP_DEG:
        return None
    name = joint_names[j] if joint_names is not None and j < len(joint_names) else f"joint {j}"
    return {"flag": "pose_jump", "joint": name, "degrees": float(turn[j]),
            "reason": f"{name} turned {turn[j]:.0f} deg since frame {int(previous_frame):06d} "
                      f"(more than {POSE_JUMP_DEG:g})"}


def camera_drop_flag(ious: dict, reference: dict, reference_frame: int) -> dict | None:
    """The camera-drop flag of a tracked frame, or None: ious / reference {camera: fitted IoU} this frame and at
    the sequence's first frame; a camera whose IoU fell by more than CAMERA_DROP beyond the median fall."""
    common = [c for c in ious if c in reference]
    if len(common) < 3:  # with two cameras the median fall is one of them
        return None
    fall = {c: float(reference[c]) - float(ious[c]) for c in common}
    median = float(np.median(list(fall.values())))
    bad = sorted((c for c in common if fall[c] > median + CAMERA_DROP), key=lambda c: -fall[c])
    if not bad:
        return None
    return {"flag": "camera_drop", "cameras": bad,
            "reason": "the body explains " + ", ".join(f"{c} far worse than in frame {int(reference_frame):06d} "
                                                       f"({ious[c]:.3f} vs {reference[c]:.3f})" for c in bad)
                      + " while the other cameras hold: its masks may be from another frame, out of sync or wrong"}


def warning_line(frame: int, flags: list) -> str:
    """The one stderr line of a flagged frame."""
    return f"frame {int(frame):06d}: doubtful fit: " + "; ".join(f["reason"] for f in flags)
