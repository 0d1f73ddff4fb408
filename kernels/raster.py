"""Silhouette rasterization of a triangle mesh into K camera masks at once (forward only).

Rules (shared with the NumPy reference ``tests/ref_raster.py``):

- A pixel (column x, row y) is covered when its centre ``(x, y)`` (integer coordinates, FORMATS.md) is inside
  the projected triangle. Points exactly on an edge belong to the triangle only for a *top* or *left* edge
  (top-left rule), so two triangles sharing an edge never both cover, and never both miss, a pixel centre on
  it. Edge functions are evaluated from the lexicographically smaller endpoint, so the two triangles of a
  shared edge compute bit-identical (negated) values: a closed mesh has no cracks even in float32.
- Both windings are filled (silhouettes do not care about facing).
- Distortion: vertices are projected *with* lens distortion (``geometry.project_point``) and joined by straight
  image edges. Distortion bends straight lines, so this is exact only at vertices; for body-sized triangles
  (a few pixels) the error is far below a pixel.
- A triangle with any vertex at or behind the near plane (``z <= near``) is skipped, not clipped: a body is
  never that close to a camera, and skipping avoids the wrap-around artefacts of projecting points behind it.
- Triangle ids: the nearest triangle per pixel by perspective-correct depth, packed as
  ``(depth in micrometres) << 32 | triangle id`` in an int64 and resolved with ``atomic_min``; equal depths go
  to the smaller id, so the result is deterministic.
"""

import warp as wp

from .geometry import CameraArg, project_point

wp.set_module_options({"enable_backward": False})

DEPTH_QUANTUM = wp.constant(1.0e6)  # depth units per metre in the packed key (micrometres)
EMPTY_KEY = wp.constant(wp.int64(9223372036854775807))


@wp.kernel
def project_vertices(
    points: wp.array(dtype=wp.vec3),
    cams: wp.array(dtype=CameraArg),
    out: wp.array2d(dtype=wp.vec3),
):
    """out[k, i] = (u, v, z) of points[i] in camera k; (0, 0, z) when z <= near."""
    k, i = wp.tid()
    out[k, i] = project_point(cams[k], points[i])


@wp.func
def edge_function(a: wp.vec2, b: wp.vec2, p: wp.vec2):
    """Twice the signed area of (a, b, p), computed from the smaller endpoint so (a, b) and (b, a) agree."""
    if a[0] < b[0] or (a[0] == b[0] and a[1] < b[1]):
        return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
    return -((a[0] - b[0]) * (p[1] - b[1]) - (a[1] - b[1]) * (p[0] - b[0]))


@wp.func
def is_top_left(a: wp.vec2, b: wp.vec2):
    """For a triangle with positive edge functions inside: a left edge goes up (dy < 0), a top edge right."""
    dy = b[1] - a[1]
    return dy < 0.0 or (dy == 0.0 and b[0] > a[0])


@wp.func
def edge_covers(e: float, top_left: bool):
    return e > 0.0 or (e == 0.0 and top_left)


@wp.func
def pixel_range(lo: float, hi: float, size: int):
    """First and last integer in [lo, hi] clipped to [0, size - 1] (empty when first > last)."""
    flo = wp.clamp(lo, -1.0, float(size))
    fhi = wp.clamp(hi, -1.0, float(size))
    first = wp.max(int(wp.ceil(flo)), 0)
    last = wp.min(int(wp.floor(fhi)), size - 1)
    return wp.vec2i(first, last)


@wp.kernel
def rasterize_triangles(
    uvz: wp.array2d(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    cams: wp.array(dtype=CameraArg),
    with_ids: int,
    masks: wp.array3d(dtype=wp.uint8),
    keys: wp.array3d(dtype=wp.int64),
):
    """One thread per (camera k, triangle f): loop over its pixel bounding box, write 1 where covered.

    masks must be zero on entry; concurrent writers all write 1 (a benign race). With ``with_ids``, ``keys``
    (filled with EMPTY_KEY) receives atomic_min of the packed (depth, f) key.
    """
    k, f = wp.tid()
    cam = cams[k]
    face = faces[f]
    q0 = uvz[k, face[0]]
    q1 = uvz[k, face[1]]
    q2 = uvz[k, face[2]]
    if q0[2] <= cam.near or q1[2] <= cam.near or q2[2] <= cam.near:
        return
    a = wp.vec2(q0[0], q0[1])
    b = wp.vec2(q1[0], q1[1])
    c = wp.vec2(q2[0], q2[1])
    za = q0[2]
    zb = q1[2]
    zc = q2[2]
    area = edge_function(a, b, c)
    if not (area > 0.0 or area < 0.0):  # degenerate (or NaN from a wild distortion)
        return
    if area < 0.0:  # one winding for the edge rules
        t = b
        b = c
        c = t
        tz = zb
        zb = zc
        zc = tz
        area = -area
    xs = pixel_range(wp.min(a[0], wp.min(b[0], c[0])), wp.max(a[0], wp.max(b[0], c[0])), cam.width)
    ys = pixel_range(wp.min(a[1], wp.min(b[1], c[1])), wp.max(a[1], wp.max(b[1], c[1])), cam.height)
    tl_ab = is_top_left(a, b)
    tl_bc = is_top_left(b, c)
    tl_ca = is_top_left(c, a)
    inv_area = 1.0 / area
    for y in range(ys[0], ys[1] + 1):
        for x in range(xs[0], xs[1] + 1):
            p = wp.vec2(float(x), float(y))
            e_bc = edge_function(b, c, p)  # weight of a
            e_ca = edge_function(c, a, p)  # weight of b
            e_ab = edge_function(a, b, p)  # weight of c
            if edge_covers(e_bc, tl_bc) and edge_covers(e_ca, tl_ca) and edge_covers(e_ab, tl_ab):
                masks[k, y, x] = wp.uint8(1)
                if with_ids != 0:
                    # perspective-correct depth: 1/z is affine in the image
                    inv_z = (e_bc / za + e_ca / zb + e_ab / zc) * inv_area
                    depth = wp.clamp(1.0 / inv_z, 0.0, 2000.0)
                    key = (wp.int64(depth * DEPTH_QUANTUM) << wp.int64(32)) | wp.int64(f)
                    wp.atomic_min(keys, k, y, x, key)


@wp.kernel
def keys_to_ids(keys: wp.array3d(dtype=wp.int64), ids: wp.array3d(dtype=wp.int32)):
    """Unpack the nearest-triangle keys: the triangle id, -1 where nothing was drawn."""
    k, y, x = wp.tid()
    key = keys[k, y, x]
    if key == EMPTY_KEY:
        ids[k, y, x] = -1
    else:
        ids[k, y, x] = wp.int32(key & wp.int64(0xFFFFFFFF))


@wp.kernel
def fill_keys(keys: wp.array3d(dtype=wp.int64)):
    k, y, x = wp.tid()
    keys[k, y, x] = EMPTY_KEY
