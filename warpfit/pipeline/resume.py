"""Resuming a run: a complete frame folder read back into its FrameResult."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import read_ply
from ..output.detail_file import read_rest_offsets
from ..body.params import BodyParams
from .records import FrameResult

# the run's settings a frame folder must match to be taken over (defaults for files written before the key)
RESUME_KEYS = ("mode", "cameras", "shape_source", "model")
_JSON_TYPES = {list: "array", str: "string", int: "number", float: "number", bool: "boolean", type(None): "null"}


def load_frame(out: Path, frame: int, model, meta: dict) -> FrameResult:
    """Rebuild a FrameResult from the complete frame folder OUT/<frame>/ (its params.json, visual_hull.ply and
    hull_skeleton.json); meta: this run's settings (RESUME_KEYS), refused when the folder's differ."""
    d = Path(out) / f"{frame:06d}"
    path = d / "params.json"
    fix = f"delete the frame folder {d} (it is fitted again) or rerun without --resume"
    try:
        p = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise InputError(f"{path}: unreadable params.json ({why}): {fix}") from None
    if not isinstance(p, dict):
        kind = _JSON_TYPES.get(type(p), "value")
        raise InputError(f"{path}: not a params.json of warpfit fit (a JSON {kind}, not an object): {fix}")
    for key in RESUME_KEYS:
        default = {"shape_source": "fitted", "model": meta.get("model")}.get(key)
        if key in meta and p.get(key, default) != meta[key]:
            raise InputError(f"{path}: written with {key} = {p.get(key)!r} but this run uses "
                             f"{meta[key]!r}: rerun without --resume or use another --out")
    want = {"shape": (int(model.num_shape),), "pose": (int(model.num_joints), 3), "translation": (3,)}
    arrays = {}
    for key, shape in want.items():
        try:
            a = np.asarray(p.get(key), np.float64)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != shape or not np.all(np.isfinite(a)):
            got = "missing" if key not in p else "not numbers" if a is None else (
                "not finite" if a.shape == shape else f"of shape {a.shape}")
            raise InputError(f"{path}: corrupt params.json: '{key}' is {got}, expected numbers of shape {shape}: "
                             f"{fix}")
        arrays[key] = a
    iou = p.get("iou")
    if not (_number(p.get("mean_iou")) and isinstance(iou, dict) and iou and all(map(_number, iou.values()))):
        raise InputError(f"{path}: corrupt params.json: 'mean_iou' and 'iou' must be numbers: {fix}")
    shape, pose, trans = arrays["shape"], arrays["pose"], arrays["translation"]
    try:
        hv, hf = read_ply(d / "visual_hull.ply")
        skel = {k: v for k, v in json.loads((d / "hull_skeleton.json").read_text()).items()
                if not k.startswith("_") and isinstance(v, list) and len(v) == 3}
    except (OSError, ValueError, KeyError, AttributeError, RecursionError) as exc:
        raise InputError(f"{d}: cannot resume from this frame folder ({exc}); {fix}") from None
    offsets = read_rest_offsets(d, p, model)  # the detail layer, when the frame has one
    body = model.forward(shape=shape, pose=pose, translation=trans, rest_offsets=offsets)
    metrics = {k: p.get(k) for k in ("objective", "iou", "mean_iou", "timings_s", "total_s", "tracking", "ground_truth",
                                     "warnings", "hull_iou")}
    metrics["quality_flags"] = p.get("quality_flags") or []
    metrics["resumed"] = True
    return FrameResult(
        frame=frame, vertices=np.asarray(body.vertices, np.float64), faces=np.asarray(model.faces),
        joints={k: np.asarray(v, np.float64) for k, v in body.canonical_joints.items()},
        shape=shape, pose=pose, translation=trans, metrics=metrics,
        hull_vertices=hv, hull_faces=hf, hull_skeleton={k: np.asarray(v, np.float64) for k, v in skel.items()},
        rest_offsets=offsets,
    )


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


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
