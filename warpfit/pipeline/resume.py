"""Resuming a run: a complete frame folder read back into its FrameResult."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import read_ply
from ..body.params import BodyParams
from .records import FrameResult

# the run's settings a frame folder must match to be taken over (defaults for files written before the key)
RESUME_KEYS = ("mode", "cameras", "shape_source", "model")


def load_frame(out: Path, frame: int, model, meta: dict) -> FrameResult:
    """Rebuild a FrameResult from the complete frame folder OUT/<frame>/ (its params.json, visual_hull.ply and
    hull_skeleton.json); meta: this run's settings (RESUME_KEYS), refused when the folder's differ."""
    d = Path(out) / f"{frame:06d}"
    try:
        p = json.loads((d / "params.json").read_text())
        for key in RESUME_KEYS:
            default = {"shape_source": "fitted", "model": meta.get("model")}.get(key)
            if key in meta and p.get(key, default) != meta[key]:
                raise InputError(f"{d / 'params.json'}: written with {key} = {p.get(key)!r} but this run uses "
                                 f"{meta[key]!r}: rerun without --resume or use another --out")
        shape, pose, trans = (np.asarray(p[k], np.float64) for k in ("shape", "pose", "translation"))
        hv, hf = read_ply(d / "visual_hull.ply")
        skel = {k: v for k, v in json.loads((d / "hull_skeleton.json").read_text()).items()
                if not k.startswith("_") and isinstance(v, list) and len(v) == 3}
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{d}: cannot resume from this frame folder ({exc}); delete it or rerun without --resume") from None
    body = model.forward(shape=shape, pose=pose, translation=trans)
    metrics = {k: p.get(k) for k in ("objective", "iou", "mean_iou", "timings_s", "total_s", "tracking", "ground_truth",
                                     "warnings", "hull_iou")}
    metrics["quality_flags"] = p.get("quality_flags") or []
    metrics["resumed"] = True
    return FrameResult(
        frame=frame, vertices=np.asarray(body.vertices, np.float64), faces=np.asarray(model.faces),
        joints={k: np.asarray(v, np.float64) for k, v in body.canonical_joints.items()},
        shape=shape, pose=pose, translation=trans, metrics=metrics,
        hull_vertices=hv, hull_faces=hf, hull_skeleton={k: np.asarray(v, np.float64) for k, v in skel.items()},
    )


def read_start(start):
    """(frame, BodyParams, mean IoU) of a neighbouring frame's fit: a :class:`FrameResult` or its params.json."""
    if isinstance(start, FrameResult):
        return int(start.frame), BodyParams.of(start), float(start.metrics["mean_iou"])
    path = Path(start)
    try:
        p = json.loads(path.read_text())
        params = BodyParams(*(np.asarray(p[k], np.float64) for k in ("shape", "pose", "translation")))
        return int(p["frame"]), params, float(p["mean_iou"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: cannot start from this file ({exc}); give a frame's params.json of warpfit fit") from None
