"""Silhouette consistency of a camera rig: which silhouette pixels the visual hull of the other cameras explains.

For a set S of cameras, H_S is the visual hull of their silhouettes (the classic voxel-centre test on the
full-resolution masks). With a correct calibration the person lies inside H_S, so every silhouette pixel of
every camera, in S or not, sees H_S: a pixel whose ray misses H_S is *unexplained*. A miscalibrated camera b
shows twice: the hull of the others leaves part of b's own silhouette unexplained (its leave-one-out
prediction is displaced), and b's displaced cone cuts away part of the person, which leaves pixels of the
other cameras unexplained; without b the rest is consistent again.

One measurement (:func:`measure_frame`) gives, for one frame, the unexplained pixel count of every camera's
silhouette against the full hull and against every leave-one-out hull (K + 1 hulls), at the price of about
one carve:

- a box around the person: a coarse carve of the camera ring's box that tolerates one camera missing a voxel
  (a bad camera does not shrink it), its largest connected piece, plus a margin;
- in that box, a carve at twice the voxel size (kernel ``carve_voxels``, the conservative footprint test,
  one miss tolerated) holds every voxel some leave-one-out hull may hold; per sub-voxel, the set of cameras
  that reject its centre (a bit mask, NumPy on the full-resolution masks): H_all holds the voxels nobody
  rejects, H_-j also those only camera j rejects (each seen by at least ``MIN_VIEWS`` of its cameras);
- each hull's surface layer (``SHELL`` voxels deep: the silhouette of a solid is its surface's) is drawn
  into every camera at the working scale (masks block-downsampled so the person is about ``person_px``
  pixels tall; voxels one working pixel wide) as footprints, the pixels whose centres lie within (a little
  more than) half a voxel's projected size of its projected centre.

A silhouette pixel counts as unexplained when no footprint of the hull covers it (with ``tolerance_px`` > 0:
when it lies farther than that from the drawing). The default, 0, resolves about half a working pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ..capture.cameras import camera_args
from ..capture.masks import downsample_masks, foreground_box
from ..errors import InputError
from ..ops.carve import COARSE_FACTOR, VoxelGrid, carve_voxels, classify_cells, integral_images, ring_box
from ..runtime import resolve_device, warp

PERSON_PX = 240  # working scale: the person's median silhouette height, pixels
TOLERANCE_PX = 0  # working pixels a silhouette pixel may lie off the hull's silhouette and count as explained
BOX_RESOLUTION = 40  # voxels along the longest side of the coarse box carves
BOX_MARGIN_M = 0.05  # added around the coarse hull's box
MAX_VOXELS = 24_000_000  # fine grid cap: larger boxes get coarser voxels
MIN_VIEWS = 2  # a hull voxel is seen by at least this many of the cameras that carve
MAX_CAMERAS = 64  # one bit per camera in a uint64
SHELL = 3  # voxels of a hull's surface layer that are drawn (the silhouette of a solid is its surface's)
FOOTPRINT = 0.55  # a voxel's footprint reaches this many projected voxel sizes from its centre: half, and a
# little more, so that the footprints of a row of voxels seen face on leave no gap between them


@dataclass
class FrameCounts:
    """One frame's measurement. unexplained: (K + 1, K) float: row j < K the hull without camera j (the full
    hull when j does not carve this frame), row K the full hull; column i camera i's silhouette pixels it
    leaves unexplained (working scale). pixels: (K,) silhouette pixels per camera (0: empty or not used);
    overlap, union: (K,) pixels of the leave-one-out prediction's intersection and union with the silhouette
    (its IoU); factor: the working scale's downsampling; voxel_size: metres; bounds: (2, 3) the box, metres;
    views: {camera index: (silhouette, prediction, principal point (x, y), focal length)} for the cameras asked
    for (``keep``), in a window around the silhouette at the working scale.
    """

    unexplained: np.ndarray
    pixels: np.ndarray
    overlap: np.ndarray
    union: np.ndarray
    factor: int
    voxel_size: float
    bounds: np.ndarray
    views: dict = field(default_factory=dict)


def project_columns(cam, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Camera.project`` as three columns (u, v, z) in the points' precision (float32 points: float32
    pixels), computed column by column: an (N, 3) @ (3, 3) product goes through BLAS, which on a busy CPU
    costs several times the whole arithmetic here."""
    R, t, K = cam.R.tolist(), cam.t.tolist(), cam.K.tolist()  # Python floats keep the points' precision
    X, Y, Z = points[:, 0], points[:, 1], points[:, 2]
    xc = R[0][0] * X + R[0][1] * Y + R[0][2] * Z + t[0]
    yc = R[1][0] * X + R[1][1] * Y + R[1][2] * Z + t[1]
    z = R[2][0] * X + R[2][1] * Y + R[2][2] * Z + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = xc / z, yc / z
    k1, k2, p1, p2, k3 = cam.dist.tolist()
    if k1 or k2 or p1 or p2 or k3:
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x, y = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
    u = K[0][0] * x + K[0][1] * y + K[0][2]
    v = K[1][1] * y + K[1][2]
    behind = z <= cam.near
    u[behind] = np.nan
    v[behind] = np.nan
    return u, v, z


