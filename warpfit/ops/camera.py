"""Launcher of ``warpfit.kernels.camera``: the objective's gradient w.r.t. per-camera extrinsic corrections."""

from __future__ import annotations

import numpy as np

from ..runtime import kernels, warp
from .contour import _check, _out

ks = kernels("camera")
geometry = kernels("geometry")

DEFAULT_CHUNKS = 64  # strided parts per camera: enough threads on a GPU, a few KB back to the host


def camera_correction_gradient(vertices, cameras, tau, adj_uv, *, chunks: int = DEFAULT_CHUNKS, rot_parts=None,
                               trans_parts=None, read: bool = True):
    """dE/dphi and dE/dtau per camera from the pixels' adjoint.

    vertices: wp.array (V,) vec3 world metres; cameras: wp.array (K,) geometry.CameraArg, the corrected cameras;
    tau: wp.array (K,) vec3, their translation corrections (camera frame, metres); adj_uv: wp.array (K*V,) vec2,
    dE/duv (``Objective.uv.grad`` after a backward pass). Returns (dE/dphi (K, 3), dE/dtau (K, 3)) float64 NumPy,
    phi a left rotation increment of the correction (``warpfit.kernels.camera``). rot_parts / trans_parts: (K,
    chunks) vec3d buffers to reuse; read=False only launches (no host sync, e.g. inside a captured graph) and
    returns the buffers, for :func:`sum_parts` later.
    """
    wp = warp()
    _check("vertices", vertices, wp.vec3, 1)
    _check("cameras", cameras, geometry.CameraArg, 1)
    K, V = cameras.shape[0], vertices.shape[0]
    _check("tau", tau, wp.vec3, 1, (K,))
    _check("adj_uv", adj_uv, wp.vec2, 1, (K * V,))
    chunks = int(max(1, min(int(chunks), V)))
    dev = vertices.device
    rot_parts = _out("rot_parts", rot_parts, wp.vec3d, (K, chunks), dev)
    trans_parts = _out("trans_parts", trans_parts, wp.vec3d, (K, chunks), dev)
    wp.launch(ks.camera_correction_partials, dim=(K, chunks), inputs=[vertices, cameras, tau, adj_uv, chunks],
              outputs=[rot_parts, trans_parts], device=dev, record_tape=False)
    return sum_parts(rot_parts, trans_parts) if read else (rot_parts, trans_parts)


def sum_parts(rot_parts, trans_parts):
    """(K, chunks) parts -> (dE/dphi (K, 3), dE/dtau (K, 3)) float64, added in a fixed order on the host."""
    K, chunks = rot_parts.shape
    rot = rot_parts.numpy().reshape(K, chunks, 3)
    trans = trans_parts.numpy().reshape(K, chunks, 3)
    return np.add.reduce(rot, axis=1), np.add.reduce(trans, axis=1)
