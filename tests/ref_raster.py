"""NumPy references for the raster family: brute-force point-in-triangle over every pixel centre."""

import numpy as np


def edge_function(a, b, p):
    """Twice the signed area of (a, b, p) from the lexicographically smaller endpoint (as the kernel).

    a, b: (2,) ; p: (..., 2). float64 (the tests use coordinates on a 1/16 grid where float32 is exact too).
    """
    if a[0] < b[0] or (a[0] == b[0] and a[1] < b[1]):
        return (b[0] - a[0]) * (p[..., 1] - a[1]) - (b[1] - a[1]) * (p[..., 0] - a[0])
    return -((a[0] - b[0]) * (p[..., 1] - b[1]) - (a[1] - b[1]) * (p[..., 0] - b[0]))


def is_top_left(a, b):
    dy = b[1] - a[1]
    return dy < 0 or (dy == 0 and b[0] > a[0])


def raster_triangle_2d(a, b, c, height, width):
    """(H, W) bool coverage of the pixel-space triangle (a, b, c) with the top-left rule."""
    a, b, c = (np.asarray(v, np.float64) for v in (a, b, c))
    ys, xs = np.mgrid[0:height, 0:width]
    p = np.stack([xs, ys], axis=-1).astype(np.float64)
    area = edge_function(a, b, c)
    if area == 0 or not np.isfinite(area):
        return np.zeros((height, width), bool)
    if area < 0:
        b, c = c, b
    inside = np.ones((height, width), bool)
    for u, v in ((b, c), (c, a), (a, b)):
        e = edge_function(u, v, p)
        inside &= (e > 0) | ((e == 0) & is_top_left(u, v))
    return inside


def raster_mesh_2d(uv, faces, height, width, valid=None):
    """Union of triangle coverages, (H, W) uint8; also the per-pixel coverage count (to find double cover)."""
    count = np.zeros((height, width), np.int32)
    for i, f in enumerate(faces):
        if valid is not None and not valid[f].all():
            continue
        count += raster_triangle_2d(uv[f[0]], uv[f[1]], uv[f[2]], height, width)
    return (count > 0).astype(np.uint8), count


def raster_mesh(vertices, faces, camera):
    """(H, W) uint8 mask of a world mesh in a Camera (projection by Camera.project, float64)."""
    uv, z = camera.project(vertices)
    valid = z > camera.near
    return raster_mesh_2d(np.nan_to_num(uv), np.asarray(faces), camera.height, camera.width, valid)[0]


def fill_convex_poly_masks(vertices, faces, camera, shift=8):
    """cv2.fillConvexPoly per triangle with sub-pixel ``shift`` (one call per triangle: fillPoly over many
    triangles would fill by parity)."""
    import cv2

    uv, z = camera.project(vertices)
    mask = np.zeros((camera.height, camera.width), np.uint8)
    s = float(1 << shift)
    for f in np.asarray(faces):
        if not (z[f] > camera.near).all():
            continue
        pts = np.round(uv[f] * s).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=shift)
    return mask


def icosphere(subdivisions=2, radius=1.0, center=(0.0, 0.0, 0.0)):
    """A closed triangle mesh: (V, 3) float64 vertices, (F, 3) int32 faces (consistent outward winding)."""
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
         [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [x / np.linalg.norm(x) for x in v]
    faces = [tuple(x) for x in f]
    for _ in range(subdivisions):
        cache = {}

        def mid(i, j):
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = verts[i] + verts[j]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return np.asarray(verts) * radius + np.asarray(center, float), np.asarray(faces, np.int32)
