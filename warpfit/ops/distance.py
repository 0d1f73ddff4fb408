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
int64 cross-multiplication). Two launch sequences, the same distances (ties between equidistant sites may pick
different feature indices):

- ``method="lines"`` (the CPU default): one thread per line, O(N); the last pass walks contiguous memory.
- ``method="pba"`` (the CUDA default): the 1D pass along the outermost spatial axis in one kernel with the
  segment summaries in shared memory (lines up to 1024; longer ones use chunk summaries with a site bit mask),
  then the last pass along the contiguous axis by parallel banding (Cao et al. 2010) in shared memory, whose
  cost does not grow with the distances: ``PBA_BANDS`` threads per line build the lower envelopes of their
  bands, merge them pairwise in log2(bands) rounds, and colour their band from the merged envelope. The middle
  pass in 3D, and last-pass lines longer than ``TILE_LINE`` (1024, e.g. 1920 px video rows), use banded
  kernels: ``BAND``-element bands, the nearest site at each band start found by an outward search, then FH per
  band over the sites between its two boundary argmins.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ShapeError
from ..runtime import kernels, resolve_device, warp
from ..validate import _fmt_shape, check_ndim

distance_kernels = kernels("distance")

__all__ = ["DistanceTransform", "SilhouetteCost", "distance_transform", "silhouette_cost"]

_MAX_SIDE = 4096  # keeps squared distances (<= 3 * 4096^2) and breakpoint numerators inside int32
_MAX_ELEMENTS = 2**31 - 1  # feature indices are flat int32

_METHODS = ("auto", "lines", "pba")  # see the module docstring
BAND = 32  # elements per band of the banded pba passes; <= 32 so each chunk's sites fit one bit-mask word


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


def _line_set(full_shape, axis: int):
    """Lines along ``axis`` of a contiguous buffer of ``full_shape``; returns (LineSet, number of lines)."""
    stride = int(np.prod(full_shape[axis + 1 :], dtype=np.int64))
    length = int(full_shape[axis])
    ls = distance_kernels.LineSet()
    ls.length = length
    ls.stride = stride
    ls.inner_count = stride
    ls.outer_stride = length * stride
    total = int(np.prod(full_shape, dtype=np.int64))
    return ls, total // length


