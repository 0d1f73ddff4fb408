"""Visual hull: carve a capture frame (``warpfit.ops.carve``), mesh it (Warp marching cubes), write it.

The mesh is the 0.5 iso-surface of the occupancy grid padded by one empty voxel on every side (so it is
closed), extracted with ``warp.geometry.IsoSurfaceMarchingCubes`` on the grid's device; vertices in metres,
world frame. Optional Taubin smoothing (trimesh) keeps the volume nearly unchanged.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..fileio import write_ply
from ..ops.carve import carve
from ..runtime import resolve_device, warp


def marching_cubes_grid(grid, device=None, blur: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The closed 0.5 iso-surface of ``grid``'s occupancy (padded by one empty voxel), Warp marching cubes.

    grid: :class:`~warpfit.ops.carve.VoxelGrid`; blur: box-filter the occupancy (3^3) first for a less
    staircased surface. Returns (vertices (V, 3) float64 metres world frame, faces (F, 3) int64), faces wound
    so that normals point out (one vertex per crossed grid edge, shared by its faces).
    Raises InputError when the grid is empty.
    """
    wp = warp()
    device = resolve_device(device)
    occ = np.asarray(grid.occupancy)
    if not occ.any():
        raise InputError("visual hull is empty: nothing to mesh")
    field = np.pad(occ.astype(np.float32), 1)  # (nz+2, ny+2, nx+2), [z, y, x]
    if blur:
        from scipy import ndimage

        field = ndimage.uniform_filter(field, size=3, mode="constant")
    field = np.ascontiguousarray(field.transpose(2, 1, 0))  # marching cubes indexes nodes [x, y, z]
    h = float(grid.voxel_size)
    lower = np.asarray(grid.origin, np.float64) - h  # node 0 of the padded grid = centre of voxel -1
    upper = lower + (np.array(field.shape) - 1) * h
    from warp.geometry import IsoSurfaceMarchingCubes

    verts, faces = IsoSurfaceMarchingCubes.extract(
        wp.array(field, dtype=wp.float32, device=device), 0.5,
        lower=wp.vec3(*lower.astype(np.float32)), upper=wp.vec3(*upper.astype(np.float32)),
    )
    v = verts.numpy().astype(np.float64)
    f = faces.numpy().reshape(-1, 3).astype(np.int64)
    if signed_volume(v, f) < 0:  # make normals point out whatever the tables' winding
        f = f[:, ::-1].copy()
    return v, f


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume (cubic metres) enclosed by a closed triangle mesh; positive for outward normals."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def hull_mesh(grid, smooth: int = 0, largest_component: bool = True, device=None, blur: bool = False):
    """grid: :class:`~warpfit.ops.carve.VoxelGrid` -> ``trimesh.Trimesh`` (metres, world frame, outward normals).

    smooth: Taubin smoothing iterations (0 = none); largest_component: keep only the connected piece with
    the most faces; blur: see :func:`marching_cubes_grid`. Raises InputError when the grid is empty.
    """
    import trimesh

    v, f = marching_cubes_grid(grid, device=device, blur=blur)
    mesh = trimesh.Trimesh(v, f, process=True)
    if largest_component and len(mesh.faces):
        parts = mesh.split(only_watertight=False)
        if len(parts) > 1:
            mesh = max(parts, key=lambda m: len(m.faces))
    if mesh.volume < 0:
        mesh.invert()
    if smooth:
        trimesh.smoothing.filter_taubin(mesh, iterations=int(smooth))
    return mesh


def write_mesh_ply(path, mesh) -> None:
    """Write ``mesh`` (a ``trimesh.Trimesh``) as binary PLY, atomically (:func:`warpfit.fileio.write_ply`)."""
    write_ply(path, np.asarray(mesh.vertices), np.asarray(mesh.faces))


def carve_hull(capture, frame: int, resolution: int = 256, tolerance: int = 0, device=None, bounds=None,
               conservative: bool = False):
    """Carve one frame of a :class:`~warpfit.capture.folder.Capture` -> :class:`~warpfit.ops.carve.VoxelGrid`.

    The default here is the classic visual hull (``conservative=False``: voxel centres tested), the tighter
    one that the skeleton and fit stages want: about 1.15x the body's volume against 1.3-1.4x for the
    conservative footprint test, every true surface vertex still within one voxel (``warpfit.ops.carve.carve``).
    """
    masks = capture.masks(frame)
    return carve(masks, capture.cameras, bounds=bounds, resolution=resolution, tolerance=tolerance, device=device,
                 conservative=conservative)
