"""Rotations in NumPy float64: axis-angle <-> matrix, and the smallest rotation between two directions.

Axis-angle vectors ``r`` (radians, right-hand rule) are the body model's pose convention; every module that
turns one into a matrix or back uses these functions (two forms of Rodrigues' formula: see :func:`rotvec_to_matrix`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def rodrigues(r, series_below: float = 1e-6) -> np.ndarray:
    """(N, 3) axis-angle -> (N, 3, 3) rotation matrices: I + a [r]x + c [r]x^2 with a = sin t / t and
    c = 2 sin^2(t/2) / t^2 (no cancellation), a Taylor series for t < ``series_below`` rad (the IK takes 1e-4 so
    its finite differences stay smooth through zero). Uses [r]x^2 = r r^T - t^2 I: no 3 x 3 products."""
    r = np.asarray(r, dtype=np.float64)
    t2 = np.einsum("ij,ij->i", r, r)
    t = np.sqrt(t2)
    small = t < series_below
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(ts) / ts)
    c = np.where(small, 0.5 - t2 / 24.0, 2.0 * np.sin(0.5 * ts) ** 2 / np.where(small, 1.0, t2))
    R = c[:, None, None] * (r[:, :, None] * r[:, None, :])
    diag = 1.0 - c * t2
    ar = a[:, None] * r
    for i in range(3):
        R[:, i, i] += diag
    R[:, 0, 1] -= ar[:, 2]
    R[:, 1, 0] += ar[:, 2]
    R[:, 0, 2] += ar[:, 1]
    R[:, 2, 0] -= ar[:, 1]
    R[:, 1, 2] -= ar[:, 0]
    R[:, 2, 1] += ar[:, 0]
    return R


def rotvec_to_matrix(r) -> np.ndarray:
    """One axis-angle (3,) -> its (3, 3) rotation: I + sin t K + (1 - cos t) K^2 about the unit axis K.

    Agrees with :func:`rodrigues` to ~1e-15 but not to the bit, and fits see the last bit, so the synthetic poses
    and the escape's restarts keep this form, the body model and the IK :func:`rodrigues` (docs/DECISIONS.md)."""
    r = np.asarray(r, dtype=np.float64)
    t = float(np.linalg.norm(r))
    if t < 1e-12:
        return np.eye(3)
    k = r / t
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(t) * K + (1.0 - np.cos(t)) * (K @ K)


def matrix_to_rotvec(R) -> np.ndarray:
    """(3, 3) or (N, 3, 3) rotations -> (3,) or (N, 3) axis-angle, radians (angle in [0, pi])."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()


def rotation_between(a, b) -> np.ndarray:
    """Axis-angle (3,) of the smallest rotation taking direction ``a`` onto ``b`` (both (3,), any length);
    opposite directions: half a turn about an axis perpendicular to ``a``."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.zeros(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return np.pi * perp / np.linalg.norm(perp)
    return axis / s * np.arctan2(s, c)


def align(a, b) -> np.ndarray:
    """(3, 3) matrix of :func:`rotation_between` ``a`` and ``b``."""
    return rotvec_to_matrix(rotation_between(a, b))


def rot_x(deg: float) -> np.ndarray:
    """Rotation about x by ``deg`` degrees (positive tips +z towards -y: a forward lean of the trunk)."""
    return rotvec_to_matrix([np.radians(deg), 0.0, 0.0])


def rot_z(rad: float) -> np.ndarray:
    """Rotation about z by ``rad`` radians (a turn to the body's left)."""
    return rotvec_to_matrix([0.0, 0.0, rad])
