"""NumPy float64 references of the smooth silhouette objective (``warpfit.fitting.objective``) and its selection."""

from __future__ import annotations

import numpy as np


def ellipsoid_mesh(center=(0.0, 0.0, 1.0), radii=(0.3, 0.2, 0.5), n_lat=10, n_lon=16):
    """A closed UV ellipsoid with outward (counter-clockwise seen from outside) faces.

    Returns (vertices (V, 3) float64, faces (F, 3) int32)."""
    c = np.asarray(center, float)
    r = np.asarray(radii, float)
    verts = [c + r * [0, 0, 1]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            verts.append(c + r * [np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    verts.append(c + r * [0, 0, -1])
    V = len(verts)
    faces = []
    ring = lambda i, j: 1 + (i - 1) * n_lon + (j % n_lon)  # noqa: E731
    for j in range(n_lon):
        faces.append([0, ring(1, j), ring(1, j + 1)])
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c2, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces.append([a, c2, d])
            faces.append([a, d, b])
    for j in range(n_lon):
        faces.append([V - 1, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)])
    return np.asarray(verts), np.asarray(faces, np.int32)


def project(camera, vertices):
    """(V, 3) -> uv (V, 2), z (V,) float64 (distortion included, as Camera.project but finite uv)."""
    uv, z = camera.project(vertices)
    return np.nan_to_num(uv), z


def facing(uv, z, faces, near):
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    s = np.where(area >= 0, 1, -1)
    s[(z[faces] <= near).any(axis=1)] = 0
    return s


def _background(mask, p):
    x = int(np.floor(p[0] + 0.5))
    y = int(np.floor(p[1] + 0.5))
    if x < 0 or y < 0 or x >= mask.shape[1] or y >= mask.shape[0]:
        return True
    return mask[y, x] == 0


def outline(edges, edge_faces, face_sign, uv, model_mask, offset=1.5, return_side=False):
    """Sorted edge ids on the outer outline of one camera (see kernels/contour.py) [and their outward
    side: +1 when the background is along perp(b - a) = (-dy, dx)]."""
    out = []
    sides = []
    for e, ((i, j), (f0, f1)) in enumerate(zip(edges, edge_faces)):
        s0 = face_sign[f0]
        if s0 == 0:
            continue
        if f1 >= 0 and (face_sign[f1] == 0 or face_sign[f1] == s0):
            continue
        a, b = uv[i], uv[j]
        ab = b - a
        ln = np.linalg.norm(ab)
        if ln < 1e-9:
            continue
        n = np.array([-ab[1], ab[0]]) / ln
        m = 0.5 * (a + b)
        plus = _background(model_mask, m + offset * n)
        if plus or _background(model_mask, m - offset * n):
            out.append(e)
            sides.append(1 if plus else -1)
    if return_side:
        return np.asarray(out, np.int64), np.asarray(sides, np.int64)
    return np.asarray(out, np.int64)


def bilinear(img, p):
    h, w = img.shape
    u = np.clip(p[0], 0, w - 1)
    v = np.clip(p[1], 0, h - 1)
    x0 = int(max(min(np.floor(u), w - 2), 0))
    y0 = int(max(min(np.floor(v), h - 2), 0))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = u - x0, v - y0
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def seg_dist2(p, a, b):
    ab = b - a
    l2 = ab @ ab
    t = 0.0 if l2 <= 1e-12 else np.clip((p - a) @ ab / l2, 0.0, 1.0)
    d = p - (a + t * ab)
    return float(d @ d)


def match(points, edge_ids, edges, uv):
    """Nearest outline edge (mesh edge id) per contour point, -1 without outline."""
    out = np.full(len(points), -1, np.int64)
    if len(edge_ids) == 0:
        return out
    for i, p in enumerate(points):
        d = [seg_dist2(p, uv[edges[e, 0]], uv[edges[e, 1]]) for e in edge_ids]
        out[i] = edge_ids[int(np.argmin(d))]
    return out


def rho(d2, kind="l2", s=1.0):
    if kind == "huber":
        return 2 * s * np.sqrt(d2) - s * s if d2 > s * s else d2
    if kind == "gm":
        return s * s * d2 / (d2 + s * s)
    return d2


def objective(vertices, cameras, dist, weights, sel, edges, *, samples=2, robust="l2", scale=1.0, one_sided=True):
    """E_smooth in float64 for a frozen selection ``sel`` = {"outline": [ids], "side": [+-1 per id],
    "points": [(P,2)], "match": [(P,)]}. one_sided: model outline samples count only outside the observed
    silhouette (dist > 0), contour points only outside the model (by the matched edge's outward side).

    Returns (total, m2i (K,), i2m (K,))."""
    K = len(cameras)
    m2i = np.zeros(K)
    i2m = np.zeros(K)
    h, w = dist.shape[1:]
    for k, cam in enumerate(cameras):
        uv, _ = project(cam, vertices)
        for e in sel["outline"][k]:
            a, b = uv[edges[e, 0]], uv[edges[e, 1]]
            ln = np.linalg.norm(b - a)
            for s in range(samples):
                m = a + (s + 0.5) / samples * (b - a)
                if not (-0.5 <= m[0] <= w - 0.5 and -0.5 <= m[1] <= h - 0.5):
                    continue
                d = bilinear(dist[k], m)
                if one_sided and d <= 0:
                    continue
                m2i[k] += weights[k] * ln / samples * rho(d * d, robust, scale)
        side = dict(zip(sel["outline"][k].tolist(), sel["side"][k].tolist()))
        for p, e in zip(sel["points"][k], sel["match"][k]):
            if e < 0:
                continue
            p = p.astype(float)
            a, b = uv[edges[e, 0]], uv[edges[e, 1]]
            ab = b - a
            if one_sided and side[e] * (ab[0] * (p[1] - a[1]) - ab[1] * (p[0] - a[0])) <= 0:
                continue
            i2m[k] += weights[k] * rho(seg_dist2(p, a, b), robust, scale)
    return m2i.sum() + i2m.sum(), m2i, i2m


def central_difference(f, x, h=1e-6, indices=None):
    """Central differences of scalar ``f`` at float64 ``x`` over flat ``indices`` (default all)."""
    x = np.asarray(x, float)
    flat = x.ravel()
    idx = range(flat.size) if indices is None else indices
    g = np.zeros(flat.size)
    for i in idx:
        xp = flat.copy()
        xm = flat.copy()
        xp[i] += h
        xm[i] -= h
        g[i] = (f(xp.reshape(x.shape)) - f(xm.reshape(x.shape))) / (2 * h)
    return g.reshape(x.shape)
