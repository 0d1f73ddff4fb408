"""warpfit's own calibration file, cameras.json (FORMATS.md): reading and writing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...errors import CalibrationError
from ...fileio import atomic_write
from ...validate import check_camera_name
from .common import UNIT_SCALE, check_numbers, make_camera, read_json


def read_cameras_json(p, image_size, units_option=None):
    """cameras.json -> (cameras in metres, up, units). units_option: the unit when the file has no "units"."""
    fname = p.name
    doc = read_json(p)
    if not isinstance(doc, dict) or not isinstance(doc.get("cameras"), dict):
        raise CalibrationError(f'{fname}: expected an object with "cameras": {{"<name>": {{...}}}} (see FORMATS.md)')
    units = doc.get("units")
    if units is not None and units not in ("m", "mm"):
        raise CalibrationError(f'{fname}: "units" must be "m" or "mm" but got {units!r}')
    if units is not None and units_option is not None and units != units_option:
        raise CalibrationError(f'{fname}: "units" is "{units}" but --units {units_option} was given: drop one')
    units = units or units_option or "m"
    up = doc.get("up")
    if up is not None:
        try:
            up = np.asarray(up, dtype=np.float64)
        except (TypeError, ValueError):
            raise CalibrationError(f'{fname}: "up" must be 3 numbers but got {up!r}') from None
        if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) < 1e-9:
            raise CalibrationError(f'{fname}: "up" must be 3 finite numbers, not all zero, but got {up.tolist()}')
        up = up / np.linalg.norm(up)
    if not doc["cameras"]:
        raise CalibrationError(f"{fname}: no cameras in \"cameras\"")
    cams = []
    for name, c in doc["cameras"].items():
        check_camera_name(name, where=fname)
        where = f"{fname}: camera '{name}'"
        if not isinstance(c, dict):
            raise CalibrationError(f"{where}: expected an object with K, R, t but got {type(c).__name__}")
        missing = [k for k in ("K", "R", "t") if c.get(k) is None]  # absent or null: only dist may be null
        if missing:
            raise CalibrationError(f"{where}: missing {', '.join(missing)} (each camera needs K, R, t; see FORMATS.md)")
        arrays = {}
        for key, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,)), ("dist", None)):
            if key not in c or c[key] is None:
                continue
            check_numbers(where, key, c[key])
            try:
                a = np.asarray(c[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise CalibrationError(f"{where}: {key} must be numbers but got {c[key]!r}") from None
            if key == "dist":
                a = a.ravel()
                if a.size not in (4, 5, 8, 12, 14):
                    raise CalibrationError(f"{where}: dist must be [k1, k2, p1, p2, k3] but has {a.size} values")
                if a.size > 5 and np.any(a[5:] != 0):
                    raise CalibrationError(f"{where}: only the 5-parameter distortion (k1 k2 p1 p2 k3) is supported")
                a = np.concatenate([a, np.zeros(1)])[:5] if a.size == 4 else a[:5]
            elif a.shape != shape:
                a = a.ravel() if key == "t" and a.size == 3 else a
                if a.shape != shape:
                    raise CalibrationError(f"{where}: {key} must have shape {shape} but got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise CalibrationError(f"{where}: {key} has NaN or infinite values")
            arrays[key] = a
        t = arrays["t"] * UNIT_SCALE[units]
        w, h = c.get("width"), c.get("height")
        if w is None or h is None:
            size = image_size(name) if image_size else None
            if size is None:
                raise CalibrationError(f"{where}: missing width/height (and no mask to take the size from)")
            w, h = size
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer() for v in (w, h)):
            raise CalibrationError(f"{where}: width and height must be integers but got {w!r} x {h!r}")
        cams.append(make_camera(fname, name, int(w), int(h), arrays["K"], arrays["R"], t, arrays.get("dist")))
    return cams, up, units


def cameras_to_json(cameras, up=None) -> dict:
    """The ``cameras.json`` document (FORMATS.md) for ``cameras``, metres."""
    doc = {"units": "m"}
    if up is not None:
        doc["up"] = [float(x) for x in np.asarray(up, dtype=np.float64).ravel()]
    doc["cameras"] = {
        c.name: {
            "width": c.width,
            "height": c.height,
            "K": c.K.tolist(),
            "dist": c.dist.tolist(),
            "R": c.R.tolist(),
            "t": c.t.tolist(),
        }
        for c in sorted(cameras, key=lambda c: c.name)
    }
    return doc


def save_cameras_json(path, cameras, up=None) -> None:
    """Write ``cameras`` (sequence of :class:`Camera`) to ``path`` as cameras.json (metres), atomically.

    ``path`` may be a folder (``cameras.json`` is written inside it). Full float64 precision.
    """


    path = Path(path)
    if path.is_dir():
        path = path / "cameras.json"
    with atomic_write(path, "w") as fh:
        fh.write(json.dumps(cameras_to_json(cameras, up), indent=1) + "\n")


