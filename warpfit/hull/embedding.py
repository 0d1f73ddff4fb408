"""Template embedding in a medial-sphere graph (steps 5-8 of :mod:`warpfit.hull.skeleton`): labelling the
extremities, placing the joints along graph paths, the continuous refinement, and left/right orientation (the
arm search for arms fused with the torso and the coverage score: :mod:`warpfit.hull.arm_search`).

Coordinates are voxel units in (x, y, z) order; x arrays are (21, 3) points in the order of
:data:`warpfit.hull.template.NAMES`.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence

import numpy as np
from scipy.optimize import minimize
from scipy.sparse.csgraph import dijkstra

from .medial import graph_path, sample_field
from .template import CHAINS, NAMES, PARENT, TIPS, Template

IDX = {n: i for i, n in enumerate(NAMES)}
_LIMB_PAIRS = [("left_" + b, "right_" + b) for b in ("elbow", "wrist", "hand", "knee", "ankle", "toe")]


# ------------------------------------------------------------------------------------------------------
# discrete embedding
# ------------------------------------------------------------------------------------------------------
TIP_LABELS = ("head_top", "left_hand", "right_hand", "left_toe", "right_toe")


def label_costs(D: np.ndarray, heights: np.ndarray, branches: np.ndarray, template: Template, vs: float,
                 height_span: float, only=None):
    """Score every labelling of extremities as (head, hand, hand, foot, foot), hands and feet unordered.

    D: (E, E) graph distances between extremities, voxels; heights: (E,) along up, voxels; branches: (E,)
    branch lengths, voxels (a long branch left unlabelled is a limb left unexplained); only: score just this
    labelling. Returns a :class:`RankedLabellings`: (cost, log_scale, (h, a1, a2, f1, f2)) sorted by cost.
    """
    T = np.array([[template.tree_distance(a, b) if a != b else 0.0 for b in TIP_LABELS] for a in TIP_LABELS])
    iu = np.triu_indices(5, 1)
    logT = np.log(T[iu] / vs)
    E = len(D)
    stature = template.height / vs

    labs = np.array([only], dtype=np.int64) if only is not None else _labellings(E)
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
    # all of them, ranked (callers look further down the list), as tuples only where a caller looks
    return RankedLabellings(cost[order], ls[order], labs[order])


@functools.lru_cache(maxsize=32)
def _labellings(E: int) -> np.ndarray:
    """Every (head, hand, hand, foot, foot) of E extremities, hands and feet unordered: (L, 5) int64, read-only."""
    labs = []
    for h in range(E):
        rest = [k for k in range(E) if k != h]
        for a1, a2 in itertools.combinations(rest, 2):
            rest2 = [k for k in rest if k not in (a1, a2)]
            for f1, f2 in itertools.combinations(rest2, 2):
                labs.append((h, a1, a2, f1, f2))
    out = np.array(labs, dtype=np.int64).reshape(-1, 5)
    out.setflags(write=False)
    return out


class RankedLabellings(Sequence):
    """The result of :func:`label_costs`: a sequence of (cost, log_scale, (h, a1, a2, f1, f2)) sorted by cost,
    made from the arrays on demand (up to ~30 000 labellings; callers read the first few and scan for one or
    two more)."""
    _CHUNK = 256

    def __init__(self, cost: np.ndarray, log_scale: np.ndarray, labs: np.ndarray):
        self._cost, self._ls, self._labs = cost, log_scale, labs

    def __len__(self) -> int:
        return len(self._cost)

    def _items(self, lo: int, hi: int) -> list:
        return [(c, s, tuple(lab)) for c, s, lab in zip(self._cost[lo:hi].tolist(), self._ls[lo:hi].tolist(),
                                                       self._labs[lo:hi].tolist())]

    def __getitem__(self, i):
        if isinstance(i, slice):
            lo, hi, step = i.indices(len(self))
            return self._items(lo, hi)[::step] if step > 0 else [self[j] for j in range(lo, hi, step)]
        j = range(len(self))[i]  # negative indices, IndexError
        return self._items(j, j + 1)[0]

    def __iter__(self):
        for lo in range(0, len(self), self._CHUNK):
            yield from self._items(lo, lo + self._CHUNK)


def label_costs_no_hands(D: np.ndarray, heights: np.ndarray, branches: np.ndarray, template: Template,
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


def embed(lab, graph, centres, template: Template, scale: float, vs: float):
    """Initial positions (21, 3) voxel xyz of all template points for one labelling (head, hand, hand,
    foot, foot) of graph nodes, or None. A hand of None leaves that arm at the thorax (for
    :func:`search_arms`)."""
    h, a1, a2, f1, f2 = lab
    d, pred = dijkstra(graph, directed=False, indices=[h, f2], return_predecessors=True)
    if not np.all(np.isfinite(d[:, [k for k in lab if k is not None]])):
        return None
    # pelvis junction: on the foot-foot path, the node closest to the head
    legpath = graph_path(pred[1], f1)
    pj = legpath[int(np.argmin(d[0][legpath]))]
    dp, predp = dijkstra(graph, directed=False, indices=pj, return_predecessors=True)
    # trunk: pelvis junction -> head tip, joints at the template's fractions (robust to the scale estimate)
    trunk = graph_path(predp, h)
    poly = centres[trunk] if len(trunk) > 1 else centres[[trunk[0], trunk[0]]]
    pos = dict(zip(CHAINS["trunk"], _at_fractions(poly, template.chain_lengths("trunk"))))
    # arms hang from the trunk node nearest the thorax
    tj = trunk[int(np.argmin(np.linalg.norm(centres[trunk] - pos["thorax"], axis=1)))]
    _dt, predt = dijkstra(graph, directed=False, indices=tj, return_predecessors=True)
    paths = {"trunk": trunk}
    for chain, start_pred, tip in (("left_leg", predp, f1), ("right_leg", predp, f2),
                                   ("left_arm", predt, a1), ("right_arm", predt, a2)):
        if tip is None:
            for name in CHAINS[chain][1:]:
                pos[name] = pos["thorax"].copy()
            continue
        nodes = graph_path(start_pred, tip)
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
    # shoulders: the template's, in the body frame (the arm paths meet the trunk at the armpits, and a raised
    # or a hanging arm would drag a shoulder placed along its path up to the neck or down the side)
    if a1 is not None and a2 is not None:
        x = np.array([pos[n] for n in NAMES])
        R = _body_frame(x)
        side = R[:, 0]
        if np.dot(pos["left_elbow"] - pos["thorax"], side) < np.dot(pos["right_elbow"] - pos["thorax"], side):
            for n in ("elbow", "wrist", "hand"):  # arm a1 is the one on the legs' right: swap the arm labels
                pos["left_" + n], pos["right_" + n] = pos["right_" + n], pos["left_" + n]
        for s_ in ("left", "right"):
            off = template.point(f"{s_}_shoulder") - template.point("thorax")
            pos[f"{s_}_shoulder"] = pos["thorax"] + R @ off * scale / vs
    return np.array([pos[n] for n in NAMES]), paths


# ------------------------------------------------------------------------------------------------------
# continuous refinement
# ------------------------------------------------------------------------------------------------------
_BONES = [(NAMES.index(PARENT[n]), i) for i, n in enumerate(NAMES) if PARENT[n] is not None]
# shoulders sit at the torso's edge, off any medial axis: no centredness for them
_CENTRED = np.array([n not in TIPS and not n.endswith("shoulder") for n in NAMES])
_MIDPOINTS = [(IDX["left_shoulder"], IDX["right_shoulder"], IDX["thorax"]),
              (IDX["left_hip"], IDX["right_hip"], IDX["pelvis"])]


def _fixed_sides(fixed_arms) -> tuple:
    """``fixed_arms`` of :func:`refine` / :func:`search_arms` -> the sides it names: True = both, False /
    None = none, or a tuple of ``"left"`` / ``"right"``."""
    if fixed_arms is True:
        return ("left", "right")
    if not fixed_arms:
        return ()
    return tuple(fixed_arms)


def refine(x0, log_scale, template: Template, dist, vs, iters=60, fixed_arms=False):
    """Continuous refinement of all 21 points (voxel xyz) and one scale; returns (x (21, 3), scale, cost).
    With ``fixed_arms`` (True = both, or a tuple of sides) those arms (shoulder to hand) keep their place and
    take no part in the terms.

    E = sum_bones ((|b| - s L_b) / sigma_b)^2                 template ratios under one scale s
      + sum_pairs ((|b_l| - |b_r|) / sigma)^2                 left/right symmetry
      - w_c sum_joints dist(x_j)                              centredness (gradient of the distance field)
      + w_in sum_bone samples max(0, 1.5 - dist)^2            bones inside
      + w_tip sum_tips |x - x0|^2 / r^2                        tips stay at the extremities found
      + sum_shoulders (((x_s - x_thorax) . u - c_s) / sigma)^2  shoulders at the template's height on the spine
                                                              (u along pelvis -> thorax): an elbow placed
                                                              wrong must not drag its shoulder round the thorax
    """
    fun, v0 = refine_objective(x0, log_scale, template, dist, vs, fixed_arms)
    res = minimize(fun, v0, jac=True, method="BFGS", options={"maxiter": iters, "gtol": 1e-3})
    return res.x[:-1].reshape(-1, 3), float(res.x[-1]), float(res.fun)


def refine_objective(x0, log_scale, template: Template, dist, vs, fixed_arms=False):
    """The energy of :func:`refine` and its start: returns (fun, v0), fun(v (64,)) -> (E, dE/dv (64,)) with
    v = the 21 points (voxel xyz, flattened) and the scale; v0 = (x0, exp(log_scale))."""
    arm = {i for side in _fixed_sides(fixed_arms) for i in _ARM[side]}
    bones = [b for b in _BONES if b[1] not in arm]
    L = np.array([template.bone_length(NAMES[c]) for _, c in bones]) / vs
    pa = np.array([p for p, _ in bones])
    ch = np.array([c for _, c in bones])
    sig_b = 0.08 * L + 0.02 / vs
    pair_idx = np.array([[bones.index(next(b for b in bones if NAMES[b[1]] == l)),
                          bones.index(next(b for b in bones if NAMES[b[1]] == r))]
                         for l, r in _LIMB_PAIRS if IDX[l] not in arm and IDX[r] not in arm])
    tips = np.array([IDX[t] for t in TIPS if IDX[t] not in arm])
    centred = _CENTRED & ~np.isin(np.arange(len(NAMES)), list(arm))
    midpoints = [m for m in _MIDPOINTS if not (m[0] in arm and m[1] in arm)]
    frozen = np.isin(np.arange(len(NAMES)), list(arm))
    # shoulders' offset along the spine axis, as in the template (m -> voxels)
    u_t = template.point("thorax") - template.point("pelvis")
    u_t = u_t / np.linalg.norm(u_t)
    shoulders = [(IDX[f"{sd}_shoulder"],
                  float((template.point(f"{sd}_shoulder") - template.point("thorax")) @ u_t) / vs)
                 for sd in ("left", "right") if IDX[f"{sd}_shoulder"] not in arm]
    sh_sigma = 0.03 / vs
    i_th, i_pe = IDX["thorax"], IDX["pelvis"]
    ts = np.linspace(0.15, 0.85, 4)
    s0 = math.exp(log_scale)
    w_c, w_in, w_tip = 0.5, 2.0, 1.0
    tip_sigma = 0.03 / vs
    mid_sigma = 0.04 / vs
    # bone -> point incidence (n_points, n_bones): gradients scattered onto the bones' ends by one product each
    # (np.add.at on a few dozen rows is dominated by its per-call cost)
    to_child = np.zeros((len(NAMES), len(pa)))
    to_child[ch, np.arange(len(pa))] = 1.0
    to_parent = np.zeros_like(to_child)
    to_parent[pa, np.arange(len(pa))] = 1.0
    to_bone = to_child - to_parent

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
        gx += to_bone @ gb
        # centredness
        # one trilinear gather: the centred joints, then 4 samples along every bone
        nc = int(centred.sum())
        pts = np.concatenate([x[centred]] + [x[pa] + t * b for t in ts])
        dv_all, gd_all = sample_field(dist, pts, grad=True)
        e -= w_c * float(dv_all[:nc].sum())
        gx[centred] -= w_c * gd_all[:nc]
        nb = len(pa)
        short = np.maximum(0.0, 1.5 - dv_all[nc:]).reshape(len(ts), nb)
        e += w_in * float((short ** 2).sum())
        gp = gd_all[nc:].reshape(len(ts), nb, 3) * (-2 * w_in * short)[..., None]
        gx += to_parent @ np.einsum("k,kbi->bi", 1 - ts, gp) + to_child @ np.einsum("k,kbi->bi", ts, gp)
        # the shoulders' (hips') midpoint near the thorax (pelvis)
        for il, ir, ic in midpoints:
            rm = (0.5 * (x[il] + x[ir]) - x[ic]) / mid_sigma
            e += float((rm ** 2).sum())
            gm = 2 * rm / mid_sigma
            gx[il] += 0.5 * gm
            gx[ir] += 0.5 * gm
            gx[ic] -= gm
        # shoulders at their height along the spine
        if shoulders:
            v = x[i_th] - x[i_pe]
            nv = np.linalg.norm(v) + 1e-9
            u = v / nv
            P = (np.eye(3) - np.outer(u, u)) / nv  # d u / d v
            for i_s, c_s in shoulders:
                a = x[i_s] - x[i_th]
                r = (float(a @ u) - s * c_s) / sh_sigma
                e += r * r
                g = 2 * r / sh_sigma
                gu = P @ a  # d (a . u) / d v
                gx[i_s] += g * u
                gx[i_th] += g * (gu - u)
                gx[i_pe] -= g * gu
                gs -= g * c_s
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

    return fun, np.r_[np.asarray(x0, dtype=np.float64).ravel(), s0]


_ARM = {side: [IDX[f"{side}_{n}"] for n in ("shoulder", "elbow", "wrist", "hand")] for side in ("left", "right")}


def _body_frame(x: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking the template frame (left, back, up) to the body frame of points x (21, 3):
    up along pelvis -> thorax, left along the hip line."""
    u = x[IDX["thorax"]] - x[IDX["pelvis"]]
    u = u / (np.linalg.norm(u) + 1e-9)
    lat = x[IDX["left_hip"]] - x[IDX["right_hip"]]
    lat = lat - np.dot(lat, u) * u
    lat = lat / (np.linalg.norm(lat) + 1e-9)
    fwd = np.cross(lat, u)
    return np.stack([lat, -fwd, u], axis=1)


