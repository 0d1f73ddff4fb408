"""Hull -> skeleton: embed a template human skeleton into a voxel visual hull (after Baran & Popovic 2007).

Steps:

1. inner distance field: 3D EDT of the occupancy (``warpfit.ops.distance_transform(..., ndim=3, inside=True)``)
   after dropping voxels below the floor and all but the largest blob;
2. medial spheres: ridge voxels of the distance field, packed greedily by decreasing radius (a sphere's centre
   may not lie inside an earlier sphere): a 128^3 hull becomes ~200-500 spheres;
3. a graph over the sphere centres: an edge where two spheres touch and the segment between their centres
   stays inside the volume, weighted by its length (components joined by their closest centres);
4. extremities: the tips of the graph's longest branches (farthest-first from the thickest sphere, each new
   branch measured from the tree found so far), up to ``max_extremities``;
5. discrete embedding: every labelling of five extremities as head, two hands, two feet is scored by how well
   their ten pairwise graph distances match the template's tree distances under one scale (which penalises
   bone ratios far from the template's and left/right asymmetry), plus up priors (feet low, only hands above
   the head) and a cost for long branches left unexplained. The pelvis is where the feet's path passes
   closest to the head, the trunk joints lie at the template's fractions of the pelvis -> head path, arms
   hang from the trunk node nearest the thorax (placed from the hand back in template lengths), legs at the
   template's fractions of their paths;
6. continuous refinement (``scipy.optimize.minimize``, BFGS with analytic gradient): joints centred (distance
   field gradient), bones at the template's lengths under one scale, left and right limbs equal, bones
   inside, the shoulders' and hips' midpoints at the thorax and pelvis, tips at their extremities. The best
   labellings are then ranked by the embedding cost plus *coverage*: medial spheres no bone passes near;
7. arms touching the torso are fused with it in a hull and leave no hand tips: one more candidate labels head
   and feet only and searches both arms over a grid of (abduction, flexion, elbow) angles from the template's
   shoulders for the configuration that stays inside and covers the hull best;
8. candidates: those labellings, each with its mirror (left <-> right: the hull cannot tell front from back).
   A caller's ``score_fn(joints) -> float`` (e.g. :func:`warpfit.ik.make_score_fn`: the model's silhouette
   cost after IK) picks among them; without it the ranking decides and, within a mirror pair, the toes
   (feet point forward). Finally the template's ``hull_bias`` (systematic offsets measured on synthetic
   hulls, e.g. knees and ankles sit low in a hull's medial axis) is subtracted.

Coordinates inside are voxel units in (x, y, z) order; results are world metres.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError, ShapeError, WarpfitError
from .template import CANONICAL, CHAINS, NAMES, PARENT, TIPS, Template, default_template

_IDX = {n: i for i, n in enumerate(NAMES)}
_LIMB_PAIRS = [("left_" + b, "right_" + b) for b in ("elbow", "wrist", "hand", "knee", "ankle", "toe")]


@dataclass
class SkeletonResult:
    """What :func:`extract_skeleton` found.

    joints: canonical name -> (3,) world metres, the chosen candidate (16 names of ``FORMATS.md``);
    points: all 21 template points (joints + tips) of the chosen candidate, name -> (3,) metres;
    candidates: list of dicts like ``points`` (every candidate considered; mirrors are adjacent:
        ``candidate_info[i]["mirror_of"]``);
    candidate_info: per candidate ``{"embedding_cost", "label_cost", "coverage_cost", "refine_cost", "scale",
        "tips", "arms" ("extremities" | "searched_arms"), "mirror_of", "toe_forward", "score"}``;
    chosen: index into ``candidates``; chosen_by: ``"score_fn"`` or ``"embedding"``;
    diagnostics: counts and timings (seconds).
    """

    joints: dict
    points: dict
    candidates: list
    candidate_info: list
    chosen: int
    chosen_by: str
    diagnostics: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------------------
# grid access and the distance field
# ------------------------------------------------------------------------------------------------------
def _grid_arrays(grid):
    """VoxelGrid -> (occupancy (nz, ny, nx) bool indexed [z, y, x], origin (3,) m of voxel [0,0,0]'s centre,
    voxel_size m)."""
    for attr in ("occupancy", "origin", "voxel_size"):
        if not hasattr(grid, attr):
            raise InputError(f"argument 'grid' expects a VoxelGrid with .{attr} but got {type(grid).__name__}")
    occ = np.asarray(grid.occupancy)
    if occ.ndim != 3:
        raise ShapeError(f"argument 'grid.occupancy' expects shape (nz, ny, nx) but got {occ.shape}")
    origin = np.asarray(grid.origin, dtype=np.float64).reshape(3)
    vs = np.asarray(grid.voxel_size, dtype=np.float64).reshape(-1)
    if vs.size != 1 and not np.allclose(vs, vs[0]):
        raise ShapeError(f"argument 'grid.voxel_size' expects one (isotropic) size but got {vs.tolist()}")
    vs = float(vs[0])
    if not vs > 0:
        raise InputError(f"argument 'grid.voxel_size' expects a positive size but got {vs}")
    return occ > 0, origin, vs


def inside_distance(occupancy: np.ndarray, device=None) -> np.ndarray:
    """Euclidean distance (voxels) from each occupied voxel to the nearest empty one; 0 outside.

    occupancy: (nz, ny, nx) bool, with an empty border (so the grid's edge counts as outside).
    Uses ``warpfit.ops.distance_transform(..., ndim=3, inside=True)`` when that launcher exists, SciPy's EDT
    otherwise (the only place this module picks an implementation).
    """
    try:
        from .ops import distance_transform  # noqa: F401  (lazy attribute of warpfit.ops)
    except (ImportError, AttributeError):
        distance_transform = None
    if distance_transform is not None:
        d = distance_transform(occupancy.astype(np.uint8), ndim=3, inside=True, device=device)
        return np.asarray(d, dtype=np.float32)
    from scipy import ndimage

    return ndimage.distance_transform_edt(occupancy).astype(np.float32)


_CORNERS = np.array([[dx, dy, dz] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)])


def _sample(field: np.ndarray, pts: np.ndarray, grad: bool = False):
    """Trilinear samples of field[z, y, x] at pts (N, 3) voxel (x, y, z); outside the grid -> 0.

    With ``grad`` also returns the (N, 3) gradient d field / d (x, y, z) of the trilinear interpolant.
    (Gathers the 8 corners directly: ``ndimage.map_coordinates`` copies the whole field to float64 per call.)
    """
    nz, ny, nx = field.shape
    p = np.asarray(pts, dtype=np.float64)
    i0 = np.floor(p).astype(np.int64)
    f = p - i0
    idx = i0[:, None, :] + _CORNERS[None]  # (N, 8, 3) x, y, z
    ok = np.all((idx >= 0) & (idx < np.array([nx, ny, nz])), axis=2)
    flat = np.where(ok, (idx[..., 2] * ny + idx[..., 1]) * nx + idx[..., 0], 0)
    v = np.where(ok, field.ravel()[flat], 0.0)  # (N, 8)
    w1 = np.where(_CORNERS[None], f[:, None, :], 1.0 - f[:, None, :])  # (N, 8, 3) per-axis weights
    val = (v * w1.prod(axis=2)).sum(1)
    if not grad:
        return val
    sgn = np.where(_CORNERS, 1.0, -1.0)  # d weight / d f per axis
    g = np.empty((len(p), 3))
    for k in range(3):
        others = [j for j in range(3) if j != k]
        g[:, k] = (v * sgn[None, :, k] * w1[:, :, others[0]] * w1[:, :, others[1]]).sum(1)
    return val, g


# ------------------------------------------------------------------------------------------------------
# medial spheres and their graph
# ------------------------------------------------------------------------------------------------------
def medial_spheres(dist: np.ndarray, min_radius: float = 1.0, cover: float = 1.0):
    """Greedy sphere packing of the medial ridge of ``dist``.

    dist: (nz, ny, nx) inner distance field, voxels. Returns centres (M, 3) voxel (x, y, z) and radii (M,)
    voxels, by decreasing radius. A ridge voxel is within 0.5 voxel of the largest value in its 3^3
    neighbourhood; it becomes a sphere unless it lies within ``cover`` x the radius of an earlier sphere.
    """
    from scipy import ndimage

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
    from scipy import sparse
    from scipy.spatial import cKDTree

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
    d = _sample(dist, pts)
    inside = np.ones(len(i), dtype=bool)
    np.logical_and.at(inside, seg, d > min_inside)
    i, j, length = i[inside], j[inside], np.maximum(length[inside], 1e-6)
    m = len(centres)
    g = sparse.coo_matrix((np.r_[length, length], (np.r_[i, j], np.r_[j, i])), shape=(m, m)).tocsr()
    return g


def _connect_components(graph, centres):
    """Join the graph's components by their closest pair of centres (the voxel blob is connected, so a thin
    limb whose spheres failed the inside test still belongs to the body). Returns (graph, n_components)."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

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


