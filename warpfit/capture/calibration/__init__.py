"""Camera calibrations in the formats labs use: finding them in a capture, reading, writing, units, and the
intrinsics of resized images. FORMATS.md is the contract.

Readers (all give :class:`~warpfit.capture.cameras.Camera` in metres, OpenCV convention):

=============  ==========================================  ================================  ==========
format         file                                        module                            units
=============  ==========================================  ================================  ==========
json           ``cameras.json``                            :mod:`.warpfit_json`             its "units"
easymocap      ``intri.yml`` + ``extri.yml``               :mod:`warpfit.capture.cameras`    m
qualisys       ``*.qca.txt``                               :mod:`.qualisys`                  mm
toml           ``calibration.toml``, ``Calib*.toml``       :mod:`.anipose`                   m or mm: detected
panoptic       ``calibration_*.json`` (CMU Panoptic)       :mod:`.panoptic`                  cm
aist           ``setting*.json`` (AIST++)                  :mod:`.anipose`                   cm
=============  ==========================================  ================================  ==========

Every format but qualisys has a writer (:func:`write_calibration`), so ``warpfit cameras --export`` converts.
"""

from __future__ import annotations

import dataclasses
import re
import warnings
from pathlib import Path

from ...errors import CalibrationError, InputError
from . import common, easymocap, warpfit_json
from .panoptic import write_panoptic

# Search order of a capture folder (FORMATS.md): warpfit's own files first, then a measuring system's own
# export, then the converted formats. Each is looked for in the folder, then in its calibration/ subfolder.
SEARCH = (
    ("json", "cameras.json", lambda n: n == "cameras.json"),
    ("easymocap", "intri.yml + extri.yml", lambda n: n == "intri.yml"),
    ("qualisys", "*.qca.txt", lambda n: n.endswith(".qca.txt")),
    ("toml", "calibration.toml or Calib*.toml", lambda n: n.endswith(".toml") and n.startswith("calib")),
    ("panoptic", "calibration_*.json", lambda n: n.startswith("calibration_") and n.endswith(".json")),
    ("aist", "setting*.json", lambda n: n.startswith("setting") and n.endswith(".json")),
)
SEARCH_DIRS = (".", "calibration")
FORMAT_NAMES = ("json", "easymocap", "toml", "aist", "panoptic")  # formats with a writer
DEFAULT_UNITS = {"json": "m", "easymocap": "m", "qualisys": "mm", "panoptic": "cm", "aist": "cm"}


def load_cameras(path, *, image_size=None, units=None):
    """Read a calibration: a capture folder (found by name, FORMATS.md) or a calibration file of any supported
    format (cameras.json, intri.yml + extri.yml, *.qca.txt, anipose TOML, CMU Panoptic, AIST++).

    path: a capture folder or a file. image_size: optional ``callable(name) -> (width, height) | None`` used
    when the file gives no size for a camera (EasyMocap files without ``H_``/``W_``). For a folder, the first
    mask (or image, or video frame) of that camera is read when no hook is given. units: ``"m"``, ``"cm"``,
    ``"mm"`` or None: the unit of the translations where the file does not say it (detected for TOML).

    Returns ``(cameras, meta)``: cameras sorted by name, translations in metres; ``meta`` = ``{"up": (3,)
    unit np.ndarray or None, "source": Path of the file read, "units": the file's unit, "format": its
    format, "partial": whether a capture may use a subset}``.
    Raises :class:`~warpfit.errors.CalibrationError` (one line, naming the file and the fix).
    """
    return read_calibration(path, image_size=image_size, units=units)



def searched() -> str:
    return ", ".join(label for _, label, _ in SEARCH)


