"""Shared parsing helpers of the calibration readers: numbers, sizes, distortion, units, one-line errors."""

from __future__ import annotations

import dataclasses

import numpy as np

from ...errors import CalibrationError

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}  # metres per unit


def array(where: str, key: str, value, shape) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` ((3,) also takes a 3x1 column), else CalibrationError."""
    if value is None:
        raise CalibrationError(f"{where}: {key} is missing")
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: {key} must be numbers but got {value!r}"[:300]) from None
    if a.shape != tuple(shape):
        if len(shape) == 1 and a.size == shape[0] and a.ndim == 2 and 1 in a.shape:
            a = a.ravel()
        else:
            raise CalibrationError(f"{where}: {key} must have shape {tuple(shape)} but got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{where}: {key} has NaN or infinite values")
    return a


def distortion(where: str, key: str, value) -> np.ndarray:
    """OpenCV distortion (k1 k2 p1 p2 [k3 ...]) -> (5,); None -> zeros; terms past k3 must be zero."""
    if value is None:
        return np.zeros(5)
    try:
        a = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: {key} must be numbers but got {value!r}"[:300]) from None
    if a.size == 0:
        return np.zeros(5)
    if a.size not in (4, 5, 8, 12, 14):
        raise CalibrationError(f"{where}: {key} must be [k1, k2, p1, p2(, k3)] but has {a.size} values")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{where}: {key} has NaN or infinite values")
    if a.size > 5 and np.any(a[5:] != 0):
        raise CalibrationError(f"{where}: {key}: only the 5-parameter distortion (k1 k2 p1 p2 k3) is supported")
    return np.concatenate([a, [0.0]]) if a.size == 4 else a[:5]


def size(where: str, key: str, value) -> tuple[int, int]:
    """``[width, height]`` in pixels (whole numbers, floats such as 1088.0 accepted) -> (w, h)."""
    try:
        w, h = (float(v) for v in value)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: {key} must be [width, height] but got {value!r}"[:300]) from None
    if not (np.isfinite(w) and np.isfinite(h) and w.is_integer() and h.is_integer()):
        raise CalibrationError(f"{where}: {key} must be whole pixels but got {value!r}")
    return int(w), int(h)


def rotation(where: str, key: str, value) -> np.ndarray:
    """A Rodrigues vector (3 values) or a 3x3 matrix -> (3, 3)."""
    import cv2

    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: {key} must be numbers but got {value!r}"[:300]) from None
    if a.size == 9:
        return array(where, key, a.reshape(3, 3), (3, 3))
    a = array(where, key, a, (3,))
    return cv2.Rodrigues(a.reshape(3, 1))[0]


def rodrigues(R) -> np.ndarray:
    """(3, 3) rotation -> (3,) Rodrigues vector."""
    import cv2

    return cv2.Rodrigues(np.ascontiguousarray(R, dtype=np.float64))[0].ravel()


def check_units_option(units, where: str = "argument '--units'"):
    if units is not None and units not in UNIT_SCALE:
        raise CalibrationError(f"{where} must be m, cm or mm but got {units!r}")
    return units


def in_metres(cameras, units: str):
    """The cameras with their translations converted from ``units`` to metres."""
    s = UNIT_SCALE[units]
    if s == 1.0:
        return list(cameras)
    return [dataclasses.replace(c, t=np.asarray(c.t) * s) for c in cameras]


def ring_radius(cameras) -> float:
    """Largest distance of a camera centre from the centroid (from the origin for one camera)."""
    centres = np.stack([c.center for c in cameras])
    ref = centres.mean(axis=0) if len(cameras) > 1 else np.zeros(3)
    return float(np.linalg.norm(centres - ref, axis=1).max())


def detect_units(cameras) -> str:
    """Metres or millimetres from the camera ring read in metres: a ring over 50 m is millimetres."""
    from ..cameras import RING_RADIUS_LIMIT_M

    return "mm" if ring_radius(cameras) > RING_RADIUS_LIMIT_M else "m"


def unique_names(where: str, names) -> None:
    seen = set()
    for n in names:
        if n in seen:
            raise CalibrationError(f"{where}: camera '{n}' appears twice")
        seen.add(n)
