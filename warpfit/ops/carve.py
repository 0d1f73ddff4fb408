"""Visual-hull carving launchers (kernels in ``warpfit.kernels.carve``) and the :class:`VoxelGrid` host class.

Pipeline of :func:`carve`: masks -> integral images (``integral_images``) -> automatic bounds (two 32^3 carves
of a box around the camera ring, unless ``bounds`` is given) -> coarse cells of 4^3 voxels classified as
empty / full / boundary (``classify_cells``) -> only the boundary cells carved voxel by voxel
(``carve_voxels``). The result equals a dense carve at the fine resolution (coarse decisions are made on
footprints padded by one pixel, so they are never less conservative than the fine test).

Two voxel tests: the conservative footprint test (default of :func:`carve`: the hull contains everything the
masks show) and the classic centre test (``conservative=False``, the default of ``warpfit hull``: tighter).

Rules (details in the kernel module's docstring): a voxel survives when it is seen by at least
``min_views`` active cameras and at most ``tolerance`` of them find no silhouette pixel in its projected
footprint. A camera that cannot see a voxel (behind it, or the footprint not wholly inside its image) never
carves it: a person cut by one camera's image border keeps the parts that camera did not record. A camera
whose mask is empty is skipped with a warning (it would carve everything away) and listed in
``VoxelGrid.skipped``.

Memory: dense uint8 occupancy, nx * ny * nz bytes: 16 MB at 256^3, 128 MB at 512^3 (fine on a GPU, slow on
the CPU); integral images are (K, H + 1, W + 1) int32 (32 MB for 8 cameras at 1004 x 1004).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ..capture.cameras import camera_args
from ..errors import InputError, ShapeError
from ..runtime import kernels, resolve_device, warp
from ..validate import as_float_array, check_mask_batch, check_positive_int

carve_kernels = kernels("carve")

COARSE_FACTOR = 4  # fine voxels per coarse cell edge
BOUNDS_RESOLUTION = 32  # voxels along the longest axis of the automatic-bounds pass
MAX_VOXELS = 1024**3  # refuse grids past 1 GB of occupancy
SAT_SEGMENT = 32  # pixels per row segment of the integral-image row pass


@dataclass
class VoxelGrid:
    """A carved occupancy grid.

    occupancy: (nz, ny, nx) uint8 0/1 NumPy array indexed [z, y, x]; origin: (3,) float64, the centre of voxel
    [0, 0, 0], metres, world frame; voxel_size: edge length, metres. Voxel [iz, iy, ix] has its centre at
    ``origin + (ix, iy, iz) * voxel_size``. skipped: names of cameras left out (empty masks).
    device_occupancy: the same occupancy as a ``wp.array3d(uint8)`` on the carving device (or None).
    """
    occupancy: np.ndarray
    origin: np.ndarray
    voxel_size: float
    skipped: list = field(default_factory=list)
    device_occupancy: object = None

    @classmethod
    def from_bounds(cls, lower, upper, resolution: int, multiple: int = 1) -> "VoxelGrid":
        """An empty grid covering the box [lower, upper] (metres) with ``resolution`` voxels along its longest
        axis; every dimension is rounded up to a multiple of ``multiple`` (the box grows at the upper end)."""
        lower = as_float_array("bounds[0]", lower, (3,))
        upper = as_float_array("bounds[1]", upper, (3,))
        extent = upper - lower
        if np.any(extent <= 0):
            raise InputError(f"argument 'bounds' expects lower < upper on every axis but got {lower} .. {upper}")
        h = float(extent.max()) / resolution
        dims = np.maximum(np.ceil(extent / h - 1e-9).astype(int), 1)
        dims = -(-dims // multiple) * multiple
        if int(np.prod(dims)) > MAX_VOXELS:
            raise InputError(f"grid of {dims.tolist()} voxels is too large (at most {MAX_VOXELS})")
        occ = np.zeros((dims[2], dims[1], dims[0]), dtype=np.uint8)
        return cls(occ, lower + 0.5 * h, h)

    @property
    def dims(self) -> tuple[int, int, int]:
        """(nx, ny, nz)."""
        nz, ny, nx = self.occupancy.shape
        return nx, ny, nz

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) outer box of the grid (lower corner of voxel 0, upper corner of the last voxel), metres."""
        lo = self.origin - 0.5 * self.voxel_size
        return np.stack([lo, lo + np.array(self.dims) * self.voxel_size])

    @property
    def volume(self) -> float:
        """Occupied volume, cubic metres."""
        return float(np.count_nonzero(self.occupancy)) * self.voxel_size**3

    def centers(self, occupied: bool = True) -> np.ndarray:
        """(N, 3) float64 centres (x, y, z), metres, of the occupied voxels (all voxels if not ``occupied``)."""
        if occupied:
            iz, iy, ix = np.nonzero(self.occupancy)
        else:
            iz, iy, ix = np.indices(self.occupancy.shape).reshape(3, -1)
        return self.origin + np.stack([ix, iy, iz], axis=1) * self.voxel_size

    def occupied_bounds(self) -> np.ndarray | None:
        """(2, 3) box (voxel faces) around the occupied voxels, metres; None when nothing is occupied."""
        idx = np.argwhere(self.occupancy)
        if len(idx) == 0:
            return None
        lo = idx.min(0)[::-1]
        hi = idx.max(0)[::-1]
        return np.stack([self.origin + (lo - 0.5) * self.voxel_size, self.origin + (hi + 0.5) * self.voxel_size])

    def arg(self):
        """This grid as a ``warpfit.kernels.carve.VoxelGridArg`` struct (host value)."""
        wp = warp()

        a = carve_kernels.VoxelGridArg()
        a.origin = wp.vec3(*self.origin.astype(np.float32))
        a.voxel_size = float(self.voxel_size)
        a.dims = wp.vec3i(*self.dims)
        return a