def working_factor(masks, cameras, person_px: int = PERSON_PX) -> int:
    """The downsampling that makes the median silhouette (of the non-empty ones) about ``person_px`` tall."""
    heights = []
    for k, c in enumerate(cameras):
        box = foreground_box(np.asarray(masks[k][: c.height, : c.width]) != 0)
        if box is not None:
            heights.append(box[0].stop - box[0].start)
    if not heights:
        return 1
    return max(1, math.ceil(float(np.median(heights)) / person_px))


def person_box(cams_arg, sat, cameras, flags, device, resolution: int = BOX_RESOLUTION,
               margin: float = BOX_MARGIN_M) -> np.ndarray | None:
    """(2, 3) box (metres) around the person: two coarse carves (the camera ring's box, then the box of what
    survived), each voxel missed by at most one camera (so that a bad camera does not cut the box) and seen by
    all but one of the cameras with a silhouette (every one of 3), their largest connected piece, plus one
    coarse voxel and ``margin``. None when nothing survives."""
    wp = warp()
    n = int(flags.sum())
    active = wp.array(flags.astype(np.int32), dtype=wp.int32, device=device)
    box = ring_box([c for c, f in zip(cameras, flags) if f])
    for _ in range(2):
        g = VoxelGrid.from_bounds(box[0], box[1], resolution)
        occ = carve_voxels(cams_arg, active, sat, g, tolerance=1, min_views=max(min(n, 3), n - 1)).numpy()
        labels, count = ndimage.label(occ)
        if count == 0:
            return None
        sizes = np.bincount(labels.ravel())[1:]
        g.occupancy = (labels == 1 + int(sizes.argmax())).astype(np.uint8)
        ob = g.occupied_bounds()
        box = np.stack([ob[0] - g.voxel_size, ob[1] + g.voxel_size])
    return np.stack([box[0] - margin, box[1] + margin])


def reject_bits(centres, cameras, masks, flags) -> tuple[np.ndarray, np.ndarray]:
    """(N,) uint64 with bit k set when carving camera k sees the point and its pixel (the one nearest to the
    projection, full resolution) is background, and (N,) the number of carving cameras that see it. A camera
    that does not see a point (behind it, outside its image) never rejects it, as in the carve."""
    bits = np.zeros(len(centres), np.uint64)
    seen_by = np.zeros(len(centres), np.int32)
    for k, c in enumerate(cameras):
        if not flags[k]:
            continue
        u, v, _ = project_columns(c, centres)
        with np.errstate(invalid="ignore"):
            pu, pv = np.floor(u + 0.5), np.floor(v + 0.5)
            seen = (pu >= 0) & (pv >= 0) & (pu <= c.width - 1) & (pv <= c.height - 1)
        iu = np.where(seen, pu, 0).astype(np.intp)
        iv = np.where(seen, pv, 0).astype(np.intp)
        outside = seen & (masks[k][iv, iu] == 0)
        bits |= outside.astype(np.uint64) << np.uint64(k)
        seen_by += seen
    return bits, seen_by


def footprints(cam, centres, voxel_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels whose centres lie within ``FOOTPRINT`` of a voxel's projected size of its projected centre (in
    both image axes), and the voxel of each: (rows (M,), columns (M,), voxels (M,)), inside ``cam``'s image."""
    u, v, z = project_columns(cam, centres)
    ok = np.isfinite(u) & np.isfinite(v)
    u, v, z, index = u[ok], v[ok], z[ok], np.flatnonzero(ok)
    r = FOOTPRINT * voxel_size * max(cam.K[0, 0], cam.K[1, 1]) / z
    u0, u1 = np.ceil(u - r), np.floor(u + r)  # the covered pixel columns u0..u1 (and rows v0..v1)
    v0, v1 = np.ceil(v - r), np.floor(v + r)
    span = int(max(np.max(u1 - u0), np.max(v1 - v0), 0)) + 1 if len(u) else 0
    rows, cols, voxels = [], [], []
    for du in range(span):
        for dv in range(span):
            pu, pv = u0 + du, v0 + dv
            m = (pu <= u1) & (pv <= v1) & (pu >= 0) & (pv >= 0) & (pu < cam.width) & (pv < cam.height)
            cols.append(pu[m].astype(np.intp))
            rows.append(pv[m].astype(np.intp))
            voxels.append(index[m])
    if not rows:
        return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0, np.intp)
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(voxels)


