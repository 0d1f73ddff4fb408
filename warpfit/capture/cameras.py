"""Calibrated pinhole cameras (OpenCV convention, metres) and their kernel argument struct.

``x_cam = R @ x_world + t``; ``pixel = K @ distort(x_cam / z)``; pixel centres at integer coordinates.
Lens distortion is honoured by projecting *with* distortion everywhere (carving, rasterizing, fitting,
overlays): masks are used as recorded, never resampled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..validate import as_float_array, check_camera_name, check_rotation
from ..errors import CalibrationError

DEFAULT_NEAR = 0.05  # metres: closer points are treated as behind the camera


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    name: ``[A-Za-z0-9_-]{1,64}``; width, height: pixels; K: (3, 3) intrinsics; dist: (5,) k1 k2 p1 p2 k3;
    R: (3, 3) world-to-camera rotation; t: (3,) world-to-camera translation, metres.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    near: float = DEFAULT_NEAR

    def __post_init__(self):
        where = f"camera '{self.name}'"
        check_camera_name(self.name)
        for attr, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,)), ("dist", (5,))):
            value = getattr(self, attr)
            try:
                arr = as_float_array(attr, value, shape)
            except Exception as exc:
                raise CalibrationError(f"{where}: {exc}") from None
            arr.setflags(write=False)
            object.__setattr__(self, attr, arr)
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(f"{where}: image size must be positive but got {self.width} x {self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise CalibrationError(
                f"{where}: focal lengths must be positive but got fx = {self.K[0, 0]:g}, fy = {self.K[1, 1]:g}"
            )
        if not np.allclose(self.K[2], [0.0, 0.0, 1.0]) or self.K[1, 0] != 0.0:
            raise CalibrationError(f"{where}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] but got {self.K.tolist()}")
        check_rotation(self.R, where)

    # --- geometry -------------------------------------------------------------------------------------
    @property
    def center(self) -> np.ndarray:
        """Camera centre in the world frame, (3,) metres."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        """Viewing direction (+z of the camera) in the world frame, (3,) unit."""
        return self.R[2].copy()

    def to_camera(self, points) -> np.ndarray:
        """points: (N, 3) world -> (N, 3) camera frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return p @ self.R.T + self.t

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """points: (N, 3) world, metres -> (uv (N, 2) pixels, z (N,) depth). Distortion included.

        Points with ``z <= near`` get NaN pixels.
        """
        xc = self.to_camera(points)
        z = xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = xc[:, 0] / z
            y = xc[:, 1] / z
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        u = self.K[0, 0] * xd + self.K[0, 1] * yd + self.K[0, 2]
        v = self.K[1, 1] * yd + self.K[1, 2]
        uv = np.stack([u, v], axis=1)
        uv[z <= self.near] = np.nan
        return uv, z

    def scaled(self, factor: int) -> "Camera":
        """The same camera for masks downsampled by an integer ``factor`` (block average of factor^2 pixels).

        New pixel i covers old pixels factor*i .. factor*i + factor - 1, so its centre is at
        factor*i + (factor - 1)/2: ``u' = (u - (factor - 1)/2) / factor``.
        """
        if factor == 1:
            return self
        s = float(factor)
        K = self.K.copy()
        K[0, :] /= s
        K[1, :] /= s
        K[0, 2] -= (s - 1) / (2 * s)
        K[1, 2] -= (s - 1) / (2 * s)
        return Camera(self.name, -(-self.width // factor), -(-self.height // factor), K, self.R, self.t, self.dist, self.near)

    # --- kernels --------------------------------------------------------------------------------------
    def arg(self):
        """This camera as a ``warpfit.kernels.geometry.CameraArg`` struct (host value)."""
        from ..runtime import warp

        wp = warp()
        from ..kernels.geometry import CameraArg

        a = CameraArg()
        a.R = wp.mat33(*self.R.astype(np.float32).ravel())
        a.t = wp.vec3(*self.t.astype(np.float32))
        a.f = wp.vec2(float(self.K[0, 0]), float(self.K[1, 1]))
        a.c = wp.vec2(float(self.K[0, 2]), float(self.K[1, 2]))
        a.skew = float(self.K[0, 1])
        k1, k2, p1, p2, k3 = (float(x) for x in self.dist)
        a.k = wp.vec3(k1, k2, k3)
        a.p = wp.vec2(p1, p2)
        a.width = self.width
        a.height = self.height
        a.near = float(self.near)
        return a


def camera_args(cameras, device=None):
    """cameras: sequence of K :class:`Camera` -> ``wp.array`` of K ``CameraArg`` on ``device``."""
    from ..runtime import resolve_device, warp

    wp = warp()
    from ..kernels.geometry import CameraArg

    return wp.array([c.arg() for c in cameras], dtype=CameraArg, device=resolve_device(device))


def look_at(name: str, eye, target, up=(0.0, 0.0, 1.0), *, width: int, height: int, focal: float,
            dist=None) -> Camera:
    """A camera at ``eye`` looking at ``target`` with world ``up`` pointing up in the image (-y)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise CalibrationError(f"camera '{name}': viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    t = -R @ eye
    K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Camera(name, width, height, K, R, t, np.zeros(5) if dist is None else np.asarray(dist, float))


# ==================================================================================================
# Calibration files: cameras.json and EasyMocap intri.yml + extri.yml (FORMATS.md is the contract). The other
# formats, the search of a capture folder and the dispatch are in warpfit.capture.calibration
# ==================================================================================================

RING_RADIUS_LIMIT_M = 50.0  # camera centres further than this from their centroid: almost surely millimetres
RING_RADIUS_MIN_MM = 0.05  # with "units": "mm", a ring smaller than 5 cm means the file was in metres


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
    from .calibration import read_calibration

    return read_calibration(path, image_size=image_size, units=units)


def _size_from_capture(folder):
    """A hook for :func:`load_cameras`: the size of the first mask (else image, else video) of a camera, or None."""
    from pathlib import Path

    from ..errors import InputError

    def size(name):
        import cv2

        for sub in ("masks", "images"):
            d = Path(folder) / sub / name
            if d.is_dir():
                files = sorted(f for f in d.iterdir() if f.suffix.lower() in (".png", ".jpg", ".jpeg"))
                if files:
                    img = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
                    if img is not None:
                        return int(img.shape[1]), int(img.shape[0])
        for ext in (".mp4", ".avi", ".mov"):
            video = Path(folder) / "videos" / f"{name}{ext}"
            if video.is_file():
                from .frames import VideoReader

                try:
                    return VideoReader(video).size
                except InputError:
                    return None
        return None

    return size


def _make_camera(where: str, name, width, height, K, R, t, dist) -> Camera:
    """Build a Camera, prefixing its validation messages with the file."""
    try:
        return Camera(name, width, height, K, R, t, np.zeros(5) if dist is None else dist)
    except CalibrationError as exc:
        raise CalibrationError(f"{where}: {exc}") from None


def _read_cameras_json(p, image_size, units_option=None):
    """cameras.json -> (cameras in metres, up, units). units_option: the unit when the file has no "units"."""
    import json

    from .calibration.common import UNIT_SCALE

    fname = p.name
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{p}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read calibration: {exc}") from None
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
        cams.append(_make_camera(fname, name, int(w), int(h), arrays["K"], arrays["R"], t, arrays.get("dist")))
    return cams, up, units


def _fs_names(fs, fname: str):
    """The ``names`` list of an EasyMocap file; numbers (unquoted names) are refused: ``01`` would become 1."""
    import cv2

    node = fs.getNode("names")
    if node.empty() or not node.isSeq():
        raise CalibrationError(f'{fname}: missing "names:" list of quoted camera names (EasyMocap format)')
    names = []
    for i in range(node.size()):
        item = node.at(i)
        if item.type() != cv2.FILE_NODE_STRING:
            raise CalibrationError(
                f'{fname}: camera name #{i + 1} in "names" is not a quoted string (reads as {item.real():g}): '
                f'quote every name, e.g. - "01", so that leading zeros survive'
            )
        names.append(check_camera_name(item.string(), where=fname))
    if not names:
        raise CalibrationError(f'{fname}: "names" is empty')
    if len(set(names)) != len(names):
        raise CalibrationError(f'{fname}: "names" lists a camera twice')
    return names


def _fs_mat(fs, key: str, fname: str, name: str, required: bool = True):
    node = fs.getNode(key)
    if node.empty():
        if required:
            raise CalibrationError(f"{fname}: camera '{name}': {key} is missing")
        return None
    if node.isReal() or node.isInt():
        m = np.array([[node.real()]])
    else:
        m = node.mat() if node.isMap() else None
        if m is None:
            raise CalibrationError(f"{fname}: camera '{name}': {key} is not a matrix (write it as !!opencv-matrix)")
    m = np.asarray(m, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        raise CalibrationError(f"{fname}: camera '{name}': {key} has NaN or infinite values")
    return m


def _open_fs(p):
    import cv2

    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # SystemError: OpenCV's binding on a parse error
        msg = " ".join(str(exc).split())[-160:]
        raise CalibrationError(f"{p}: not a readable OpenCV YAML file ({msg})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{p}: cannot open as an OpenCV YAML file")
    return fs


def _read_easymocap(intri_path, image_size):
    import cv2

    extri_path = intri_path.with_name(intri_path.name.replace("intri", "extri", 1))
    if not extri_path.is_file():
        raise CalibrationError(f"{intri_path}: intrinsics without extrinsics: {extri_path.name} is missing beside it")
    fi, fe = _open_fs(intri_path), _open_fs(extri_path)
    ni, ne = intri_path.name, extri_path.name
    names = _fs_names(fi, ni)
    names_e = _fs_names(fe, ne)
    if sorted(names) != sorted(names_e):
        only_i = sorted(set(names) - set(names_e))
        only_e = sorted(set(names_e) - set(names))
        both = [n for n in names if n in set(names_e)]
        detail = f"only in {ni}: {only_i}; only in {ne}: {only_e}"
        if not both:
            raise CalibrationError(f"{ni} and {ne} list different cameras ({detail})")
        import warnings

        # a camera without extrinsics (or intrinsics) cannot be used; the ones in both files can
        warnings.warn(f"{ni} and {ne} list different cameras ({detail}): using the {len(both)} in both",
                      stacklevel=4)
        names = both
    cams = []
    for name in names:
        K = _fs_mat(fi, f"K_{name}", ni, name)
        dist = _fs_mat(fi, f"dist_{name}", ni, name, required=False)
        if dist is None:
            dist = _fs_mat(fi, f"D_{name}", ni, name, required=False)
        if dist is not None:
            dist = dist.ravel()
            if dist.size == 4:
                dist = np.concatenate([dist, [0.0]])
            if dist.size < 5 or np.any(dist[5:] != 0):
                raise CalibrationError(f"{ni}: camera '{name}': dist_{name} must be 1x5 (k1 k2 p1 p2 k3) but has {dist.size} values")
            dist = dist[:5]
        rvec = _fs_mat(fe, f"R_{name}", ne, name)
        T = _fs_mat(fe, f"T_{name}", ne, name)
        if rvec.size == 9:  # some writers put the 3x3 matrix under R_: accept it, it is unambiguous
            R = rvec.reshape(3, 3)
        elif rvec.size == 3:
            R = cv2.Rodrigues(rvec.reshape(3, 1))[0]
        else:
            raise CalibrationError(f"{ne}: camera '{name}': R_{name} must be a 3x1 Rodrigues vector but has {rvec.size} values")
        if T.size != 3:
            raise CalibrationError(f"{ne}: camera '{name}': T_{name} must be 3x1 but has {T.size} values")
        if K.shape != (3, 3):
            raise CalibrationError(f"{ni}: camera '{name}': K_{name} must be 3x3 but got {K.shape[0]}x{K.shape[1]}")
        h = _fs_mat(fi, f"H_{name}", ni, name, required=False)
        w = _fs_mat(fi, f"W_{name}", ni, name, required=False)
        if h is not None and w is not None:
            size = (int(round(float(w.ravel()[0]))), int(round(float(h.ravel()[0]))))
        else:
            size = image_size(name) if image_size else None
            if size is None:
                raise CalibrationError(
                    f"{ni}: camera '{name}': no H_{name}/W_{name} and no mask to take the image size from"
                )
        cams.append(_make_camera(ni, name, size[0], size[1], K, R, T.ravel(), dist))
    fi.release()
    fe.release()
    return cams


def _check_units(p, cams, units: str, option=False) -> None:
    """Catch millimetres read as metres (and the reverse) from the size of the camera ring (in metres).

    option: where the unit came from, for the hint: False (a cameras.json "units" field), True (``--units``,
    the format's default or detection) or "fixed" (the format defines it: the file itself is wrong).
    """
    from .calibration.common import ring_radius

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
    import json
    from pathlib import Path

    from ..fileio import atomic_write

    path = Path(path)
    if path.is_dir():
        path = path / "cameras.json"
    with atomic_write(path, "w") as fh:
        fh.write(json.dumps(cameras_to_json(cameras, up), indent=1) + "\n")


def _yml_matrix(key: str, m) -> str:
    m = np.atleast_2d(np.asarray(m, dtype=np.float64))
    data = ", ".join(repr(float(x)) for x in m.ravel())
    return f"{key}: !!opencv-matrix\n   rows: {m.shape[0]}\n   cols: {m.shape[1]}\n   dt: d\n   data: [ {data} ]\n"


def save_easymocap(folder, cameras) -> tuple:
    """Write ``folder/intri.yml`` and ``folder/extri.yml`` (EasyMocap / OpenCV FileStorage YAML), atomically.

    intri.yml: ``names`` (quoted), ``K_<cam>`` 3x3, ``dist_<cam>`` 1x5, ``H_<cam>``, ``W_<cam>`` (ints).
    extri.yml: ``names``, ``R_<cam>`` 3x1 Rodrigues, ``Rot_<cam>`` 3x3, ``T_<cam>`` 3x1 metres.
    Returns the two paths.
    """
    import cv2
    from pathlib import Path

    folder = Path(folder)
    cams = sorted(cameras, key=lambda c: c.name)
    head = "%YAML:1.0\n---\nnames:\n" + "".join(f'   - "{c.name}"\n' for c in cams)
    intri, extri = [head], [head]
    for c in cams:
        intri.append(_yml_matrix(f"K_{c.name}", c.K))
        intri.append(_yml_matrix(f"dist_{c.name}", c.dist.reshape(1, 5)))
        intri.append(f"H_{c.name}: {c.height}\nW_{c.name}: {c.width}\n")
        rvec = cv2.Rodrigues(np.ascontiguousarray(c.R))[0]
        extri.append(_yml_matrix(f"R_{c.name}", rvec.reshape(3, 1)))
        extri.append(_yml_matrix(f"Rot_{c.name}", c.R))
        extri.append(_yml_matrix(f"T_{c.name}", c.t.reshape(3, 1)))
    from ..fileio import atomic_write

    folder.mkdir(parents=True, exist_ok=True)
    for name, text in (("intri.yml", intri), ("extri.yml", extri)):
        with atomic_write(folder / name, "w") as fh:
            fh.write("".join(text))
    return folder / "intri.yml", folder / "extri.yml"
