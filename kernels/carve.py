"""Silhouette carving: integral images, conservative voxel carving, coarse cell classification, point splats.

Grid convention (``VoxelGridArg``): voxel (ix, iy, iz) has its centre at ``origin + (ix, iy, iz) * voxel_size``
and spans +- voxel_size / 2 around it; occupancy arrays are indexed ``[iz, iy, ix]`` (x fastest).

The carving test of one voxel against camera k (``voxel_footprint``): the 8 corners of the voxel are
projected (with distortion); their pixel bounding box, widened to whole pixels (pixel j covers
[j - 0.5, j + 0.5]), is the voxel's footprint. For a pinhole camera the projection of a cube is the convex
hull of its projected corners, so the box holds every pixel the voxel touches: testing "any silhouette pixel
in the box" with an integral image is conservative and O(1) per camera.

Camera k *sees* a voxel when all 8 corners are in front of its near plane and the footprint lies entirely
inside its image. Only a camera that sees the voxel may carve it (a voxel partly outside the image, or
behind the camera, may hold person the camera did not record). A voxel survives when it is seen by at least
``min_views`` active cameras and at most ``tolerance`` of those find no silhouette pixel in its footprint.
"""

import warp as wp

from .geometry import CameraArg, camera_to_pixel

wp.set_module_options({"enable_backward": False})

# coarse cell states (classify_cells)
CELL_EMPTY = wp.constant(0)  # every fine voxel inside is carved
CELL_FULL = wp.constant(1)  # every fine voxel inside survives
CELL_BOUNDARY = wp.constant(2)  # decide per fine voxel

# footprint states
FP_BEHIND = wp.constant(0)  # every corner behind the near plane
FP_STRADDLES = wp.constant(1)  # some corners behind the near plane
FP_FRONT = wp.constant(2)  # every corner in front: the box is valid

BIG_PIXEL = wp.constant(1.0e6)  # clamp before float -> int: near-plane voxels project very far


@wp.struct
class VoxelGridArg:
    """A regular voxel grid as kernels see it (made by ``warpfit.ops.carve.VoxelGrid.arg``)."""

    origin: wp.vec3  # centre of voxel (0, 0, 0), metres
    voxel_size: float  # metres
    dims: wp.vec3i  # (nx, ny, nz)


@wp.func
def voxel_footprint(cam: CameraArg, grid: VoxelGridArg, ix: int, iy: int, iz: int, step: int, pad: float):
    """Pixel box (x0, y0, x1, y1), inclusive, of the cell of ``step`` voxels starting at voxel (ix, iy, iz).

    Returns (state, box): the box is valid only when state == FP_FRONT. ``pad`` widens it by that many pixels
    (coarse cells use 1 px so that float rounding and mild lens distortion cannot make them less
    conservative than their fine voxels).
    """
    h = grid.voxel_size
    p0 = grid.origin + wp.vec3((float(ix) - 0.5) * h, (float(iy) - 0.5) * h, (float(iz) - 0.5) * h)
    xc0 = cam.R * p0 + cam.t
    s = float(step) * h
    # camera-frame edge vectors of the cell: columns of R scaled by the cell size
    ex = wp.vec3(cam.R[0, 0], cam.R[1, 0], cam.R[2, 0]) * s
    ey = wp.vec3(cam.R[0, 1], cam.R[1, 1], cam.R[2, 1]) * s
    ez = wp.vec3(cam.R[0, 2], cam.R[1, 2], cam.R[2, 2]) * s
    umin = float(BIG_PIXEL)
    vmin = float(BIG_PIXEL)
    umax = -float(BIG_PIXEL)
    vmax = -float(BIG_PIXEL)
    behind = int(0)
    for c in range(8):
        xc = xc0
        if (c & 1) != 0:
            xc = xc + ex
        if (c & 2) != 0:
            xc = xc + ey
        if (c & 4) != 0:
            xc = xc + ez
        if xc[2] <= cam.near:
            behind += 1
        else:
            uv = camera_to_pixel(cam, xc)
            umin = wp.min(umin, uv[0])
            umax = wp.max(umax, uv[0])
            vmin = wp.min(vmin, uv[1])
            vmax = wp.max(vmax, uv[1])
    state = FP_FRONT
    if behind == 8:
        state = FP_BEHIND
    elif behind > 0:
        state = FP_STRADDLES
    lo = -float(BIG_PIXEL)
    hi = float(BIG_PIXEL)
    x0 = int(wp.floor(wp.clamp(umin - pad, lo, hi) + 0.5))
    x1 = int(wp.floor(wp.clamp(umax + pad, lo, hi) + 0.5))
    y0 = int(wp.floor(wp.clamp(vmin - pad, lo, hi) + 0.5))
    y1 = int(wp.floor(wp.clamp(vmax + pad, lo, hi) + 0.5))
    return state, wp.vec4i(x0, y0, x1, y1)


