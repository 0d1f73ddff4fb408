"""The smooth silhouette objective the fitter minimises, its adjoint (``wp.Tape``) and the exact Eq. 5 report.

The paper's cost (Eq. 4-5) on binary silhouettes, per camera k with observed mask S and model mask S_m,

    E = sum_k d(S_m, S) + d(S, S_m),      d(S, T) = sum_ij S_ij D_ij(T) / (sum_ij S_ij)^1.5,

is piecewise constant in the model parameters. For a small misalignment each term is a contour integral: the
pixels of S_m outside S form a band along the model outline whose depth is D(S) there, so
``sum S_m D(S) ~= int_{outline of S_m outside S} D_S^2 / 2 ds`` (likewise the other way round). The fitter
minimises that smooth form (``E_smooth``):

    E_smooth = sum_k w_k [ sum_{e in outline_k} sum_{s=1..n} len_e / n * rho(D+_k(m_es)^2)        (d(S_m, S))
                         + sum_{p in contour_k, p outside the model} rho(dist(p, seg_{c(p)})^2) ], (d(S, S_m))
    w_k = 1 / (2 A_k^1.5),  A_k = observed area of camera k in pixels,

* outline_k: mesh edges whose two faces face opposite ways in camera k and which lie on the outer boundary of
  the current model mask (a pixel 1.5 px beside the projected edge midpoint is background); chosen each
  evaluation (forward only, not differentiated);
* m_es: midpoint-rule samples along the projected edge; D_k: the observed mask's signed distance to its
  boundary (pixels, + outside, - inside, bilinearly sampled); D+ = D where D > 0, else the sample is skipped
  (``one_sided=True``, as Eq. 4 counts only model pixels outside S); with ``one_sided=False`` the signed D is
  used, which also pushes outline parts inside S outwards. Samples outside the image are skipped (a person
  cut by the image border is not penalised there);
* contour_k: points on the observed boundary (midpoints between 4-neighbour inside/outside pixel pairs,
  1 px of contour each); c(p): the nearest projected outline edge (exact, grid-accelerated search), found
  each evaluation (forward only); with ``one_sided`` only points on the outer side of their edge count;
* rho: ``"l2"`` (d^2), ``"huber"`` or ``"gm"`` (Geman-McClure) with ``robust_scale`` pixels;
* per vertex (:meth:`Objective.set_vertex_scales`), for a body part the masks often lose (hands, feet): the
  model-to-image samples of an outline edge whose two vertices have a saturation scale go through Geman-McClure
  of their mean scale instead of ``robust``: a part the masks lost costs about a constant (it is not pulled in),
  one near the observed outline is fitted as any other, and the image-to-model term still pulls it onto the
  outline it has.

Why one-sided by default: a mesh's contour generator zig-zags, so part of its edges lie up to a fraction of an
edge inside the true outline; the signed form pulls those outwards and the whole model swells by a fraction of
a pixel, while the two-sided image term pulls it in. Measured on the body model at 160 px (model offset along
its normals by +-0.2 px): the two-sided E_smooth rises only 17% there and its minimum is off the truth; the
one-sided one rises 70-80% and its minimum is at the truth.

Both terms have units px^3, like Eq. 4's numerator, and w_k makes them scale free as in Eq. 5, so values at
different pyramid levels compare. w_k uses the *observed* area (a constant): the smooth form has no incentive
to grow or shrink the model through the denominator. The gradient (w.r.t. vertices, and through the body
model w.r.t. shape/pose) is the exact derivative of E_smooth for the frozen selection.
"""

from __future__ import annotations

import numpy as np

from ..capture.cameras import camera_args
from ..errors import ShapeError
from ..metrics import iou
from ..ops import distance_transform, silhouette_cost
from ..ops.distance import signed_boundary_distance
from ..ops import contour as ops
from ..ops.raster import RasterPlan
from ..runtime import resolve_device, warp
from ..validate import check_mask_batch

__all__ = ["Objective", "mesh_edges", "signed_distance", "contour_points"]