def find_calibration(folder) -> Path:
    """The calibration file of a capture folder, by the :data:`SEARCH` order; CalibrationError if none.

    Several files of the first kind found are an error (which one is meant?); files of later kinds found
    beside the one used are named in a warning.
    """
    folder = Path(folder)
    found = []  # (rank, path)
    for d in SEARCH_DIRS:
        base = folder / d
        if not base.is_dir():
            continue
        names = sorted(f.name for f in base.iterdir() if f.is_file() and not f.name.startswith("."))
        for rank, (fmt, _, test) in enumerate(SEARCH):
            found += [(rank, base / n) for n in names if test(n.lower())]
    if not found:
        for d in SEARCH_DIRS:
            if (folder / d / "extri.yml").is_file():
                raise CalibrationError(f"{folder / d / 'extri.yml'}: extrinsics without intrinsics: "
                                       f"intri.yml is missing beside it")
        raise CalibrationError(f"{folder}: no calibration found: expected one of {searched()} in this folder or "
                               f"its calibration/ subfolder (or pass --calibration FILE)")
    best = min(r for r, _ in found)
    first = [p for r, p in found if r == best]
    if len(first) > 1:
        listed = ", ".join(str(p.relative_to(folder)) for p in first)
        raise CalibrationError(f"{folder}: several calibrations of one kind ({listed}): choose one with "
                               f"--calibration FILE")
    # warpfit synth writes cameras.json and intri.yml + extri.yml of one rig: no need to mention the pair
    skip = {"easymocap"} if SEARCH[best][0] == "json" else set()
    others = [str(p.relative_to(folder)) for r, p in found if r != best and SEARCH[r][0] not in skip]
    if others:
        warnings.warn(f"{folder}: calibration {first[0].relative_to(folder)} used; also found {', '.join(others)} "
                      f"(choose another with --calibration FILE)", stacklevel=3)
    return first[0]


def format_of(p: Path):
    """(format name, parsed JSON document or None) of a calibration file, from its name (and JSON content)."""
    name = p.name.lower()
    if name.endswith(".qca.txt"):
        return "qualisys", None
    if name.endswith(".toml"):
        return "toml", None
    if name.endswith((".yml", ".yaml")):
        return "easymocap", None
    if name.endswith(".json"):
        if name == "cameras.json":
            return "json", None
        doc = common.read_json(p)
        if isinstance(doc, dict) and isinstance(doc.get("cameras"), dict):
            return "json", None
        if isinstance(doc, dict) and isinstance(doc.get("cameras"), list):
            return "panoptic", doc
        if isinstance(doc, list):
            return "aist", doc
        raise CalibrationError(f'{p}: not a known calibration JSON (cameras.json {{"cameras": {{...}}}}, CMU Panoptic '
                               f'{{"cameras": [...]}} or an AIST++ list of cameras; see FORMATS.md)')
    raise InputError(f"{p}: unknown calibration format (expected cameras.json, intri.yml + extri.yml, *.qca.txt, "
                     f"*.toml, calibration_*.json or setting*.json; see FORMATS.md)")


