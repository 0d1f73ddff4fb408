"""Qualisys ``.qca.txt`` calibration exports, read as Pose2Sim's ``calib_qca_fun`` reads them.

Per ``<camera>`` whose ``model`` contains video, hybrid or none (marker-only cameras are skipped):

- name: ``serial``; image size: ``fov_video`` (right - left + 1) x (bottom - top + 1);
- intrinsics in sub-pixel units (64 per pixel): fx = focalLengthU / 64, cx = centerPointU / 64 - fov left,
  fy, cy likewise with V and top; distortion k1 k2 p1 p2 = radialDistortion1, radialDistortion2,
  tangentalDistortion1, tangentalDistortion2, each / 64 (radialDistortion3 is not read, as in Pose2Sim);
- ``transform``: the camera's position x y z in millimetres and its orientation r11..r33 in Qualisys axes.
  With M the matrix of rows (r11 r12 r13), (r21 r22 r23), (r31 r32 r33) and c the position, world to
  camera is R = Rx(pi) M, t = -Rx(pi) M c (Pose2Sim: the transpose of the column-read matrix, world to camera
  perspective, then the camera turned by pi about its own x axis: Qualisys' camera axes to OpenCV's).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ...errors import CalibrationError
from .common import make_camera, unique_names

SUBPIXEL = 64.0
VIDEO_MODELS = ("video", "hybrid", "none")
FLIP_X = np.diag([1.0, -1.0, -1.0])  # rotation by pi about the camera's x axis


def _float(where: str, el, key: str) -> float:
    v = el.get(key)
    if v is None:
        raise CalibrationError(f"{where}: <{el.tag}> has no {key}= attribute")
    try:
        x = float(v)
    except ValueError:
        raise CalibrationError(f"{where}: <{el.tag} {key}={v!r}> is not a number") from None
    if not np.isfinite(x):
        raise CalibrationError(f"{where}: <{el.tag} {key}> is not finite")
    return x


def _child(where: str, cam, tag: str):
    el = cam.find(tag)
    if el is None:
        raise CalibrationError(f"{where}: no <{tag}> element (a Qualisys camera needs fov_video, intrinsic, transform)")
    return el


def read_qca(p: Path) -> list:
    """Cameras of a Qualisys export, translations in millimetres (the caller converts)."""


    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as exc:
        raise CalibrationError(f"{p}: not a readable Qualisys .qca.txt (XML: {exc})") from None
    except OSError as exc:
        raise CalibrationError(f"{p}: cannot read calibration: {exc}") from None
    all_cams = root.findall("cameras/camera")
    if not all_cams:
        raise CalibrationError(f"{p}: no <cameras><camera> elements (not a Qualisys calibration export)")
    cams = []
    for i, cam in enumerate(all_cams):
        model = cam.get("model", "").lower()
        if not any(m in model for m in VIDEO_MODELS):
            continue
        name = cam.get("serial") or f"#{i + 1}"
        where = f"{p.name}: camera '{name}'"
        fov = _child(where, cam, "fov_video")
        intr = _child(where, cam, "intrinsic")
        tr = _child(where, cam, "transform")
        left, top = _float(where, fov, "left"), _float(where, fov, "top")
        w = _float(where, fov, "right") - left + 1
        h = _float(where, fov, "bottom") - top + 1
        if not (w.is_integer() and h.is_integer()):
            raise CalibrationError(f"{where}: fov_video must be whole pixels but gives {w:g} x {h:g}")
        fu, fv = _float(where, intr, "focalLengthU") / SUBPIXEL, _float(where, intr, "focalLengthV") / SUBPIXEL
        cu = _float(where, intr, "centerPointU") / SUBPIXEL - left
        cv = _float(where, intr, "centerPointV") / SUBPIXEL - top
        K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
        dist = np.array([_float(where, intr, k) / SUBPIXEL for k in
                         ("radialDistortion1", "radialDistortion2", "tangentalDistortion1", "tangentalDistortion2")]
                        + [0.0])
        M = np.array([[_float(where, tr, f"r{i}{j}") for j in (1, 2, 3)] for i in (1, 2, 3)])
        c = np.array([_float(where, tr, k) for k in ("x", "y", "z")])
        R = FLIP_X @ M
        t = -R @ c
        cams.append(make_camera(p.name, name, int(w), int(h), K, R, t, dist))
    if not cams:
        raise CalibrationError(f"{p}: no video camera (model video, hybrid or none): marker cameras give no images")

    unique_names(p.name, [c.name for c in cams])
    return cams
