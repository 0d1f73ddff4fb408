"""The smooth contour form of the silhouette objective: projection, outline selection, contour correspondences and the
two terms (the exact Eq. 5 on masks is :class:`warpfit.ops.distance.SilhouetteCost`).

The exact Eq. 5 cost of the paper is piecewise constant in the model parameters (binary rasterization), so the
fit minimises a smooth contour form of it (``warpfit.fitting.objective`` has the definition). Per camera ``k``:

* ``project_vertices``                    (differentiable)  vertices -> pixels ``uv[k * V + v]``; its
                                                            hand-written adjoint ``project_vertices_adjoint_kernel``
* ``classify_faces``                      (forward only)    front / back / invalid per face and camera
* ``select_outline_edges``, ``compact_outline_edges`` (forward only) mesh edges on the model's outer outline
                                                            (flags, exclusive scan, compaction in edge order),
                                                            with the side the model's outside lies on
* ``count_outline_cells``, ``fill_outline_cells`` (forward only) bin outline edges into a grid (counting sort)
* ``match_contour_points``                (forward only)    observed contour point -> nearest outline edge
                                                            (exact ring search over the grid)
* ``model_to_image_terms``               (value and gradient) sum over outline samples of len * rho_e(D_obs(m)^2)
* ``image_to_model_terms``               (value and gradient) sum over contour points of rho(dist(p, segment)^2)

Repeatable to the bit on a GPU: no floating-point atomics. Each outline edge and contour point writes its own
float64 term and its gradient w.r.t. its edge's two projected vertices; ``camera_sums_kernel`` adds the terms
per camera in a fixed order (a block per camera: a strided loop and a tile reduction), and the backward
(``scatter_edge_gradients_kernel``, ``gather_vertex_gradients_kernel``) adds the gradients, times the output
adjoint, into the vertices as 64-bit fixed point (integer addition does not depend on the order; the scale comes
from the camera's largest gradient, so nothing overflows and float32 precision is kept).

Pixel centres at integer coordinates (FORMATS.md); image arrays are indexed ``[k, row (v), column (u)]``.
Every kernel is ``enable_backward=False`` (the gradients are hand-written) except ``project_vertices``, whose
automatic adjoint the tests compare with the hand-written one.
"""

import warp as wp

from warpfit.kernels.geometry import CameraArg, project_point, world_to_camera

ROBUST_L2 = wp.constant(0)
ROBUST_HUBER = wp.constant(1)
ROBUST_GEMAN_MCCLURE = wp.constant(2)


@wp.func
def robust_rho(d2: float, kind: int, scale: float):
    """rho of a squared distance ``d2`` (pixels^2): d^2 (L2), Huber (d^2 within ``scale``, then linear) or
    Geman-McClure s^2 d^2 / (d^2 + s^2). All three equal d^2 near zero."""
    if kind == ROBUST_HUBER:
        if d2 > scale * scale:
            return 2.0 * scale * wp.sqrt(d2) - scale * scale
        return d2
    if kind == ROBUST_GEMAN_MCCLURE:
        s2 = scale * scale
        return s2 * d2 / (d2 + s2)
    return d2


@wp.func
def robust_rho_grad(d2: float, kind: int, scale: float):
    """d rho / d d2 of :func:`robust_rho`."""
    if kind == ROBUST_HUBER:
        if d2 > scale * scale:
            return scale / wp.sqrt(d2)
        return 1.0
    if kind == ROBUST_GEMAN_MCCLURE:
        s2 = scale * scale
        q = d2 + s2
        return s2 * s2 / (q * q)
    return 1.0


@wp.func
def bilinear_cell(img: wp.array3d(dtype=float), k: int, p: wp.vec2):
    """The four pixels of ``img[k]`` around ``p = (u, v)`` (clamped to the border pixels), row-major, and the
    fractions (fx, fy) of ``p`` inside their cell."""
    h = img.shape[1]
    w = img.shape[2]
    u = wp.clamp(p[0], 0.0, float(w - 1))
    v = wp.clamp(p[1], 0.0, float(h - 1))
    x0 = wp.max(wp.min(int(wp.floor(u)), w - 2), 0)
    y0 = wp.max(wp.min(int(wp.floor(v)), h - 2), 0)
    x1 = wp.min(x0 + 1, w - 1)
    y1 = wp.min(y0 + 1, h - 1)
    c = wp.vec4(img[k, y0, x0], img[k, y0, x1], img[k, y1, x0], img[k, y1, x1])
    return c, wp.vec2(u - float(x0), v - float(y0))


