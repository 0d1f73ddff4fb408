"""Exact Euclidean distance transforms of mask batches and the paper's silhouette cost (Eq. 4-5).

Public API:

- :func:`distance_transform` -- one call, allocates its result (NumPy in -> NumPy out, Warp in -> Warp out).
- :class:`DistanceTransform` -- a plan with preallocated buffers for a fixed shape; ``run()`` only launches
  (no allocation, no host sync), so the fitter can call it every iteration or capture it in a CUDA graph.
- :func:`silhouette_cost` -- ``E = sum_k d(S_m^k, S^k) + d(S^k, S_m^k)``.

Conventions: distances in pixels (voxels), pixel centres at integer coordinates, unit spacing on every axis.
``D(T)`` is 0 on the set elements of ``T`` and the Euclidean distance to the nearest set element elsewhere;
``inside=True`` gives the distance to the nearest *unset* element instead (0 on unset elements), i.e.
``scipy.ndimage.distance_transform_edt(mask != 0)``. A mask with no site (no set element, or with
``inside=True`` no unset element) gives ``+inf`` everywhere and feature indices ``-1``.

Algorithm (``warpfit.kernels.distance``): exact separable EDT, a 1D pass then one lower-envelope-of-parabolas pass
(Felzenszwalb-Huttenlocher) per further axis, integer-exact (int32 squared distances, breakpoints compared by
int64 cross-multiplication). ``method="lines"`` (CPU default) runs one thread per line, O(N). ``"bands"`` (session
1's CUDA kernels) cuts lines into bands of ``band`` elements, one thread each: the 1D pass from per-chunk site
summaries; the parabola pass finds the exact nearest site at each band start by an outward search (stops at the
distance found), then runs FH per band over only the sites between its two boundary argmins (the argmin is
monotone along a line). ``"tiles"`` / ``"tilescan"`` (CUDA alternatives, see ``CUDA_METHOD``): the 1D pass along
the outermost spatial axis with chunk-major threads (coalesced; the chunk summaries carry a site bit mask, so the
mask is read once), then, for the last pass along the contiguous axis (lines up to ``TILE_LINE`` = 1024; longer
lines use the banded pass), two lines per 64-thread block held in a shared-memory tile (``wp.tile_load``):
band-start argmins by outward search in shared memory, handed between threads through a shared tile, then per band
FH with a global linked-list stack (``tiles``) or a direct monotone scan in shared memory (``tilescan``). In 2D
the 1D pass hands over int16 distances instead of int32 squares. ``"pba"`` (the CUDA default, 2x faster than
``tiles`` on silhouettes): the 1D and middle passes of ``tiles``, then the last pass by parallel banding (Cao et
al. 2010, phases 2-3) in shared memory, whose cost does not grow with the distances: ``PBA_BANDS`` (16) threads per
line each build the lower envelope of their band (FH stack in shared memory), neighbouring bands merge envelopes
pairwise in log2(bands) rounds (the bridge of two lower hulls), and each thread colours its band from the envelope
entry at its start, found by binary search in the compacted envelope; its 1D pass is one kernel
(:func:`edt_column_words`, ``COLUMN_WORDS``). All methods give the same distances; ties between equidistant sites
may pick different feature indices.
"""

from __future__ import annotations

import math

import numpy as np

from ..validate import _fmt_shape, check_ndim
from ..errors import ShapeError
from ..runtime import resolve_device, warp

__all__ = ["DistanceTransform", "SilhouetteCost", "distance_transform", "silhouette_cost"]

_MAX_SIDE = 4096  # keeps squared distances (<= 3 * 4096^2) and breakpoint numerators inside int32
_MAX_ELEMENTS = 2**31 - 1  # feature indices are flat int32

