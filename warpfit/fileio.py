"""Atomic writes of the files warpfit produces (FORMATS.md): a temporary name in the same folder, then
``os.replace``, so an interrupted run never leaves a half-written file under its final name.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import tempfile
import zlib

import numpy as np

from .errors import InputError
from .validate import check_shape_coefficients


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Open a temporary file beside ``path`` (``mode`` 'w' or 'wb'); on success rename it to ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was.
    """
    if mode not in ("w", "wb"):
        raise InputError(f"atomic_write: mode must be 'w' or 'wb' but got {mode!r}")
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "w" else {})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def write_json(path, data, indent: int = 2) -> None:
    """Write ``data`` (NumPy arrays and scalars allowed) as JSON, atomically."""
    with atomic_write(path, "w") as f:
        json.dump(data, f, indent=indent, default=_jsonable)
        f.write("\n")


def write_ply(path, vertices, faces=None) -> None:
    """Write a binary little-endian PLY, atomically. vertices: (V, 3) metres; faces: (F, 3) int or None.

    Written directly (no trimesh needed); trimesh, MeshLab and Open3D read it.
    """
    v = np.ascontiguousarray(np.asarray(vertices, dtype="<f4").reshape(-1, 3))
    f = None if faces is None else np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if f is not None and f.size and (f.min() < 0 or f.max() >= len(v)):
        raise InputError(f"write_ply '{path}': face indices must lie in [0, {len(v)}) but got {f.min()}..{f.max()}")
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}",
              "property float x", "property float y", "property float z"]
    if f is not None:
        header += [f"element face {len(f)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with atomic_write(path, "wb") as out:
        out.write(("\n".join(header) + "\n").encode("ascii"))
        out.write(v.tobytes())
        if f is not None and len(f):
            rec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
            rec["n"] = 3
            rec["i"] = f
            out.write(rec.tobytes())


# --- PNG out, PLY in -------------------------------------------------------------------------------------

def encode_png(image) -> bytes:
    """(H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA uint8 -> PNG file bytes (zlib only, no OpenCV needed)."""
    a = np.ascontiguousarray(np.asarray(image))
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3, 4)) or a.size == 0:
        raise InputError(f"encode_png: expects a non-empty uint8 (H, W), (H, W, 3) or (H, W, 4) image but got "
                         f"{a.dtype} {a.shape}")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    h, w = a.shape[:2]
    channels = 1 if a.ndim == 2 else a.shape[2]
    colour_type = {1: 0, 3: 2, 4: 6}[channels]
    raw = np.zeros((h, 1 + w * channels), np.uint8)  # filter byte 0 (None) per row
    raw[:, 1:] = a.reshape(h, w * channels)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, colour_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6))
            + chunk(b"IEND", b""))