def _path(pred: np.ndarray, target: int) -> list[int]:
    out = [int(target)]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def find_extremities(graph, root: int, min_branch: float, max_count: int, radii=None):
    """Tips of the longest branches: farthest node from the root, then repeatedly the farthest node from the
    tree of paths found so far. A branch reaches its graph length plus the radius of its tip sphere (a head is
    one big sphere on a short neck). Returns a list of (node, reach) while reach >= min_branch (voxels)."""
    from scipy.sparse.csgraph import dijkstra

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
        tree = sorted(set(tree) | set(_path(pred, e)))
    return out


# ------------------------------------------------------------------------------------------------------
# discrete embedding
# ------------------------------------------------------------------------------------------------------
_TIP_LABELS = ("head_top", "left_hand", "right_hand", "left_toe", "right_toe")


def _label_costs(D: np.ndarray, heights: np.ndarray, branches: np.ndarray, template: Template, vs: float,
                 height_span: float, only=None):
    """Score every labelling of extremities as (head, hand, hand, foot, foot), hands and feet unordered.

    D: (E, E) graph distances between extremities, voxels; heights: (E,) along up, voxels; branches: (E,)
    branch lengths, voxels (a long branch left unlabelled is a limb left unexplained); only: score just this
    labelling. Returns a list of (cost, log_scale, (h, a1, a2, f1, f2)) sorted by cost.
    """
    T = np.array([[template.tree_distance(a, b) if a != b else 0.0 for b in _TIP_LABELS] for a in _TIP_LABELS])
    iu = np.triu_indices(5, 1)
    logT = np.log(T[iu] / vs)
    E = len(D)
    stature = template.height / vs

    if only is not None:
        labs = np.array([only], dtype=np.int64)
    else:
        labs = []
        for h in range(E):
            rest = [k for k in range(E) if k != h]
            for a1, a2 in itertools.combinations(rest, 2):
                rest2 = [k for k in rest if k not in (a1, a2)]
                for f1, f2 in itertools.combinations(rest2, 2):
                    labs.append((h, a1, a2, f1, f2))
        labs = np.array(labs, dtype=np.int64).reshape(-1, 5)
    if len(labs) == 0:
        return []
    d = D[labs[:, iu[0]], labs[:, iu[1]]]  # (L, 10)
    valid = np.all(np.isfinite(d) & (d > 0), axis=1)
    labs, d = labs[valid], d[valid]
    res = np.log(d) - logT[None]
    ls = res.mean(1)
    cost = ((res - ls[:, None]) ** 2).sum(1) * 25.0  # ~1 per 20 % mismatch of one distance
    h, a1, a2, f1, f2 = labs.T
    # weak up prior: feet below the head, feet near the bottom of the hull
    cost += 4.0 * np.maximum(0.0, (np.maximum(heights[f1], heights[f2]) - heights[h]) / height_span) ** 2
    cost += 2.0 * (np.minimum(heights[f1], heights[f2]) / height_span) ** 2
    # only hands rise above the head
    rows = np.arange(len(labs))
    others = np.ones((len(labs), E), bool)
    for col in (h, a1, a2):
        others[rows, col] = False
    top = np.where(others, heights[None], -np.inf).max(1)
    cost += 100.0 * np.maximum(0.0, (top - heights[h]) / height_span) ** 2
    unused = np.ones((len(labs), E), bool)
    for col in labs.T:
        unused[rows, col] = False
    sq = np.where(unused, branches[None] ** 2, 0.0).sum(1)
    cost += 7.0 * sq / (0.3 * stature * np.exp(ls)) ** 2
    order = np.argsort(cost, kind="stable")
    return [(float(cost[i]), float(ls[i]), tuple(int(k) for k in labs[i])) for i in order]


