"""The world's up axis and floor of a calibration whose frame is the lab's (z-up, y-up or arbitrary).

Up, in order of precedence (FORMATS.md "Up axis and floor"):

1. ``--up +z|-z|+y|-y|+x|-x`` (``Capture.open(up=...)``);
2. an ``"up"`` in cameras.json;
3. found from the cameras: each camera's image 'up' direction (minus its y axis, in world coordinates; cameras
   are mounted roughly upright) averaged, and, with three or more cameras spread around the subject, the normal
   of the plane through their centres (cameras on a ring at similar heights), signed by the image-up vote.
   An estimate within ``SNAP_DEG`` of a world axis is taken as that axis (labs' frames are axis-aligned; the
   estimate is a few degrees off from cameras at different heights and pitches); otherwise the estimate itself;
4. +z when the cameras say nothing (one camera, or image axes in every direction).

Floor: the person stands on it, so it is at the hull's lowest points (:func:`floor_from_hull`).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

AXES = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
        "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0)}
SNAP_DEG = 20.0  # an estimate this close to a world axis is that axis
AGREE_DEG = 30.0  # the image-up vote and the centres' plane normal are combined when this close
MIN_VOTE = 0.6  # |mean image-up| below this: the cameras' image axes do not agree on an up (half rolled)


def parse_up(value) -> np.ndarray | None:
    """``--up`` as given: None, an axis name (``+z``, ``z``, ``-y``...) or 3 numbers -> unit (3,) float64."""
    if value is None:
        return None
    if isinstance(value, str):
        key = value.strip().lower()
        key = key if key[:1] in "+-" else "+" + key
        if key in AXES:
            return np.array(AXES[key])
        raise InputError(f"argument '--up' expects +z, -z, +y, -y, +x or -x but got {value!r}")
    try:
        v = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise InputError(f"argument 'up' expects an axis such as '+z' or 3 numbers but got {value!r}") from None
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n == 0.0:
        raise InputError(f"argument 'up' must be 3 finite numbers, not all zero, but got {v.tolist()}")
    return v / n


def axis_name(up) -> str | None:
    """'+z' etc. when ``up`` is (numerically) a world axis, else None."""
    up = np.asarray(up, dtype=np.float64)
    for name, a in AXES.items():
        if np.dot(up, a) > 1.0 - 1e-9:
            return name
    return None


def describe(up) -> str:
    """``+z`` for an axis, else the vector with 3 decimals."""
    return axis_name(up) or "(" + ", ".join(f"{x:.3f}" for x in np.asarray(up, np.float64)) + ")"


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))))


def up_from_cameras(cameras):
    """World up found from the cameras' orientations and centres: ``(up (3,), how)`` where ``how`` says what it
    was found from in a few words, or ``(None, why)`` when the cameras say nothing clear."""
    if not cameras:
        return None, "no cameras"
    R = np.stack([np.asarray(c.R, np.float64) for c in cameras])
    image_up = -R[:, 1, :]  # the image's up direction (-y of the camera), world coordinates
    vote = image_up.mean(axis=0)
    strength = float(np.linalg.norm(vote))
    centres = np.stack([np.asarray(c.center, np.float64) for c in cameras])
    normal = None
    if len(cameras) >= 3:
        x = centres - centres.mean(axis=0)
        _, s, vt = np.linalg.svd(x, full_matrices=False)
        spread = np.r_[s, np.zeros(3 - len(s))]
        # spread around the subject in two directions (not a line), thin in the third: a ring of cameras
        if spread[0] > 1e-6 and spread[1] > 0.3 * spread[0] and spread[2] < 0.35 * spread[1]:
            normal = vt[2] if len(vt) == 3 else np.cross(vt[0], vt[1])
            normal = normal / np.linalg.norm(normal)
    n_cams = f"{len(cameras)} camera{'s' if len(cameras) != 1 else ''}"
    if strength >= MIN_VOTE:
        img = vote / strength
        if normal is not None:
            normal = normal if np.dot(normal, img) >= 0 else -normal
            if _angle(normal, img) <= AGREE_DEG:
                est = img + normal
                return est / np.linalg.norm(est), f"the image-up of {n_cams} and the plane of their centres"
        return img, f"the image-up of {n_cams}"
    if normal is not None:
        # cameras rolled in every direction: the plane of their centres, signed so that they look down at
        # the subject (as mounted cameras do) rather than up
        look = np.stack([np.asarray(c.R, np.float64)[2] for c in cameras]).mean(axis=0)
        if abs(float(np.dot(look, normal))) > 0.05:
            normal = normal if np.dot(look, normal) < 0 else -normal
            return normal, f"the plane of the centres of {n_cams} (looking down)"
    return None, f"the image axes of {n_cams} do not agree on an up"


def snap(up, limit_deg: float = SNAP_DEG):
    """``(axis vector, name, angle)`` of the world axis nearest ``up`` when within ``limit_deg``, else
    ``(up, None, angle to the nearest axis)``."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    name = max(AXES, key=lambda k: float(np.dot(up, AXES[k])))
    angle = _angle(up, AXES[name])
    if angle <= limit_deg:
        return np.array(AXES[name]), name, angle
    return up, None, angle


def find_up(cameras, *, given=None, calibration_up=None, calibration_name: str = "the calibration"):
    """The up to fit in and a sentence saying where it came from: ``(up (3,) unit float64, up_source)``.

    given: ``--up`` (see :func:`parse_up`); calibration_up: an up stored in the calibration file (cameras.json)."""
    if given is not None:
        up = parse_up(given)
        return up, f"{describe(up)} from --up"
    if calibration_up is not None:
        up = parse_up(calibration_up)
        return up, f"{describe(up)} from {calibration_name}"
    est, how = up_from_cameras(cameras)
    if est is None:
        return np.array(AXES["+z"]), f"+z by default ({how}; pass --up to say it)"
    up, name, angle = snap(est)
    if name is not None:
        return up, f"{name} found from {how} ({angle:.1f} deg from {name}; --up overrides)"
    return up, (f"{describe(up)} found from {how}: no world axis within {SNAP_DEG:g} deg (nearest "
                f"{angle:.1f} deg away; --up overrides)")


def heights(points, up) -> np.ndarray:
    """Heights (m) of (N, 3) world points along ``up``."""
    up = np.asarray(up, np.float64)
    return np.asarray(points, np.float64).reshape(-1, 3) @ (up / np.linalg.norm(up))


def floor_from_hull(vertices, up, *, quantile: float = 0.005) -> float:
    """Height (m, along ``up``) of the floor under a person's visual hull: its lowest points (a low quantile,
    so a stray vertex does not move it). Cameras looking down see under no foot, so the true floor is at most
    a few cm above this."""
    h = heights(vertices, up)
    if not len(h):
        raise InputError("the visual hull is empty: no floor to find under it")
    return float(np.quantile(h, quantile))
