"""Launchers of the contour objective's kernels (``warpfit.kernels.contour``): the smooth form of the silhouette cost.

Each launcher validates, allocates what was not given (``out=``-style arguments let
:class:`warpfit.fitting.objective.Objective` preallocate everything once and replay without allocations, e.g. under a
CUDA graph), launches on the arrays' device and returns its outputs. Inputs are Warp arrays (the objective's
hot loop never leaves the device). ``record_tape=False`` keeps forward-only selection launches off a tape.
"""

from __future__ import annotations

from ..errors import ShapeError
from ..runtime import active_tape, kernels, warp

ks = kernels("contour")
geometry = kernels("geometry")


def _shape(a) -> str:
    return "(" + ", ".join(str(s) for s in a.shape) + ")"


def _check(name, arr, dtype, ndim, shape=None):
    """``arr`` must be a ``wp.array`` of ``dtype`` with ``ndim`` dims (and ``shape``, ``None`` = any)."""
    wp = warp()
    if not isinstance(arr, wp.array):
        raise ShapeError(f"argument '{name}' expects a wp.array but got {type(arr).__name__}")
    if arr.dtype != dtype or arr.ndim != ndim:
        raise ShapeError(
            f"argument '{name}' expects a {ndim}-D wp.array of {wp.types.type_repr(dtype)} but got a "
            f"{arr.ndim}-D array of {wp.types.type_repr(arr.dtype)}"
        )
    if shape is not None and any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise ShapeError(f"argument '{name}' expects shape {want} but got {_shape(arr)}")


def _out(name, arr, dtype, shape, device, requires_grad=False, zero=False):
    wp = warp()
    if arr is None:
        return wp.zeros(shape, dtype=dtype, device=device, requires_grad=requires_grad)
    _check(name, arr, dtype, len(shape), shape)
    if zero:
        arr.zero_()
    return arr


def _cameras(cameras):

    _check("cameras", cameras, geometry.CameraArg, 1)
    return cameras.shape[0]


def project_vertices(vertices, cameras, *, uv=None, depth=None, record_tape=True):
    """Project every vertex into every camera (differentiable w.r.t. ``vertices``).

    vertices: wp.array (V,) vec3, metres; cameras: wp.array (K,) geometry.CameraArg (``warpfit.capture.cameras.camera_args``).
    Returns (uv (K*V,) vec2 pixels, depth (K*V,) float camera z in metres; depth <= near: not projected).
    The backward into ``vertices`` is hand-written (one thread per vertex, cameras summed in order: the same
    gradient on every run, no atomics); cameras that require gradients get Warp's generated adjoint instead (it
    reaches the camera parameters too, with atomic adds).
    """
    wp = warp()

    _check("vertices", vertices, wp.vec3, 1)
    k = _cameras(cameras)
    n = k * vertices.shape[0]
    dev = vertices.device
    uv = _out("uv", uv, wp.vec2, (n,), dev, requires_grad=vertices.requires_grad)
    depth = _out("depth", depth, wp.float32, (n,), dev)
    tape = active_tape() if record_tape else None
    custom = tape is not None and vertices.requires_grad and uv.requires_grad and not cameras.requires_grad
    wp.launch(ks.project_vertices, dim=n, inputs=[vertices, cameras], outputs=[uv, depth], device=dev,
              record_tape=record_tape and not custom)
    if custom:
        with_depth = depth.requires_grad and depth.grad is not None

        def backward():
            wp.launch(ks.project_vertices_adjoint_kernel, dim=vertices.shape[0],
                      inputs=[vertices, cameras, uv.grad, depth.grad if with_depth else depth, int(with_depth)],
                      outputs=[vertices.grad], device=dev, record_tape=False)

        tape.record_func(backward, [a for a in (uv, depth, vertices) if a.requires_grad])
    return uv, depth