def _label_costs_no_hands(D: np.ndarray, heights: np.ndarray, branches: np.ndarray, template: Template,
                          vs: float, height_span: float):
    """Labellings of extremities as (head, foot, foot) only, for hulls whose arms are fused with the torso:
    the same distance-ratio cost over the three pairs, and the head must be the top of the hull.
    Returns a list of (cost, log_scale, (h, None, None, f1, f2)) sorted by cost."""
    tl = ("head_top", "left_toe", "right_toe")
    T = np.array([template.tree_distance(tl[0], tl[1]), template.tree_distance(tl[0], tl[2]),
                  template.tree_distance(tl[1], tl[2])])
    stature = template.height / vs
    out = []
    for h in range(len(D)):
        rest = [k for k in range(len(D)) if k != h]
        for f1, f2 in itertools.combinations(rest, 2):
            d = np.array([D[h, f1], D[h, f2], D[f1, f2]])
            if np.any(d <= 0) or not np.all(np.isfinite(d)):
                continue
            res = np.log(d) - np.log(T / vs)
            ls = float(res.mean())
            cost = float(((res - ls) ** 2).sum()) * 25.0
            cost += 200.0 * max(0.0, (heights.max() - heights[h]) / height_span) ** 2
            cost += 2.0 * (min(heights[f1], heights[f2]) / height_span) ** 2
            unused = np.delete(branches, [h, f1, f2])
            # two arms may still stick out: forgive the two longest unused branches
            unused = np.sort(unused)[:-2] if len(unused) > 2 else unused[:0]
            cost += 7.0 * float(((unused / (0.3 * stature * math.exp(ls))) ** 2).sum())
            out.append((cost, ls, (h, None, None, f1, f2)))
    out.sort(key=lambda c: c[0])
    return out


