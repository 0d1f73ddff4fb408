"""CMU Panoptic Studio ``calibration_<sequence>.json``: ``{"cameras": [{"name": "00_03", "type": "hd",
"resolution": [1920, 1080], "panel": 0, "node": 3, "K": 3x3, "distCoef": [k1, k2, p1, p2, k3], "R": 3x3,
"t": [[x], [y], [z]]}, ...]}``, world to camera, OpenCV convention, translations in centimetres.

A Panoptic calibration lists every camera of the dome (480 VGA, 31 HD, 10 Kinect): a capture uses those it
has images, videos or masks of.
"""

from __future__ import annotations

import re
from pathlib import Path

from ...errors import CalibrationError
from ...fileio import write_json
from . import common
from .common import make_camera


def read_panoptic(p: Path, doc) -> list:
    """Cameras of a Panoptic calibration, translations as written (centimetres)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("cameras"), list) or not doc["cameras"]:
        raise CalibrationError(f'{p}: expected {{"cameras": [{{"name", "resolution", "K", "distCoef", "R", "t"}}, '
                               f'...]}} (CMU Panoptic calibration)')
    cams = []
    for i, d in enumerate(doc["cameras"]):
        if not isinstance(d, dict):
            raise CalibrationError(f"{p.name}: camera #{i + 1} must be an object (CMU Panoptic calibration)")
        name = str(d.get("name", f"#{i + 1}"))
        where = f"{p.name}: camera '{name}'"
        missing = [k for k in ("resolution", "K", "R", "t") if k not in d]
        if missing:
            raise CalibrationError(f"{where}: missing {', '.join(missing)} "
                                   f"(each camera needs resolution, K, distCoef, R, t)")
        w, h = common.size(where, "resolution", d["resolution"])
        K = common.array(where, "K", d["K"], (3, 3))
        dist = common.distortion(where, "distCoef", d.get("distCoef"))
        R = common.array(where, "R", d["R"], (3, 3))
        t = common.array(where, "t", d["t"], (3,))
        cams.append(make_camera(p.name, name, w, h, K, R, t, dist))
    common.unique_names(p.name, [c.name for c in cams])
    return cams


def write_panoptic(path, cameras, units: str = "cm") -> list:

    scale = 1.0 / common.UNIT_SCALE[units]
    out = []
    for i, c in enumerate(sorted(cameras, key=lambda c: c.name)):
        m = re.fullmatch(r"(\d+)_(\d+)", c.name)
        panel, node = (int(m.group(1)), int(m.group(2))) if m else (0, i)
        out.append({
            "name": c.name, "type": "hd", "resolution": [int(c.width), int(c.height)], "panel": panel, "node": node,
            "K": [[float(x) for x in row] for row in c.K], "distCoef": [float(x) for x in c.dist],
            "R": [[float(x) for x in row] for row in c.R], "t": [[float(x) * scale] for x in c.t],
        })
    write_json(path, {"calibDataSource": "warpfit", "cameras": out}, indent=1)
    return [Path(path)]
