"""A frame's visual hull: carved from its views and meshed; then the mask pieces the hull does not explain dropped."""

from __future__ import annotations

import dataclasses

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


# a part one view's segmentation lost is restored from the others (restore_missing_parts) on rigs of at least
# this many cameras, when it holds at least this share of the hull's volume: smaller pieces only one camera
# carves are the tolerant carve's looser shell, and with fewer cameras the others' hull is too loose to trust
MISSING_PART_CAMERAS = 6
MISSING_PART_SHARE = 0.02


def carve_hull(views: Views, *, resolution: int, tolerance: int, min_views: int | None, device=None,
               restore_missing: bool = False):
    """Visual hull of one frame: (VoxelGrid, vertices (N, 3) float64 metres, faces (M, 3) int64).

    resolution: voxels along the longest side of the box; tolerance: cameras allowed to miss a voxel; min_views:
    cameras that must see it (None: :func:`default_min_views`); restore_missing: with tolerance 0 and at least
    MISSING_PART_CAMERAS cameras, put back a part a single view lost (:func:`restore_missing_parts`)."""
    min_views = default_min_views(len(views)) if min_views is None else int(min_views)
    grid = carve(views.masks, list(views.cameras), resolution=int(resolution), tolerance=int(tolerance),
                 min_views=min_views, device=device)
    if restore_missing and int(tolerance) == 0 and len(views) >= MISSING_PART_CAMERAS:
        grid = restore_missing_parts(grid, views, resolution=int(resolution), min_views=min_views, device=device)
    try:
        import trimesh  # noqa: F401  (a machine without trimesh gets the raw marching-cubes mesh)

        mesh = hull_mesh(grid, device=device)
        v, f = mesh.vertices, mesh.faces
    except ImportError:
        v, f = marching_cubes_grid(grid, device=device)
    return grid, np.asarray(v, np.float64), np.asarray(f, np.int64)


def restore_missing_parts(grid, views: Views, *, resolution: int, min_views: int, device=None,
                          min_share: float = MISSING_PART_SHARE):
    """The hull ``grid`` (carved with no camera allowed to miss a voxel) with the parts one view lost put back:
    where the person matches the background in one camera, that camera carves a limb away although every
    other camera sees it. A carve tolerating one miss keeps it; of the voxels it adds, those whose centre
    exactly one camera rejects are grouped (26-connected) per rejecting camera, and a group of at least
    ``min_share`` of the hull's volume is a lost part: kept, with the looser carve's shell around it (one voxel).
    Smaller groups (the shell, concavities only one camera sees) are not. Returns ``grid`` itself when nothing
    is restored, else a grid on the tolerant carve's voxels (``grid``'s voxels resampled to it)."""
    cams, masks = list(views.cameras), np.asarray(views.masks) != 0
    loose = carve(views.masks, cams, resolution=resolution, tolerance=1, min_views=min_views, device=device)
    centres = loose.centers()
    idx = np.argwhere(loose.occupancy)  # the same order as centres (both C order)
    g = np.round((centres - grid.origin) / grid.voxel_size).astype(np.int64)  # (x, y, z) in the strict grid
    inside = np.all((g >= 0) & (g < np.array(grid.dims)), axis=1)
    strict = np.zeros(len(g), bool)
    strict[inside] = grid.occupancy[g[inside, 2], g[inside, 1], g[inside, 0]] != 0
    extra = np.flatnonzero(~strict)
    if not len(extra) or not strict.any():
        return grid
    rejects = np.zeros((len(extra), len(cams)), bool)
    for k, cam in enumerate(cams):
        uv, z = cam.project(centres[extra])
        ok = np.isfinite(uv).all(axis=1) & (z > 0)
        px = np.full(uv.shape, -1, np.int64)
        px[ok] = np.round(uv[ok])
        ok &= (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < min(masks.shape[2], cam.width)) \
            & (px[:, 1] < min(masks.shape[1], cam.height))
        rejects[ok, k] = ~masks[k][px[ok, 1], px[ok, 0]]  # a camera that does not see a voxel never carves it
    single = rejects.sum(1) == 1
    owner = np.zeros(loose.occupancy.shape, np.int16)  # 1 + the one rejecting camera, 0 elsewhere
    owner[tuple(idx[extra[single]].T)] = 1 + np.argmax(rejects[single], axis=1)
    least = min_share * grid.volume / loose.voxel_size ** 3
    lost = np.zeros(loose.occupancy.shape, bool)
    cube = np.ones((3, 3, 3), bool)
    per_camera = np.bincount(owner.ravel(), minlength=len(cams) + 1)
    for k in range(len(cams)):
        if per_camera[k + 1] < least:  # no group of this camera's can reach the least size
            continue
        box = ndimage.find_objects((owner == k + 1).astype(np.int8))[0]  # label only the voxels' box
        lab, n = ndimage.label(owner[box] == k + 1, structure=cube)
        if n:
            big = np.flatnonzero(np.bincount(lab.ravel())[1:] >= least) + 1
            lost[box] |= np.isin(lab, big)
    if not lost.any():
        return grid
    loose_occ = loose.occupancy != 0
    lost = ndimage.binary_dilation(lost, structure=cube) & loose_occ
    occ = np.zeros(loose.occupancy.shape, np.uint8)
    occ[tuple(idx[strict].T)] = 1
    occ[lost] = 1
    return dataclasses.replace(loose, occupancy=occ, device_occupancy=None)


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
