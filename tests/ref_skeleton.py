"""Test helpers for the hull skeleton: posed stick figures of the template, voxelised as capsules.

A figure is the template's 21 points moved by per-joint rotations (subtree about the joint) and filled with
capsules of body-like radii, so tests know the ground-truth joints of the volume they hand to
``extract_skeleton``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from warpfit.hull.template import NAMES, PARENT, default_template


def rot(axis, deg):
    """Rotation matrix (3, 3) about ``axis`` by ``deg`` degrees (right hand)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = np.deg2rad(deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _descendants(name):
    out = {name}
    changed = True
    while changed:
        changed = False
        for n, p in PARENT.items():
            if p in out and n not in out:
                out.add(n)
                changed = True
    return out


# pose: joint name -> rotation applied to its subtree about the joint (world frame, applied parents first)
POSES = {
    "apose": {},
    "tpose": {"left_shoulder": rot((0, 1, 0), -48), "right_shoulder": rot((0, 1, 0), 48),
              "left_elbow": rot((0, 1, 0), -6), "right_elbow": rot((0, 1, 0), 6)},
    "arms_down": {"left_shoulder": rot((0, 1, 0), 28), "right_shoulder": rot((0, 1, 0), -28)},
    "arm_raised": {"left_shoulder": rot((0, 1, 0), -125)},
    "elbows_bent": {"left_elbow": rot((1, 0, 0), -80), "right_elbow": rot((1, 0, 0), -80)},
    "walking": {"left_hip": rot((1, 0, 0), 25), "right_hip": rot((1, 0, 0), -20),
                "left_knee": rot((1, 0, 0), 30), "left_shoulder": rot((1, 0, 0), -20),
                "right_shoulder": rot((1, 0, 0), 20)},
    "crouch": {"left_hip": rot((1, 0, 0), -35), "right_hip": rot((1, 0, 0), -35),
               "left_knee": rot((1, 0, 0), 60), "right_knee": rot((1, 0, 0), 60),
               "left_ankle": rot((1, 0, 0), -25), "right_ankle": rot((1, 0, 0), -25)},
}


def posed_points(pose: str | dict, template=None, yaw_deg: float = 0.0, offset=(0.0, 0.0, 0.0)) -> dict:
    """Template points (name -> (3,) m) in a named pose, then turned about z by ``yaw_deg`` and shifted."""
    tpl = template or default_template()
    pts = {n: tpl.point(n).copy() for n in NAMES}
    rots = POSES[pose] if isinstance(pose, str) else pose
    for joint in NAMES:  # NAMES is parent-before-child
        if joint not in rots:
            continue
        pivot = pts[joint].copy()
        for n in _descendants(joint):
            if n != joint:
                pts[n] = pivot + rots[joint] @ (pts[n] - pivot)
    # keep the lowest point of the feet on the floor
    lo = min(pts["left_toe"][2], pts["right_toe"][2], pts["left_ankle"][2] - 0.05, pts["right_ankle"][2] - 0.05)
    Rz = rot((0, 0, 1), yaw_deg)
    return {n: Rz @ (p - np.array([0, 0, lo - 0.035])) + np.asarray(offset) for n, p in pts.items()}


_RADIUS = {  # capsule radius (m) of the bone ending at this point
    "left_hip": 0.1, "left_knee": 0.075, "left_ankle": 0.055, "left_toe": 0.04,
    "thorax": 0.14, "neck": 0.06, "head": 0.065, "head_top": 0.095,
    "left_shoulder": 0.08, "left_elbow": 0.045, "left_wrist": 0.037, "left_hand": 0.03,
}


@dataclass
class Grid:
    """A minimal VoxelGrid: occupancy (nz, ny, nx) uint8 [z, y, x], origin (3,) m, voxel_size m."""

    occupancy: np.ndarray
    origin: np.ndarray
    voxel_size: float


def voxelise(points: dict, resolution: int = 64, margin: float = 0.1) -> Grid:
    """Capsules along every bone of the figure (plus torso side capsules), in a cube grid of ``resolution``."""
    caps = []
    for n, p in PARENT.items():
        if p is None:
            continue
        key = n.replace("right_", "left_")
        caps.append((points[p], points[n], _RADIUS.get(key, 0.05)))
    for s in ("left", "right"):  # torso width: hip -> shoulder capsules
        caps.append((points[f"{s}_hip"], points[f"{s}_shoulder"] * 0.8 + points["thorax"] * 0.2, 0.1))
    allp = np.array(list(points.values()))
    lo = allp.min(0) - margin - 0.1
    hi = allp.max(0) + margin + 0.1
    vs = float((hi - lo).max() / resolution)
    shape = np.ceil((hi - lo) / vs).astype(int)  # x, y, z
    gx, gy, gz = [lo[k] + vs * np.arange(shape[k]) for k in range(3)]
    Z, Y, X = np.meshgrid(gz, gy, gx, indexing="ij")
    P = np.stack([X, Y, Z], axis=-1)
    occ = np.zeros(P.shape[:3], dtype=bool)
    for a, b, r in caps:
        ab = b - a
        t = np.clip(((P - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
        d = np.linalg.norm(P - (a + t[..., None] * ab), axis=-1)
        occ |= d <= r
    return Grid(occ.astype(np.uint8), lo.copy(), vs)
