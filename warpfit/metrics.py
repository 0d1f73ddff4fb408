"""Accuracy metrics: symmetric surface distance between meshes, joint errors, silhouette IoU.

Pure NumPy + SciPy (no trimesh, no rtree): the GPU machine has neither. Distances are exact point-to-triangle
distances (not nearest-sample approximations), so the only error left is the Monte-Carlo error of sampling
the surfaces, well below 0.5 mm for the default sample count on a body-sized mesh.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .errors import ShapeError
from .validate import as_float_array, check_mask_batch, check_ndim


def _mesh(name: str, vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = as_float_array(f"{name}_vertices", vertices)
    check_ndim(f"{name}_vertices", v, (2,), "(V, 3)")
    if v.shape[1] != 3 or v.shape[0] == 0:
        raise ShapeError(f"argument '{name}_vertices' expects shape (V, 3) with V > 0 but got {v.shape}")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0 or f.dtype.kind not in "iu":
        raise ShapeError(f"argument '{name}_faces' expects integer shape (F, 3) with F > 0 but got "
                         f"{f.dtype} {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ShapeError(f"argument '{name}_faces' indexes vertices 0..{len(v) - 1} but holds {f.min()}..{f.max()}")
    return v, f.astype(np.int64)


def vertex_normals(vertices, faces) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals (outward for counter-clockwise faces; zero where a vertex has
    no area)."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def sample_surface(vertices, faces, count: int, seed: int = 0) -> np.ndarray:
    """Area-uniform random points on a triangle mesh.

    vertices: (V, 3) metres; faces: (F, 3) int; count: number of points -> (count, 3) float64 metres.
    """
    v, f = _mesh("mesh", vertices, faces)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = area.sum()
    if not total > 0:
        raise ShapeError("argument 'faces' spans zero area: cannot sample the surface")
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(f), size=int(count), p=area / total)
    r1 = np.sqrt(rng.random(int(count)))
    r2 = rng.random(int(count))
    t = tri[idx]
    # uniform barycentric sampling (Osada et al.)
    return (1 - r1)[:, None] * t[:, 0] + (r1 * (1 - r2))[:, None] * t[:, 1] + (r1 * r2)[:, None] * t[:, 2]


def _closest_on_triangles(p, a, b, c) -> np.ndarray:
    """Closest points on triangles (a, b, c) to points p, all (N, 3) -> (N, 3). Ericson, RTCD 5.1.5, vectorised.

    Regions are applied from the lowest to the highest priority so the first matching one of Ericson's
    sequence wins, exactly as in the scalar algorithm.
    """
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c

    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        out = a + ab * v[:, None] + ac * w[:, None]  # interior
        e = (d4 - d3) + (d5 - d6)
        t_bc = np.where(e != 0, (d4 - d3) / e, 0.0)
        t_ac = np.where((d2 - d6) != 0, d2 / (d2 - d6), 0.0)
        t_ab = np.where((d1 - d3) != 0, d1 / (d1 - d3), 0.0)
    regions = [  # lowest priority first
        ((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + (c - b) * t_bc[:, None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t_ac[:, None]),
        ((d6 >= 0) & (d5 <= d6), c),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t_ab[:, None]),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d1 <= 0) & (d2 <= 0), a),
    ]
    for cond, point in regions:
        out = np.where(cond[:, None], point, out)
    return out


def _split_large(tri: np.ndarray, max_levels: int = 6) -> np.ndarray:
    """Split triangles (T, 3, 3) whose centroid-to-vertex radius exceeds twice the median into 4 (midpoints),
    repeatedly: the same surface, but a small largest radius keeps the candidate search below tight."""
    r = np.linalg.norm(tri - tri.mean(axis=1, keepdims=True), axis=2).max(axis=1)
    limit = 2.0 * float(np.median(r))
    for _ in range(max_levels):
        big = r > limit
        if not big.any():
            break
        t = tri[big]
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
        parts = np.concatenate([np.stack(x, axis=1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
        tri = np.concatenate([tri[~big], parts])
        r = np.linalg.norm(tri - tri.mean(axis=1, keepdims=True), axis=2).max(axis=1)
    return tri


def point_mesh_distance(points, vertices, faces, *, chunk: int = 50_000) -> np.ndarray:
    """Exact unsigned distance from each point to a triangle mesh.

    points: (N, 3) metres; vertices: (V, 3) metres; faces: (F, 3) int -> (N,) float64 metres.
    Candidates come from a cKDTree over triangle centroids; a point's answer is accepted only once the
    farthest candidate centroid is farther than (best distance + largest triangle radius), which proves no
    other triangle can be closer; otherwise the candidate set grows (up to all triangles).
    chunk: point-triangle pairs per vectorised pass (bounds the ~30 (chunk, 3) float64 temporaries alive at once).
    """
    p = as_float_array("points", points)
    check_ndim("points", p, (2,), "(N, 3)")
    v, f = _mesh("mesh", vertices, faces)
    if len(p) == 0:
        return np.zeros(0)
    tri = _split_large(v[f])
    centroid = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centroid[:, None], axis=2).max()
    tree = cKDTree(centroid)
    best = np.full(len(p), np.inf)

    def candidates(idx, k):
        cd, ci = tree.query(p[idx], k=k)
        cd, ci = cd.reshape(len(idx), -1), ci.reshape(len(idx), -1)
        step = max(1, chunk // k)
        for s in range(0, len(idx), step):
            sl = slice(s, s + step)
            pts = np.repeat(p[idx[sl]], ci.shape[1], axis=0)
            t = tri[ci[sl].ravel()]
            q = _closest_on_triangles(pts, t[:, 0], t[:, 1], t[:, 2])
            d = np.linalg.norm(pts - q, axis=1).reshape(-1, ci.shape[1])
            best[idx[sl]] = np.minimum(best[idx[sl]], d.min(axis=1))
        return cd[:, -1]

    k = min(16, len(f))
    todo = np.arange(len(p))
    last = candidates(todo, k)
    if k < len(f):
        todo = todo[last < best[todo] + radius]
        if len(todo):
            # every triangle that could still be closer has its centroid within best + radius: count them and
            # take exactly that many nearest (grouped by count so the work stays vectorised)
            need = np.asarray(tree.query_ball_point(p[todo], best[todo] + radius, return_length=True))
            need = np.minimum(np.maximum(need, k), len(f))
            order = np.argsort(need)
            todo, need = todo[order], need[order]
            s = 0
            while s < len(todo):
                kk = int(need[s])
                e = int(np.searchsorted(need, 2 * kk, side="right"))  # counts up to twice this one
                candidates(todo[s:e], min(int(need[e - 1]), len(f)))
                s = e
    return best


def surface_distance(vertices_a, faces_a, vertices_b, faces_b, *, samples: int = 20_000, seed: int = 0) -> dict:
    """Symmetric surface distance between meshes A and B (metres).

    Samples ``samples`` area-uniform points on each surface and takes each one's exact distance to the other
    surface. Returns ``{"mean", "p95", "max", "rms", "a_to_b_mean", "b_to_a_mean", "a_to_b_p95", "b_to_a_p95"}``
    where mean/p95/max/rms are over both directions pooled.
    """
    va, fa = _mesh("a", vertices_a, faces_a)
    vb, fb = _mesh("b", vertices_b, faces_b)
    pa = sample_surface(va, fa, samples, seed)
    pb = sample_surface(vb, fb, samples, seed + 1)
    ab = point_mesh_distance(pa, vb, fb)
    ba = point_mesh_distance(pb, va, fa)
    both = np.concatenate([ab, ba])
    return {
        "mean": float(both.mean()),
        "p95": float(np.percentile(both, 95)),
        "max": float(both.max()),
        "rms": float(np.sqrt(np.mean(both**2))),
        "a_to_b_mean": float(ab.mean()),
        "b_to_a_mean": float(ba.mean()),
        "a_to_b_p95": float(np.percentile(ab, 95)),
        "b_to_a_p95": float(np.percentile(ba, 95)),
    }


def vertex_error(vertices_a, vertices_b) -> dict:
    """Per-vertex distance between two meshes of the same topology: ``{"mean", "p95", "max"}`` metres."""
    a = as_float_array("vertices_a", vertices_a)
    b = as_float_array("vertices_b", vertices_b)
    if a.shape != b.shape:
        raise ShapeError(f"arguments 'vertices_a' and 'vertices_b' must have the same shape but got {a.shape} and {b.shape}")
    d = np.linalg.norm(a - b, axis=-1)
    return {"mean": float(d.mean()), "p95": float(np.percentile(d, 95)), "max": float(d.max())}


def joint_errors(joints, reference) -> dict:
    """Euclidean error per joint name present in both dicts (name -> (3,) metres).

    Returns ``{"per_joint": {name: metres}, "mean": metres, "max": metres}``; names only in one dict are
    ignored; no common name is a ShapeError.
    """
    names = [n for n in reference if n in joints]
    if not names:
        raise ShapeError(f"arguments 'joints' and 'reference' share no joint name (got {sorted(joints)} and {sorted(reference)})")
    per = {n: float(np.linalg.norm(np.asarray(joints[n], float) - np.asarray(reference[n], float))) for n in names}
    vals = np.array(list(per.values()))
    return {"per_joint": per, "mean": float(vals.mean()), "max": float(vals.max())}


def iou(masks_a, masks_b) -> np.ndarray:
    """Intersection over union per view of two mask batches (K, H, W) (or (H, W)) of 0/1 -> (K,) float64.

    A view where both masks are empty has IoU 1 (they agree).
    """
    a = check_mask_batch("masks_a", masks_a)
    b = check_mask_batch("masks_b", masks_b)
    if a.shape != b.shape:
        raise ShapeError(f"arguments 'masks_a' and 'masks_b' must have the same shape but got {a.shape} and {b.shape}")
    a = np.asarray(a).reshape((-1,) + a.shape[-2:]) > 0
    b = np.asarray(b).reshape((-1,) + b.shape[-2:]) > 0
    # count_nonzero per view, not a sum over axes (which widens the booleans to integers first): 2x faster
    inter = np.array([np.count_nonzero(x & y) for x, y in zip(a, b)], np.float64)
    union = np.array([np.count_nonzero(x | y) for x, y in zip(a, b)], np.float64)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def outline(mask, axes=None) -> np.ndarray:
    """The set elements of ``mask`` (any shape, 0/1) with an unset (or outside) neighbour along any of ``axes``
    (default all) -> bool array of the same shape: a silhouette's outline pixels with ``axes=(-2, -1)`` on a
    (K, H, W) batch, a voxel grid's surface voxels (6-neighbourhood) with the default on (nz, ny, nx)."""
    m = np.asarray(mask) != 0
    axes = range(m.ndim) if axes is None else [a % m.ndim for a in axes]
    inner = m.copy()
    for ax in axes:
        p = np.pad(m, [(1, 1) if a == ax else (0, 0) for a in range(m.ndim)])
        n = m.shape[ax]
        inner &= p.take(range(0, n), axis=ax) & p.take(range(2, n + 2), axis=ax)
    return m & ~inner