def mirror_points(x: np.ndarray) -> np.ndarray:
    """Swap left and right labels of (21, 3) points (positions stay: the mirror *assignment*)."""
    out = x.copy()
    for i, n in enumerate(NAMES):
        if n.startswith("left_"):
            j = IDX["right_" + n[5:]]
            out[i], out[j] = x[j], x[i]
    return out


def unbias(x: np.ndarray, vs: float, bias: dict | None) -> np.ndarray:
    """Subtract the template's ``hull_bias`` (body frame of the labelled skeleton) from x (21, 3)."""
    x = x.copy()
    if not bias:
        return x
    u = x[IDX["thorax"]] - x[IDX["pelvis"]]
    u /= np.linalg.norm(u) + 1e-9
    lat = x[IDX["left_hip"]] - x[IDX["right_hip"]]
    lat -= np.dot(lat, u) * u
    lat /= np.linalg.norm(lat) + 1e-9
    fwd = np.cross(lat, u)
    for name, (b_lat, b_fwd, b_up) in bias.items():
        for n, sg in ((name, 1.0), (name.replace("left_", "right_"), -1.0)) if name.startswith("left_") else ((name, 1.0),):
            x[IDX[n]] -= (sg * b_lat * lat + b_fwd * fwd + b_up * u) / vs
    return x


