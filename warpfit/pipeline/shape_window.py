"""One shape for a sequence: fitted to its first frames together (option ``shape_frames``), each frame with its
own pose, and kept when the frames' summed Eq. 5 is lower."""

from __future__ import annotations

import warnings

import numpy as np

from ..body.params import BodyParams
from ..errors import WarpfitError
from ..fitting import sequence
from .fitted import fitted_masks

# pyramid and L-BFGS-B iterations per level of the joint fit (120 at full size: a little better at 1.6x the time)
SEQUENCE_PYRAMID, SEQUENCE_ITERS = (4, 2, 1), 60


def refit_shape(held: list, model, device=None) -> None:
    """The joint shape fit over the held frames (:class:`~warpfit.pipeline.records.FrameRecord` s): pose + shape
    of all of them together (:func:`warpfit.fitting.sequence.fit_sequence`), kept when their summed Eq. 5 at
    full size is lower. Updates the records (results and fitted masks) in place and records
    metrics["objective"]["sequence"] in each."""
    frames = [(rec.views, BodyParams.of(rec.result)) for rec in held]
    numbers = [int(rec.result.frame) for rec in held]
    try:
        fit = sequence.fit_sequence(model, frames, pyramid=SEQUENCE_PYRAMID, max_iter=SEQUENCE_ITERS, device=device)
    except WarpfitError as exc:  # e.g. an optimiser failure: the frames as tracked
        warnings.warn(f"frames {numbers[0]:06d}-{numbers[-1]:06d}: joint shape fit failed ({exc}); "
                      "the frames stay as tracked", stacklevel=3)
        for rec in held:
            rec.result.metrics["objective"]["sequence"] = {"frames": numbers, "kept": False, "eq5": None,
                                                           "error": " ".join(str(exc).split())}
        return
    before, after = float(np.sum(fit.eq5_start)), float(np.sum(fit.eq5))
    kept = bool(after < before)
    info = {"frames": numbers, "kept": kept, "eq5_frames_before": before, "eq5_frames_after": after,
            "level": int(SEQUENCE_PYRAMID[-1])}
    for i, rec in enumerate(held):
        r = rec.result
        r.metrics["objective"]["sequence"] = {**info, "eq5_before": float(fit.eq5_start[i]),
                                              "eq5": float(fit.eq5[i]) if kept else None}
        if not kept:
            continue
        r.shape, r.pose, r.translation = fit.shape.copy(), fit.poses[i].copy(), fit.translations[i].copy()
        body = model.forward(shape=r.shape, pose=r.pose, translation=r.translation, rest_offsets=r.rest_offsets)
        r.vertices = np.asarray(body.vertices, np.float64)
        r.joints = {k: np.asarray(v, np.float64) for k, v in body.canonical_joints.items()}
        rec.fitted, ious = fitted_masks(body, model, rec.views, device)
        r.metrics["iou"] = {name: float(v) for name, v in zip(rec.views.names, ious)}
        r.metrics["mean_iou"] = float(np.mean(ious))
