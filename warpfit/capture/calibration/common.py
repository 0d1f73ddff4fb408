"""Shared parsing helpers of the calibration readers: numbers, sizes, distortion, units, one-line errors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from ...errors import CalibrationError, InputError
from ..cameras import Camera

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}  # metres per unit
RING_RADIUS_LIMIT_M = 50.0  # camera centres further than this from their centroid: almost surely millimetres
RING_RADIUS_MIN_MM = 0.05  # with "units": "mm", a ring smaller than 5 cm means the file was in metres


def array(where: str, key: str, value, shape) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` ((3,) also takes a 3x1 column), else CalibrationError."""
    if value is None:
        raise CalibrationError(f"{where}: {key} is missing")
    check_numbers(where, key, value)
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
    check_numbers(where, key, value)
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
    check_numbers(where, key, value)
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
    return "mm" if ring_radius(cameras) > RING_RADIUS_LIMIT_M else "m"


def unique_names(where: str, names) -> None:
    seen = set()
    for n in names:
        if n in seen:
            raise CalibrationError(f"{where}: camera '{n}' appears twice")
        seen.add(n)


SAME_CENTRE_M = 1e-3  # two cameras whose centres are closer than this are one extrinsic given twice


def check_distinct_centres(where, cameras) -> None:
    """Two cameras at one centre (identical extrinsics, a copied R and t) see no depth between them: a
    CalibrationError naming both."""
    cams = list(cameras)
    if len(cams) < 2:
        return
    centres = np.stack([np.asarray(c.center, np.float64) for c in cams])
    dist = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    dist[np.tril_indices(len(cams))] = np.inf
    i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
    if dist[i, j] >= SAME_CENTRE_M:
        return
    a, b = cams[i], cams[j]
    same = np.allclose(a.R, b.R, atol=1e-9) and np.allclose(np.ravel(a.t), np.ravel(b.t), atol=1e-9)
    what = "identical extrinsics (R and t)" if same else f"the same centre ({dist[i, j] * 1000:.2g} mm apart)"
    raise CalibrationError(f"{where}: cameras '{a.name}' and '{b.name}' have {what}: a copied extrinsic? Each "
                           f"camera needs its own R and t: fix the calibration (or leave one out with --cameras)")


def make_camera(where: str, name, width, height, K, R, t, dist) -> Camera:
    """Build a Camera, prefixing its validation messages with the file."""
    try:
        return Camera(name, width, height, K, R, t, np.zeros(5) if dist is None else dist)
    except CalibrationError as exc:
        raise CalibrationError(f"{where}: {exc}") from None


def check_units(p, cams, units: str, option=False) -> None:
    """Catch millimetres read as metres (and the reverse) from the size of the camera ring (in metres).

    option: where the unit came from, for the hint: False (a cameras.json "units" field), True (``--units``,
    the format's default or detection) or "fixed" (the format defines it: the file itself is wrong).
    """
    radius = ring_radius(cams)
    if radius > RING_RADIUS_LIMIT_M:
        fix = ("check the file's translations" if option == "fixed" else
               "pass --units mm (or the unit the file is in)" if option else
               'set "units": "mm" in cameras.json, or convert T to metres')
        raise CalibrationError(
            f"{p.name}: cameras are ~{radius / 1000:.3g} km from their centre: is 'units' really '{units}'? "
            f"(translations look like millimetres: {fix})"
        )
    if units != "m" and len(cams) > 1 and radius < RING_RADIUS_MIN_MM:
        fix = ("check the file's translations" if option == "fixed" else "pass --units m" if option else
               'set "units": "m"')
        raise CalibrationError(
            f"{p.name}: with \"units\": \"{units}\" the cameras are only {radius * 1000:.3g} mm from their "
            f"centre: the translations look like metres already ({fix})"
        )


def size_from_capture(folder):
    """A hook for :func:`warpfit.capture.calibration.load_cameras`: the size of the first mask (else image, else video) of a camera, or None."""
    def size(name):

        for sub in ("masks", "images"):
            d = Path(folder) / sub / name
            if d.is_dir():
                files = sorted(f for f in d.iterdir() if f.suffix.lower() in (".png", ".jpg", ".jpeg"))
                if files:
                    from ..media import image_size

                    try:  # from the header: a huge or special file is refused before it is decoded
                        return image_size(files[0])
                    except InputError:
                        return None
        for ext in (".mp4", ".avi", ".mov"):
            video = Path(folder) / "videos" / f"{name}{ext}"
            if video.is_file():
                from ..frames import VideoReader

                try:
                    return VideoReader(video).size
                except InputError:
                    return None
        return None

    return size


MAX_CALIBRATION_BYTES = 64 * 2**20  # a calibration file larger than this is refused before it is read


def _unique_keys(pairs):
    """json's object_pairs_hook: a key given twice is an error (json keeps the last silently)."""
    doc = {}
    for k, v in pairs:
        if k in doc:
            raise _DuplicateKey(k)
        doc[k] = v
    return doc


class _DuplicateKey(ValueError):
    pass


def read_json(p: Path):
    """A calibration file's JSON document, or a one-line CalibrationError naming the file and where it breaks
    (a regular file within MAX_CALIBRATION_BYTES, UTF-8, not nested past Python's recursion limit, no key twice)."""
    from ..media import check_regular_file

    try:
        check_regular_file(p, "calibration", MAX_CALIBRATION_BYTES)
    except InputError as exc:
        raise CalibrationError(str(exc)) from None
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"{p}: not UTF-8 text (byte {exc.start}): save the calibration as UTF-8") from None
    except OSError as exc:
        raise CalibrationError(f"{p}: cannot read calibration: {exc.strerror or exc}") from None
    try:
        doc = json.loads(text, object_pairs_hook=_unique_keys)
    except _DuplicateKey as exc:
        raise CalibrationError(f"{p}: key {exc.args[0]!r} appears twice in one object (JSON keeps only the "
                               f"last): remove one") from None
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{p}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except RecursionError:
        raise CalibrationError(f"{p}: JSON nested too deeply: not a calibration, check the file") from None
    return doc


def check_numbers(where: str, key: str, value) -> None:
    """Calibration numbers must be numbers: strings (``"1000"``), booleans and nulls inside an array are refused
    (NumPy would convert ``"1000"`` silently)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "fiu":
            return
        value = value.tolist()
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, (list, tuple)):
            stack.extend(v)
        elif isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise CalibrationError(f"{where}: {key} must be numbers but has {v!r} ({type(v).__name__})"[:300])
