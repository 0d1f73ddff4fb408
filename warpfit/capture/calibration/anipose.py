"""Anipose-style camera dictionaries: the TOML of Anipose, FreeMoCap and Pose2Sim (``calibration.toml``,
``Calib*.toml``) and the JSON list of AIST++ (``setting<N>.json``).

Each camera is ``name``, ``size`` [width, height], ``matrix`` 3x3, ``distortions`` (k1 k2 p1 p2 [k3]),
``rotation`` (Rodrigues vector, world to camera) and ``translation`` (world to camera), OpenCV convention.
The TOML carries no unit (Pose2Sim writes metres, Anipose and FreeMoCap the board's unit, usually mm);
AIST++ is in centimetres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import CalibrationError
from ...fileio import atomic_write, write_json
from . import common
from .common import make_camera

# Tables of a Pose2Sim / Anipose TOML that are not cameras
NON_CAMERA_TABLES = ("metadata", "capture_volume", "charuco", "checkerboard")


def camera_from_dict(where: str, key: str, d: dict):
    """One anipose camera dictionary -> Camera, translation in the file's unit."""
    here = f"{where}: camera '{key}'"
    if d.get("fisheye", False):
        raise CalibrationError(f"{here}: fisheye = true: the fisheye lens model is not supported "
                               f"(calibrate with the pinhole model, k1 k2 p1 p2 k3)")
    missing = [k for k in ("size", "matrix", "rotation", "translation") if k not in d]
    if missing:
        raise CalibrationError(f"{here}: missing {', '.join(missing)} "
                               f"(each camera needs size, matrix, rotation, translation)")
    name = d.get("name", key)
    if not isinstance(name, str):
        name = str(name)
    w, h = common.size(here, "size", d["size"])
    K = common.array(here, "matrix", d["matrix"], (3, 3))
    dist = common.distortion(here, "distortions", d.get("distortions"))
    R = common.rotation(here, "rotation", d["rotation"])
    t = common.array(here, "translation", d["translation"], (3,))
    return make_camera(where, name, w, h, K, R, t, dist)


def camera_to_dict(c, scale: float = 1.0) -> dict:
    """Camera -> anipose dictionary; ``scale`` multiplies the translation (metres -> the file's unit)."""
    dist = [float(x) for x in c.dist]
    if dist[4] == 0.0:
        dist = dist[:4]  # Pose2Sim's layout: k1 k2 p1 p2
    return {
        "name": c.name,
        "size": [int(c.width), int(c.height)],
        "matrix": [[float(x) for x in row] for row in c.K],
        "distortions": dist,
        "rotation": [float(x) for x in common.rodrigues(c.R)],
        "translation": [float(x) * scale for x in c.t],
    }


# --- TOML ------------------------------------------------------------------------------------------

def _load_toml(p: Path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{p}: invalid TOML ({' '.join(str(exc).split())})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read calibration: {exc}") from None


def read_toml(p: Path) -> list:
    """Cameras of an anipose-style TOML, translations as written (the caller decides the unit)."""
    doc = _load_toml(p)
    cams = []
    for key, table in doc.items():
        if key in NON_CAMERA_TABLES or not isinstance(table, dict):
            continue
        if "matrix" not in table and not any(k in table for k in ("size", "rotation", "translation")):
            continue  # some other table (settings), not a camera
        cams.append(camera_from_dict(p.name, key, table))
    if not cams:
        raise CalibrationError(f"{p}: no camera tables (expected [cam] tables with size, matrix, distortions, "
                               f"rotation, translation: Anipose / Pose2Sim calibration)")
    common.unique_names(p.name, [c.name for c in cams])
    return cams


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[ " + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))


def toml_text(cameras, units: str = "m") -> str:
    """The TOML document of ``cameras`` (Pose2Sim / Anipose layout), translations in ``units``."""
    scale = 1.0 / common.UNIT_SCALE[units]
    out = []
    for c in sorted(cameras, key=lambda c: c.name):
        d = camera_to_dict(c, scale)
        out.append(f"[{c.name}]\n")
        for key in ("name", "size", "matrix", "distortions", "rotation", "translation"):
            out.append(f"{key} = {_toml_value(d[key])}\n")
        out.append("fisheye = false\n\n")
    out.append("[metadata]\nadjusted = false\nerror = 0.0\n")
    return "".join(out)


def write_toml(path, cameras, units: str = "m") -> list:

    with atomic_write(path, "w") as fh:
        fh.write(toml_text(cameras, units))
    return [Path(path)]


# --- AIST++ JSON -----------------------------------------------------------------------------------

def read_aist(p: Path, doc) -> list:
    """Cameras of an AIST++ camera file (a JSON list of anipose dictionaries), translations as written."""
    if not isinstance(doc, list) or not doc:
        raise CalibrationError(f"{p}: an AIST++ camera file is a non-empty JSON list of cameras")
    cams = []
    for i, d in enumerate(doc):
        if not isinstance(d, dict):
            raise CalibrationError(f"{p.name}: camera #{i + 1} must be an object with name, size, matrix, "
                                   f"distortions, rotation, translation (AIST++)")
        cams.append(camera_from_dict(p.name, str(d.get("name", f"#{i + 1}")), d))
    common.unique_names(p.name, [c.name for c in cams])
    return cams


def write_aist(path, cameras, units: str = "cm") -> list:

    scale = 1.0 / common.UNIT_SCALE[units]
    write_json(path, [camera_to_dict(c, scale) for c in sorted(cameras, key=lambda c: c.name)], indent=1)
    return [Path(path)]
