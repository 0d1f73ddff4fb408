"""The body posed onto a hull skeleton: IK of every labelling the skeleton offers, the best by silhouette cost."""

from __future__ import annotations

import numpy as np

from ..body.params import BodyParams
from ..capture.views import Views
from ..hull.frame_skeletons import skeleton_joints
from .ik import choose_assignment


def skeleton_ik(model, skel, views: Views, *, shape=None, fit_shape: bool = True, device=None):
    """Pose initialisation from a hull skeleton: IK of every candidate joint set ``skel`` offers (its labellings
    and their left/right mirrors), the one whose body explains the silhouettes best (exact Eq. 5,
    :func:`warpfit.fitting.ik.choose_assignment`); ``fit_shape=False`` keeps ``shape`` as given.

    Returns (BodyParams, info): info holds the chosen ``candidate``, the ``scores``, and ``ranked``: every
    candidate's IK result best first, as (candidate index, Eq. 5 score, BodyParams)."""
    candidates = list(getattr(skel, "candidates", None) or [skeleton_joints(skel)])
    index, results, scores = choose_assignment(model, candidates, list(views.cameras), views.masks, shape=shape,
                                               device=device, fit_shape=fit_shape)
    r = results[index]
    order = [int(i) for i in np.argsort(scores)]
    info = {"candidate": int(index), "candidates": len(candidates), "scores": [float(x) for x in scores],
            "skeleton_choice": int(getattr(skel, "chosen", 0)), "joint_error_m": float(r.joint_error_m),
            "joints": {k: np.asarray(v, np.float64) for k, v in candidates[index].items() if k in r.joints},
            "ranked": [(i, float(scores[i]), BodyParams.of(results[i])) for i in order]}
    return BodyParams.of(r), info
