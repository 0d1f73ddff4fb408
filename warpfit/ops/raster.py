"""Host launchers of ``warpfit.kernels.raster``: point projection and mesh silhouettes for K cameras at once.

NumPy in -> NumPy out; Warp arrays in -> Warp arrays out (on their device). For a loop (the fitter renders
every iteration) build a :class:`RasterPlan` once: it owns every buffer, so :meth:`RasterPlan.run` only
launches (no allocation) and can be captured in a CUDA graph.
"""

from __future__ import annotations

import numpy as np

from ..capture.cameras import Camera, camera_args
from ..errors import ShapeError
from ..runtime import kernels, resolve_device, warp
from ..validate import check_ndim, check_positive_int, check_shape

raster_kernels = kernels("raster")

MAX_SIZE = 4096  # largest mask width/height supported (tested)


def _is_warp(x) -> bool:
    return type(x).__module__.startswith("warp") and hasattr(x, "device")


def _cameras(cameras, scale=1):

    cams = list(cameras) if not isinstance(cameras, Camera) else [cameras]
    if not cams:
        raise ShapeError("argument 'cameras' must hold at least one Camera but is empty")
    for i, c in enumerate(cams):
        if not isinstance(c, Camera):
            raise ShapeError(f"argument 'cameras' expects Camera objects but item {i} is {type(c).__name__}")
    scale = check_positive_int("scale", scale)
    cams = [c.scaled(scale) for c in cams]
    for c in cams:
        if c.width > MAX_SIZE or c.height > MAX_SIZE:
            raise ShapeError(f"camera '{c.name}' is {c.width}x{c.height}: masks up to {MAX_SIZE}x{MAX_SIZE} are supported")
    return cams


def _points(name, points, device):
    """(N, 3) NumPy or Warp (vec3 or float32 (N, 3)) -> wp.array(dtype=vec3) on device."""
    wp = warp()
    if _is_warp(points):
        if points.dtype == wp.vec3 and points.ndim == 1:
            arr = points
        elif points.dtype == wp.float32 and points.ndim == 2 and points.shape[1] == 3:
            arr = wp.array(ptr=points.ptr, shape=(points.shape[0],), dtype=wp.vec3, device=points.device,
                           copy=False) if points.is_contiguous else wp.array(points.numpy(), dtype=wp.vec3, device=points.device)
        else:
            raise ShapeError(f"argument '{name}' expects a Warp array of vec3 or float32 (N, 3) but got "
                             f"dtype={points.dtype.__name__} shape={tuple(points.shape)}")
        return arr if arr.device == device else arr.to(device)
    a = np.asarray(points)
    check_ndim(name, a, (2,), "(N, 3)")
    check_shape(name, a, (None, 3))
    if a.dtype.kind not in "fiu":
        raise ShapeError(f"argument '{name}' expects numbers but got dtype={a.dtype}")
    if not np.all(np.isfinite(a)):
        raise ShapeError(f"argument '{name}' must be finite but has NaN/inf values")
    return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.vec3, device=device)


def _faces(faces, num_vertices, device):
    wp = warp()
    if _is_warp(faces):
        f = faces.numpy()
    else:
        f = np.asarray(faces)
    f = f.reshape(-1, 3) if f.size == 0 else f
    if f.dtype.kind not in "iu":
        raise ShapeError(f"argument 'faces' expects integer vertex indices but got dtype={f.dtype}")
    if f.ndim == 1 and _is_warp(faces):  # vec3i array -> (F, 3)
        f = f.reshape(-1, 3)
    check_shape("faces", f, (None, 3))
    if f.size and (f.min() < 0 or f.max() >= num_vertices):
        raise ShapeError(f"argument 'faces' indexes vertices 0..{num_vertices - 1} but holds {int(f.min())}..{int(f.max())}")
    return wp.array(np.ascontiguousarray(f, dtype=np.int32), dtype=wp.vec3i, device=device)


def _launch_project(points_wp, cams_wp, out_wp, device):
    wp = warp()

    wp.launch(raster_kernels.project_vertices, dim=(out_wp.shape[0], out_wp.shape[1]), inputs=[points_wp, cams_wp],
              outputs=[out_wp], device=device)


def project_points(points, cameras, *, device=None):
    """Project world points into each camera, distortion included.

    points: (N, 3) metres (NumPy, or Warp vec3 / float32 (N, 3)); cameras: sequence of K Camera.
    Returns (K, N, 3) float32 (u, v, z): pixels and camera depth in metres. NumPy out: u, v are NaN where
    z <= near (as :meth:`Camera.project`); Warp out (a (K, N) vec3 array): (0, 0, z) there.
    """
    wp = warp()
    dev = resolve_device(device if device is not None or not _is_warp(points) else points.device)

    cams = _cameras(cameras)
    pts = _points("points", points, dev)
    out = wp.empty((len(cams), pts.shape[0]), dtype=wp.vec3, device=dev)
    if pts.shape[0]:
        _launch_project(pts, camera_args(cams, dev), out, dev)
    if _is_warp(points):
        return out
    res = out.numpy().reshape(len(cams), -1, 3)
    near = np.array([c.near for c in cams], np.float32)[:, None]
    res[..., :2][res[..., 2] <= near] = np.nan
    return res