@wp.func
def sample_bilinear(img: wp.array3d(dtype=float), k: int, p: wp.vec2):
    """Bilinear sample of ``img[k]`` at pixel ``p = (u, v)`` (clamped to the border pixels)."""
    c, f = bilinear_cell(img, k, p)
    top = c[0] * (1.0 - f[0]) + c[1] * f[0]
    bot = c[2] * (1.0 - f[0]) + c[3] * f[0]
    return top * (1.0 - f[1]) + bot * f[1]


@wp.func
def sample_bilinear_grad(img: wp.array3d(dtype=float), k: int, p: wp.vec2):
    """d :func:`sample_bilinear` / d p (0 along an axis where ``p`` is clamped to the border)."""
    c, f = bilinear_cell(img, k, p)
    gu = (1.0 - f[1]) * (c[1] - c[0]) + f[1] * (c[3] - c[2])
    gv = (c[2] * (1.0 - f[0]) + c[3] * f[0]) - (c[0] * (1.0 - f[0]) + c[1] * f[0])
    if p[0] < 0.0 or p[0] > float(img.shape[2] - 1):
        gu = 0.0
    if p[1] < 0.0 or p[1] > float(img.shape[1] - 1):
        gv = 0.0
    return wp.vec2(gu, gv)


@wp.func
def in_image(img: wp.array3d(dtype=float), p: wp.vec2):
    """``p`` lies on the image (pixel centres 0..W-1, so the image spans -0.5 .. W - 0.5)."""
    return p[0] >= -0.5 and p[1] >= -0.5 and p[0] <= float(img.shape[2]) - 0.5 and p[1] <= float(img.shape[1]) - 0.5


@wp.func
def nearest_on_segment(p: wp.vec2, a: wp.vec2, b: wp.vec2):
    """The parameter t in [0, 1] of the point of segment ``a b`` nearest to ``p`` (0 for a degenerate segment)
    and ``p`` minus that point."""
    ab = b - a
    l2 = wp.dot(ab, ab)
    t = float(0.0)
    if l2 > 1.0e-12:
        t = wp.clamp(wp.dot(p - a, ab) / l2, 0.0, 1.0)
    return t, p - (a + t * ab)


@wp.func
def point_segment_distance_sq(p: wp.vec2, a: wp.vec2, b: wp.vec2):
    """Squared distance from ``p`` to the segment ``a b`` (pixels^2); smooth in a, b away from the ends."""
    t, d = nearest_on_segment(p, a, b)
    return wp.dot(d, d)


@wp.kernel
def project_vertices(
    vertices: wp.array(dtype=wp.vec3),
    cameras: wp.array(dtype=CameraArg),
    uv: wp.array(dtype=wp.vec2),
    depth: wp.array(dtype=float),
):
    """uv[k * V + v], depth[k * V + v] (camera z, metres; <= near means not projected). dim = K * V."""
    tid = wp.tid()
    nv = vertices.shape[0]
    k = tid // nv
    v = tid - k * nv
    p = project_point(cameras[k], vertices[v])
    uv[tid] = wp.vec2(p[0], p[1])
    depth[tid] = p[2]