def orient(x: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, float]:
    """Pair arms with legs on the same side and label left by the toes' direction.

    Returns the points with left/right fixed so that (left_shoulder - right_shoulder) and
    (left_hip - right_hip) agree and point along up x forward, forward from ankle to toe; and the
    confidence (cosine) of that forward direction.
    """
    x = x.copy()
    P = lambda n: x[IDX[n]]  # noqa: E731
    sh = P("left_shoulder") - P("right_shoulder")
    hp = P("left_hip") - P("right_hip")
    if np.dot(sh, hp) < 0:  # arms labelled against the legs: swap the arms only
        for n in ("shoulder", "elbow", "wrist", "hand"):
            i, j = IDX["left_" + n], IDX["right_" + n]
            x[[i, j]] = x[[j, i]]
        sh = -sh
    fwd = (P("left_toe") - P("left_ankle")) + (P("right_toe") - P("right_ankle"))
    fwd = fwd - np.dot(fwd, up) * up
    side = sh / (np.linalg.norm(sh) + 1e-9) + hp / (np.linalg.norm(hp) + 1e-9)
    left = np.cross(up, fwd)
    conf = float(np.dot(left, side) / (np.linalg.norm(left) * np.linalg.norm(side) + 1e-9))
    if conf < 0:
        x = mirror_points(x)
        conf = -conf
    return x, conf