@wp.func
def box_inside(cam: CameraArg, b: wp.vec4i):
    return b[0] >= 0 and b[1] >= 0 and b[2] <= cam.width - 1 and b[3] <= cam.height - 1


@wp.func
def box_outside(cam: CameraArg, b: wp.vec4i):
    return b[2] < 0 or b[3] < 0 or b[0] > cam.width - 1 or b[1] > cam.height - 1


@wp.func
def box_sum(sat: wp.array3d(dtype=wp.int32), k: int, b: wp.vec4i):
    """Number of silhouette pixels in the inclusive box b (inside the image) of camera k."""
    return sat[k, b[3] + 1, b[2] + 1] - sat[k, b[1], b[2] + 1] - sat[k, b[3] + 1, b[0]] + sat[k, b[1], b[0]]


@wp.kernel
def integral_rows(masks: wp.array3d(dtype=wp.uint8), seg_len: int, sat: wp.array3d(dtype=wp.int32),
                  seg_total: wp.array3d(dtype=wp.int32)):
    """Row prefix sums within segments of ``seg_len`` pixels: sat[k, y + 1, x + 1] = nonzero count of
    masks[k, y, x0..x] from the segment start x0; seg_total[k, y, s] = the count of segment s. Segments keep
    a warp's loads within a few cache lines (one thread per whole row would stride by a row per thread)."""
    k, y, s = wp.tid()
    x0 = s * seg_len
    x1 = wp.min(x0 + seg_len, masks.shape[2])
    run = int(0)
    for x in range(x0, x1):
        if masks[k, y, x] != wp.uint8(0):
            run += 1
        sat[k, y + 1, x + 1] = run
    seg_total[k, y, s] = run


@wp.kernel
def integral_rows_offsets(seg_len: int, seg_total: wp.array3d(dtype=wp.int32), sat: wp.array3d(dtype=wp.int32)):
    """Add the totals of the preceding segments: sat[k, y + 1, x + 1] becomes the full row prefix sum."""
    k, y, x = wp.tid()
    s = x / seg_len
    off = int(0)
    for i in range(s):
        off += seg_total[k, y, i]
    sat[k, y + 1, x + 1] += off


@wp.kernel
def integral_cols(sat: wp.array3d(dtype=wp.int32)):
    """Column prefix sums over the row sums: sat becomes the summed-area table."""
    k, x = wp.tid()
    run = int(0)
    for y in range(1, sat.shape[1]):
        run += sat[k, y, x]
        sat[k, y, x] = run


@wp.kernel
def classify_cells(
    cams: wp.array(dtype=CameraArg),
    active: wp.array(dtype=wp.int32),
    sat: wp.array3d(dtype=wp.int32),
    grid: VoxelGridArg,
    factor: int,
    tolerance: int,
    min_views: int,
    cells: wp.array3d(dtype=wp.uint8),
):
    """Classify coarse cells of factor^3 fine voxels as CELL_EMPTY / CELL_FULL / CELL_BOUNDARY.

    EMPTY: more than ``tolerance`` cameras see the (padded) cell and find no silhouette in it, so they miss
    every fine voxel inside. FULL: every camera either misses, cannot see any of it, or finds its whole
    footprint silhouette; with at most ``tolerance`` cameras not surely hitting and at least ``min_views``
    surely seeing, every fine voxel survives. Otherwise BOUNDARY. ``cells`` is indexed [cz, cy, cx].
    """
    cz, cy, cx = wp.tid()
    ix = cx * factor
    iy = cy * factor
    iz = cz * factor
    misses = int(0)
    others = int(0)
    hits = int(0)
    for k in range(cams.shape[0]):
        if active[k] == 0:
            continue
        cam = cams[k]
        state, b = voxel_footprint(cam, grid, ix, iy, iz, factor, 1.0)
        if state == FP_BEHIND:
            continue
        if state == FP_STRADDLES:
            others += 1
            continue
        if box_outside(cam, b):
            continue
        if not box_inside(cam, b):
            others += 1
            continue
        n = box_sum(sat, k, b)
        area = (b[2] - b[0] + 1) * (b[3] - b[1] + 1)
        if n == 0:
            misses += 1
        elif n == area:
            hits += 1
        else:
            others += 1
    result = CELL_BOUNDARY
    if misses > tolerance:
        result = CELL_EMPTY
    elif misses + others <= tolerance and hits + misses >= min_views:
        result = CELL_FULL
    cells[cz, cy, cx] = wp.uint8(result)