def read_calibration(path, *, image_size=None, units=None):
    """Read one calibration file (any format of the table above) or find and read a capture folder's.

    image_size: optional ``callable(name) -> (width, height) | None`` for files without image sizes (EasyMocap
    without ``H_``/``W_``, cameras.json without width/height). units: ``"m"``, ``"cm"``, ``"mm"`` or None: the
    unit of the translations where the file does not say it (TOML: detected from the camera ring when None).

    Returns ``(cameras sorted by name, meta)``; meta = ``{"up": (3,) or None, "source": Path, "units": str,
    "format": str, "partial": bool}`` (partial: the file describes more cameras than a capture uses, as CMU
    Panoptic's, so cameras without images are left out instead of refused).
    """
    common.check_units_option(units)
    p = Path(path)
    if p.is_dir():
        folder = p
        p = find_calibration(p)
        if image_size is None:
            image_size = common.size_from_capture(folder)
    elif not p.exists():
        raise CalibrationError(f"{p}: calibration file does not exist")
    fmt, doc = format_of(p)
    up = None
    if fmt == "json":
        cams, up, used = warpfit_json.read_cameras_json(p, image_size, units)
        option = False
    elif fmt == "easymocap":
        if p.name.startswith("extri"):
            intri = p.with_name(p.name.replace("extri", "intri", 1))
            if not intri.is_file():
                raise CalibrationError(f"{p}: extrinsics without intrinsics: {intri.name} is missing beside it")
            p = intri
        used = units or "m"
        cams, option = common.in_metres(easymocap.read_easymocap(p, image_size), used), True
    elif fmt == "qualisys":
        from .qualisys import read_qca

        if units not in (None, "mm"):
            raise CalibrationError(f"{p.name}: a Qualisys export is in millimetres by definition: drop --units {units}")
        used, option = "mm", "fixed"
        cams = common.in_metres(read_qca(p), used)
    elif fmt == "toml":
        from .anipose import read_toml

        raw = read_toml(p)
        used = units or common.detect_units(raw)
        cams, option = common.in_metres(raw, used), True
    else:
        from .anipose import read_aist
        from .panoptic import read_panoptic

        raw = read_panoptic(p, doc) if fmt == "panoptic" else read_aist(p, doc)
        used = units or DEFAULT_UNITS[fmt]
        cams, option = common.in_metres(raw, used), True
    common.check_units(p, cams, used, option=option)
    cams = sorted(cams, key=lambda c: c.name)
    if fmt != "panoptic":  # a studio's file: only the cameras a capture uses are checked (Capture.open)
        common.check_distinct_centres(p, cams)
    return cams, {"up": up, "source": p, "units": used, "format": fmt, "partial": fmt == "panoptic"}


def export_format(path) -> str:
    """The format a file name asks for (FORMATS.md, ``warpfit cameras --export``)."""
    name = Path(path).name.lower()
    if name.endswith(".qca.txt"):
        raise InputError(f"{path}: warpfit does not write Qualisys files: export to calib.toml or cameras.json")
    if name.endswith(".toml"):
        return "toml"
    if name.endswith((".yml", ".yaml")):
        return "easymocap"
    if name.endswith(".json"):
        if name.startswith("calibration_"):
            return "panoptic"
        if name.startswith("setting"):
            return "aist"
        return "json"
    raise InputError(f"{path}: cannot tell the format from the name (use .json, intri.yml, .toml, "
                     f"calibration_*.json or setting*.json, or pass --format)")


def write_calibration(path, cameras, fmt=None, *, up=None) -> list:
    """Write ``cameras`` to ``path`` in ``fmt`` (default: from the name, :func:`export_format`), atomically.

    json: cameras.json (metres, ``up`` kept); easymocap: intri.yml + extri.yml in the folder of ``path``;
    toml: Pose2Sim / Anipose TOML in metres; aist: AIST++ list in cm; panoptic: CMU Panoptic in cm.
    Returns the paths written.
    """
    path = Path(path)
    fmt = fmt or export_format(path)
    if fmt not in FORMAT_NAMES:
        raise InputError(f"argument '--format' must be one of {', '.join(FORMAT_NAMES)} but got {fmt!r}")
    if fmt == "json":
        warpfit_json.save_cameras_json(path, cameras, up=up)
        return [path / "cameras.json" if path.is_dir() else path]
    if fmt == "easymocap":
        if path.suffix.lower() in (".yml", ".yaml") and not path.name.startswith(("intri", "extri")):
            raise InputError(f"{path}: an EasyMocap calibration is intri.yml + extri.yml: export to "
                             f"{path.with_name('intri.yml')}")
        return list(easymocap.save_easymocap(path.parent if path.suffix else path, cameras))
    if fmt == "toml":
        from .anipose import write_toml

        return write_toml(path, cameras)
    if fmt == "aist":
        from .anipose import write_aist

        return write_aist(path, cameras)

    return write_panoptic(path, cameras)


# --- images resized after calibration --------------------------------------------------------------

RESIZE_MODES = ("letterbox", "scale")