# --------------------------------------------------------------------------------------------------------
# launchers (one per kernel)


def _as_mask_batch(masks, cameras, device):
    """masks: (K, H, W) NumPy / Warp uint8 (nonzero = person) or a list of K (H_k, W_k) arrays (padded).

    A (K, H, W) batch may be larger than a camera's image (``Capture.masks`` zero-pads smaller views right
    and bottom): each camera reads only its own width x height.
    """
    wp = warp()
    if isinstance(masks, wp.array):
        if masks.ndim != 3 or masks.dtype != wp.uint8:
            raise ShapeError(f"argument 'masks' expects a (K, H, W) uint8 Warp array but got {masks.ndim}-D {masks.dtype}")
        shape = masks.shape
        arr = masks if masks.device == device else wp.clone(masks, device=device)
    else:
        if isinstance(masks, (list, tuple)):
            parts = [check_mask_batch(f"masks[{i}]", m, allow_2d=True) for i, m in enumerate(masks)]
            if any(p.ndim != 2 for p in parts):
                raise ShapeError("argument 'masks' as a list expects (H, W) arrays")
            H = max(p.shape[0] for p in parts)
            W = max(p.shape[1] for p in parts)
            a = np.zeros((len(parts), H, W), np.uint8)
            for i, p in enumerate(parts):
                a[i, : p.shape[0], : p.shape[1]] = p != 0
            sizes = [p.shape for p in parts]
        else:
            a = check_mask_batch("masks", masks, allow_2d=False)
            a = (a != 0).astype(np.uint8) if a.dtype != np.uint8 or a.max() > 1 else np.ascontiguousarray(a)
            sizes = [a.shape[1:]] * a.shape[0]
        shape = a.shape
        if cameras is not None and isinstance(masks, (list, tuple)):
            for cam, s in zip(cameras, sizes):
                if (cam.height, cam.width) != tuple(s):
                    raise ShapeError(
                        f"camera '{cam.name}' is {cam.width} x {cam.height} but its mask is {s[1]} x {s[0]}"
                    )
        arr = wp.array(a, dtype=wp.uint8, device=device)
    if cameras is not None:
        if shape[0] != len(cameras):
            raise ShapeError(f"argument 'masks' has {shape[0]} views but {len(cameras)} cameras were given")
        for cam in cameras:
            if cam.width > shape[2] or cam.height > shape[1]:
                raise ShapeError(
                    f"camera '{cam.name}' is {cam.width} x {cam.height} but the masks are {shape[2]} x {shape[1]}"
                )
    return arr


