"""Medial spheres of a voxel volume and the graph over them (steps 1-4 of :mod:`warpfit.hull.skeleton`).

Coordinates are voxel units in (x, y, z) order; fields are indexed [z, y, x] like ``VoxelGrid.occupancy``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from ..ops import distance_transform


def inside_distance(occupancy: np.ndarray, device=None) -> np.ndarray:
    """Euclidean distance (voxels) from each occupied voxel to the nearest empty one; 0 outside.

    occupancy: (nz, ny, nx) bool, with an empty border (so the grid's edge counts as outside); returns
    (nz, ny, nx) float32 from ``warpfit.ops.distance_transform(..., ndim=3, inside=True)`` on ``device``.
    """
    d = distance_transform(np.ascontiguousarray(occupancy, dtype=np.uint8), ndim=3, inside=True, device=device)
    return np.asarray(d, dtype=np.float32)


_CORNERS = np.array([[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)])


def sample_field(field: np.ndarray, pts: np.ndarray, grad: bool = False):
    """Trilinear samples of field[z, y, x] at pts (N, 3) voxel (x, y, z); outside the grid -> 0.

    With ``grad`` also returns the (N, 3) gradient d field / d (x, y, z) of the trilinear interpolant.
    (Gathers the 8 corners directly: ``ndimage.map_coordinates`` copies the whole field to float64 per call.)
    """
    nz, ny, nx = field.shape
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    i0 = np.floor(p).astype(np.int64)
    f = p - i0
    idx = i0[:, None, :] + _CORNERS[None]  # (N, 8, 3) x, y, z
    ok = np.all((idx >= 0) & (idx < np.array([nx, ny, nz])), axis=2)
    flat = np.where(ok, (idx[..., 2] * ny + idx[..., 1]) * nx + idx[..., 0], 0)
    V = np.where(ok, field.ravel()[flat], 0.0).reshape(-1, 2, 2, 2)  # [n, dx, dy, dz]
    fx, fy, fz = f[:, 0, None], f[:, 1, None], f[:, 2, None]
    # one axis at a time (z, then y, then x): the interpolant and its slopes without (N, 8, 3) weights
    dz = V[..., 1] - V[..., 0]  # (N, dx, dy): the slope along z
    a = V[..., 0] + fz[..., None] * dz  # (N, dx, dy), along z
    b = a[..., 0] + fy * (a[..., 1] - a[..., 0])  # (N, dx), along y
    val = b[:, 0] + fx[:, 0] * (b[:, 1] - b[:, 0])
    if not grad:
        return val
    dz = dz[..., 0] + fy * (dz[..., 1] - dz[..., 0])
    dy = a[..., 1] - a[..., 0]  # (N, dx)
    g = np.empty((len(p), 3))
    g[:, 0] = b[:, 1] - b[:, 0]
    g[:, 1] = dy[:, 0] + fx[:, 0] * (dy[:, 1] - dy[:, 0])
    g[:, 2] = dz[:, 0] + fx[:, 0] * (dz[:, 1] - dz[:, 0])
    return val, g


def medial_spheres(dist: np.ndarray, min_radius: float = 1.0, cover: float = 1.0):
    """Greedy sphere packing of the medial ridge of ``dist``.

    dist: (nz, ny, nx) inner distance field, voxels. Returns centres (M, 3) voxel (x, y, z) and radii (M,)
    voxels, by decreasing radius. A ridge voxel is within 0.5 voxel of the largest value in its 3^3
    neighbourhood; it becomes a sphere unless it lies within ``cover`` x the radius of an earlier sphere.
    """
    ridge = (dist >= min_radius) & (dist >= ndimage.maximum_filter(dist, size=3) - 0.5)
    zyx = np.argwhere(ridge)
    r = dist[ridge]
    order = np.argsort(-r, kind="stable")
    zyx, r = zyx[order], r[order]
    covered = np.zeros(dist.shape, dtype=bool)
    shape = np.array(dist.shape)
    keep = []
    for i in range(len(r)):
        z, y, x = zyx[i]
        if covered[z, y, x]:
            continue
        keep.append(i)
        rc = cover * float(r[i])
        lo = np.maximum(zyx[i] - int(math.ceil(rc)), 0)
        hi = np.minimum(zyx[i] + int(math.ceil(rc)) + 1, shape)
        gz, gy, gx = np.ogrid[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        ball = (gz - z) ** 2 + (gy - y) ** 2 + (gx - x) ** 2 <= rc * rc
        covered[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] |= ball
    keep = np.asarray(keep, dtype=np.int64)
    return zyx[keep][:, ::-1].astype(np.float64), r[keep].astype(np.float64)


def sphere_graph(centres: np.ndarray, radii: np.ndarray, dist: np.ndarray, slack: float = 1.5,
                 min_inside: float = 0.5):
    """Edges between touching spheres whose centre segment stays inside.

    centres: (M, 3) voxel xyz; radii: (M,) voxels; dist: the inner distance field. Returns a SciPy CSR
    matrix (M, M) of edge lengths (voxels). ``slack`` voxels of gap are tolerated between spheres; every
    sample of the segment must have distance > ``min_inside`` voxels.
    """
    tree = cKDTree(centres)
    pairs = tree.query_pairs(r=2.0 * float(radii.max()) + slack, output_type="ndarray")
    if len(pairs) == 0:
        return sparse.csr_matrix((len(centres), len(centres)))
    i, j = pairs[:, 0], pairs[:, 1]
    length = np.linalg.norm(centres[i] - centres[j], axis=1)
    ok = length <= radii[i] + radii[j] + slack
    i, j, length = i[ok], j[ok], length[ok]
    # sample each segment every half voxel
    n = np.maximum(np.ceil(length * 2).astype(int), 1)
    seg = np.repeat(np.arange(len(i)), n + 1)
    t = np.concatenate([np.linspace(0.0, 1.0, k + 1) for k in n])
    pts = centres[i][seg] + t[:, None] * (centres[j][seg] - centres[i][seg])
    d = sample_field(dist, pts)
    inside = np.ones(len(i), dtype=bool)
    np.logical_and.at(inside, seg, d > min_inside)
    i, j, length = i[inside], j[inside], np.maximum(length[inside], 1e-6)
    m = len(centres)
    g = sparse.coo_matrix((np.r_[length, length], (np.r_[i, j], np.r_[j, i])), shape=(m, m)).tocsr()
    return g


def connect_components(graph, centres):
    """Join the graph's components by their closest pair of centres (the voxel blob is connected, so a thin
    limb whose spheres failed the inside test still belongs to the body). Returns (graph, n_components)."""
    ncomp, comp = connected_components(graph, directed=False)
    if ncomp == 1:
        return graph, 1
    graph = graph.tolil()
    main = comp == np.bincount(comp).argmax()
    while not main.all():
        a = np.flatnonzero(main)
        b = np.flatnonzero(~main)
        d, k = cKDTree(centres[a]).query(centres[b])
        j = int(np.argmin(d))
        i = int(a[k[j]])
        jb = int(b[j])
        w = max(float(d[j]), 1e-6)
        graph[i, jb] = w
        graph[jb, i] = w
        main |= comp == comp[jb]
    return graph.tocsr(), ncomp


def graph_path(pred: np.ndarray, target: int) -> list[int]:
    out = [int(target)]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def find_extremities(graph, root: int, min_branch: float, max_count: int, radii=None):
    """Tips of the longest branches: farthest node from the root, then repeatedly the farthest node from the
    tree of paths found so far. A branch reaches its graph length plus the radius of its tip sphere (a head is
    one big sphere on a short neck). Returns a list of (node, reach) while reach >= min_branch (voxels)."""
    tree = [root]
    out = []
    for _ in range(max_count):
        d, pred, _src = dijkstra(graph, directed=False, indices=tree, return_predecessors=True, min_only=True)
        d = np.where(np.isfinite(d), d, -1.0)
        if radii is not None:
            d = np.where(d > 0, d + radii, d)
        e = int(np.argmax(d))
        if d[e] < min_branch:
            break
        out.append((e, float(d[e])))
        tree = sorted(set(tree) | set(graph_path(pred, e)))
    return out