def adapt_to_size(camera, width: int, height: int, mode: str):
    """The camera for images resized from its calibrated size to ``width`` x ``height``.

    scale: each axis scaled on its own (sx = width / W, sy = height / H). letterbox: scaled uniformly by
    s = min(width / W, height / H) to fit, then centred with equal padding on both sides.
    Pixel centres at integer coordinates: a calibrated pixel u lands at s (u + 1/2) - 1/2 + offset.
    Distortion acts on normalised coordinates and is unchanged.
    """
    if mode not in RESIZE_MODES:
        raise InputError(f"argument '--resized' must be letterbox or scale but got {mode!r}")
    W, H = camera.width, camera.height
    if (width, height) == (W, H):
        return camera
    if mode == "scale":
        sx, sy, ox, oy = width / W, height / H, 0.0, 0.0
    else:
        sx = sy = min(width / W, height / H)
        ox, oy = (width - sx * W) / 2.0, (height - sy * H) / 2.0
    K = camera.K.copy()
    K[0, :2] *= sx
    K[1, 1] *= sy
    K[0, 2] = sx * (K[0, 2] + 0.5) - 0.5 + ox
    K[1, 2] = sy * (K[1, 2] + 0.5) - 0.5 + oy
    return dataclasses.replace(camera, width=int(width), height=int(height), K=K)


# --- calibration names against the capture's folder and video names --------------------------------

def _norm(name: str) -> str:
    return "".join(ch for ch in name.lower() if ch.isalnum())


def _number(name: str):

    nums = re.findall(r"\d+", name)
    return int(nums[0]) if len(nums) == 1 else None


def match_names(calibrated, media) -> dict:
    """``{calibration name: media name}`` for the names that correspond, by the first rule that pairs them
    one to one: the same name; the same letters and digits ignoring case and ``_``/``-``; one name contained
    in the other (``int_cam01_img`` and ``cam01``); the same single number (``camera_1`` and ``cam01``).
    Names left unpaired are absent."""
    out = {c: c for c in calibrated if c in set(media)}
    rules = (
        lambda a, b: _norm(a) == _norm(b),
        lambda a, b: bool(_norm(a)) and bool(_norm(b)) and (_norm(b) in _norm(a) or _norm(a) in _norm(b)),
    )
    for rule in rules:
        left_c = [c for c in calibrated if c not in out]
        left_m = [m for m in media if m not in out.values()]
        pairs = {c: [m for m in left_m if rule(c, m)] for c in left_c}
        back = {m: [c for c in left_c if rule(c, m)] for m in left_m}
        for c, ms in pairs.items():
            if len(ms) == 1 and len(back[ms[0]]) == 1:
                out[c] = ms[0]
    left_c = [c for c in calibrated if c not in out]
    left_m = [m for m in media if m not in out.values()]
    nc, nm = [_number(c) for c in left_c], [_number(m) for m in left_m]
    if left_c and left_m and None not in nc and None not in nm and len(set(nc)) == len(nc) and len(set(nm)) == len(nm):
        for c, n in zip(left_c, nc):
            if n in nm:
                out[c] = left_m[nm.index(n)]
    return out


def rename(camera, name: str):

    return camera if camera.name == name else dataclasses.replace(camera, name=name)


def describe(cameras) -> list:
    """One line per camera: name, size, focal length, principal point, centre, viewing direction."""
    rows = []
    for c in cameras:
        ctr, fwd = c.center, c.forward
        rows.append(f"{c.name:<16} {c.width:>5} x {c.height:<5} f {c.K[0, 0]:8.1f} {c.K[1, 1]:8.1f}  "
                    f"c {c.K[0, 2]:7.1f} {c.K[1, 2]:7.1f}  centre [{ctr[0]:7.3f} {ctr[1]:7.3f} {ctr[2]:7.3f}] m  "
                    f"looks [{fwd[0]:6.3f} {fwd[1]:6.3f} {fwd[2]:6.3f}]")
    return rows


__all__ = ["find_calibration", "read_calibration", "write_calibration", "export_format", "adapt_to_size",
           "match_names", "RESIZE_MODES"]