def write_png(path, image) -> None:
    """Write an 8-bit grey/RGB/RGBA image (see :func:`encode_png`) as PNG, atomically."""
    data = encode_png(image)
    with atomic_write(path, "wb") as f:
        f.write(data)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def read_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle-mesh PLY (binary little/big endian or ASCII) -> (vertices (V, 3) float64, faces (F, 3) int64).

    Only the vertex x, y, z and the face index lists are read (other properties are skipped); polygon faces
    are fanned into triangles. Raises InputError naming the file when it is not such a PLY.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' magic / end_header)")
    nl = data.find(b"\n", end)
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[nl + 1:]
    fmt, elements = None, []
    for line in header:
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property" and elements:
            elements[-1][2].append(tok[1:])
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: unsupported PLY format {fmt!r}")
    endian = ">" if fmt == "binary_big_endian" else "<"
    verts = np.zeros((0, 3))
    faces = np.zeros((0, 3), np.int64)
    try:
        if fmt == "ascii":
            lines = body.decode("ascii").split("\n")
            pos = 0
            for name, count, props in elements:
                rows = lines[pos:pos + count]
                pos += count
                if name == "vertex":
                    names = [p[-1] for p in props]
                    arr = np.array([r.split() for r in rows], dtype=np.float64).reshape(count, -1)
                    verts = arr[:, [names.index(c) for c in "xyz"]]
                elif name == "face":
                    tris = []
                    for r in rows:
                        idx = [int(x) for x in r.split()]
                        poly = idx[1:1 + idx[0]]
                        tris += [(poly[0], poly[i], poly[i + 1]) for i in range(1, len(poly) - 1)]
                    faces = np.array(tris, np.int64).reshape(-1, 3)
        else:
            off = 0
            for name, count, props in elements:
                if all(p[0] != "list" for p in props):
                    dt = np.dtype([(p[-1], endian + _PLY_TYPES[p[0]]) for p in props])
                    arr = np.frombuffer(body, dtype=dt, count=count, offset=off)
                    off += dt.itemsize * count
                    if name == "vertex":
                        verts = np.stack([arr[c].astype(np.float64) for c in "xyz"], axis=1)
                    continue
                if name != "face" or len(props) != 1:
                    raise InputError(f"{path}: PLY element '{name}' with list properties is not supported")
                _, ctype, itype, _ = props[0]
                cdt, idt = np.dtype(endian + _PLY_TYPES[ctype]), np.dtype(endian + _PLY_TYPES[itype])
                first = int(np.frombuffer(body, cdt, 1, off)[0]) if count else 3
                rec = np.dtype([("n", cdt), ("i", idt, (first,))])
                arr = np.frombuffer(body, rec, count, off) if count else None
                if count and np.all(arr["n"] == first) and first >= 3:  # the common case: all the same size
                    poly = arr["i"].astype(np.int64)
                    off += rec.itemsize * count
                else:
                    polys = []
                    for _ in range(count):
                        n = int(np.frombuffer(body, cdt, 1, off)[0])
                        off += cdt.itemsize
                        polys.append(np.frombuffer(body, idt, n, off).astype(np.int64))
                        off += idt.itemsize * n
                    poly = None
                if poly is not None:
                    faces = np.concatenate([poly[:, [0, i, i + 1]] for i in range(1, poly.shape[1] - 1)])
                else:
                    faces = np.array([(p[0], p[i], p[i + 1]) for p in polys for i in range(1, len(p) - 1)],
                                     np.int64).reshape(-1, 3)
    except InputError:
        raise
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"{path}: corrupt or truncated PLY ({exc})") from None
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        raise InputError(f"{path}: face indices outside 0..{len(verts) - 1}")
    return np.ascontiguousarray(verts), np.ascontiguousarray(faces)


def read_shape(path, model=None) -> np.ndarray:
    """The body shape of an earlier fit: the ``"shape"`` list of a ``summary.json`` (the sequence's shape; an
    output folder stands for its summary.json) or of a frame's ``params.json`` -> (S,) float64 sigma. Raises
    InputError naming the file when it has none, or, given the :class:`~warpfit.body.model.BodyModel` of this run,
    when the file names another model (its ``"model"`` fingerprint; files without one are taken as they are)."""
    if os.path.isdir(path):
        path = os.path.join(path, "summary.json")
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise InputError(f"{path}: not a JSON file ({exc})") from None
    shape = doc.get("shape") if isinstance(doc, dict) else None
    if shape is None:
        how = " (an --independent fit has no sequence shape: use one frame's params.json)" \
            if isinstance(doc, dict) and doc.get("mode") == "independent" else ""
        raise InputError(f"{path}: no \"shape\" list (expected a summary.json or params.json of warpfit fit){how}")
    fitted_with = doc.get("model")
    if model is not None and fitted_with is not None and fitted_with != model.fingerprint:
        raise InputError(f"{path}: its shape was fitted with body model {fitted_with} but this run uses "
                         f"{model.fingerprint}; shape coefficients do not carry over to another model")
    return check_shape_coefficients(f"{path}: \"shape\"", shape)