@wp.kernel(enable_backward=False)
def project_vertices_adjoint_kernel(
    vertices: wp.array(dtype=wp.vec3),
    cameras: wp.array(dtype=CameraArg),
    adj_uv: wp.array(dtype=wp.vec2),
    adj_depth: wp.array(dtype=float),
    with_depth: int,
    adj_vertices: wp.array(dtype=wp.vec3),
):
    """Hand-written adjoint of :func:`project_vertices`: ``adj_vertices[v] += sum_k J_kv^T (adj_uv[k * V + v],
    adj_depth[k * V + v])`` (``adj_depth`` read only with ``with_depth``). One thread per vertex sums its
    cameras in order: no atomics, so the same sum on every run (Warp's automatic adjoint adds K atomics per
    vertex in whatever order the threads come). dim = V."""
    v = wp.tid()
    nv = vertices.shape[0]
    x = vertices[v]
    acc = wp.vec3(0.0)
    for k in range(cameras.shape[0]):
        cam = cameras[k]
        i = k * nv + v
        xc = world_to_camera(cam, x)
        gc = wp.vec3(0.0)
        if xc[2] > cam.near:  # as project_point: a point on or behind the near plane has constant (u, v)
            inv_z = 1.0 / xc[2]
            xn = xc[0] * inv_z
            yn = xc[1] * inv_z
            r2 = xn * xn + yn * yn
            radial = 1.0 + r2 * (cam.k[0] + r2 * (cam.k[1] + r2 * cam.k[2]))
            dradial = cam.k[0] + r2 * (2.0 * cam.k[1] + 3.0 * r2 * cam.k[2])  # d radial / d r2
            # Jacobian of distort_normalized
            dxd_dx = radial + 2.0 * xn * xn * dradial + 2.0 * cam.p[0] * yn + 6.0 * cam.p[1] * xn
            dxd_dy = 2.0 * xn * yn * dradial + 2.0 * cam.p[0] * xn + 2.0 * cam.p[1] * yn
            dyd_dx = dxd_dy  # the radial and tangential terms are symmetric in (xn, yn) here
            dyd_dy = radial + 2.0 * yn * yn * dradial + 6.0 * cam.p[0] * yn + 2.0 * cam.p[1] * xn
            g = adj_uv[i]
            gxd = cam.f[0] * g[0]  # u = fx xd + skew yd + cx, v = fy yd + cy
            gyd = cam.skew * g[0] + cam.f[1] * g[1]
            gxn = gxd * dxd_dx + gyd * dyd_dx
            gyn = gxd * dxd_dy + gyd * dyd_dy
            gc = wp.vec3(gxn * inv_z, gyn * inv_z, -(gxn * xn + gyn * yn) * inv_z)
        if with_depth != 0:
            gc = gc + wp.vec3(0.0, 0.0, adj_depth[i])
        acc = acc + wp.transpose(cam.R) * gc
    adj_vertices[v] = adj_vertices[v] + acc


@wp.kernel(enable_backward=False)
def classify_faces(
    faces: wp.array2d(dtype=wp.int32),
    uv: wp.array(dtype=wp.vec2),
    depth: wp.array(dtype=float),
    cameras: wp.array(dtype=CameraArg),
    num_vertices: int,
    facing: wp.array(dtype=wp.int8),
):
    """facing[k * F + f] = sign of the projected triangle's signed area (+1 / -1), 0 when a corner is not in
    front of the camera. dim = K * F."""
    tid = wp.tid()
    nf = faces.shape[0]
    k = tid // nf
    f = tid - k * nf
    base = k * num_vertices
    i0 = base + faces[f, 0]
    i1 = base + faces[f, 1]
    i2 = base + faces[f, 2]
    near = cameras[k].near
    if depth[i0] <= near or depth[i1] <= near or depth[i2] <= near:
        facing[tid] = wp.int8(0)
        return
    a = uv[i0]
    b = uv[i1]
    c = uv[i2]
    area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    if area >= 0.0:
        facing[tid] = wp.int8(1)
    else:
        facing[tid] = wp.int8(-1)


@wp.func
def is_background(mask: wp.array3d(dtype=wp.uint8), k: int, p: wp.vec2):
    x = int(wp.floor(p[0] + 0.5))
    y = int(wp.floor(p[1] + 0.5))
    if x < 0 or y < 0 or x >= mask.shape[2] or y >= mask.shape[1]:
        return True
    return mask[k, y, x] == wp.uint8(0)


