"""What the pipeline hands on: a frame's public result, and what it keeps of a frame while a sequence runs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..capture.views import Views


@dataclass
class FrameResult:
    """The fit of one frame.

    frame: frame number; vertices: (V, 3) float64 metres, world frame; faces: (F, 3) int32; joints: canonical
    16 joints, name -> (3,) metres; shape: (20,) PCA coefficients (units of sigma); pose: (J, 3) axis-angle
    local rotations (radians), pose[0] the root; translation: (3,) metres; metrics: dict with
    ``objective`` ({stage: {"smooth": E_smooth, "eq5": the paper's Eq. 5 on rasterized masks, "level": the
    pyramid factor both were taken at}}, stages ik, pose, shape, refine or track), ``iou`` ({camera: float}),
    ``mean_iou``, ``timings_s`` ({stage: seconds}), ``total_s``, ``tracking`` (bool), ``ground_truth``
    (dict or None), ``resumed`` (bool); hull_vertices (N, 3) / hull_faces (M, 3): the visual hull mesh;
    hull_skeleton: name -> (3,) joints extracted from the hull; rest_offsets: None or (V, 3) metres, the detail
    layer (option detail) added to the rest body before the skinning, the sequence's one body.
    """

    frame: int
    vertices: np.ndarray
    faces: np.ndarray
    joints: dict
    shape: np.ndarray
    pose: np.ndarray
    translation: np.ndarray
    metrics: dict
    hull_vertices: np.ndarray
    hull_faces: np.ndarray
    hull_skeleton: dict = field(default_factory=dict)
    rest_offsets: np.ndarray | None = None

    @property
    def folder(self) -> str:
        return f"{int(self.frame):06d}"


@dataclass
class FrameRecord:
    """A fitted frame before its files are written: its result, the views it was fitted to (cameras with an
    empty mask left out, masks as cleaned), the fitted silhouettes (K, H, W) uint8, its hull_skeleton.json
    document and its stage timer (:class:`~warpfit.pipeline.timer.StageTimer`)."""

    result: FrameResult
    views: Views
    fitted: np.ndarray
    skeleton_doc: dict
    timer: object


@dataclass
class FrameSummary:
    """A frame's result without its meshes (what summary.json and the report need)."""

    frame: int
    shape: np.ndarray
    translation: np.ndarray
    metrics: dict


# the optimiser stages a frame may end with, last first
_LAST_STAGES = ("sequence", "detail", "cameras", "refine", "shape", "pose", "track")


def final_eq5(objective: dict):
    """Eq. 5 at the end of a frame's last optimiser stage, from ``FrameResult.metrics["objective"]`` (None when
    the frame has none)."""
    for stage in _LAST_STAGES:
        if (objective.get(stage) or {}).get("eq5") is not None:
            return float(objective[stage]["eq5"])
    return None