@wp.kernel
def carve_voxels(
    cams: wp.array(dtype=CameraArg),
    active: wp.array(dtype=wp.int32),
    sat: wp.array3d(dtype=wp.int32),
    grid: VoxelGridArg,
    cells: wp.array3d(dtype=wp.uint8),
    factor: int,
    tolerance: int,
    min_views: int,
    centre_only: int,
    occupancy: wp.array3d(dtype=wp.uint8),
):
    """occupancy[iz, iy, ix] = 1 when the voxel survives (module docstring), else 0.

    With ``factor > 0`` the voxel's coarse cell ``cells[iz // factor, iy // factor, ix // factor]`` decides
    EMPTY/FULL cells without testing; only BOUNDARY cells run the per-camera test. ``factor == 0``: dense.
    ``centre_only == 1`` replaces the footprint by the one pixel nearest the projected voxel centre (the
    classic, not conservative, visual-hull test: a hull without the footprint's dilation). The coarse cells
    stay valid: a voxel centre lies in its cell, so its pixel lies in the cell's padded footprint.
    """
    iz, iy, ix = wp.tid()
    if factor > 0:
        c = int(cells[iz / factor, iy / factor, ix / factor])
        if c == CELL_EMPTY:
            occupancy[iz, iy, ix] = wp.uint8(0)
            return
        if c == CELL_FULL:
            occupancy[iz, iy, ix] = wp.uint8(1)
            return
    misses = int(0)
    seen = int(0)
    for k in range(cams.shape[0]):
        if active[k] == 0:
            continue
        cam = cams[k]
        state = FP_FRONT
        b = wp.vec4i()
        if centre_only == 0:
            state, b = voxel_footprint(cam, grid, ix, iy, iz, 1, 0.0)
        else:
            xc = cam.R * (grid.origin + wp.vec3(float(ix), float(iy), float(iz)) * grid.voxel_size) + cam.t
            if xc[2] <= cam.near:
                state = FP_BEHIND
            else:
                uv = camera_to_pixel(cam, xc)
                pu = int(wp.floor(wp.clamp(uv[0], -float(BIG_PIXEL), float(BIG_PIXEL)) + 0.5))
                pv = int(wp.floor(wp.clamp(uv[1], -float(BIG_PIXEL), float(BIG_PIXEL)) + 0.5))
                b = wp.vec4i(pu, pv, pu, pv)
        if state != FP_FRONT:
            continue  # behind or cut by the near plane: this camera cannot see the voxel
        if not box_inside(cam, b):
            continue  # (partly) outside the image: this camera cannot see all of it
        seen += 1
        if box_sum(sat, k, b) == 0:
            misses += 1
            if misses > tolerance:
                break
    keep = int(0)
    if misses <= tolerance and seen >= min_views:
        keep = 1
    occupancy[iz, iy, ix] = wp.uint8(keep)


@wp.kernel
def splat_points(points: wp.array(dtype=wp.vec3), cam: CameraArg, image: wp.array2d(dtype=wp.uint8)):
    """image[v, u] = 1 at the nearest pixel of each projected point in front of the camera (benign races)."""
    tid = wp.tid()
    xc = cam.R * points[tid] + cam.t
    if xc[2] <= cam.near:
        return
    uv = camera_to_pixel(cam, xc)
    u = wp.floor(uv[0] + 0.5)
    v = wp.floor(uv[1] + 0.5)
    if u < 0.0 or v < 0.0 or u > float(cam.width - 1) or v > float(cam.height - 1):
        return
    image[int(v), int(u)] = wp.uint8(1)