@wp.kernel(enable_backward=False)
def select_outline_edges(
    edges: wp.array2d(dtype=wp.int32),
    edge_faces: wp.array2d(dtype=wp.int32),
    facing: wp.array(dtype=wp.int8),
    uv: wp.array(dtype=wp.vec2),
    model_mask: wp.array3d(dtype=wp.uint8),
    num_vertices: int,
    offset: float,
    outline_flag: wp.array(dtype=wp.int32),
    edge_side: wp.array(dtype=wp.int8),
):
    """``outline_flag[k * E + e]`` = 1 when edge e is on the outer outline of camera k, else 0 (every entry
    written). dim = K * E.

    An edge is on the outline when its two faces face opposite ways in camera k (or it is a mesh border edge
    with a visible face) and a point ``offset`` pixels beside its projected midpoint, along the 2D normal on
    either side, is background in the model mask (outline edges hidden inside the silhouette are dropped).
    ``edge_side[k * E + e]`` records which side is outside the model (+1: along ``perp(b - a)``, -1: against).
    """
    tid = wp.tid()
    outline_flag[tid] = 0
    ne = edges.shape[0]
    nf = facing.shape[0] // model_mask.shape[0]
    k = tid // ne
    e = tid - k * ne
    f0 = edge_faces[e, 0]
    f1 = edge_faces[e, 1]
    s0 = int(facing[k * nf + f0])
    if s0 == 0:
        return
    if f1 >= 0:
        s1 = int(facing[k * nf + f1])
        if s1 == 0 or s1 == s0:
            return
    a = uv[k * num_vertices + edges[e, 0]]
    b = uv[k * num_vertices + edges[e, 1]]
    ab = b - a
    ln = wp.length(ab)
    if ln < 1.0e-9:
        return
    n = wp.vec2(-ab[1], ab[0]) / ln
    m = 0.5 * (a + b)
    out_plus = is_background(model_mask, k, m + offset * n)
    if out_plus or is_background(model_mask, k, m - offset * n):
        if out_plus:
            edge_side[tid] = wp.int8(1)
        else:
            edge_side[tid] = wp.int8(-1)
        outline_flag[tid] = 1


@wp.kernel(enable_backward=False)
def compact_outline_edges(
    outline_flag: wp.array(dtype=wp.int32),
    flag_offsets: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    outline: wp.array2d(dtype=wp.int32),
):
    """``outline[k, :counts[k]]``: the flagged edges of camera k in increasing id (``flag_offsets`` is the
    exclusive scan of ``outline_flag`` over the flattened (K, E)), so the selection does not depend on thread
    order; entries beyond the capacity are dropped (``counts`` still counts them). dim = K * E."""
    tid = wp.tid()
    ne = outline_flag.shape[0] // outline.shape[0]
    k = tid // ne
    e = tid - k * ne
    slot = flag_offsets[tid] - flag_offsets[k * ne]
    if outline_flag[tid] != 0 and slot < outline.shape[1]:
        outline[k, slot] = e
    if e == ne - 1:
        counts[k] = slot + outline_flag[tid]


@wp.func
def cell_of(p: wp.vec2, cell: float, gh: int, gw: int):
    cx = wp.clamp(int(wp.floor((p[0] + 0.5) / cell)), 0, gw - 1)
    cy = wp.clamp(int(wp.floor((p[1] + 0.5) / cell)), 0, gh - 1)
    return wp.vec2i(cx, cy)


