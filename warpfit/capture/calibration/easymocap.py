"""EasyMocap's calibration, intri.yml + extri.yml (OpenCV FileStorage): reading and writing."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ...errors import CalibrationError
from ...fileio import atomic_write
from ...validate import check_camera_name
from .common import make_camera


def _fs_names(fs, fname: str):
    """The ``names`` list of an EasyMocap file; numbers (unquoted names) are refused: ``01`` would become 1."""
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

    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # SystemError: OpenCV's binding on a parse error
        msg = " ".join(str(exc).split())[-160:]
        raise CalibrationError(f"{p}: not a readable OpenCV YAML file ({msg})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{p}: cannot open as an OpenCV YAML file")
    return fs


def read_easymocap(intri_path, image_size):

    extri_path = intri_path.with_name(intri_path.name.replace("intri", "extri", 1))
    if not extri_path.is_file():
        what = "is missing beside it" if not extri_path.exists() else "is not a regular file (a FIFO, device or folder)"
        raise CalibrationError(f"{intri_path}: intrinsics without extrinsics: {extri_path.name} {what}; give the "
                               f"extrinsics as a regular file")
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
        cams.append(make_camera(ni, name, size[0], size[1], K, R, T.ravel(), dist))
    fi.release()
    fe.release()
    return cams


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

    folder.mkdir(parents=True, exist_ok=True)
    for name, text in (("intri.yml", intri), ("extri.yml", extri)):
        with atomic_write(folder / name, "w") as fh:
            fh.write("".join(text))
    return folder / "intri.yml", folder / "extri.yml"