def classify_faces(faces, uv, depth, cameras, *, out=None):
    """Facing of each face in each camera: +1 / -1 (sign of projected area), 0 when behind the near plane.

    faces: wp.array2d (F, 3) int32; uv, depth: from :func:`project_vertices`. Returns (K*F,) int8. Forward only.
    """
    wp = warp()

    _check("faces", faces, wp.int32, 2, (None, 3))
    k = _cameras(cameras)
    _check("uv", uv, wp.vec2, 1)
    _check("depth", depth, wp.float32, 1, (uv.shape[0],))
    if uv.shape[0] % k:
        raise ShapeError(f"argument 'uv' expects K*V = {k}*V entries but got {uv.shape[0]}")
    n = k * faces.shape[0]
    out = _out("out", out, wp.int8, (n,), uv.device)
    wp.launch(ks.classify_faces, dim=n, inputs=[faces, uv, depth, cameras, uv.shape[0] // k], outputs=[out],
              device=uv.device, record_tape=False)
    return out


def select_outline_edges(edges, edge_faces, facing, uv, model_mask, *, offset=1.5, counts=None, outline=None,
                         edge_side=None, flags=None, flag_offsets=None):
    """Outer-outline edges per camera, compacted in increasing edge id: ``outline[k, :counts[k]]``.

    edges, edge_faces: wp.array2d (E, 2) int32 (``warpfit.fitting.objective.mesh_edges``; edge_faces[:, 1] = -1 on a
    mesh border); facing: (K*F,) int8 from :func:`classify_faces`; uv: (K*V,) vec2; model_mask: wp.array3d
    (K, H, W) uint8, the current model's silhouettes; offset: pixels beside the edge that must be background.
    outline: (K, cap) int32 (default cap = E); entries beyond cap are dropped (counts still counts them).
    edge_side: (K*E,) int8, written for outline edges: +1 when the model's outside is along perp(b - a)
    (the 2D normal (-dy, dx)), -1 against. flags / flag_offsets: (K*E,) int32 work arrays (allocated when not
    given). Returns (counts (K,) int32, outline, edge_side). Forward only; the same result on every run.
    """
    wp = warp()

    _check("edges", edges, wp.int32, 2, (None, 2))
    _check("edge_faces", edge_faces, wp.int32, 2, (edges.shape[0], 2))
    _check("model_mask", model_mask, wp.uint8, 3)
    _check("facing", facing, wp.int8, 1)
    _check("uv", uv, wp.vec2, 1)
    k = model_mask.shape[0]
    if uv.shape[0] % k or facing.shape[0] % k:
        raise ShapeError(f"arguments 'uv' / 'facing' must hold K = {k} cameras but got {uv.shape[0]} / {facing.shape[0]}")
    dev = uv.device
    n = k * edges.shape[0]
    counts = _out("counts", counts, wp.int32, (k,), dev)
    outline = _out("outline", outline, wp.int32, (k, outline.shape[1] if outline is not None else edges.shape[0]), dev)
    edge_side = _out("edge_side", edge_side, wp.int8, (n,), dev)
    flags = _out("flags", flags, wp.int32, (n,), dev)
    flag_offsets = _out("flag_offsets", flag_offsets, wp.int32, (n,), dev)
    if n == 0:
        counts.zero_()
        return counts, outline, edge_side
    wp.launch(ks.select_outline_edges, dim=n,
              inputs=[edges, edge_faces, facing, uv, model_mask, uv.shape[0] // k, float(offset)],
              outputs=[flags, edge_side], device=dev, record_tape=False)
    wp.utils.array_scan(flags, flag_offsets, inclusive=False)
    wp.launch(ks.compact_outline_edges, dim=n, inputs=[flags, flag_offsets], outputs=[counts, outline], device=dev,
              record_tape=False)
    return counts, outline, edge_side


class OutlineGrid:
    """Buffers of the outline's spatial bins for K cameras of H x W pixels (``cell`` pixels per bin).

    cell_counts / cell_start / cell_fill: (K, GH, GW) int32 (views of flat arrays), binned: (K * cap,) int32
    edge ids, half_length: (K,) float32 pixels. Made once by the objective, refilled by
    :func:`bin_outline_edges` each evaluation.
    """
    def __init__(self, K, H, W, cap, cell=4.0, device=None):
        wp = warp()
        self.cell = float(cell)
        if not self.cell > 0:
            raise ShapeError(f"argument 'cell' expects a positive number of pixels but got {cell}")
        self.shape = (int(K), max(1, -(-int(H) // int(self.cell))), max(1, -(-int(W) // int(self.cell))))
        n = self.shape[0] * self.shape[1] * self.shape[2]
        self.flat_counts = wp.zeros(n, dtype=wp.int32, device=device)
        self.flat_start = wp.zeros(n, dtype=wp.int32, device=device)
        self.flat_fill = wp.zeros(n, dtype=wp.int32, device=device)
        self.cell_counts = self.flat_counts.reshape(self.shape)
        self.cell_start = self.flat_start.reshape(self.shape)
        self.cell_fill = self.flat_fill.reshape(self.shape)
        self.binned = wp.zeros(max(1, int(K) * int(cap)), dtype=wp.int32, device=device)
        self.half_length = wp.zeros(int(K), dtype=wp.float32, device=device)


def bin_outline_edges(edges, outline, counts, uv, grid: OutlineGrid):
    """Bin the compacted outline edges of each camera by projected midpoint into ``grid`` (counting pass,
    exclusive scan, scatter). Returns ``grid``. Forward only."""
    wp = warp()

    _check("edges", edges, wp.int32, 2, (None, 2))
    _check("outline", outline, wp.int32, 2)
    k, cap = outline.shape
    _check("counts", counts, wp.int32, 1, (k,))
    _check("uv", uv, wp.vec2, 1)
    if not isinstance(grid, OutlineGrid) or grid.shape[0] != k or grid.binned.shape[0] < k * cap:
        raise ShapeError(f"argument 'grid' expects an OutlineGrid for {k} cameras and {cap} edges each")
    dev = uv.device
    nv = uv.shape[0] // k
    grid.flat_counts.zero_()
    grid.flat_fill.zero_()
    grid.half_length.zero_()
    wp.launch(ks.count_outline_cells, dim=k * cap, inputs=[edges, outline, counts, uv, nv, grid.cell],
              outputs=[grid.cell_counts, grid.half_length], device=dev, record_tape=False)
    wp.utils.array_scan(grid.flat_counts, grid.flat_start, inclusive=False)
    wp.launch(ks.fill_outline_cells, dim=k * cap,
              inputs=[edges, outline, counts, uv, nv, grid.cell, grid.cell_start],
              outputs=[grid.cell_fill, grid.binned], device=dev, record_tape=False)
    return grid


def match_contour_points(points, point_counts, edges, uv, grid: OutlineGrid, *, match=None):
    """Nearest projected outline edge of each observed contour point (exact, ring search over ``grid``).

    points: wp.array2d (K, P) vec2 pixels, valid for i < point_counts[k]; grid: filled by
    :func:`bin_outline_edges`. Returns match (K, P) int32 mesh edge ids (-1: no outline). Forward only.
    """
    wp = warp()

    _check("points", points, wp.vec2, 2)
    k, p = points.shape
    _check("point_counts", point_counts, wp.int32, 1, (k,))
    _check("edges", edges, wp.int32, 2, (None, 2))
    _check("uv", uv, wp.vec2, 1)
    if not isinstance(grid, OutlineGrid) or grid.shape[0] != k:
        raise ShapeError(f"argument 'grid' expects an OutlineGrid for {k} cameras")
    match = _out("match", match, wp.int32, (k, p), uv.device)
    match.fill_(-1)
    wp.launch(ks.match_contour_points, dim=k * p,
              inputs=[points, point_counts, edges, uv, uv.shape[0] // k, grid.cell, grid.cell_start,
                      grid.cell_fill, grid.binned, grid.half_length],
              outputs=[match], device=uv.device, record_tape=False)
    return match


ROBUST = {"l2": 0, "huber": 1, "gm": 2}


def _robust(robust):
    if robust not in ROBUST:
        raise ShapeError(f"argument 'robust' expects one of {sorted(ROBUST)} but got {robust!r}")
    return ROBUST[robust]


class TermBuffers:
    """Work arrays of the two terms (:func:`accumulate_model_to_image`, :func:`accumulate_image_to_model`) for K
    cameras of V vertices, ``cap`` outline slots and P contour points per camera: per-slot / per-point float64
    terms and (d/d a, d/d b) gradients with their edge, each term's largest gradient per camera, and the
    fixed-point vertex sums. Made once by the objective (so an evaluation allocates nothing, e.g. under a CUDA
    graph)."""
    def __init__(self, K, V, cap, P, device=None):
        wp = warp()
        K, V, cap, P = int(K), int(V), int(cap), int(P)
        self.shape = (K, V, cap, P)
        # per term: values, gradients, their edges, largest gradient per camera, per-camera sums
        self.slot = tuple(wp.zeros(*a, device=device) for a in (((K, cap), wp.float64), (K * cap, wp.vec4),
                          (K * cap, wp.int32), (K, wp.float32), (K, wp.float64)))
        self.point = tuple(wp.zeros(*a, device=device) for a in (((K, P), wp.float64), (K * P, wp.vec4),
                           (K * P, wp.int32), (K, wp.float32), (K, wp.float64)))
        self.acc = wp.zeros(2 * K * V, dtype=wp.int64, device=device)  # cleared by every gather


def _term_buffers(buffers, k, nv, cap, p, dev):
    if buffers is None:
        return TermBuffers(k, nv, cap or 1, p or 1, device=dev)
    if not isinstance(buffers, TermBuffers):
        raise ShapeError(f"argument 'buffers' expects a TermBuffers but got {type(buffers).__name__}")
    K, V, bcap, bp = buffers.shape
    if (K, V) != (k, nv) or (cap is not None and bcap != cap) or (p is not None and bp != p):
        raise ShapeError(f"argument 'buffers' expects TermBuffers for K = {k}, V = {nv}"
                         + (f", cap = {cap}" if cap is not None else "") + (f", P = {p}" if p is not None else "")
                         + f" but got K = {K}, V = {V}, cap = {bcap}, P = {bp}")
    return buffers


def _term(kernel, args, counts, work, acc, uv, edges, per_camera, total):
    """One term: ``kernel`` writes each entry's float64 value into ``work[0]`` (K, n) (n outline slots or contour
    points a camera), its (d/d a, d/d b) and edge into ``work[1]`` / ``work[2]`` and each camera's largest
    gradient into ``work[3]``; ``camera_sums_kernel`` sums them per camera into ``work[4]``, which is added into
    ``per_camera`` and ``total``, in a fixed order. When a tape is active and ``uv`` wants a gradient, a backward is
    recorded: the gradients times the output adjoint go into ``uv.grad`` through ``acc`` (fixed point, the same
    sum in any order). That backward reads ``work`` as this forward left it: run it before the next forward
    with the same buffers (the objective's evaluations do)."""
    wp = warp()

    dev = uv.device
    values, grad, grad_edge, grad_max, parts = work
    k, n = values.shape
    nv = uv.shape[0] // k
    grad_max.zero_()
    wp.launch(kernel, dim=k * n, inputs=args, outputs=list(work[:4]), device=dev, record_tape=False)
    wp.launch_tiled(ks.camera_sums_kernel, dim=[k], inputs=[values, counts], outputs=[parts], block_dim=256,
                    device=dev, record_tape=False)
    wp.launch(ks.add_camera_parts_kernel, dim=1, inputs=[parts], outputs=[per_camera, total], device=dev,
              record_tape=False)
    tape = active_tape()
    if tape is None or not uv.requires_grad:
        return
    # outputs without a gradient contribute none (allocated now: the backward may run inside a CUDA graph)
    adj_pc = per_camera.grad if per_camera.grad is not None else wp.zeros(k, dtype=wp.float64, device=dev)
    adj_total = total.grad if total.grad is not None else wp.zeros(1, dtype=wp.float64, device=dev)

    def backward():
        wp.launch(ks.scatter_edge_gradients_kernel, dim=k * n,
                  inputs=[grad, grad_edge, grad_max, adj_pc, adj_total, edges, nv], outputs=[acc], device=dev,
                  record_tape=False)
        wp.launch(ks.gather_vertex_gradients_kernel, dim=k * nv, inputs=[acc, grad_max, adj_pc, adj_total, n],
                  outputs=[uv.grad], device=dev, record_tape=False)

    tape.record_func(backward, [uv, per_camera, total])


def accumulate_model_to_image(edges, outline, counts, uv, dist, weights, *, samples=2, robust="l2",
                              robust_scale=1.0, one_sided=True, per_camera=None, total=None, buffers=None,
                              edge_scales=None):
    """Add the model-to-image term: sum over outline samples m of edge e of
    ``weights[k] * len/samples * rho_e(dist[k](m)^2)`` (``one_sided``: only samples outside the
    observed silhouette, dist > 0).

    dist: wp.array3d (K, H, W) float, the observed signed distance map (pixels); weights: (K,) float per-camera
    normalisation; edge_scales: (E,) float pixels per mesh edge: where > 0, that edge's rho_e is Geman-McClure of
    this scale instead of ``robust`` (None: 0 everywhere); per_camera: (K,) float64, total: (1,) float64
    (accumulated into; not zeroed here); buffers: :class:`TermBuffers` (allocated when not given).
    Differentiable w.r.t. ``uv`` (a hand-written backward on the active ``wp.Tape``). Every sum is in a fixed
    order: the same value and gradient on every run. Returns (per_camera, total).
    """
    wp = warp()

    _check("edges", edges, wp.int32, 2, (None, 2))
    _check("outline", outline, wp.int32, 2)
    k, cap = outline.shape
    _check("counts", counts, wp.int32, 1, (k,))
    _check("uv", uv, wp.vec2, 1)
    _check("dist", dist, wp.float32, 3, (k, None, None))
    _check("weights", weights, wp.float32, 1, (k,))
    if edge_scales is None:
        edge_scales = wp.zeros(edges.shape[0], dtype=wp.float32, device=uv.device)
    _check("edge_scales", edge_scales, wp.float32, 1, (edges.shape[0],))
    if samples < 1:
        raise ShapeError(f"argument 'samples' expects a positive integer but got {samples}")
    if dist.shape[1] < 2 or dist.shape[2] < 2:
        raise ShapeError(f"argument 'dist' expects images of at least 2 x 2 pixels but got {_shape(dist)}")
    if uv.shape[0] % k:
        raise ShapeError(f"argument 'uv' expects K*V = {k}*V entries but got {uv.shape[0]}")
    dev = uv.device
    nv = uv.shape[0] // k
    per_camera = _out("per_camera", per_camera, wp.float64, (k,), dev, requires_grad=True)
    total = _out("total", total, wp.float64, (1,), dev, requires_grad=True)
    b = _term_buffers(buffers, k, nv, cap, None, dev)
    args = [edges, outline, counts, uv, dist, weights, edge_scales, nv, int(samples), _robust(robust),
            float(robust_scale), int(bool(one_sided))]
    _term(ks.model_to_image_terms, args, counts, b.slot, b.acc, uv, edges, per_camera, total)
    return per_camera, total


def accumulate_image_to_model(points, point_counts, match, edges, edge_side, uv, weights, *, robust="l2",
                              robust_scale=1.0, one_sided=True, per_camera=None, total=None, buffers=None):
    """Add the image-to-model term: sum over contour points of ``weights[k] * rho(dist(p, matched edge)^2)``
    (``one_sided``: only points outside the model, judged by the matched edge's ``edge_side``).

    points (K, P) vec2, point_counts (K,), match (K, P) from :func:`match_contour_points`; edge_side (K*E,)
    int8 from :func:`select_outline_edges`; buffers: :class:`TermBuffers`. Differentiable w.r.t. ``uv``, in a
    fixed order as :func:`accumulate_model_to_image`. Returns (per_camera (K,) float64, total (1,) float64),
    accumulated into.
    """
    wp = warp()

    _check("points", points, wp.vec2, 2)
    k, p = points.shape
    _check("point_counts", point_counts, wp.int32, 1, (k,))
    _check("match", match, wp.int32, 2, (k, p))
    _check("edges", edges, wp.int32, 2, (None, 2))
    _check("uv", uv, wp.vec2, 1)
    _check("weights", weights, wp.float32, 1, (k,))
    _check("edge_side", edge_side, wp.int8, 1, (k * edges.shape[0],))
    if uv.shape[0] % k:
        raise ShapeError(f"argument 'uv' expects K*V = {k}*V entries but got {uv.shape[0]}")
    dev = uv.device
    nv = uv.shape[0] // k
    per_camera = _out("per_camera", per_camera, wp.float64, (k,), dev, requires_grad=True)
    total = _out("total", total, wp.float64, (1,), dev, requires_grad=True)
    b = _term_buffers(buffers, k, nv, None, p, dev)
    args = [points, point_counts, match, edges, edge_side, uv, weights, nv, _robust(robust), float(robust_scale),
            int(bool(one_sided))]
    _term(ks.image_to_model_terms, args, point_counts, b.point, b.acc, uv, edges, per_camera, total)
    return per_camera, total