METHODS = ("lines", "bands", "tiles", "tilescan", "pba")
# The kernels ``method="auto"`` picks on CUDA: "pba". On an H200 (bench/results/h200_s3/bench_cuda.json, one run of
# the suite) 8 x 1004^2 body-like blobs took 0.288 ms with "pba", 0.588 with "tiles", 0.800 with "bands" and 1.30
# with "tilescan"; on 20 % salt noise 0.322 ms with "pba", 0.299 with "tilescan" (its direct scan suits short
# distances), 1.67 with "tiles". pba's row pass is 0.23 of its 0.29 ms; all exact against SciPy.
CUDA_METHOD = "pba"
# A CUDA option of pba, exact and tested on the CPU (all lanes of a block); an H100 probe of 11 builds
# (bench/results/h100_s16/pba_probe.json, session 16) picked the default:
# - COLUMN_WORDS (on): the first pass (lines <= 1024) as one kernel with the segment summaries in shared memory
#   (edt_column_words) instead of chunk summaries in global memory + a fill kernel: 0.054 ms against 0.077 on
#   blobs, 0.047 against 0.152 on noise. With it and 16 bands per line (the kernel constant PBA_BANDS) the batch
#   took 0.262 ms on blobs and 0.230 on noise, against 0.287 / 0.322 for the session-3 build on the same card;
#   session 17 (16 segments a line in edt_column_words, leaner FH / colouring / store in edt_line_pba): 0.230 /
#   0.202 ms against 0.262 / 0.229 on an H200 (bench/results/h200_s17/).
# (A last step that coloured from the merged band stacks, edt_line_pba2, with an element-strided variant, was
#   slower in every build measured, 0.32-0.56 ms on blobs in that probe; removed in session 17.)
COLUMN_WORDS = True


def _is_warp_array(x) -> bool:
    if type(x).__module__.startswith("numpy"):
        return False
    try:
        wp = warp()
    except Exception:
        return False
    return isinstance(x, wp.array)


def _check_spatial(name: str, shape, ndim: int):
    if ndim not in (2, 3):
        raise ShapeError(f"argument 'ndim' expects 2 or 3 but got {ndim!r}")
    layout = "(H, W) or (K, H, W)" if ndim == 2 else "(D, H, W) or (B, D, H, W)"

    class _S:  # check_ndim wants .ndim / .shape
        pass

    s = _S()
    s.ndim, s.shape = len(shape), tuple(shape)
    check_ndim(name, s, (ndim, ndim + 1), layout)
    if any(int(d) <= 0 for d in shape):
        raise ShapeError(f"argument '{name}' expects non-empty {layout} but got {_fmt_shape(shape)}")
    spatial = tuple(int(d) for d in shape[-ndim:])
    if max(spatial) > _MAX_SIDE:
        raise ShapeError(
            f"argument '{name}' expects spatial sides <= {_MAX_SIDE} but got {_fmt_shape(shape)}"
        )
    if int(np.prod(shape, dtype=np.int64)) > _MAX_ELEMENTS:
        raise ShapeError(f"argument '{name}' expects fewer than 2^31 elements but got {_fmt_shape(shape)}")
    return spatial


def _line_set(kernels, full_shape, axis: int):
    """Lines along ``axis`` of a contiguous buffer of ``full_shape``; returns (LineSet, number of lines)."""
    stride = int(np.prod(full_shape[axis + 1 :], dtype=np.int64))
    length = int(full_shape[axis])
    ls = kernels.LineSet()
    ls.length = length
    ls.stride = stride
    ls.inner_count = stride
    ls.outer_stride = length * stride
    total = int(np.prod(full_shape, dtype=np.int64))
    return ls, total // length


