"""A capture's ground truth (synthetic captures write one under gt/) and a fit's errors against it."""

from __future__ import annotations

import json
from pathlib import Path

from ..fileio import read_ply
from ..metrics import joint_errors, surface_distance, vertex_error


def read_ground_truth(root, frame: int):
    """Ground truth of a capture folder's frame: (vertices, faces, joints dict or None), or None without gt/."""
    d = Path(root) / "gt" / f"{frame:06d}"
    if not (d / "body.ply").is_file():
        return None
    v, f = read_ply(d / "body.ply")
    joints = None
    if (d / "joints.json").is_file():
        joints = json.loads((d / "joints.json").read_text())
        joints = joints.get("joints", joints)
    return v, f, joints


def errors_against(vertices, faces, joints, hull_v, hull_f, gt, samples: int = 20000) -> dict:
    """Errors of a fit against ground truth gt = (vertices, faces, joints dict or None); millimetres."""
    gv, gf, gj = gt
    sd = surface_distance(vertices, faces, gv, gf, samples=samples)
    out = {"surface_mean_mm": 1e3 * sd["mean"], "surface_p95_mm": 1e3 * sd["p95"], "surface_max_mm": 1e3 * sd["max"]}
    if gj:
        je = joint_errors(joints, gj)
        out["joint_mean_mm"] = 1e3 * je["mean"]
        out["joint_max_mm"] = 1e3 * je["max"]
    if len(gv) == len(vertices):
        out["vertex_mean_mm"] = 1e3 * vertex_error(vertices, gv)["mean"]
    if hull_v is not None and len(hull_f):
        hd = surface_distance(hull_v, hull_f, gv, gf, samples=samples)
        out["hull_surface_mean_mm"] = 1e3 * hd["mean"]
        out["hull_surface_p95_mm"] = 1e3 * hd["p95"]
    return out