def integral_images(masks, cameras=None, device=None, segment: int | None = None):
    """Summed-area tables of a mask batch (kernels ``carve_kernels.integral_rows``, ``carve_kernels.integral_rows_offsets``,
    ``carve_kernels.integral_cols``).

    masks: (K, H, W) uint8 (NumPy or Warp; nonzero = person) or a list of (H_k, W_k) arrays.
    Returns a ``wp.array3d(int32)`` (K, H + 1, W + 1) with ``sat[k, y, x]`` = number of person pixels in
    rows < y, columns < x. segment: pixels per row segment of the row pass (default 32 on CUDA, a whole
    row on the CPU).
    """
    wp = warp()
    device = resolve_device(device)
    m = _as_mask_batch(masks, cameras, device)
    K, H, W = m.shape
    sat = wp.zeros((K, H + 1, W + 1), dtype=wp.int32, device=device)
    # CUDA: rows in 32-pixel segments (coalesced enough), then segment offsets; CPU: one segment per row
    seg = segment if segment is not None else (SAT_SEGMENT if device.is_cuda else max(W, 1))
    seg = check_positive_int("segment", seg)
    nseg = -(-W // seg)
    seg_total = wp.empty((K, H, nseg), dtype=wp.int32, device=device)

    wp.launch(carve_kernels.integral_rows, dim=(K, H, nseg), inputs=[m, seg, sat, seg_total], device=device)
    if nseg > 1:
        wp.launch(carve_kernels.integral_rows_offsets, dim=(K, H, W), inputs=[seg, seg_total, sat], device=device)
    wp.launch(carve_kernels.integral_cols, dim=(K, W + 1), inputs=[sat], device=device)
    return sat


def _check_common(cam_args, active, sat, tolerance, min_views):
    K = cam_args.shape[0]
    if active.shape[0] != K:
        raise ShapeError(f"argument 'active' expects shape ({K},) but got ({active.shape[0]},)")
    if sat.ndim != 3 or sat.shape[0] != K:
        raise ShapeError(f"argument 'sat' expects shape ({K}, H + 1, W + 1) but got {sat.shape}")
    if not (isinstance(tolerance, (int, np.integer)) and tolerance >= 0):
        raise InputError(f"argument 'tolerance' expects an integer >= 0 but got {tolerance!r}")
    check_positive_int("min_views", min_views)


def classify_cells(cam_args, active, sat, grid: VoxelGrid, factor: int = COARSE_FACTOR, tolerance: int = 0,
                   min_views: int = 1, out=None):
    """Coarse cells of ``factor``^3 voxels of ``grid``: (nz/f, ny/f, nx/f) uint8 Warp array of
    CELL_EMPTY (0) / CELL_FULL (1) / CELL_BOUNDARY (2) (kernel ``classify_cells``).

    cam_args: ``wp.array(CameraArg)`` (K,); active: ``wp.array(int32)`` (K,) 1 = use the camera;
    sat: ``integral_images`` output on the same device. Grid dims must be multiples of ``factor``.
    """
    wp = warp()

    _check_common(cam_args, active, sat, tolerance, min_views)
    check_positive_int("factor", factor)
    nx, ny, nz = grid.dims
    if nx % factor or ny % factor or nz % factor:
        raise ShapeError(f"grid dims {grid.dims} are not multiples of factor {factor}")
    shape = (nz // factor, ny // factor, nx // factor)
    if out is None:
        out = wp.empty(shape, dtype=wp.uint8, device=sat.device)
    elif tuple(out.shape) != shape:
        raise ShapeError(f"argument 'out' expects shape {shape} but got {out.shape}")
    wp.launch(carve_kernels.classify_cells, dim=shape,
              inputs=[cam_args, active, sat, grid.arg(), factor, int(tolerance), int(min_views), out],
              device=sat.device)
    return out


def carve_voxels(cam_args, active, sat, grid: VoxelGrid, cells=None, factor: int = 0, tolerance: int = 0,
                 min_views: int = 1, out=None, centre_only: bool = False):
    """Occupancy (nz, ny, nx) uint8 Warp array of ``grid`` (kernel ``carve_voxels``).

    cells: ``classify_cells`` output for ``factor`` > 0 (coarse-to-fine: only boundary cells are tested);
    None with factor = 0 carves every voxel (dense). centre_only: test only the pixel under each voxel
    centre instead of the conservative footprint (``warpfit check`` uses it: no dilation).
    """
    wp = warp()

    _check_common(cam_args, active, sat, tolerance, min_views)
    nx, ny, nz = grid.dims
    if factor == 0:
        # dense: ``cells`` is not read (a caller may pass any array, e.g. to keep graph capture free of
        # allocations)
        if cells is None:
            cells = wp.zeros((1, 1, 1), dtype=wp.uint8, device=sat.device)
    elif cells is None:
        raise InputError("argument 'cells' is required when factor > 0")
    else:
        want = (nz // factor, ny // factor, nx // factor)
        if tuple(cells.shape) != want:
            raise ShapeError(f"argument 'cells' expects shape {want} for factor {factor} but got {cells.shape}")
    if out is None:
        out = wp.empty((nz, ny, nx), dtype=wp.uint8, device=sat.device)
    elif tuple(out.shape) != (nz, ny, nx):
        raise ShapeError(f"argument 'out' expects shape {(nz, ny, nx)} but got {out.shape}")
    wp.launch(carve_kernels.carve_voxels, dim=(nz, ny, nx),
              inputs=[cam_args, active, sat, grid.arg(), cells, int(factor), int(tolerance), int(min_views),
                                                 int(bool(centre_only)), out],
              device=sat.device)
    return out


def splat_points(points, camera, device=None, out=None):
    """Mark the nearest pixel of each projected point (kernel ``splat_points``).

    points: (N, 3) float metres (NumPy or ``wp.array(vec3)``); camera: :class:`~warpfit.capture.cameras.Camera`.
    Returns (H, W) uint8 0/1 NumPy array (a Warp array when ``out`` is a Warp array).
    """
    wp = warp()

    device = resolve_device(device)
    if not isinstance(points, wp.array):
        p = as_float_array("points", points, (None, 3), dtype=np.float32)
        points = wp.array(p, dtype=wp.vec3, device=device)
    image = out if out is not None else wp.zeros((camera.height, camera.width), dtype=wp.uint8, device=device)
    if tuple(image.shape) != (camera.height, camera.width):
        raise ShapeError(f"argument 'out' expects shape {(camera.height, camera.width)} but got {image.shape}")
    if points.shape[0] > 0:
        wp.launch(carve_kernels.splat_points, dim=points.shape[0], inputs=[points, camera.arg(), image],
                  device=device)
    return image if out is not None else image.numpy()


# --------------------------------------------------------------------------------------------------------
# the public carve


def ring_box(cameras) -> np.ndarray:
    """(2, 3) generous search box: the camera centres' centroid +- the largest centre distance from it."""
    c = np.array([cam.center for cam in cameras])
    mid = c.mean(0)
    r = float(np.linalg.norm(c - mid, axis=1).max()) if len(c) > 1 else 3.0
    r = max(r, 0.5)
    return np.stack([mid - r, mid + r])


def active_cameras(sat, cameras, exclude=()) -> tuple[np.ndarray, list]:
    """(K,) int32 use flags: cameras with an empty mask (or named in ``exclude``) are 0. Returns (flags,
    names of cameras skipped for an empty mask)."""
    totals = sat.numpy()[:, -1, -1]
    flags = np.ones(len(cameras), np.int32)
    skipped = []
    for i, cam in enumerate(cameras):
        if cam.name in exclude:
            flags[i] = 0
        elif totals[i] == 0:
            flags[i] = 0
            skipped.append(cam.name)
    return flags, skipped


def auto_bounds(cam_args, active, sat, cameras, tolerance: int = 0, margin: float = 0.05) -> np.ndarray:
    """(2, 3) box (metres) around what the silhouettes carve from :func:`ring_box` at 32^3, then again at
    32^3 inside that box, plus one coarse voxel and ``margin`` metres. Here a voxel must be seen by half of the active cameras (rounded up), so the
    cones of the one or two cameras that alone see the space near the ring do not stretch the box, and
    connected pieces smaller than a tenth of the largest are dropped. Raises InputError when nothing is left.
    """
    box = ring_box(cameras)
    n_active = int(active.numpy().sum())
    for _ in range(2):  # the second pass, inside the first box, has ~4x smaller voxels
        g = VoxelGrid.from_bounds(box[0], box[1], BOUNDS_RESOLUTION)
        occ = carve_voxels(cam_args, active, sat, g, tolerance=tolerance, min_views=max(1, -(-n_active // 2)))
        occ = occ.numpy()
        labels, n = ndimage.label(occ)
        if n > 1:
            sizes = np.bincount(labels.ravel())[1:]
            occ = np.isin(labels, 1 + np.flatnonzero(sizes >= 0.1 * sizes.max())).astype(np.uint8)
        g.occupancy = occ
        ob = g.occupied_bounds()
        if ob is None:
            raise InputError(
                "the silhouettes carve to an empty volume around the camera ring (masks empty or inconsistent, "
                "or calibration wrong); pass bounds= explicitly"
            )
        box = np.stack([ob[0] - g.voxel_size, ob[1] + g.voxel_size])
    return np.stack([box[0] - margin, box[1] + margin])


def carve(masks, cameras, bounds=None, resolution: int = 128, tolerance: int = 0, coarse_to_fine: bool = True,
          device=None, min_views: int = 1, exclude=(), keep_on_device: bool = False,
          conservative: bool = True) -> VoxelGrid:
    """Carve the visual hull of K silhouettes.

    masks: (K, H, W) uint8 0/1 (NumPy or Warp; nonzero = person), or a list of K (H_k, W_k) arrays;
    cameras: K :class:`~warpfit.capture.cameras.Camera` in the same order; bounds: (2, 3) [lower, upper] metres, or
    None for automatic bounds; resolution: voxels along the longest axis of the box (dims are rounded up to
    multiples of 4); tolerance: keep voxels missed by at most this many cameras; coarse_to_fine: classify
    4^3-voxel cells first and carve only their boundary cells (same result as dense); min_views: a voxel
    must be seen by this many active cameras; exclude: camera names to leave out; conservative: True tests
    each voxel's whole projected footprint (the hull contains everything the masks show, plus a shell of about
    a voxel), False only the pixel under its centre (the classic visual hull: tighter, may lose up to half a
    voxel at the surface and thin parts narrower than a voxel). Coarse-to-fine is exact for both tests: a
    coarse cell is decided only when its padded footprint is all-empty or all-silhouette.
    Returns a :class:`VoxelGrid` (occupancy (nz, ny, nx) uint8 indexed [z, y, x]).
    """
    wp = warp()

    device = resolve_device(device)
    cameras = list(cameras)
    if not cameras:
        raise InputError("argument 'cameras' must not be empty")
    check_positive_int("resolution", resolution, maximum=1024)
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, np.integer)) or tolerance < 0:
        raise InputError(f"argument 'tolerance' expects an integer >= 0 but got {tolerance!r}")
    sat = integral_images(masks, cameras, device)
    flags, skipped = active_cameras(sat, cameras, exclude)
    if skipped:
        warnings.warn(f"carve: camera(s) {', '.join(skipped)} have an empty mask and are skipped", stacklevel=2)
    if flags.sum() == 0:
        raise InputError("no usable camera: every mask is empty (or excluded)")
    active = wp.array(flags, dtype=wp.int32, device=device)
    cams = camera_args(cameras, device)
    if bounds is None:
        bounds = auto_bounds(cams, active, sat, cameras, tolerance)
    b = as_float_array("bounds", bounds, (2, 3))
    grid = VoxelGrid.from_bounds(b[0], b[1], resolution, multiple=COARSE_FACTOR)
    if coarse_to_fine:
        cells = classify_cells(cams, active, sat, grid, COARSE_FACTOR, tolerance, min_views)
        occ = carve_voxels(cams, active, sat, grid, cells, COARSE_FACTOR, tolerance, min_views,
                           centre_only=not conservative)
    else:
        occ = carve_voxels(cams, active, sat, grid, None, 0, tolerance, min_views, centre_only=not conservative)
    grid.occupancy = occ.numpy()
    grid.skipped = skipped
    grid.device_occupancy = occ if keep_on_device else None
    return grid