class DistanceTransform:
    """A distance-transform plan for masks of one fixed ``shape`` on one device.

    shape: (H, W) or (K, H, W) for ``ndim=2``; (D, H, W) or (B, D, H, W) for ``ndim=3``.
    After construction ``run(masks)`` launches a fixed sequence of kernels (2 to 7 by method and ``ndim``, plus
    one when ``return_indices``) into preallocated buffers and returns them:

    - ``distance``: Warp float32 array of ``shape``, pixels; ``+inf`` where the image has no site.
    - ``indices`` (only with ``return_indices``): Warp int32 array ``shape + (ndim,)``, the (row, col) --
      (z, y, x) in 3D -- of a nearest site inside the same image/volume, ``-1`` where there is none.
      For a (B, D, H, W) batch it is (B * D, H, W, 3) (Warp arrays have at most 4 dimensions).

    method: ``"auto"`` (``"lines"`` on a CPU, ``CUDA_METHOD`` on CUDA), ``"lines"``, ``"bands"``, ``"tiles"``,
    ``"tilescan"`` or ``"pba"`` (see the module docstring); band: chunk/band length of the banded passes
    (elements; the tiles/pba last pass picks its own).

    ``run`` allocates nothing and never synchronises, so it can be recorded with ``wp.ScopedCapture``
    (call it once before capturing, so each mask dtype's kernel overload is compiled). The returned arrays
    are the plan's own buffers: the next ``run`` overwrites them.
    """

    def __init__(self, shape, *, ndim: int = 2, inside: bool = False, return_indices: bool = False, device=None,
                 method: str = "auto", band: int = 32):
        wp = warp()
        from ..kernels import distance as kernels

        self._k = kernels
        self.shape = tuple(int(d) for d in shape)
        self.ndim = int(ndim)
        self.spatial = _check_spatial("shape", self.shape, self.ndim)
        self.inside = bool(inside)
        self.return_indices = bool(return_indices)
        self.device = resolve_device(device)
        if method not in ("auto",) + METHODS:
            raise ShapeError(f"argument 'method' expects 'auto' or one of {METHODS} but got {method!r}")
        # one thread per line suits a single-threaded CPU; a GPU needs the banded kernels' parallelism
        self.method = (CUDA_METHOD if self.device.is_cuda else "lines") if method == "auto" else method
        self.band = int(band)
        if self.band < 1:
            raise ShapeError(f"argument 'band' expects a positive integer but got {band!r}")
        full = self.shape if len(self.shape) == self.ndim + 1 else (1,) + self.shape
        self._full = full
        n = int(np.prod(full, dtype=np.int64))
        self.size = n
        dev = self.device
        # bands (GPU): the 1D pass along the contiguous last axis, then the parabola passes along strided axes,
        # where adjacent threads are adjacent lines (coalesced). lines (CPU): the reverse, so the parabola pass
        # that ends the transform walks contiguous memory (about 2x faster single-threaded).
        # tiles (GPU): the 1D pass along the outermost spatial axis (coalesced, line_fastest), the last pass
        # along the contiguous axis with each line in shared memory (edt_line_tile), so the lines order.
        axes = list(range(len(full) - 1, len(full) - 1 - self.ndim, -1))
        if self.method in ("lines", "tiles", "tilescan", "pba"):
            axes = axes[::-1]
        self._passes = [_line_set(kernels, full, a) for a in axes]
        self._sq = [wp.empty(n, dtype=wp.int32, device=dev) for _ in range(2 if self.ndim == 3 else 1)]
        self._v = wp.empty(n, dtype=wp.int32, device=dev)
        self._zn = wp.empty(n, dtype=wp.int32, device=dev)
        self._zd = wp.empty(n, dtype=wp.int32, device=dev)
        self._dist = wp.empty(n, dtype=wp.float32, device=dev)
        self.distance = self._dist.reshape(self.shape)
        if self.return_indices:
            self._feat = [wp.empty(n, dtype=wp.int32, device=dev) for _ in range(2)]
            self._coords = wp.empty((n, self.ndim), dtype=wp.int32, device=dev)
            ishape = self.shape + (self.ndim,)
            if len(ishape) > 4:  # Warp arrays have at most 4 dims: (B, D, H, W, 3) -> (B * D, H, W, 3)
                ishape = (self.shape[0] * self.shape[1],) + self.shape[2:] + (self.ndim,)
            self.indices = self._coords.reshape(ishape)
        else:
            dummy = wp.empty(1, dtype=wp.int32, device=dev)
            self._feat = [dummy, dummy]
            self._coords = None
            self.indices = None
        ls_last = self._passes[-1][0]
        self._tiles = self.method in ("tiles", "tilescan", "pba")
        self._tile_last = self._tiles and ls_last.stride == 1 and ls_last.length <= kernels.TILE_LINE
        if self._tile_last:
            # about 31 bands per line: its 32 band-start searches fill one warp (a block holds TILE_ROWS lines)
            self._tile_band = max(4, -(-ls_last.length // 31))
        self._sq16 = None
        if self._tile_last and self.ndim == 2:
            # 2D: the 1D pass feeds the shared-memory pass directly, as int16 distances (half the traffic)
            self._sq16 = wp.empty(n, dtype=wp.int16, device=dev)
        if self.method != "lines":
            # per pass: chunk/band summaries (first/last site per chunk; argmin per band start)
            ls0, lines0 = self._passes[0]
            self._nchunks = -(-ls0.length // self.band)
            self._first = wp.empty(lines0 * self._nchunks, dtype=wp.int32, device=dev)
            self._last = wp.empty(lines0 * self._nchunks, dtype=wp.int32, device=dev)
            self._nbands = [-(-ls.length // self.band) for ls, _ in self._passes]
            self._karg = wp.empty(max(lines * (nb + 1) for (_, lines), nb in zip(self._passes, self._nbands)),
                                  dtype=wp.int32, device=dev)
        self._dummy_u = wp.empty(1, dtype=wp.uint32, device=dev)
        # tiles/pba, lines of <= 1024 along the first (strided) axis: the one-kernel 1D pass (edt_column_words)
        col_max = int(kernels.COL_SEGS) * int(kernels.COL_WORDS) * 32
        self._column_words = COLUMN_WORDS and self._tiles and self._passes[0][0].length <= col_max
        # tiles with chunks of <= 32: the chunk summaries carry a site bit mask, and the 1D fill reads no mask
        self._bits = None
        if self._tiles and self.band <= 32:
            self._bits = wp.empty(self._first.shape[0], dtype=wp.uint32, device=dev)
        self._dummy_f = wp.empty(1, dtype=wp.float32, device=dev)
        self._dummy_i = wp.empty(1, dtype=wp.int32, device=dev)

    def _check_masks(self, masks):
        wp = warp()
        if not isinstance(masks, wp.array):
            raise ShapeError(f"argument 'masks' expects a warp.array but got {type(masks).__name__}")
        if tuple(masks.shape) != self.shape:
            raise ShapeError(
                f"argument 'masks' expects shape {_fmt_shape(self.shape)} but got {_fmt_shape(masks.shape)}"
            )
        if masks.device != self.device:
            raise ShapeError(f"argument 'masks' expects device {self.device} but got {masks.device}")
        if not masks.is_contiguous:
            raise ShapeError("argument 'masks' expects a contiguous warp.array")
        if hasattr(masks.dtype, "_shape_"):  # vector/matrix dtypes
            raise ShapeError(f"argument 'masks' expects a scalar dtype but got {masks.dtype.__name__}")

    def run(self, masks):
        """masks: warp.array of ``shape`` on the plan's device, any scalar dtype, nonzero = set.
        Returns ``distance`` or ``(distance, indices)`` (the plan's buffers)."""
        wp = warp()
        self._check_masks(masks)
        k = self._k
        flat = masks.flatten()
        wf = 1 if self.return_indices else 0
        dev = self.device
        inside = 1 if self.inside else 0
        bands = self.method != "lines"
        ls, lines = self._passes[0]
        if self._column_words:  # one kernel, the cross-segment hand-off in shared memory
            sq0 = self._sq16 if self._sq16 is not None else self._sq[0]
            wp.launch_tiled(k.edt_column_words, dim=[-(-lines // int(k.COL_LINES))], block_dim=int(k.COL_LANES),
                            device=dev, inputs=[flat, ls, inside, lines, wf, sq0, self._feat[0]])
        elif bands:
            nc, band = self._nchunks, self.band
            lf = 1 if self._tiles else 0  # tiles: chunk-major threads, coalesced on a strided axis
            sq0 = self._sq16 if self._sq16 is not None else self._sq[0]
            use_bits = self._bits is not None
            wp.launch(k.edt_chunk_sites, dim=lines * nc, device=dev,
                      inputs=[flat, ls, inside, band, nc, lines, lf, self._first, self._last,
                              1 if use_bits else 0, self._bits if use_bits else self._dummy_u])
            if use_bits:  # the mask is read once: the fill works from the chunk bit masks
                wp.launch(k.edt_chunk_fill_bits, dim=lines * nc, device=dev,
                          inputs=[ls, band, nc, lines, self._first, self._last, self._bits, sq0, self._feat[0], wf])
            else:
                wp.launch(k.edt_chunk_fill, dim=lines * nc, device=dev,
                          inputs=[flat, ls, inside, band, nc, lines, lf, self._first, self._last, sq0,
                                  self._feat[0], wf])
        elif ls.stride > 1 and not dev.is_cuda:  # one thread per outer block: only for a (serial) CPU
            wp.launch(k.edt_first_pass_sweep, dim=self.size // ls.outer_stride, device=dev,
                      inputs=[flat, ls, inside, self._v, self._sq[0], self._feat[0], wf])
        else:
            wp.launch(k.edt_first_pass, dim=lines, device=dev,
                      inputs=[flat, ls, inside, self._sq[0], self._feat[0], wf])
        src = 0
        for j, (ls, lines) in enumerate(self._passes[1:], start=1):
            final = 1 if j == len(self._passes) - 1 else 0
            dst = 1 - src
            outs = [self._dummy_i if final else self._sq[dst], self._feat[dst], self._dist if final else self._dummy_f]
            if final and self._tile_last:
                sq_in = self._sq16 if self._sq16 is not None else self._sq[src]
                rows = int(k.TILE_ROWS)
                if self.method == "pba":
                    wp.launch_tiled(k.edt_line_pba, dim=[-(-lines // rows)], block_dim=int(k.PBA_LANES), device=dev,
                                    inputs=[sq_in, self._feat[src], ls.length, lines, wf, self._feat[dst], self._dist])
                else:
                    wp.launch_tiled(k.edt_line_tile, dim=[-(-lines // rows)], block_dim=32 * rows, device=dev,
                                    inputs=[sq_in, self._feat[src], ls.length, lines, self._tile_band,
                                            1 if self.method == "tilescan" else 0, wf,
                                            self._v, self._zn, self._zd, self._feat[dst], self._dist])
            elif bands:
                nb = self._nbands[j]
                wp.launch(k.edt_band_argmin, dim=lines * (nb + 1), device=dev,
                          inputs=[self._sq[src], ls, lines, self.band, nb, self._karg])
                wp.launch(k.edt_band_fill, dim=lines * nb, device=dev,
                          inputs=[self._sq[src], self._feat[src], ls, lines, self.band, nb, self._karg,
                                  self._v, self._zn, self._zd, wf, final, *outs])
            else:
                wp.launch(k.edt_parabola_pass, dim=lines, device=dev,
                          inputs=[self._sq[src], self._feat[src], ls, self._v, self._zn, self._zd, wf, final, *outs])
            src = dst
        if not self.return_indices:
            return self.distance
        sp = (0,) * (3 - self.ndim) + self.spatial
        wp.launch(k.edt_feature_coords, dim=self.size, device=dev,
                  inputs=[self._feat[src], int(np.prod(self.spatial)), self.ndim, wp.vec3i(*sp), self._coords])
        return self.distance, self.indices


def _host_masks(name: str, masks) -> np.ndarray:
    a = np.asarray(masks)
    if a.dtype == object or a.dtype.kind not in "biuf":
        raise ShapeError(f"argument '{name}' expects a numeric or bool array but got dtype {a.dtype}")
    return np.ascontiguousarray(a != 0).view(np.uint8)


def distance_transform(masks, *, ndim: int = 2, inside: bool = False, return_indices: bool = False, device=None):
    """Exact Euclidean distance transform of a mask batch.

    masks: ndim=2: (H, W) or (K, H, W); ndim=3: (D, H, W) or (B, D, H, W). Any dtype, nonzero = set
        (bool, uint8 0/1, uint8 0/255, ...). Sides up to 4096.
    inside: False -> distance to the nearest set element (0 on the mask); True -> distance to the nearest
        unset element (0 off the mask).
    return_indices: also return, per element, the coordinates of a nearest site in its own image:
        int32 ``masks.shape + (ndim,)``, (row, col) in 2D, (z, y, x) in 3D; ``-1`` where there is no site.
    device: where to compute; NumPy input defaults to Warp's preferred device, a Warp array stays on its own.

    Returns float32 distances of ``masks.shape`` in pixels (``+inf`` in an image without any site), or
    ``(distances, indices)``. NumPy in -> NumPy out; Warp array in -> Warp arrays out (no host copy).
    """
    wp = warp()
    if _is_warp_array(masks):
        dev = masks.device if device is None else resolve_device(device)
        if dev != masks.device:
            raise ShapeError(f"argument 'masks' is on {masks.device} but device={dev} was requested")
        _check_spatial("masks", masks.shape, ndim)
        if not masks.is_contiguous:
            masks = masks.contiguous()
        plan = DistanceTransform(masks.shape, ndim=ndim, inside=inside, return_indices=return_indices, device=dev)
        return plan.run(masks)
    a = _host_masks("masks", masks)
    _check_spatial("masks", a.shape, ndim)
    dev = resolve_device(device)
    plan = DistanceTransform(a.shape, ndim=ndim, inside=inside, return_indices=return_indices, device=dev)
    out = plan.run(wp.array(a, dtype=wp.uint8, device=dev))
    if return_indices:
        return out[0].numpy(), out[1].numpy().reshape(a.shape + (ndim,))
    return out.numpy()


def _cost_terms(sums: np.ndarray, delta: float):
    """sums: (K, 4) float64 [sum S_m D(S), sum S D(S_m), |S_m|, |S|] -> per-camera E_k (K,) float64."""
    per = np.zeros(len(sums), dtype=np.float64)
    for k, (a, b, nm, no) in enumerate(sums):
        t1 = a / nm**delta if nm > 0 else 0.0  # empty source: the sum is empty -> 0
        t2 = b / no**delta if no > 0 else 0.0
        per[k] = t1 + t2  # a non-empty source over an empty target carries +inf
    return per


def _cost_masks(name: str, masks, device):
    wp = warp()
    if _is_warp_array(masks):
        m = masks if masks.is_contiguous else masks.contiguous()
    else:
        m = _host_masks(name, masks)
    _check_spatial(name, m.shape, 2)
    if isinstance(m, wp.array):
        if device is not None and m.device != device:
            raise ShapeError(f"argument '{name}' is on {m.device} but device {device} was requested")
        return m
    return wp.array(m, dtype=wp.uint8, device=device)


class SilhouetteCost:
    """The paper's cost against fixed observed silhouettes, reusable every iteration (Eq. 4-5).

    observed_masks: (K, H, W) or (H, W), any dtype, nonzero = set (NumPy or Warp). Its distance field is
    computed once here. ``run(model_masks)`` (a Warp array of the same shape on ``device``) launches the
    model's distance transform and the per-row reduction into preallocated buffers -- no allocation, no host
    sync, so it can be graph-captured; ``result()`` then syncs and returns (total, per_camera (K,) float64).
    """

    def __init__(self, observed_masks, delta: float = 1.5, *, device=None):
        wp = warp()
        from ..kernels import distance as kernels

        self._k = kernels
        try:
            self.delta = float(delta)
        except (TypeError, ValueError):
            raise ShapeError(f"argument 'delta' expects a number but got {delta!r}") from None
        if not math.isfinite(self.delta):
            raise ShapeError(f"argument 'delta' expects a finite number but got {delta}")
        if device is None and _is_warp_array(observed_masks):
            device = observed_masks.device
        self.device = resolve_device(device)
        self.observed = _cost_masks("observed_masks", observed_masks, self.device)
        self.shape = tuple(self.observed.shape)
        self._obs_dist = DistanceTransform(self.shape, device=self.device).run(self.observed)
        self._plan = DistanceTransform(self.shape, device=self.device)
        h, w = self.shape[-2:]
        self._k_count = 1 if len(self.shape) == 2 else self.shape[0]
        self.sums = wp.empty((self._k_count * h, 4), dtype=wp.float64, device=self.device)

    def run(self, model_masks):
        """model_masks: Warp array of the observed shape on this device; returns ``sums`` (K * H, 4) float64
        per image row: [sum S_m D(S), sum S D(S_m), |S_m|, |S|]."""
        wp = warp()
        d_model = self._plan.run(model_masks)  # checks shape / device / dtype
        wp.launch(self._k.silhouette_row_sums, dim=self.sums.shape[0], device=self.device,
                  inputs=[model_masks.flatten(), self.observed.flatten(), d_model.flatten(),
                          self._obs_dist.flatten(), self.shape[-1], self.sums])
        return self.sums

    def result(self):
        """(total: float, per_camera: (K,) float64) of the last ``run`` (synchronises through the copy)."""
        per = _cost_terms(self.sums.numpy().reshape(self._k_count, -1, 4).sum(axis=1), self.delta)
        return float(per.sum()), per


def silhouette_cost(model_masks, observed_masks, delta: float = 1.5, *, device=None):
    """The paper's silhouette cost, Eq. 4-5, with exact distance transforms.

    model_masks, observed_masks: (K, H, W) or (H, W), any dtype, nonzero = set; NumPy or Warp arrays
        (both on one device). d(S, T) = sum_ij S_ij D_ij(T) / (sum_ij S_ij)^delta, D(T) the distance to T's
        nearest pixel (pixels); E = sum_k d(S_m^k, S^k) + d(S^k, S_m^k).
    Empty masks: a term with an empty source S is 0 (empty sum); a non-empty S against an empty target T is
        +inf. So a camera where both masks are empty costs 0, and one where exactly one is empty costs +inf.
    For repeated calls against the same observed masks use :class:`SilhouetteCost`.

    Returns (total: float, per_camera: (K,) float64 ndarray).
    """
    wp = warp()
    if device is None:
        for m in (model_masks, observed_masks):
            if _is_warp_array(m):
                device = m.device
                break
    dev = resolve_device(device)
    mm = _cost_masks("model_masks", model_masks, dev)
    om = _cost_masks("observed_masks", observed_masks, dev)
    if tuple(mm.shape) != tuple(om.shape):
        raise ShapeError(
            f"argument 'observed_masks' expects the shape of 'model_masks' {_fmt_shape(mm.shape)} "
            f"but got {_fmt_shape(om.shape)}"
        )
    cost = SilhouetteCost(om, delta, device=dev)
    cost.run(mm)
    return cost.result()