class DistanceTransform:
    """A distance-transform plan for masks of one fixed ``shape`` on one device.

    shape: (H, W) or (K, H, W) for ``ndim=2``; (D, H, W) or (B, D, H, W) for ``ndim=3``.
    After construction ``run(masks)`` launches a fixed sequence of kernels (2 to 7 by method, shape and
    ``ndim``, plus one when ``return_indices``) into preallocated buffers and returns them:

    - ``distance``: Warp float32 array of ``shape``, pixels; ``+inf`` where the image has no site.
    - ``indices`` (only with ``return_indices``): Warp int32 array ``shape + (ndim,)``, the (row, col) --
      (z, y, x) in 3D -- of a nearest site inside the same image/volume, ``-1`` where there is none.
      For a (B, D, H, W) batch it is (B * D, H, W, 3) (Warp arrays have at most 4 dimensions).

    method: ``"auto"`` (``"lines"`` on a CPU, ``"pba"`` on CUDA), ``"lines"`` or ``"pba"`` (see the module
    docstring); either runs on any device and gives the same distances.

    ``run`` allocates nothing and never synchronises, so it can be recorded with ``wp.ScopedCapture``
    (call it once before capturing, so each mask dtype's kernel overload is compiled). The returned arrays
    are the plan's own buffers: the next ``run`` overwrites them.
    """
    def __init__(self, shape, *, ndim: int = 2, inside: bool = False, return_indices: bool = False, device=None,
                 method: str = "auto"):
        wp = warp()

        self._k = distance_kernels
        self.shape = tuple(int(d) for d in shape)
        self.ndim = int(ndim)
        self.spatial = _check_spatial("shape", self.shape, self.ndim)
        self.inside = bool(inside)
        self.return_indices = bool(return_indices)
        self.device = resolve_device(device)
        if method not in _METHODS:
            raise ShapeError(f"argument 'method' expects one of {_METHODS} but got {method!r}")
        # one thread per line suits a single-threaded CPU; a GPU needs the banded kernels' parallelism
        self.method = ("pba" if self.device.is_cuda else "lines") if method == "auto" else method
        full = self.shape if len(self.shape) == self.ndim + 1 else (1,) + self.shape
        self._full = full
        n = int(np.prod(full, dtype=np.int64))
        self.size = n
        dev = self.device
        # the 1D pass along the outermost spatial axis, the last pass along the contiguous one: lines walks
        # contiguous memory in its final pass, pba holds each final line in a shared-memory tile
        axes = list(range(len(full) - self.ndim, len(full)))
        self._passes = [_line_set(full, a) for a in axes]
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
        pba = self.method == "pba"
        ls_last = self._passes[-1][0]
        self._tile_last = pba and ls_last.length <= distance_kernels.TILE_LINE  # the last pass in edt_line_pba
        self._sq16 = None
        if self._tile_last and self.ndim == 2:
            # 2D: the 1D pass feeds the shared-memory pass directly, as int16 distances (half the traffic)
            self._sq16 = wp.empty(n, dtype=wp.int16, device=dev)
        col_max = int(distance_kernels.COL_SEGS) * int(distance_kernels.COL_WORDS) * 32
        self._column_words = pba and self._passes[0][0].length <= col_max  # the 1D pass in edt_column_words
        if pba:
            # per pass: chunk summaries of the 1D pass (first/last site and site bits per chunk), band-start
            # argmins of the banded parabola passes
            ls0, lines0 = self._passes[0]
            self._nchunks = -(-ls0.length // BAND)
            self._first = wp.empty(lines0 * self._nchunks, dtype=wp.int32, device=dev)
            self._last = wp.empty(lines0 * self._nchunks, dtype=wp.int32, device=dev)
            self._bits = wp.empty(lines0 * self._nchunks, dtype=wp.uint32, device=dev)
            self._nbands = [-(-ls.length // BAND) for ls, _ in self._passes]
            self._karg = wp.empty(max(lines * (nb + 1) for (_, lines), nb in zip(self._passes, self._nbands)),
                                  dtype=wp.int32, device=dev)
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
        pba = self.method == "pba"
        ls, lines = self._passes[0]
        sq0 = self._sq16 if self._sq16 is not None else self._sq[0]
        if self._column_words:  # one kernel, the cross-segment hand-off in shared memory
            wp.launch_tiled(k.edt_column_words, dim=[-(-lines // int(k.COL_LINES))], block_dim=int(k.COL_LANES),
                            device=dev, inputs=[flat, ls, inside, lines, wf, sq0, self._feat[0]])
        elif pba:  # chunk summaries (the mask is read once), then the fill from their bit masks
            nc = self._nchunks
            wp.launch(k.edt_chunk_sites, dim=lines * nc, device=dev,
                      inputs=[flat, ls, inside, BAND, lines, self._first, self._last, self._bits])
            wp.launch(k.edt_chunk_fill_bits, dim=lines * nc, device=dev,
                      inputs=[ls, BAND, nc, lines, self._first, self._last, self._bits, sq0, self._feat[0], wf])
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
                wp.launch_tiled(k.edt_line_pba, dim=[-(-lines // int(k.TILE_ROWS))], block_dim=int(k.PBA_LANES),
                                device=dev,
                                inputs=[sq_in, self._feat[src], ls.length, lines, wf, self._feat[dst], self._dist])
            elif pba:
                nb = self._nbands[j]
                wp.launch(k.edt_band_argmin, dim=lines * (nb + 1), device=dev,
                          inputs=[self._sq[src], ls, lines, BAND, nb, self._karg])
                wp.launch(k.edt_band_fill, dim=lines * nb, device=dev,
                          inputs=[self._sq[src], self._feat[src], ls, lines, BAND, nb, self._karg,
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


def signed_boundary_distance(masks, set_pixels):
    """Signed distance to each silhouette's boundary on the masks' device, no host copy.

    masks: wp.array (K, H, W) uint8 0/1; set_pixels: (K,) ints, each image's count of set pixels (the caller
    has them: no device sync here). Returns wp.array (K, H, W) float32 pixels: + outside, - inside, the
    boundary half a pixel from the pixel centres beside it; an empty image H + W everywhere, a full one
    -(distance to the image border + 0.5) (``warpfit.kernels.distance.signed_boundary_distance``)."""
    wp = warp()
    if not _is_warp_array(masks) or masks.dtype != wp.uint8 or masks.ndim != 3:
        got = f"a {masks.ndim}-D warp.array of {wp.types.type_repr(masks.dtype)}" if _is_warp_array(masks) \
            else type(masks).__name__
        raise ShapeError(f"argument 'masks' expects a 3-D warp.array of uint8 but got {got}")
    K, H, W = masks.shape
    n = np.asarray(set_pixels).reshape(-1)
    if n.shape != (K,):
        raise ShapeError(f"argument 'set_pixels' expects ({K},) counts (one per image) but got shape {n.shape}")
    dev = masks.device
    m = masks if masks.is_contiguous else masks.contiguous()
    outside = DistanceTransform(m.shape, device=dev).run(m)
    inside = DistanceTransform(m.shape, inside=True, device=dev).run(m)
    # per image: 0 both, 1 empty (no boundary), 2 full (the boundary is the image border)
    kind = wp.array(np.where(n == 0, 1, np.where(n == H * W, 2, 0)).astype(np.int32), dtype=wp.int32, device=dev)
    out = wp.empty((K, H, W), dtype=wp.float32, device=dev)
    wp.launch(distance_kernels.signed_boundary_distance, dim=K * H * W, device=dev,
              inputs=[outside.flatten(), inside.flatten(), m.flatten(), kind, H, W], outputs=[out.flatten()])
    return out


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

        self._k = distance_kernels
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
    warp()  # initialised before the first launch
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
