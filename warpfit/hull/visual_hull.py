"""A frame's visual hull: carved from its views and meshed; then the mask pieces the hull does not explain dropped."""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from ..capture.masks import foreground_box
from ..capture.views import Views
from ..ops import carve, rasterize_masks
from .carve import hull_mesh, marching_cubes_grid


def default_min_views(k: int) -> int:
    """Cameras that must see a hull voxel when not given: K - 1 (K for K < 3), so a ghost volume close to one
    camera, outside the others' fields of view, is not kept."""
    return k - 1 if k >= 3 else k


def carve_hull(views: Views, *, resolution: int, tolerance: int, min_views: int | None, device=None):
    """Visual hull of one frame: (VoxelGrid, vertices (N, 3) float64 metres, faces (M, 3) int64).

    resolution: voxels along the longest side of the box; tolerance: cameras allowed to miss a voxel; min_views:
    cameras that must see it (None: :func:`default_min_views`)."""
    min_views = default_min_views(len(views)) if min_views is None else int(min_views)
    grid = carve(views.masks, list(views.cameras), resolution=int(resolution), tolerance=int(tolerance),
                 min_views=min_views, device=device)
    try:
        import trimesh  # noqa: F401  (a machine without trimesh gets the raw marching-cubes mesh)

        mesh = hull_mesh(grid, device=device)
        v, f = mesh.vertices, mesh.faces
    except ImportError:
        v, f = marching_cubes_grid(grid, device=device)
    return grid, np.asarray(v, np.float64), np.asarray(f, np.int64)


def drop_unsupported_pieces(views: Views, hull_vertices, hull_faces, device=None, *, min_support: float = 0.5,
                            grow_px: int = 2) -> np.ndarray:
    """Drop the foreground pieces that the visual hull does not explain: a false positive in one view (a blob
    larger than clean_masks' ``min_blob``, a passer-by) carves no volume with the others, so it is not in the
    hull's silhouette there, while every piece of the person is.

    views: the masks as carved, with their cameras; hull_vertices (N, 3) metres, hull_faces (M, 3): the hull's
    mesh. A view with several 8-connected pieces keeps those with at least ``min_support`` of their pixels inside
    the hull's silhouette grown by ``grow_px`` pixels (the mesh's surface lies up to a voxel inside the carved
    volume); a view where no piece qualifies is left as it is. Returns (K, H, W) uint8 (``views.masks`` itself
    when nothing changes).
    """
    masks, cameras = views.masks, list(views.cameras)
    m = np.asarray(masks) != 0
    labelled = []  # per view: (labels of the person's bounding box, pieces, box), as in clean_masks
    for k in range(m.shape[0]):
        box = foreground_box(m[k])
        if box is None:
            labelled.append((None, 0, None))
            continue
        n, lab = cv2.connectedComponents(np.ascontiguousarray(m[k][box]).view(np.uint8), connectivity=8)
        labelled.append((lab, n - 1, box))  # label 0: the background
    if hull_faces is None or not len(hull_faces) or all(n < 2 for _, n, _ in labelled):
        return masks

    hull = rasterize_masks(np.asarray(hull_vertices, np.float32), np.asarray(hull_faces, np.int32), cameras,
                           device=device)[:, : m.shape[1], : m.shape[2]] != 0
    out, changed = np.asarray(masks, np.uint8).copy(), False
    for k, (lab, n, box) in enumerate(labelled):
        if n < 2:
            continue
        grown = ndimage.binary_dilation(hull[k], structure=np.ones((3, 3), bool), iterations=int(grow_px))[box]
        sizes = np.bincount(lab.ravel(), minlength=n + 1)
        inside = np.bincount(lab.ravel(), weights=grown.ravel(), minlength=n + 1)
        keep = inside[1:] >= min_support * sizes[1:]
        if keep.any() and not keep.all():
            piece = np.zeros(n + 1, np.uint8)
            piece[1:] = keep
            out[k] = 0
            out[k][box] = piece[lab]
            changed = True
    return out if changed else masks