def mesh_edges(faces) -> tuple[np.ndarray, np.ndarray]:
    """Unique edges of a triangle mesh and their adjacent faces.

    faces: (F, 3) int. Returns (edges (E, 2) int32 with edges[:, 0] < edges[:, 1], edge_faces (E, 2) int32:
    the first two faces holding the edge; -1 in column 1 for a border edge).
    """
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ShapeError(f"argument 'faces' expects shape (F, 3) but got {f.shape}")
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=0)
    fid = np.tile(np.arange(len(f)), 3)
    e.sort(axis=1)
    key = e[:, 0] * (int(f.max(initial=0)) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    key, e, fid = key[order], e[order], fid[order]
    first = np.ones(len(key), bool)
    first[1:] = key[1:] != key[:-1]
    starts = np.flatnonzero(first)
    edges = e[starts].astype(np.int32)
    ef = np.full((len(starts), 2), -1, np.int32)
    ef[:, 0] = fid[starts]
    nxt = starts + 1
    has2 = nxt < len(key)
    has2[has2] = ~first[nxt[has2]]
    ef[has2, 1] = fid[nxt[has2]]
    return edges, ef


def signed_distance(mask, device=None) -> np.ndarray:
    """Signed distance to a mask's boundary: (H, W) or (K, H, W) masks -> float32 pixels, + outside, - inside.

    The boundary lies half a pixel from the pixel centres next to it: outside, ``D = edt(outside) - 0.5``;
    inside, ``D = -(edt(inside) - 0.5)``, both exact (:func:`warpfit.ops.distance.signed_boundary_distance`, on
    ``device``; None: Warp's default). An empty mask gives a large constant (the camera then has weight 0);
    a full one gives -(distance to the image border + 0.5).
    """
    wp = warp()
    m = np.asarray(mask) != 0
    batch = m[None] if m.ndim == 2 else m
    K = batch.shape[0]
    dev = resolve_device(device)
    masks = wp.array(np.ascontiguousarray(batch).view(np.uint8), dtype=wp.uint8, device=dev)
    out = signed_boundary_distance(masks, np.count_nonzero(batch.reshape(K, -1), axis=1)).numpy()
    return out[0] if m.ndim == 2 else out


def contour_points(mask) -> np.ndarray:
    """Observed contour samples: midpoints between 4-neighbour inside/outside pixel pairs.

    mask: (H, W). Returns (P, 2) float32 pixel coordinates (u, v). Pairs across the image border are not
    contour (the person may continue outside the image).
    """
    m = np.asarray(mask) != 0
    rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
    if not len(rows):
        return np.zeros((0, 2), np.float32)
    # within the silhouette's box and one pixel around it (the same points in the same order, a fraction of
    # the image to scan)
    y0, x0 = max(rows[0] - 1, 0), max(cols[0] - 1, 0)
    m = m[y0: rows[-1] + 2, x0: cols[-1] + 2]
    pts = []
    dx = m[:, 1:] != m[:, :-1]
    y, x = np.nonzero(dx)
    pts.append(np.stack([x + (x0 + 0.5), (y + y0).astype(np.float64)], axis=1))
    dy = m[1:, :] != m[:-1, :]
    y, x = np.nonzero(dy)
    pts.append(np.stack([(x + x0).astype(np.float64), y + (y0 + 0.5)], axis=1))
    return np.concatenate(pts, axis=0).astype(np.float32)


class Objective:
    """The smooth silhouette objective for fixed cameras, observed masks and mesh topology.

    cameras: K :class:`~warpfit.capture.cameras.Camera` (already scaled to the masks' resolution);
    masks: (K, H, W) observed silhouettes, nonzero = person, H/W = the cameras' largest height/width;
    faces: (F, 3) int; num_vertices: V; robust: ``"l2" | "huber" | "gm"``; robust_scale: pixels at this
    resolution; samples: midpoint-rule points per outline edge; outline_offset: pixels (outline test);
    one_sided: the Eq. 4 form (see the module docstring); outline_capacity: initial outline edges per camera
    (grown when exceeded);
    grid_cell: pixels per bin of the outline grid used by the nearest-edge search (speed only);
    vertex_scales: None or (V,) pixels, see :meth:`set_vertex_scales`.

    Everything is allocated here once; an evaluation only launches (graph-capturable on CUDA):

    >>> obj = Objective(cameras, masks, faces, V, device="cpu")
    >>> e, grad = obj.value_and_grad(vertices)        # NumPy (V, 3) metres -> (float, (V, 3))

    or, inside a larger tape (the body model upstream):

    >>> tape = wp.Tape()
    >>> with tape: verts = ...                        # (V,) vec3, requires_grad
    >>> obj.evaluate(verts, tape)                     # selection (not recorded) + terms (recorded)
    >>> tape.backward(obj.total)                      # obj.total: (1,) float64
    """
    def __init__(self, cameras, masks, faces, num_vertices: int, *, device=None, robust: str = "l2",
                 robust_scale: float = 3.0, samples: int = 2, outline_offset: float = 1.5,
                 outline_capacity: int | None = None, grid_cell: float = 4.0, one_sided: bool = True,
                 vertex_scales=None):
        wp = warp()

        if robust not in ops.ROBUST:
            raise ShapeError(f"argument 'robust' expects one of {sorted(ops.ROBUST)} but got {robust!r}")
        self.device = resolve_device(device)
        self.cameras = list(cameras)
        m = check_mask_batch("masks", masks, allow_2d=False)
        K, H, W = m.shape
        if K != len(self.cameras):
            raise ShapeError(f"argument 'masks' expects {len(self.cameras)} cameras (one per camera) but got {K}")
        want = (max(c.height for c in self.cameras), max(c.width for c in self.cameras))
        if (H, W) != want:
            raise ShapeError(f"argument 'masks' expects (K, H, W) = ({K}, {want[0]}, {want[1]}) for these cameras "
                             f"but got {m.shape}")
        self.K, self.H, self.W = K, H, W
        self.observed = (m != 0).astype(np.uint8)
        self.num_vertices = int(num_vertices)
        f = np.ascontiguousarray(np.asarray(faces), dtype=np.int32)
        self.faces_np = f
        self.edges_np, self.edge_faces_np = mesh_edges(f)
        self.robust, self.robust_scale = robust, float(robust_scale)
        self.samples, self.outline_offset = int(samples), float(outline_offset)
        self.one_sided = bool(one_sided)

        dev = self.device
        self.area = self.observed.reshape(K, -1).sum(1).astype(np.float64)
        self.weights_np = np.where(self.area > 0, 0.5 / np.maximum(self.area, 1.0) ** 1.5, 0.0).astype(np.float32)
        self.observed_wp = wp.array(self.observed, dtype=wp.uint8, device=dev)
        # the observed distance fields of all cameras in one batch, made and kept on the objective's device
        self.dist = signed_boundary_distance(self.observed_wp, self.area.astype(np.int64))
        pts = [contour_points(mk) for mk in self.observed]
        P = max(1, max(len(p) for p in pts))
        pts_pad = np.zeros((K, P, 2), np.float32)
        for k, p in enumerate(pts):
            pts_pad[k, : len(p)] = p
        self.point_counts_np = np.array([len(p) for p in pts], np.int32)
        self._all_points, self.gated = pts, False  # every contour point, for gate_points(None)

        self.cams = camera_args(self.cameras, dev)
        self.faces = wp.array(f, dtype=wp.int32, device=dev)
        self.edges = wp.array(self.edges_np, dtype=wp.int32, device=dev)
        self.edge_faces = wp.array(self.edge_faces_np, dtype=wp.int32, device=dev)
        self.points = wp.array(pts_pad, dtype=wp.vec2, device=dev)
        self.point_counts = wp.array(self.point_counts_np, dtype=wp.int32, device=dev)
        self.weights = wp.array(self.weights_np, dtype=wp.float32, device=dev)
        self.edge_scales = wp.zeros(len(self.edges_np), dtype=wp.float32, device=dev)
        if vertex_scales is not None:
            self.set_vertex_scales(vertex_scales)
        # outline edges per camera are a few thousand; kernels run over the capacity, so keep it tight and
        # grow it when an evaluation overflows (grow_if_needed)
        cap = int(outline_capacity or min(len(self.edges_np), 4096))
        n = K * self.num_vertices
        self.uv = wp.zeros(n, dtype=wp.vec2, device=dev, requires_grad=True)
        self.depth = wp.zeros(n, dtype=wp.float32, device=dev)
        self.facing = wp.zeros(K * len(f), dtype=wp.int8, device=dev)
        self.edge_side = wp.zeros(K * len(self.edges_np), dtype=wp.int8, device=dev)
        self.outline_flags = wp.zeros(K * len(self.edges_np), dtype=wp.int32, device=dev)
        self.outline_offsets = wp.zeros(K * len(self.edges_np), dtype=wp.int32, device=dev)
        self.counts = wp.zeros(K, dtype=wp.int32, device=dev)
        self.outline = wp.zeros((K, cap), dtype=wp.int32, device=dev)
        self.match = wp.zeros((K, P), dtype=wp.int32, device=dev)
        self.per_camera_m2i = wp.zeros(K, dtype=wp.float64, device=dev, requires_grad=True)
        self.per_camera_i2m = wp.zeros(K, dtype=wp.float64, device=dev, requires_grad=True)
        self.total = wp.zeros(1, dtype=wp.float64, device=dev, requires_grad=True)
        self._sel_uv = wp.zeros(n, dtype=wp.vec2, device=dev)
        self._sel_depth = wp.zeros(n, dtype=wp.float32, device=dev)
        self.grid = ops.OutlineGrid(K, H, W, cap, cell=grid_cell, device=dev)
        self.buffers = ops.TermBuffers(K, self.num_vertices, cap, P, device=dev)
        self.raster = RasterPlan(self.cameras, f, self.num_vertices, device=dev)
        self._ops = ops

    # --- one evaluation -----------------------------------------------------------------------------------
    def select(self, vertices):
        """Forward-only part: project, classify faces, render the model mask, pick outline edges, match the
        observed contour. vertices: (V,) wp.array(vec3) on this device. Not recorded on any tape."""
        self._ops.project_vertices(vertices, self.cams, uv=self._sel_uv, depth=self._sel_depth, record_tape=False)
        self._select_from(vertices, self._sel_uv, self._sel_depth)

    def _select_from(self, vertices, uv, depth):
        """The selection from an existing projection uv / depth (K * V,) of ``vertices`` (not recorded)."""
        ops = self._ops
        ops.classify_faces(self.faces, uv, depth, self.cams, out=self.facing)
        model_mask = self.raster.run(vertices)
        ops.select_outline_edges(self.edges, self.edge_faces, self.facing, uv, model_mask,
                                 offset=self.outline_offset, counts=self.counts, outline=self.outline,
                                 edge_side=self.edge_side, flags=self.outline_flags,
                                 flag_offsets=self.outline_offsets)
        ops.bin_outline_edges(self.edges, self.outline, self.counts, uv, self.grid)
        ops.match_contour_points(self.points, self.point_counts, self.edges, uv, self.grid, match=self.match)

    def record_selecting(self, vertices, tape, *, select: bool = True):
        """One evaluation that projects once (cheaper than :meth:`select` + :meth:`record`, same result):
        the projection and the terms are recorded on ``tape`` (a ``wp.Tape``), the selection in between,
        from that same projection, is not. select=False keeps the previous selection."""
        ops = self._ops
        for a in (self.total, self.per_camera_m2i, self.per_camera_i2m):
            a.zero_()
        with tape:
            ops.project_vertices(vertices, self.cams, uv=self.uv, depth=self.depth)
        if select:
            self._select_from(vertices, self.uv, self.depth)
        with tape:
            self._accumulate()

    def record(self, vertices):
        """Differentiable part (record it on a tape): zero the accumulators, project, add both terms into
        ``self.total`` (1,) float64 and ``self.per_camera_m2i`` / ``self.per_camera_i2m`` (K,) float64."""
        ops = self._ops
        for a in (self.total, self.per_camera_m2i, self.per_camera_i2m):
            a.zero_()
        ops.project_vertices(vertices, self.cams, uv=self.uv, depth=self.depth)
        self._accumulate()

    def _accumulate(self):
        """Both terms from the current projection ``self.uv`` and selection (recorded when a tape is active)."""
        ops = self._ops
        ops.accumulate_model_to_image(self.edges, self.outline, self.counts, self.uv, self.dist, self.weights,
                                      samples=self.samples, robust=self.robust, robust_scale=self.robust_scale,
                                      one_sided=self.one_sided, per_camera=self.per_camera_m2i, total=self.total,
                                      buffers=self.buffers, edge_scales=self.edge_scales)
        ops.accumulate_image_to_model(self.points, self.point_counts, self.match, self.edges, self.edge_side,
                                      self.uv, self.weights, robust=self.robust, robust_scale=self.robust_scale,
                                      one_sided=self.one_sided, per_camera=self.per_camera_i2m, total=self.total,
                                      buffers=self.buffers)

    def set_vertex_scales(self, vertex_scales=None) -> None:
        """Saturation scales (V,) pixels >= 0 of the model-to-image term per vertex (None: 0 everywhere): an
        outline edge whose two vertices both have one > 0 costs Geman-McClure of their mean instead of ``robust``.
        Rewritten in place (a captured graph reads them)."""
        sc = np.zeros(self.num_vertices)
        if vertex_scales is not None:
            sc = np.asarray(vertex_scales, np.float64)
            if sc.shape != (self.num_vertices,) or not np.all(sc >= 0.0):
                raise ShapeError(f"argument 'vertex_scales' expects ({self.num_vertices},) pixels >= 0 but got "
                                 f"shape {sc.shape}")
        e0, e1 = self.edges_np[:, 0], self.edges_np[:, 1]
        both = (sc[e0] > 0.0) & (sc[e1] > 0.0)
        self.edge_scales.assign(np.where(both, 0.5 * (sc[e0] + sc[e1]), 0.0).astype(np.float32))

    def set_camera_weights(self, camera_weights=None) -> None:
        """Multipliers (K,) > 0 of each camera's two terms on top of w_k (None: 1 each; the exact Eq. 5 report
        is not weighted). Rewritten in place (a captured graph reads them)."""
        m = np.ones(self.K) if camera_weights is None else np.asarray(camera_weights, np.float64)
        if m.shape != (self.K,) or not np.all(np.isfinite(m) & (m > 0.0)):
            raise ShapeError(f"argument 'camera_weights' expects ({self.K},) finite values > 0 but got {m!r}")
        self.weights.assign((self.weights_np * m).astype(np.float32))

    def gate_points(self, vertices=None, fraction: float | None = None) -> np.ndarray:
        """Leave out of the image-to-model term the observed contour points that no body near ``vertices``
        explains (a floor shadow, a blob touching the person): per camera, those more than ``fraction`` x the
        model silhouette's longer bounding-box side (+ 1 px) outside the model mask. (A model part outside the
        observed mask, a part this view lost, is left to a saturating ``robust``.)

        vertices: (V,) wp.array vec3 or (V, 3) NumPy; None (or fraction None): every point again. Rewrites the
        point arrays in place (a captured graph reads them); the selection is redone at the next evaluation.
        Returns (K,) the kept fraction of each camera's points."""
        pts = self._all_points
        if vertices is None or fraction is None:
            kept = pts
        else:
            wp = warp()
            v = vertices
            if not isinstance(v, wp.array):
                v = wp.array(np.asarray(v, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)
            mm = self.raster.run(v).numpy()
            out = np.asarray(distance_transform(mm, device=self.device))  # pixels to the model mask, 0 on it
            kept = []
            for k, p in enumerate(pts):
                ys, xs = np.nonzero(mm[k])
                if not len(p) or not len(ys):
                    kept.append(p)
                    continue
                limit = float(fraction) * max(ys.max() - ys.min(), xs.max() - xs.min()) + 1.0
                # a contour point lies between two pixels: the nearer one's distance (both rounding ways)
                lo = np.floor(p).astype(np.int64)
                hi = np.ceil(p).astype(np.int64)
                d = np.minimum(out[k, lo[:, 1], lo[:, 0]], out[k, hi[:, 1], hi[:, 0]])
                kept.append(p[d <= limit])
        counts = np.array([len(p) for p in kept], np.int32)
        pad = np.zeros(self.points.shape + (2,), np.float32)
        for k, p in enumerate(kept):
            pad[k, : len(p)] = p
        self.points.assign(pad)
        self.point_counts.assign(counts)
        self.point_counts_np = counts
        self.gated = vertices is not None and fraction is not None
        total = np.array([max(len(p), 1) for p in pts], np.float64)
        return counts / total

    def grow_if_needed(self, need: int | None = None) -> bool:
        """After an evaluation: when a camera had more outline edges than the capacity (some were dropped),
        enlarge the buffers and return True (the caller re-evaluates). need: the largest of ``counts`` when the
        caller has read it already; None reads it (a device sync)."""
        wp = warp()
        need = int(self.counts.numpy().max(initial=0)) if need is None else int(need)
        cap = self.outline.shape[1]
        if need <= cap:
            return False
        cap = min(len(self.edges_np), max(need + need // 4, 2 * cap))
        self.outline = wp.zeros((self.K, cap), dtype=wp.int32, device=self.device)
        self.grid = self._ops.OutlineGrid(self.K, self.H, self.W, cap, cell=self.grid.cell, device=self.device)
        self.buffers = self._ops.TermBuffers(self.K, self.num_vertices, cap, self.points.shape[1], device=self.device)
        return True

    def zero_grad(self):
        """Zero the gradient buffers this objective owns (call before each backward pass)."""
        for a in (self.uv, self.total, self.per_camera_m2i, self.per_camera_i2m):
            a.grad.zero_()

    def evaluate(self, vertices, tape=None):
        """Select (not recorded), then record the terms on ``tape`` (a ``wp.Tape``; None: no tape).
        Does not synchronise; read ``self.total`` for the value."""
        self.select(vertices)
        if tape is None:
            self.record(vertices)
        else:
            with tape:
                self.record(vertices)

    def value_and_grad(self, vertices, *, frozen: bool = False):
        """vertices: (V, 3) NumPy metres -> (E_smooth float, dE/dvertices (V, 3) float64 NumPy).

        frozen: keep the outline / correspondences of the previous call (for finite differences)."""
        wp = warp()
        v = wp.array(np.asarray(vertices, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device,
                     requires_grad=True)
        if not frozen:
            self.select(v)
            if self.grow_if_needed():
                self.select(v)
        tape = wp.Tape()
        with tape:
            self.record(v)
        self.zero_grad()
        tape.backward(self.total)
        return float(self.total.numpy()[0]), v.grad.numpy().astype(np.float64)

    def value(self, vertices, *, frozen: bool = False) -> float:
        """E_smooth at (V, 3) NumPy vertices (no gradient)."""
        wp = warp()
        v = wp.array(np.asarray(vertices, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)
        if not frozen:
            self.select(v)
            if self.grow_if_needed():
                self.select(v)
        self.record(v)
        return float(self.total.numpy()[0])

    def selection(self) -> dict:
        """The current selection as NumPy, per camera: "outline" (sorted edge ids), "side" (their outward side,
        +-1), "points" (P_k, 2) observed contour points, "match" (P_k,) their nearest outline edge."""
        counts = np.minimum(self.counts.numpy(), self.outline.shape[1])
        outline = self.outline.numpy()
        match = self.match.numpy()
        pts = self.points.numpy()
        side = self.edge_side.numpy().reshape(self.K, -1)
        ids = [np.sort(outline[k, : counts[k]]) for k in range(self.K)]
        return {
            "outline": ids,
            "side": [side[k, ids[k]].astype(np.int64) for k in range(self.K)],
            "points": [pts[k, : self.point_counts_np[k]] for k in range(self.K)],
            "match": [match[k, : self.point_counts_np[k]] for k in range(self.K)],
        }

    def terms(self) -> dict:
        """Per-camera terms of the last evaluation: {"model_to_image": (K,), "image_to_model": (K,)}."""
        return {"model_to_image": self.per_camera_m2i.numpy().copy(), "image_to_model": self.per_camera_i2m.numpy().copy()}

    # --- exact report -------------------------------------------------------------------------------------
    def exact(self, vertices) -> dict:
        """The paper's Eq. 5 on rasterized masks and per-camera IoU at (V, 3) NumPy or (V,) Warp vertices.

        Returns {"eq5": float, "eq5_per_camera": (K,), "iou": (K,), "model_masks": (K, H, W) uint8}."""
        wp = warp()

        v = vertices
        if not isinstance(v, wp.array):
            v = wp.array(np.asarray(v, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)
        mm = self.raster.run(v)
        total, per = silhouette_cost(mm, self.observed_wp)
        masks = mm.numpy().copy()
        return {"eq5": float(total), "eq5_per_camera": np.asarray(per), "iou": iou(masks, self.observed),
                "model_masks": masks}