class RasterPlan:
    """Buffers for rendering one mesh topology into fixed cameras, reused every call.

    cameras: K Camera (already scaled for a pyramid level; sizes may differ: masks are (K, max H, max W),
    each camera drawn in its own width x height); faces: (F, 3) int; num_vertices: V.
    ``run(vertices)`` with (V, 3) Warp vec3 on ``device`` launches only: no allocation, graph-capturable.
    """
    def __init__(self, cameras, faces, num_vertices: int, *, return_triangle_ids: bool = False, device=None):
        wp = warp()

        self.device = resolve_device(device)
        self.cameras = _cameras(cameras)
        self.num_vertices = int(num_vertices)
        self.faces = _faces(faces, self.num_vertices, self.device)
        self.height = max(c.height for c in self.cameras)
        self.width = max(c.width for c in self.cameras)
        K = len(self.cameras)
        self.cams = camera_args(self.cameras, self.device)
        self.uvz = wp.empty((K, self.num_vertices), dtype=wp.vec3, device=self.device)
        self.masks = wp.zeros((K, self.height, self.width), dtype=wp.uint8, device=self.device)
        self.return_triangle_ids = bool(return_triangle_ids)
        shape_ids = (K, self.height, self.width) if self.return_triangle_ids else (1, 1, 1)
        self.keys = wp.empty(shape_ids, dtype=wp.int64, device=self.device)
        self.ids = wp.empty(shape_ids, dtype=wp.int32, device=self.device)

    def run(self, vertices):
        """vertices: (V, 3) wp.array(dtype=vec3) on the plan's device. Returns the plan's ``masks`` (K, H, W)
        uint8 0/1 (and ``ids`` (K, H, W) int32, -1 for background, when the plan has triangle ids).
        The returned arrays are overwritten by the next run."""
        wp = warp()

        if vertices.shape[0] != self.num_vertices:
            raise ShapeError(f"argument 'vertices' expects ({self.num_vertices}, 3) but got ({vertices.shape[0]}, 3)")
        K, F = len(self.cameras), self.faces.shape[0]
        self.masks.zero_()
        if self.return_triangle_ids:
            wp.launch(raster_kernels.fill_keys, dim=self.keys.shape, inputs=[self.keys], device=self.device)
        if F and self.num_vertices:
            _launch_project(vertices, self.cams, self.uvz, self.device)
            wp.launch(raster_kernels.rasterize_triangles, dim=(K, F),
                      inputs=[self.uvz, self.faces, self.cams, int(self.return_triangle_ids)],
                      outputs=[self.masks, self.keys], device=self.device)
        if self.return_triangle_ids:
            wp.launch(raster_kernels.keys_to_ids, dim=self.keys.shape, inputs=[self.keys], outputs=[self.ids], device=self.device)
            return self.masks, self.ids
        return self.masks


def rasterize_masks(vertices, faces, cameras, *, scale: int = 1, return_triangle_ids: bool = False, device=None):
    """Silhouettes of a triangle mesh in K cameras (pixel centre inside a triangle, top-left rule).

    vertices: (V, 3) metres, world frame; faces: (F, 3) int vertex indices; cameras: sequence of K Camera
    (sizes up to 4096 x 4096; differing sizes give (K, max H, max W), zero outside each camera's own size);
    scale: render at 1/scale resolution with ``Camera.scaled(scale)`` (pyramid levels).
    Returns masks (K, H, W) uint8 0/1, and with ``return_triangle_ids`` also ids (K, H, W) int32: the nearest
    triangle per pixel (-1 for background). NumPy in -> NumPy out; Warp in -> Warp out.
    Triangles with a vertex at or behind a camera's near plane are skipped (see ``kernels/raster.py``).
    """
    warp_in = _is_warp(vertices)
    dev = resolve_device(device if device is not None or not warp_in else vertices.device)
    cams = _cameras(cameras, scale)
    verts = _points("vertices", vertices, dev)
    plan = RasterPlan(cams, faces, verts.shape[0], return_triangle_ids=return_triangle_ids, device=dev)
    out = plan.run(verts)
    if warp_in:
        return out
    if return_triangle_ids:
        return out[0].numpy(), out[1].numpy()
    return out.numpy()