@wp.kernel(enable_backward=False)
def count_outline_cells(
    edges: wp.array2d(dtype=wp.int32),
    outline: wp.array2d(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    uv: wp.array(dtype=wp.vec2),
    num_vertices: int,
    cell: float,
    cell_counts: wp.array3d(dtype=wp.int32),
    half_length: wp.array(dtype=float),
):
    """Bin each outline edge by its projected midpoint into a grid of ``cell``-pixel cells (counting pass),
    and keep the longest half-length per camera (bounds the search radius). Zero both outputs first.
    dim = K * E_cap."""
    tid = wp.tid()
    cap = outline.shape[1]
    k = tid // cap
    j = tid - k * cap
    if j >= wp.min(counts[k], cap):
        return
    e = outline[k, j]
    a = uv[k * num_vertices + edges[e, 0]]
    b = uv[k * num_vertices + edges[e, 1]]
    c = cell_of(0.5 * (a + b), cell, cell_counts.shape[1], cell_counts.shape[2])
    wp.atomic_add(cell_counts, k, c[1], c[0], 1)
    wp.atomic_max(half_length, k, 0.5 * wp.length(b - a))


@wp.kernel(enable_backward=False)
def fill_outline_cells(
    edges: wp.array2d(dtype=wp.int32),
    outline: wp.array2d(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    uv: wp.array(dtype=wp.vec2),
    num_vertices: int,
    cell: float,
    cell_start: wp.array3d(dtype=wp.int32),
    cell_fill: wp.array3d(dtype=wp.int32),
    binned: wp.array(dtype=wp.int32),
):
    """Scatter outline edge ids into their cells: ``binned[cell_start[k, y, x] + slot]`` (``cell_start`` is
    the exclusive prefix sum of the counting pass over the flattened (K, GH, GW) grid; zero ``cell_fill``
    first). dim = K * E_cap."""
    tid = wp.tid()
    cap = outline.shape[1]
    k = tid // cap
    j = tid - k * cap
    if j >= wp.min(counts[k], cap):
        return
    e = outline[k, j]
    a = uv[k * num_vertices + edges[e, 0]]
    b = uv[k * num_vertices + edges[e, 1]]
    c = cell_of(0.5 * (a + b), cell, cell_start.shape[1], cell_start.shape[2])
    slot = wp.atomic_add(cell_fill, k, c[1], c[0], 1)
    binned[cell_start[k, c[1], c[0]] + slot] = e


@wp.kernel(enable_backward=False)
def match_contour_points(
    points: wp.array2d(dtype=wp.vec2),
    point_counts: wp.array(dtype=wp.int32),
    edges: wp.array2d(dtype=wp.int32),
    uv: wp.array(dtype=wp.vec2),
    num_vertices: int,
    cell: float,
    cell_start: wp.array3d(dtype=wp.int32),
    cell_fill: wp.array3d(dtype=wp.int32),
    binned: wp.array(dtype=wp.int32),
    half_length: wp.array(dtype=float),
    match: wp.array2d(dtype=wp.int32),
):
    """match[k, i] = the outline edge (mesh edge id) nearest to observed contour point i of camera k, or -1;
    of equally near edges the smallest id, so the result does not depend on the order of edges in a cell.

    Exact nearest segment by a ring search over the binned outline: rings of cells around the point's cell
    are visited outward until no unvisited cell can hold a closer segment (a segment within distance d has
    its midpoint within d + half_length[k]). dim = K * P."""
    tid = wp.tid()
    np_ = points.shape[1]
    k = tid // np_
    i = tid - k * np_
    if i >= point_counts[k]:
        return
    gh = cell_start.shape[1]
    gw = cell_start.shape[2]
    p = points[k, i]
    c = cell_of(p, cell, gh, gw)
    # cells outside the grid are clamped into it, so distances below are measured from the clamped point
    best = float(1.0e30)
    best_e = int(-1)
    base = k * num_vertices
    hl = half_length[k]
    rmax = wp.max(gh, gw)
    r = int(0)
    while r <= rmax:
        y0 = c[1] - r
        y1 = c[1] + r
        x0 = c[0] - r
        x1 = c[0] + r
        for y in range(wp.max(y0, 0), wp.min(y1, gh - 1) + 1):
            step = int(1)
            if y != y0 and y != y1:
                step = x1 - x0  # inner rows: only the two ends belong to the ring
            if step < 1:
                step = 1
            x = x0
            while x <= x1:
                if x >= 0 and x < gw:
                    s0 = cell_start[k, y, x]
                    n = cell_fill[k, y, x]
                    for q in range(n):
                        e = binned[s0 + q]
                        d2 = point_segment_distance_sq(p, uv[base + edges[e, 0]], uv[base + edges[e, 1]])
                        # ties (a point nearest to a vertex two outline edges share) go to the smaller edge
                        # id: the order inside a cell comes from atomics, so on a GPU it changes run to run
                        if d2 < best or (d2 == best and e < best_e):
                            best = d2
                            best_e = e
                x += step
        # every unvisited cell lies at least r * cell from the point (it is inside its own cell)
        if best_e >= 0:
            reach = float(r) * cell - hl
            if reach > 0.0 and reach * reach >= best:
                break
        r += 1
    match[k, i] = best_e


@wp.func
def outline_sample(uv: wp.array(dtype=wp.vec2), edges: wp.array2d(dtype=wp.int32), base: int, e: int, s: int,
                   samples: int):
    """Sample s of ``samples`` (midpoint rule) along the projected edge e: its point and its parameter t."""
    a = uv[base + edges[e, 0]]
    b = uv[base + edges[e, 1]]
    t = (float(s) + 0.5) / float(samples)
    return a + t * (b - a), t


@wp.func
def largest_component(ga: wp.vec2, gb: wp.vec2):
    """max |component| of the two gradients, +inf when one is not finite (the gather then gives the camera's
    vertices NaN gradients: a fixed-point sum cannot carry a NaN)."""
    if not (wp.isfinite(ga) and wp.isfinite(gb)):
        return float(wp.inf)
    return wp.max(wp.max(wp.abs(ga[0]), wp.abs(ga[1])), wp.max(wp.abs(gb[0]), wp.abs(gb[1])))


@wp.func
def store_edge_gradient(grad: wp.array(dtype=wp.vec4), grad_edge: wp.array(dtype=wp.int32),
                        grad_max: wp.array(dtype=float), tid: int, k: int, e: int, ga: wp.vec2, gb: wp.vec2):
    """Entry ``tid`` of camera k: its gradients w.r.t. edge e's two projected vertices, and the camera's largest
    component so far (atomic max: exact in any order)."""
    grad[tid] = wp.vec4(ga[0], ga[1], gb[0], gb[1])
    grad_edge[tid] = e
    wp.atomic_max(grad_max, k, largest_component(ga, gb))


@wp.kernel(enable_backward=False)
def model_to_image_terms(
    edges: wp.array2d(dtype=wp.int32),
    outline: wp.array2d(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    uv: wp.array(dtype=wp.vec2),
    dist: wp.array3d(dtype=float),
    weights: wp.array(dtype=float),
    edge_scales: wp.array(dtype=float),
    num_vertices: int,
    samples: int,
    robust: int,
    robust_scale: float,
    one_sided: int,
    value: wp.array2d(dtype=wp.float64),
    grad: wp.array(dtype=wp.vec4),
    grad_edge: wp.array(dtype=wp.int32),
    grad_max: wp.array(dtype=float),
):
    """Model outline -> observed signed distance map (``one_sided``: only outline outside the observed
    silhouette costs, as in Eq. 4, d(S_m, S) = sum over S_m of D(S)), per outline slot j of camera k: the edge
    integrated with the midpoint rule over ``samples`` points, ``value[k, j] = sum_s weights[k] * len / samples
    * rho(dist[k](m_s)^2)`` (samples off the image skipped; rho: ``robust`` with ``robust_scale``, or
    Geman-McClure with ``edge_scales[e]`` pixels where that is > 0, a saturating cost), and its gradient
    ``grad[k * cap + j]`` = (d/d a, d/d b), a and b the uv of ``edges[e, 0]`` and ``edges[e, 1]``, ``grad_edge`` =
    e (-1: no entry), the camera's largest |component| into ``grad_max[k]`` (atomic max: exact). dim = K * cap."""
    tid = wp.tid()
    cap = outline.shape[1]
    k = tid // cap
    j = tid - k * cap
    grad_edge[tid] = -1
    if j >= wp.min(counts[k], cap):
        return
    e = outline[k, j]
    base = k * num_vertices
    ab = uv[base + edges[e, 1]] - uv[base + edges[e, 0]]
    ln = wp.length(ab)
    dln = wp.vec2(0.0, 0.0)  # d len / d b (= -d len / d a)
    if ln > 0.0:
        dln = ab / ln
    c = weights[k] / float(samples)
    kind = robust
    scale = robust_scale
    if edge_scales[e] > 0.0:
        kind = ROBUST_GEMAN_MCCLURE
        scale = edge_scales[e]
    acc = wp.float64(0.0)
    ga = wp.vec2(0.0, 0.0)
    gb = wp.vec2(0.0, 0.0)
    for s in range(samples):
        m, t = outline_sample(uv, edges, base, e, s, samples)
        if in_image(dist, m):  # Eq. 5 only counts pixels on the image
            d = sample_bilinear(dist, k, m)
            if one_sided == 0 or d > 0.0:
                rho = robust_rho(d * d, kind, scale)
                acc += wp.float64(weights[k] * ln / float(samples) * rho)
                # d (c len rho(d^2)) = c (rho d len + len rho' 2 d grad D . d m), m = a + t (b - a)
                gm = (ln * robust_rho_grad(d * d, kind, scale) * 2.0 * d) * sample_bilinear_grad(dist, k, m)
                ga = ga + c * (-rho * dln + (1.0 - t) * gm)
                gb = gb + c * (rho * dln + t * gm)
    value[k, j] = acc
    store_edge_gradient(grad, grad_edge, grad_max, tid, k, e, ga, gb)


@wp.kernel(enable_backward=False)
def image_to_model_terms(
    points: wp.array2d(dtype=wp.vec2),
    point_counts: wp.array(dtype=wp.int32),
    match: wp.array2d(dtype=wp.int32),
    edges: wp.array2d(dtype=wp.int32),
    edge_side: wp.array(dtype=wp.int8),
    uv: wp.array(dtype=wp.vec2),
    weights: wp.array(dtype=float),
    num_vertices: int,
    robust: int,
    robust_scale: float,
    one_sided: int,
    value: wp.array2d(dtype=wp.float64),
    grad: wp.array(dtype=wp.vec4),
    grad_edge: wp.array(dtype=wp.int32),
    grad_max: wp.array(dtype=float),
):
    """Observed contour -> model outline, per contour point i of camera k (1 pixel of contour each):
    ``value[k, i] = weights[k] * rho(dist(p, matched segment)^2)``, 0 for a point that does not count (no match;
    with ``one_sided`` a point inside the model, judged by the matched edge's outward side: Eq. 4's d(S, S_m)
    only counts observed pixels outside the model); its gradient laid out as :func:`model_to_image_terms`'.
    The nearest point of the segment is q = a + t (b - a) with t minimising |p - q|^2, so d|p - q|^2 / d t = 0
    there (or t is clamped, constant): d/d a = -2 (p - q)(1 - t), d/d b = -2 (p - q) t. dim = K * P."""
    tid = wp.tid()
    np_ = points.shape[1]
    k = tid // np_
    i = tid - k * np_
    grad_edge[tid] = -1
    if i >= point_counts[k]:
        return
    value[k, i] = wp.float64(0.0)
    e = match[k, i]
    if e < 0:
        return
    base = k * num_vertices
    a = uv[base + edges[e, 0]]
    b = uv[base + edges[e, 1]]
    p = points[k, i]
    ab = b - a
    if one_sided != 0:
        side = float(edge_side[k * edges.shape[0] + e])
        if side * (ab[0] * (p[1] - a[1]) - ab[1] * (p[0] - a[0])) <= 0.0:
            return
    t, r = nearest_on_segment(p, a, b)
    d2 = wp.dot(r, r)
    value[k, i] = wp.float64(weights[k] * robust_rho(d2, robust, robust_scale))
    c = -2.0 * weights[k] * robust_rho_grad(d2, robust, robust_scale)
    store_edge_gradient(grad, grad_edge, grad_max, tid, k, e, (c * (1.0 - t)) * r, (c * t) * r)


@wp.kernel(enable_backward=False)
def camera_sums_kernel(
    values: wp.array2d(dtype=wp.float64),
    counts: wp.array(dtype=wp.int32),
    parts: wp.array(dtype=wp.float64),
):
    """``parts[k] = sum(values[k, :counts[k]])`` in a fixed order: a block per camera (launch_tiled, dim K), each
    thread a strided partial, then a tile reduction."""
    k, lane = wp.tid()
    bd = wp.block_dim()
    n = wp.min(counts[k], values.shape[1])
    acc = wp.float64(0.0)
    for q in range(lane, n, bd):
        acc += values[k, q]
    wp.tile_store(parts, wp.tile_sum(wp.tile(acc)), offset=k)


@wp.kernel(enable_backward=False)
def add_camera_parts_kernel(parts: wp.array(dtype=wp.float64), per_camera: wp.array(dtype=wp.float64),
                            total: wp.array(dtype=wp.float64)):
    """``per_camera[k] += parts[k]`` and ``total[0] += sum(parts)``, in camera order (one thread)."""
    acc = wp.float64(0.0)
    for k in range(parts.shape[0]):
        per_camera[k] = per_camera[k] + parts[k]
        acc += parts[k]
    total[0] = total[0] + acc


@wp.func
def fixed_point_scale(grad_max: float, adj: wp.float64, bound: int):
    """Scale that puts a camera's gradients times its output adjoint ``adj`` into 64-bit fixed point: ``bound``
    additions of magnitude at most ``grad_max * |adj|`` stay below 2^62."""
    big = wp.float64(grad_max) * wp.abs(adj) * wp.float64(bound)
    if big > wp.float64(0.0):
        return wp.float64(4.611686018427388e18) / big
    return wp.float64(1.0)


@wp.func
def to_fixed_point(x: float, adj: wp.float64, scale: wp.float64):
    return wp.int64(wp.floor(wp.float64(x) * adj * scale + wp.float64(0.5)))


@wp.kernel(enable_backward=False)
def scatter_edge_gradients_kernel(
    grad: wp.array(dtype=wp.vec4),
    grad_edge: wp.array(dtype=wp.int32),
    grad_max: wp.array(dtype=float),
    adj_per_camera: wp.array(dtype=wp.float64),
    adj_total: wp.array(dtype=wp.float64),
    edges: wp.array2d(dtype=wp.int32),
    num_vertices: int,
    acc: wp.array(dtype=wp.int64),
):
    """Backward of a term: each entry's (d/d a, d/d b) times its camera's output adjoint (``adj_total[0] +
    adj_per_camera[k]``) added to its edge's two vertices, ``acc[2 (k V + v) + c]``, in 64-bit fixed point
    (integer atomics: the sum does not depend on the order). ``grad`` holds K equal runs, one per camera.
    dim = len(grad)."""
    tid = wp.tid()
    e = grad_edge[tid]
    if e < 0:
        return
    per_k = grad.shape[0] // grad_max.shape[0]
    k = tid // per_k
    if not wp.isfinite(grad_max[k]):
        return  # the gather writes NaN
    adj = adj_total[0] + adj_per_camera[k]
    sc = fixed_point_scale(grad_max[k], adj, per_k)
    g = grad[tid]
    ia = 2 * (k * num_vertices + edges[e, 0])
    ib = 2 * (k * num_vertices + edges[e, 1])
    wp.atomic_add(acc, ia, to_fixed_point(g[0], adj, sc))
    wp.atomic_add(acc, ia + 1, to_fixed_point(g[1], adj, sc))
    wp.atomic_add(acc, ib, to_fixed_point(g[2], adj, sc))
    wp.atomic_add(acc, ib + 1, to_fixed_point(g[3], adj, sc))


@wp.kernel(enable_backward=False)
def gather_vertex_gradients_kernel(
    acc: wp.array(dtype=wp.int64),
    grad_max: wp.array(dtype=float),
    adj_per_camera: wp.array(dtype=wp.float64),
    adj_total: wp.array(dtype=wp.float64),
    per_k: int,
    adj_uv: wp.array(dtype=wp.vec2),
):
    """``adj_uv[k V + v] +=`` the fixed-point sums of :func:`scatter_edge_gradients_kernel` (same scale), and
    clear them for the next backward; NaN for every vertex of a camera with a non-finite gradient. dim = K * V."""
    tid = wp.tid()
    nv = adj_uv.shape[0] // grad_max.shape[0]
    k = tid // nv
    if not wp.isfinite(grad_max[k]):
        adj_uv[tid] = wp.vec2(wp.nan, wp.nan)
        return
    x = acc[2 * tid]
    y = acc[2 * tid + 1]
    if x != wp.int64(0) or y != wp.int64(0):
        sc = fixed_point_scale(grad_max[k], adj_total[0] + adj_per_camera[k], per_k)
        adj_uv[tid] = adj_uv[tid] + wp.vec2(float(wp.float64(x) / sc), float(wp.float64(y) / sc))
        acc[2 * tid] = wp.int64(0)
        acc[2 * tid + 1] = wp.int64(0)