def _on_surface(index, owner, shape, depth: int = SHELL) -> np.ndarray:
    """(N,) bool: the voxels (``index`` (N, 3) [z, y, x] into a grid of ``shape``) within ``depth`` 6-steps of
    the outside of a hull that holds them (every hull for ``owner`` -1, the hull without camera j for owner
    j). A shell one voxel thick leaves gaps between the footprints where a ray grazes a voxel's corner."""
    pad = depth + 1
    grid = np.zeros(tuple(int(n) + 2 * pad for n in shape), np.int16)  # 0: none, 1: every hull, j + 2: owner j
    at = index + pad
    grid[tuple(at.T)] = owner + 2
    mine = owner + 2
    steps = [(axis, step) for axis in range(3) for step in (-1, 1)]
    inside = np.ones(len(index), bool)
    for axis, step in steps:
        nb = at.copy()
        nb[:, axis] += step
        other = grid[tuple(nb.T)]
        inside &= (other == 1) | ((other == mine) & (mine > 1))
    for _ in range(depth - 1):
        deep = np.zeros(grid.shape, bool)
        deep[tuple(at.T)] = inside
        for axis, step in steps:
            nb = at.copy()
            nb[:, axis] += step
            inside = inside & deep[tuple(nb.T)]
    return ~inside


def _unexplained(mask, drawn, tolerance_px: int) -> int:
    """Silhouette pixels farther than ``tolerance_px`` (chessboard distance) from the drawn silhouette."""
    if tolerance_px > 0:
        drawn = ndimage.binary_dilation(drawn, np.ones((3, 3), bool), iterations=tolerance_px)
    return int(np.count_nonzero(mask & ~drawn))


def measure_frame(cameras, masks, carving, *, device=None, factor: int | None = None,
                  person_px: int = PERSON_PX, tolerance_px: int = TOLERANCE_PX, voxel_px: float = 1.0,
                  bounds=None, context=None, keep=(), defer: bool = False):
    """Measure one frame (module docstring).

    cameras: K Camera; masks: (K, H, W) 0/1, each camera using its own top-left width x height; carving: (K,)
    bool, the cameras whose silhouettes build the hulls (the others are only measured); factor: the working
    downsampling (None: :func:`working_factor`); bounds: the person's box (None: :func:`person_box`);
    context: a dict this call fills with the frame's integral images and box, reused when it is passed again
    (a second measurement of the same frame with fewer carving cameras); keep: cameras whose silhouette and
    leave-one-out prediction are returned (``FrameCounts.views``). Returns a :class:`FrameCounts`, or None
    when the silhouettes carve to nothing; defer=True: the device part (the carves) done, a function of no
    arguments that does the host part (NumPy only: it may run in another thread) and returns that.
    """
    wp = warp()
    device = resolve_device(device)
    cameras = list(cameras)
    K = len(cameras)
    if K > MAX_CAMERAS:
        raise InputError(f"check: at most {MAX_CAMERAS} cameras but got {K}")
    masks = np.asarray(masks)
    full = [masks[k, : c.height, : c.width] for k, c in enumerate(cameras)]
    present = np.array([bool(m.any()) for m in full])
    carving = np.asarray(carving, bool) & present
    context = {} if context is None else context
    if "sat" not in context:
        context["sat"] = integral_images(masks, cameras, device)
        context["cams"] = camera_args(cameras, device)
    sat, cams_arg = context["sat"], context["cams"]
    if bounds is None:
        if "bounds" not in context:
            context["bounds"] = person_box(cams_arg, sat, cameras, present, device)
        bounds = context["bounds"]
    if bounds is None:
        return (lambda: None) if defer else None
    factor = working_factor(masks, cameras, person_px) if factor is None else int(factor)
    scams = [c.scaled(factor) for c in cameras]

    # voxels one working pixel wide at the box centre (the median over the cameras)
    centre = np.asarray(bounds, float).mean(0)
    h = voxel_px * float(np.median([np.linalg.norm(c.center - centre) / max(c.K[0, 0], c.K[1, 1]) for c in scams]))
    extent = np.asarray(bounds[1], float) - np.asarray(bounds[0], float)
    h = max(h, float((np.prod(extent) / MAX_VOXELS) ** (1 / 3)))
    # the voxels some leave-one-out hull may hold: a carve at twice the voxel size with the conservative
    # footprint test, missed by at most one camera (it holds every finer voxel the centre test keeps, but for
    # a sliver along an image border), then the centre test of its 8 sub-voxels per camera
    coarse = VoxelGrid.from_bounds(bounds[0], bounds[1], math.ceil(extent.max() / (2 * h)),
                                   multiple=COARSE_FACTOR)
    active = wp.array(carving.astype(np.int32), dtype=wp.int32, device=device)
    cells = classify_cells(cams_arg, active, sat, coarse, COARSE_FACTOR, 1, MIN_VIEWS)
    occ = carve_voxels(cams_arg, active, sat, coarse, cells, COARSE_FACTOR, 1, MIN_VIEWS).numpy()

    def host_part():
        return _count_unexplained(occ, coarse, cameras, scams, masks, full, present, carving, bounds, factor,
                                  tolerance_px, keep)
    return host_part if defer else host_part()