def _at_arclength(poly: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Points of the polyline (P, 3) at arclengths ``target`` (clipped to its ends)."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    return np.stack([np.interp(target, s, poly[:, k]) for k in range(3)], axis=1)


def _at_fractions(poly: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Points (n, 3) along the polyline (P, 3) at the cumulative fractions of ``lengths`` (n - 1,)."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    return _at_arclength(poly, np.r_[0.0, np.cumsum(lengths)] / max(float(lengths.sum()), 1e-12) * seg.sum())


def _place_chain(poly: np.ndarray, lengths: np.ndarray, scale: float, limb: bool) -> np.ndarray:
    """Positions of a chain's points along a path (P, 3) from its junction (poly[0]) to its tip (poly[-1]).

    lengths: template bone lengths (n - 1,) in voxels. The tip and the joints near it are placed from the tip
    backwards at the template lengths times ``scale`` (the hull's limbs end where the template's do); the
    joint next to the junction of a limb (shoulder, hip) lies off the medial path (the arm's axis meets the
    torso's at the armpit), so it continues the axis of the path beyond the next joint for one bone length.
    """
    rev = poly[::-1]
    total = float(np.linalg.norm(np.diff(rev, axis=0), axis=1).sum())
    back = np.r_[0.0, np.cumsum(lengths[::-1])] * scale  # tip, ..., junction
    pts = _at_arclength(rev, np.minimum(back, total))[::-1]  # junction ... tip
    pts[0] = poly[0]
    if limb and len(lengths) >= 3:
        # lengths: junction->prox, prox->mid, mid->distal, ...; prox is pts[1], mid pts[2]
        s_mid = min(back[-3], total)
        ahead = _at_arclength(rev, np.array([min(s_mid + 0.6 * lengths[1] * scale, total)]))[0]
        d = ahead - pts[2]
        if np.linalg.norm(d) > 1e-6:
            pts[1] = pts[2] + d / np.linalg.norm(d) * lengths[1] * scale
    return pts


def _embed(lab, graph, centres, template: Template, scale: float, vs: float):
    """Initial positions (21, 3) voxel xyz of all template points for one labelling (head, hand, hand,
    foot, foot) of graph nodes, or None. A hand of None leaves that arm at the thorax (for
    :func:`_virtual_arms`)."""
    from scipy.sparse.csgraph import dijkstra

    h, a1, a2, f1, f2 = lab
    d, pred = dijkstra(graph, directed=False, indices=[h, f2], return_predecessors=True)
    if not np.all(np.isfinite(d[:, [k for k in lab if k is not None]])):
        return None
    # pelvis junction: on the foot-foot path, the node closest to the head
    legpath = _path(pred[1], f1)
    pj = legpath[int(np.argmin(d[0][legpath]))]
    dp, predp = dijkstra(graph, directed=False, indices=pj, return_predecessors=True)
    # trunk: pelvis junction -> head tip, joints at the template's fractions (robust to the scale estimate)
    trunk = _path(predp, h)
    poly = centres[trunk] if len(trunk) > 1 else centres[[trunk[0], trunk[0]]]
    pos = dict(zip(CHAINS["trunk"], _at_fractions(poly, template.chain_lengths("trunk"))))
    # arms hang from the trunk node nearest the thorax
    tj = trunk[int(np.argmin(np.linalg.norm(centres[trunk] - pos["thorax"], axis=1)))]
    _dt, predt = dijkstra(graph, directed=False, indices=tj, return_predecessors=True)
    paths = {"trunk": trunk}
    for chain, start_pred, tip in (("left_arm", predt, a1), ("right_arm", predt, a2),
                                   ("left_leg", predp, f1), ("right_leg", predp, f2)):
        if tip is None:
            for name in CHAINS[chain][1:]:
                pos[name] = pos["thorax"].copy()
            continue
        nodes = _path(start_pred, tip)
        paths[chain] = nodes
        poly = centres[nodes] if len(nodes) > 1 else centres[[nodes[0], nodes[0]]]
        poly = np.vstack([pos[CHAINS[chain][0]], poly])  # start at the placed junction joint
        if chain.endswith("leg"):
            # legs: the template's fractions of the crotch -> toe path (the crotch junction lies near the
            # hips, unlike the arms' junction, which the armpits pull far below the shoulders)
            pts = _at_fractions(poly, template.chain_lengths(chain))
        else:
            pts = _place_chain(poly, template.chain_lengths(chain) / vs, scale, limb=True)
        for name, p in zip(CHAINS[chain][1:], pts[1:]):
            pos[name] = p
    return np.array([pos[n] for n in NAMES]), paths


# ------------------------------------------------------------------------------------------------------
# continuous refinement
# ------------------------------------------------------------------------------------------------------
_BONES = [(NAMES.index(PARENT[n]), i) for i, n in enumerate(NAMES) if PARENT[n] is not None]
# shoulders sit at the torso's edge, off any medial axis: no centredness for them
_CENTRED = np.array([n not in TIPS and not n.endswith("shoulder") for n in NAMES])
_MIDPOINTS = [(_IDX["left_shoulder"], _IDX["right_shoulder"], _IDX["thorax"]),
              (_IDX["left_hip"], _IDX["right_hip"], _IDX["pelvis"])]


def _refine(x0, log_scale, template: Template, dist, vs, iters=60, fixed_arms: bool = False):
    """Continuous refinement of all 21 points (voxel xyz) and one scale; returns (x (21, 3), scale, cost).
    With ``fixed_arms`` the arms (shoulder to hand) keep their place and take no part in the terms.

    E = sum_bones ((|b| - s L_b) / sigma_b)^2                 template ratios under one scale s
      + sum_pairs ((|b_l| - |b_r|) / sigma)^2                 left/right symmetry
      - w_c sum_joints dist(x_j)                              centredness (gradient of the distance field)
      + w_in sum_bone samples max(0, 1.5 - dist)^2            bones inside
      + w_tip sum_tips |x - x0|^2 / r^2                        tips stay at the extremities found
    """
    from scipy.optimize import minimize

    arm = set(_ARM["left"] + _ARM["right"]) if fixed_arms else set()
    bones = [b for b in _BONES if b[1] not in arm]
    L = np.array([template.bone_length(NAMES[c]) for _, c in bones]) / vs
    pa = np.array([p for p, _ in bones])
    ch = np.array([c for _, c in bones])
    sig_b = 0.08 * L + 0.02 / vs
    pair_idx = np.array([[bones.index(next(b for b in bones if NAMES[b[1]] == l)),
                          bones.index(next(b for b in bones if NAMES[b[1]] == r))]
                         for l, r in _LIMB_PAIRS if _IDX[l] not in arm])
    tips = np.array([_IDX[t] for t in TIPS if _IDX[t] not in arm])
    centred = _CENTRED & ~np.isin(np.arange(len(NAMES)), list(arm))
    midpoints = [m for m in _MIDPOINTS if m[0] not in arm]
    frozen = np.isin(np.arange(len(NAMES)), list(arm))
    ts = np.linspace(0.15, 0.85, 4)
    s0 = math.exp(log_scale)
    w_c, w_in, w_tip = 0.5, 2.0, 1.0
    tip_sigma = 0.03 / vs
    mid_sigma = 0.04 / vs

    def fun(v):
        x = v[:-1].reshape(-1, 3)
        s = v[-1]
        gx = np.zeros_like(x)
        b = x[ch] - x[pa]
        blen = np.linalg.norm(b, axis=1) + 1e-9
        u = b / blen[:, None]
        rl = (blen - s * L) / sig_b
        e = float((rl ** 2).sum())
        gb = (2 * rl / sig_b)[:, None] * u
        gs = float((-2 * rl / sig_b * L).sum())
        rs = (blen[pair_idx[:, 0]] - blen[pair_idx[:, 1]]) / (0.02 / vs)
        e += float((rs ** 2).sum())
        gsym = 2 * rs / (0.02 / vs)
        gb[pair_idx[:, 0]] += gsym[:, None] * u[pair_idx[:, 0]]
        gb[pair_idx[:, 1]] -= gsym[:, None] * u[pair_idx[:, 1]]
        np.add.at(gx, ch, gb)
        np.add.at(gx, pa, -gb)
        # centredness
        # one trilinear gather: the centred joints, then 4 samples along every bone
        nc = int(centred.sum())
        pts = np.concatenate([x[centred]] + [x[pa] + t * b for t in ts])
        dv_all, gd_all = _sample(dist, pts, grad=True)
        e -= w_c * float(dv_all[:nc].sum())
        gx[centred] -= w_c * gd_all[:nc]
        nb = len(pa)
        for k, t in enumerate(ts):
            sl = slice(nc + k * nb, nc + (k + 1) * nb)
            short = np.maximum(0.0, 1.5 - dv_all[sl])
            e += w_in * float((short ** 2).sum())
            gp = gd_all[sl] * (-2 * w_in * short)[:, None]
            np.add.at(gx, pa, (1 - t) * gp)
            np.add.at(gx, ch, t * gp)
        # the shoulders' (hips') midpoint near the thorax (pelvis)
        for il, ir, ic in midpoints:
            rm = (0.5 * (x[il] + x[ir]) - x[ic]) / mid_sigma
            e += float((rm ** 2).sum())
            gm = 2 * rm / mid_sigma
            gx[il] += 0.5 * gm
            gx[ir] += 0.5 * gm
            gx[ic] -= gm
        # tips
        rt = (x[tips] - x0[tips]) / tip_sigma
        e += w_tip * float((rt ** 2).sum())
        gx[tips] += w_tip * 2 * rt / tip_sigma
        # scale prior (weak, around the discrete estimate)
        rsc = (s - s0) / (0.1 * s0)
        e += float(rsc ** 2)
        gs += 2 * rsc / (0.1 * s0)
        gx[frozen] = 0.0
        return e, np.r_[gx.ravel(), gs]

    v0 = np.r_[x0.ravel(), s0]
    res = minimize(fun, v0, jac=True, method="BFGS", options={"maxiter": iters, "gtol": 1e-3})
    return res.x[:-1].reshape(-1, 3), float(res.x[-1]), float(res.fun)


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (N, S) from points p (N, 3) to segments a -> b (S, 3)."""
    ab = b - a
    t = np.clip(np.einsum("nsk,sk->ns", p[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-9), 0, 1)
    return np.linalg.norm(p[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2)


_ARM = {side: [_IDX[f"{side}_{n}"] for n in ("shoulder", "elbow", "wrist", "hand")] for side in ("left", "right")}


def _arm_grid():
    """Arm configurations searched by :func:`_virtual_arms`: (abduction, forward flexion, elbow flexion), deg."""
    return [(a, f, e) for a in (4, 10, 18, 28, 40, 55) for f in (-30, -12, 0, 12, 30, 55)
            for e in (0, 25, 50, 80, 105)]


def _virtual_arms(x, template: Template, scale: float, dist, centres, radii, vs):
    """Arms placed without extremities, for arms that touch the torso (the hull fuses them, so the graph has
    no hand tips): each arm hangs from the template's shoulder in the body frame (spine, hip line) in the
    configuration of :func:`_arm_grid` whose bones stay inside and best cover the hull. x: (21, 3) voxel xyz,
    returns a copy with both arms replaced."""
    x = x.copy()
    P = lambda n: x[_IDX[n]]  # noqa: E731
    u = P("thorax") - P("pelvis")
    u /= np.linalg.norm(u) + 1e-9
    lat = P("left_hip") - P("right_hip")
    lat -= np.dot(lat, u) * u
    lat /= np.linalg.norm(lat) + 1e-9
    fwd = np.cross(lat, u)
    R = np.stack([lat, -fwd, u], axis=1)  # template (left, back, up) -> world
    lengths = np.array([template.bone_length(n) for n in ("left_elbow", "left_wrist", "left_hand")]) * scale / vs
    bones_rest = [(p, c) for p, c in _BONES if c not in _ARM["left"] + _ARM["right"]]
    d_rest = _seg_dist(centres, x[[p for p, _ in bones_rest]], x[[c for _, c in bones_rest]]).min(1)
    margin = 0.03 / vs
    norm = radii.sum() * (0.1 / vs) ** 2
    ts = np.linspace(0.0, 1.0, 5)
    for side, sg in (("left", 1.0), ("right", -1.0)):
        off = template.point(f"{side}_shoulder") - template.point("thorax")
        sh = P("thorax") + R @ off * scale
        best = None
        for a, f, e in _arm_grid():
            a_, f_, e_ = np.deg2rad([a, f, e])
            d1 = np.array([sg * np.sin(a_), -np.cos(a_) * np.sin(f_), -np.cos(a_) * np.cos(f_)])
            fw = np.array([0.0, -1.0, 0.0]) - np.dot(d1, [0.0, -1.0, 0.0]) * d1
            fw /= np.linalg.norm(fw) + 1e-9
            d2 = np.cos(e_) * d1 + np.sin(e_) * fw
            el = sh + R @ d1 * lengths[0]
            wr = el + R @ d2 * lengths[1]
            ha = wr + R @ d2 * lengths[2]
            pts = np.array([sh, el, wr, ha])
            samples = np.concatenate([pts[i] + ts[:, None] * (pts[i + 1] - pts[i]) for i in range(3)])
            out = np.maximum(0.0, 1.0 - _sample(dist, samples))
            d = np.minimum(d_rest, _seg_dist(centres, pts[:-1], pts[1:]).min(1))
            cov = float((radii * np.maximum(0.0, d - radii - margin) ** 2).sum() / norm) * 10.0
            cost = cov + 0.5 * float((out ** 2).sum())
            if best is None or cost < best[0]:
                best = (cost, pts)
        x[_ARM[side]] = best[1]
        arm = _ARM[side]
        d_rest = np.minimum(d_rest, _seg_dist(centres, x[arm[:-1]], x[arm[1:]]).min(1))
    return x


def _coverage(x, centres, radii, vs, margin_m: float = 0.03) -> float:
    """How much of the hull the skeleton leaves unexplained: sum over medial spheres of
    r * max(0, d - r - margin)^2, d the distance from the sphere's centre to the nearest bone, normalised by
    sum r * (0.1 m)^2 (so an unexplained limb costs a few units). x: (21, 3) voxel xyz."""
    a = x[[p for p, _ in _BONES]]
    b = x[[c for _, c in _BONES]]
    ab = b - a
    t = np.clip(np.einsum("mbk,bk->mb", centres[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-9), 0, 1)
    d = np.linalg.norm(centres[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)
    excess = np.maximum(0.0, d - radii - margin_m / vs)
    return float((radii * excess ** 2).sum() / (radii.sum() * (0.1 / vs) ** 2)) * 10.0


# ------------------------------------------------------------------------------------------------------
# public API
# ------------------------------------------------------------------------------------------------------
def _mirror_points(x: np.ndarray) -> np.ndarray:
    """Swap left and right labels of (21, 3) points (positions stay: the mirror *assignment*)."""
    out = x.copy()
    for i, n in enumerate(NAMES):
        if n.startswith("left_"):
            j = _IDX["right_" + n[5:]]
            out[i], out[j] = x[j], x[i]
    return out


def _unbias(x: np.ndarray, vs: float, bias: dict | None) -> np.ndarray:
    """Subtract the template's ``hull_bias`` (body frame of the labelled skeleton) from x (21, 3)."""
    x = x.copy()
    if not bias:
        return x
    u = x[_IDX["thorax"]] - x[_IDX["pelvis"]]
    u /= np.linalg.norm(u) + 1e-9
    lat = x[_IDX["left_hip"]] - x[_IDX["right_hip"]]
    lat -= np.dot(lat, u) * u
    lat /= np.linalg.norm(lat) + 1e-9
    fwd = np.cross(lat, u)
    for name, (b_lat, b_fwd, b_up) in bias.items():
        for n, sg in ((name, 1.0), (name.replace("left_", "right_"), -1.0)) if name.startswith("left_") else ((name, 1.0),):
            x[_IDX[n]] -= (sg * b_lat * lat + b_fwd * fwd + b_up * u) / vs
    return x


def _orient(x: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, float]:
    """Pair arms with legs on the same side and label left by the toes' direction.

    Returns the points with left/right fixed so that (left_shoulder - right_shoulder) and
    (left_hip - right_hip) agree and point along up x forward, forward from ankle to toe; and the
    confidence (cosine) of that forward direction.
    """
    x = x.copy()
    P = lambda n: x[_IDX[n]]  # noqa: E731
    sh = P("left_shoulder") - P("right_shoulder")
    hp = P("left_hip") - P("right_hip")
    if np.dot(sh, hp) < 0:  # arms labelled against the legs: swap the arms only
        for n in ("shoulder", "elbow", "wrist", "hand"):
            i, j = _IDX["left_" + n], _IDX["right_" + n]
            x[[i, j]] = x[[j, i]]
        sh = -sh
    fwd = (P("left_toe") - P("left_ankle")) + (P("right_toe") - P("right_ankle"))
    fwd = fwd - np.dot(fwd, up) * up
    side = sh / (np.linalg.norm(sh) + 1e-9) + hp / (np.linalg.norm(hp) + 1e-9)
    left = np.cross(up, fwd)
    conf = float(np.dot(left, side) / (np.linalg.norm(left) * np.linalg.norm(side) + 1e-9))
    if conf < 0:
        x = _mirror_points(x)
        conf = -conf
    return x, conf


_MODEL_TEMPLATE = []


def model_template() -> Template:
    """The template of the packaged body model's mean body (cached), or the hard-coded default when the model
    file cannot be loaded."""
    if not _MODEL_TEMPLATE:
        try:
            from .model import BodyModel
            from .template import template_from_model

            _MODEL_TEMPLATE.append(template_from_model(BodyModel.load()))
        except (ImportError, WarpfitError):  # no usable model file: the default proportions
            _MODEL_TEMPLATE.append(default_template())
    return _MODEL_TEMPLATE[0]


def extract_skeleton(grid, up=(0.0, 0.0, 1.0), template: Template | None = None, *, score_fn=None,
                     max_candidates: int = 3, max_extremities: int = 9, n_embed: int = 6, floor: float | None = 0.0,
                     virtual_arms: bool = True,
                     device=None) -> SkeletonResult:
    """Embed the template skeleton into a voxel visual hull.

    grid: VoxelGrid with ``occupancy`` (nz, ny, nx) (nonzero = inside, indexed [z, y, x]), ``origin`` (3,)
        world metres of voxel [0, 0, 0]'s centre and ``voxel_size`` (m).
    up: (3,) world up direction. template: :class:`~warpfit.template.Template` (default: the packaged body
        model's mean body, :func:`model_template`).
    score_fn: optional ``score_fn(joints: dict name -> (3,) m) -> float`` (lower is better), called on every
        candidate (canonical joints); the lowest wins. Without it the embedding cost wins (a candidate and its
        mirror tie there; the one whose toes point forward is listed first).
    max_candidates: distinct labellings kept (each with its mirror, so up to 2 x this many candidates);
    n_embed: the best labellings (by graph distances) that are embedded, refined and ranked by how well their
    bones cover the hull; max_extremities: branch tips considered as head / hands / feet.
    virtual_arms: also offer the best labelling with both arms found by a search of arm configurations
    instead of hand tips (arms touching the torso; ``candidate_info[i]["arms"] == "searched_arms"``).
    floor: height (m, along ``up``) of the floor; voxels more than 2 voxels below it are dropped (silhouette
    cones reach below the floor where no camera looks from beneath); None keeps everything.
    Raises InputError when the hull is empty or has fewer than five extremities.
    """
    t0 = time.perf_counter()
    template = template or model_template()
    occ, origin, vs = _grid_arrays(grid)
    up = np.asarray(up, dtype=np.float64).reshape(3)
    up = up / np.linalg.norm(up)
    if not occ.any():
        raise InputError("argument 'grid' has an empty occupancy: no visual hull to extract a skeleton from")
    from scipy import ndimage

    if floor is not None:
        iz, iy, ix = np.indices(occ.shape, sparse=True)
        h = (origin[0] + ix * vs) * up[0] + (origin[1] + iy * vs) * up[1] + (origin[2] + iz * vs) * up[2]
        occ = occ & (h >= floor - 2 * vs)
        if not occ.any():
            raise InputError(f"argument 'grid' has no occupied voxel above the floor (height {floor} m)")
    # keep the largest blob (ghost fragments of a carve carry no skeleton), pad so borders count as outside
    lab, n = ndimage.label(occ)
    if n > 1:
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        occ = lab == int(np.argmax(sizes))
    occ = np.pad(occ, 1)
    origin = origin - vs  # voxel [0, 0, 0] of the padded grid
    dist = inside_distance(occ, device=device)
    t_dist = time.perf_counter()
    centres, radii = medial_spheres(dist)
    graph = sphere_graph(centres, radii, dist)
    from scipy.sparse.csgraph import connected_components

    graph, ncomp = _connect_components(graph, centres)
    t_graph = time.perf_counter()

    root = int(np.argmax(radii))
    exts = find_extremities(graph, root, min_branch=0.08 / vs, max_count=max_extremities, radii=radii)
    # the top of the hull is the head (or a raised hand) in every standing pose: make sure it is a candidate
    # even when a path of the graph runs through it (then its branch looks short)
    top = int(np.argmax(centres @ up + radii))
    if exts and min(np.linalg.norm(centres[[e for e, _ in exts]] - centres[top], axis=1)) > 0.1 / vs:
        exts.append((top, float(radii[top])))
    if len(exts) < 5:
        raise InputError(
            f"visual hull: found {len(exts)} extremities (head, hands, feet need 5); "
            "limbs may be merged with the torso or the hull is too coarse"
        )
    from scipy.sparse.csgraph import dijkstra

    ext_nodes = [e for e, _ in exts]
    D = dijkstra(graph, directed=False, indices=ext_nodes)[:, ext_nodes]
    zc = centres @ up
    heights = centres[ext_nodes] @ up - zc.min() + radii[ext_nodes]
    span = float(zc.max() - zc.min() + 1.0)
    labellings = _label_costs(D, heights, np.array([b for _, b in exts]), template, vs, span)
    t_label = time.perf_counter()

    embedded = []
    for cost, ls, lab_e in labellings[:n_embed]:
        lab_nodes = tuple(ext_nodes[k] for k in lab_e)
        emb = _embed(lab_nodes, graph, centres, template, math.exp(ls), vs)
        if emb is None:
            continue
        x0, _ = _orient(emb[0], up)
        x, s, fcost = _refine(x0, ls, template, dist, vs)
        x, conf = _orient(x, up)
        cov = _coverage(x, centres, radii, vs)
        embedded.append((cost + cov, cost, cov, fcost, s, x, conf, lab_nodes, "extremities"))
    embedded.sort(key=lambda e: e[0])
    embedded = embedded[:max_candidates]
    if virtual_arms:
        # arms touching the torso leave no hand tips: label head and feet only, search the arms
        heads = _label_costs_no_hands(D, heights, np.array([b for _, b in exts]), template, vs, span)
        for cost, ls, lab_e in heads[:1]:
            lab_nodes = tuple(None if k is None else ext_nodes[k] for k in lab_e)
            emb = _embed(lab_nodes, graph, centres, template, math.exp(ls), vs)
            if emb is None:
                continue
            x0, _ = _orient(emb[0], up)
            x, s, fcost = _refine(x0, ls, template, dist, vs, fixed_arms=True)
            xv = _virtual_arms(x, template, s, dist, centres, radii, vs)
            xv, s, fcost = _refine(xv, math.log(s), template, dist, vs)
            xv, conf = _orient(xv, up)
            cov = _coverage(xv, centres, radii, vs)
            # the same labelling cost as the extremity candidates, the hands snapped to graph nodes
            hands = [int(np.argmin(np.linalg.norm(centres - xv[_IDX[t]], axis=1))) for t in ("left_hand", "right_hand")]
            nodes = ext_nodes + hands
            D2 = dijkstra(graph, directed=False, indices=nodes)[:, nodes]
            h2 = np.r_[heights, centres[hands] @ up - zc.min() + radii[hands]]
            b2 = np.r_[np.array([b for _, b in exts]), 0.0, 0.0]
            # a hand snapped onto an extremity explains that branch
            for k, hn in enumerate(hands):
                if hn in ext_nodes:
                    b2[ext_nodes.index(hn)] = 0.0
            E = len(ext_nodes)
            fair = _label_costs(D2, h2, b2, template, vs, span, only=(lab_e[0], E, E + 1, lab_e[3], lab_e[4]))
            if fair:
                cost = fair[0][0]
            lab_nodes = (lab_nodes[0], None, None) + lab_nodes[3:]
            embedded.append((cost + cov, cost, cov, fcost, s, xv, conf, lab_nodes, "searched_arms"))
        embedded.sort(key=lambda e: e[0])
    cands, info = [], []
    for total, cost, cov, fcost, s, x, conf, lab_nodes, arms in embedded:
        world = origin + _unbias(x, vs, template.hull_bias) * vs
        base = len(cands)
        for k, pts in enumerate((world, _mirror_points(world))):
            cands.append({n: pts[i].copy() for i, n in enumerate(NAMES)})
            info.append({
                "embedding_cost": float(total),
                "label_cost": float(cost),
                "coverage_cost": float(cov),
                "refine_cost": float(fcost),
                "scale": float(s),
                "tips": {t: [float(v) for v in origin + centres[lab_nodes[i]] * vs]
                         for i, t in enumerate(_TIP_LABELS) if lab_nodes[i] is not None},
                "arms": arms,
                "mirror_of": base + 1 - k,
                "toe_forward": conf if k == 0 else -conf,
                "score": None,
            })
    if not cands:
        raise InputError("visual hull: no labelling of its extremities could be embedded")
    chosen, chosen_by = 0, "embedding"
    if score_fn is not None:
        for i, c in enumerate(cands):
            info[i]["score"] = float(score_fn({n: c[n] for n in CANONICAL}))
        chosen = int(np.argmin([c["score"] for c in info]))
        chosen_by = "score_fn"
    t_end = time.perf_counter()
    pts = cands[chosen]
    return SkeletonResult(
        joints={n: pts[n] for n in CANONICAL},
        points=pts,
        candidates=cands,
        candidate_info=info,
        chosen=chosen,
        chosen_by=chosen_by,
        diagnostics={
            "voxel_size": vs,
            "spheres": int(len(centres)),
            "graph_components": int(ncomp),
            "extremities": int(len(exts)),
            "branch_lengths_m": [round(b * vs, 4) for _, b in exts],
            "labellings_scored": len(labellings),
            "time_distance_s": t_dist - t0,
            "time_graph_s": t_graph - t_dist,
            "time_label_s": t_label - t_graph,
            "time_refine_s": t_end - t_label,
            "time_total_s": t_end - t0,
        },
    )


def skeleton_to_json(result: SkeletonResult) -> dict:
    """The hull_skeleton.json document: canonical names -> [x, y, z] metres plus ``"_meta"``."""
    doc = {n: [float(v) for v in result.joints[n]] for n in CANONICAL}
    doc["_meta"] = {
        "candidates_considered": len(result.candidates),
        "chosen": result.chosen,
        "chosen_by": result.chosen_by,
        "mirror_of_chosen": result.candidate_info[result.chosen]["mirror_of"],
        "scores": [ci["score"] for ci in result.candidate_info],
        "embedding_costs": [round(ci["embedding_cost"], 4) for ci in result.candidate_info],
        "tips": {t: [float(v) for v in result.points[t]] for t in TIPS},
        "diagnostics": result.diagnostics,
    }
    return doc


def write_hull_skeleton(path, result: SkeletonResult) -> None:
    """Write ``hull_skeleton.json`` atomically (``warpfit.outputs.write_json``)."""
    from .outputs import write_json

    write_json(path, skeleton_to_json(result))