def _count_unexplained(occ, coarse, cameras, scams, masks, full, present, carving, bounds, factor, tolerance_px,
                       keep) -> FrameCounts:
    """:func:`measure_frame`'s host part, from the coarse carve's occupancy ``occ`` (NumPy only)."""
    K = len(cameras)
    small = downsample_masks(masks, factor)
    smalls = [small[k, : c.height, : c.width] != 0 for k, c in enumerate(scams)]
    h = 0.5 * coarse.voxel_size
    idx = np.argwhere(occ)
    corner = np.array([[dz, dy, dx] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)])  # [z, y, x] order
    fine = (2 * idx[:, None, :] + corner[None]).reshape(-1, 3)
    centres = (coarse.origin - 0.5 * h + fine[:, ::-1] * h).astype(np.float32)
    bits, seen_by = reject_bits(centres, cameras, full, carving)
    # in every hull: rejected by none, seen by MIN_VIEWS; in the hull without j only: rejected by j alone and
    # seen by MIN_VIEWS others
    single = (bits != 0) & ((bits & (bits - np.uint64(1))) == 0)
    held = ((bits == 0) & (seen_by >= MIN_VIEWS)) | (single & (seen_by >= MIN_VIEWS + 1))
    fine, centres, bits = fine[held], centres[held], bits[held]
    owner = np.full(len(bits), -1, np.int64)  # -1: in every hull; j: only in the hull without camera j
    one = bits != 0
    owner[one] = np.round(np.log2(bits[one].astype(np.float64))).astype(np.int64)
    # the silhouette of a solid is the projection of its surface: only the voxels on the surface of a hull
    # that holds them are drawn
    surface = _on_surface(fine, owner, 2 * np.array(occ.shape))
    centres, owner = centres[surface], owner[surface]

    unexplained = np.zeros((K + 1, K))
    pixels = np.array([float(m.sum()) if present[k] else 0.0 for k, m in enumerate(smalls)])
    overlap, union = np.zeros(K), np.zeros(K)
    views = {}
    pad = tolerance_px + 1
    for i, cam in enumerate(scams):
        if not pixels[i]:
            continue
        rows, cols, vox = footprints(cam, centres, h)
        who = owner[vox]
        # everything below works in the window around the silhouette and what the hulls draw
        mask = smalls[i]
        mr, mc = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        y0 = max(min(mr[0], rows.min(initial=mr[0])) - pad, 0)
        y1 = min(max(mr[-1], rows.max(initial=mr[-1])) + pad + 1, cam.height)
        x0 = max(min(mc[0], cols.min(initial=mc[0])) - pad, 0)
        x1 = min(max(mc[-1], cols.max(initial=mc[-1])) + pad + 1, cam.width)
        mask = mask[y0:y1, x0:x1]
        shape = mask.shape
        pix = (rows - y0) * shape[1] + (cols - x0)
        every = np.zeros(shape[0] * shape[1], bool)
        every[pix[who < 0]] = True
        base = every.reshape(shape)
        unexplained[K, i] = _unexplained(mask, base, tolerance_px)
        extra = set(np.unique(who[who >= 0]).tolist())
        for j in range(K):
            drawn = base
            if j in extra:
                drawn = every.copy()
                drawn[pix[who == j]] = True
                drawn = drawn.reshape(shape)
                unexplained[j, i] = _unexplained(mask, drawn, tolerance_px)
            else:
                unexplained[j, i] = unexplained[K, i]
            if j == i:  # the leave-one-out prediction (the full hull for a camera that does not carve)
                overlap[i] = np.count_nonzero(mask & drawn)
                union[i] = np.count_nonzero(mask | drawn)
                if i in keep:
                    views[i] = (mask, drawn, (cam.K[0, 2] - x0, cam.K[1, 2] - y0), float(cam.K[0, 0]))
    return FrameCounts(unexplained, pixels, overlap, union, factor, float(h), np.asarray(bounds, float), views)
