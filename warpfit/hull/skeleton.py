"""Hull -> skeleton: embed a template human skeleton into a voxel visual hull (after Baran & Popovic 2007).

Steps:

0. (with ``masks`` and ``cameras``) a coarse hull, e.g. a 4-camera carve whose automatic box spans the camera
   ring, is carved again inside the body's box (:func:`tight_hull`);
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
   follow their paths from the trunk node nearest the thorax (elbow and wrist placed from the hand back in
   template lengths; shoulders where the template has them in the body frame of spine and hip line), legs at
   the template's fractions of their paths. Embedded are the ``n_embed`` best labellings, the best one whose
   head is the top of the hull and the best one by distance ratios and up priors alone (ghost limbs of a
   4-camera hull make the unexplained-branch term unreliable);
6. continuous refinement (``scipy.optimize.minimize``, BFGS with analytic gradient): joints centred (distance
   field gradient), bones at the template's lengths under one scale, left and right limbs equal, bones
   inside, the shoulders' and hips' midpoints at the thorax and pelvis, the shoulders at the template's
   height along the spine, tips at their extremities. The best
   labellings are then ranked by the embedding cost plus *coverage*: medial spheres no bone passes near;
7. arms touching the torso are fused with it in a hull and leave no hand tips: candidates label head and feet
   only and search both arms over a grid of (abduction, flexion, elbow) angles from the template's shoulders
   for the configuration that stays inside and covers the hull best; and the best labelling is offered with
   each one of its arms searched instead (one arm raised, the other against the torso);
8. candidates: those labellings, each with its mirror (left <-> right: the hull cannot tell front from back),
   near-duplicates dropped.
   A caller's ``score_fn(joints) -> float`` (e.g. :func:`warpfit.fitting.ik.make_score_fn`: the model's silhouette
   cost after IK) picks among them; without it the ranking decides and, within a mirror pair, the toes
   (feet point forward). Finally the template's ``hull_bias`` (systematic offsets measured on synthetic
   hulls, e.g. knees and ankles sit low in a hull's medial axis) is subtracted.

Coordinates inside are voxel units in (x, y, z) order; results are world metres.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from ..errors import InputError, ShapeError, WarpfitError
from ..fileio import write_json
from ..ops import carve
from .arm_search import coverage, search_arms
from .embedding import (
    IDX,
    TIP_LABELS,
    embed,
    label_costs,
    label_costs_no_hands,
    mirror_points,
    orient,
    refine,
    unbias,
)
from .medial import (
    connect_components,
    find_extremities,
    inside_distance,
    medial_spheres,
    sphere_graph,
)
from .template import CANONICAL, NAMES, TIPS, Template, default_template

__all__ = ["SkeletonResult", "extract_skeleton", "model_template", "skeleton_to_json", "write_hull_skeleton",
           "inside_distance", "medial_spheres", "tight_hull"]


@dataclass
class SkeletonResult:
    """What :func:`extract_skeleton` found.

    joints: canonical name -> (3,) world metres, the chosen candidate (16 names of ``FORMATS.md``);
    points: all 21 template points (joints + tips) of the chosen candidate, name -> (3,) metres;
    candidates: list of dicts like ``points`` (every candidate considered; mirrors are adjacent:
        ``candidate_info[i]["mirror_of"]``);
    candidate_info: per candidate ``{"embedding_cost", "label_cost", "coverage_cost", "refine_cost", "scale",
        "tips", "arms" ("extremities" | "searched_arms" | "searched_left_arm" | "searched_right_arm": which arms
        come from the arm search instead of hand tips), "mirror_of", "toe_forward", "score"}``;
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


def _largest_blob(occ: np.ndarray) -> np.ndarray:
    """The largest 26-connected component of a bool volume (ghost fragments of a carve carry no skeleton)."""
    lab, n = ndimage.label(occ, structure=np.ones((3, 3, 3), bool))
    if n <= 1:
        return occ
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return lab == int(np.argmax(sizes))


def tight_hull(grid, masks, cameras, *, min_voxels: int = 96, resolution: int | None = None,
               min_views: int | None = None, tolerance: int = 0, margin: float = 0.06, device=None):
    """The visual hull carved again inside the box of ``grid``'s largest blob, when that blob is coarse.

    A carve's automatic box follows what half of the cameras see: with 4 cameras it spans the whole ring
    (~5 m), so a 128-voxel hull has 4-5 cm voxels and limbs 2 voxels thick, too coarse for a skeleton.
    grid: VoxelGrid (as :func:`extract_skeleton`); masks: (K, H, W) 0/1 and cameras: K Camera, those the
    grid was carved from. When the largest blob spans fewer than ``min_voxels`` voxels along its longest
    axis, returns ``warpfit.ops.carve(masks, cameras, bounds=blob box + margin m, resolution=resolution
    (default: the grid's longest dimension), tolerance, min_views (default K - 1 for K >= 3, else K))``;
    otherwise ``grid`` itself.
    """
    occ, origin, vs = _grid_arrays(grid)
    if not occ.any():
        return grid
    blob = _largest_blob(occ)
    zyx = np.argwhere(blob)
    lo_i, hi_i = zyx.min(0)[::-1], zyx.max(0)[::-1]  # x, y, z voxel indices
    if int((hi_i - lo_i).max()) + 1 >= int(min_voxels):
        return grid

    cameras = list(cameras)
    k = len(cameras)
    if min_views is None:
        min_views = k - 1 if k >= 3 else k
    if resolution is None:
        resolution = int(max(occ.shape))
    # voxel centres +- half a voxel are the blob's faces; the margin keeps a conservative carve's shell
    bounds = np.stack([origin + (lo_i - 0.5) * vs - margin, origin + (hi_i + 0.5) * vs + margin])
    return carve(masks, cameras, bounds=bounds, resolution=int(resolution), tolerance=int(tolerance),
                 min_views=int(min_views), device=device)


_MODEL_TEMPLATE = []
# the deepest slab under ``floor`` the floor cut removes: silhouette cones reach a few cm below a floor, while a
# hull reaching far lower means the world's zero height is not the floor (a calibration in a camera's frame)
FLOOR_SLAB_MAX = 0.25


def model_template() -> Template:
    """The template of the packaged body model's mean body (cached), or the hard-coded default when the model
    file cannot be loaded."""
    if not _MODEL_TEMPLATE:
        try:
            from ..body.model import BodyModel
            from .template import template_from_model

            _MODEL_TEMPLATE.append(template_from_model(BodyModel.load()))
        except (ImportError, WarpfitError):  # no usable model file: the default proportions
            _MODEL_TEMPLATE.append(default_template())
    return _MODEL_TEMPLATE[0]


def arm_grid_for(cameras) -> str:
    """The arm search's grid for a hull carved from ``cameras`` (None: unknown): "coarse" below 6 cameras (a
    fat hull), else "fine"."""
    return "coarse" if cameras is not None and len(list(cameras)) < 6 else "fine"


def extract_skeleton(grid, up=(0.0, 0.0, 1.0), template: Template | None = None, *, score_fn=None,
                     max_candidates: int = 3, max_extremities: int = 9, n_embed: int = 6, floor: float | None = 0.0,
                     virtual_arms: bool = True, floor_clearance: float = 0.02,
                     masks=None, cameras=None, min_views: int | None = None, tolerance: int = 0,
                     dedupe_m: float = 0.02, arm_grid: str | None = None, device=None, defer: bool = False):
    """Embed the template skeleton into a voxel visual hull.

    grid: VoxelGrid with ``occupancy`` (nz, ny, nx) (nonzero = inside, indexed [z, y, x]), ``origin`` (3,)
        world metres of voxel [0, 0, 0]'s centre and ``voxel_size`` (m).
    up: (3,) world up direction. template: :class:`~warpfit.hull.template.Template` (default: the packaged body
        model's mean body, :func:`model_template`).
    score_fn: optional ``score_fn(joints: dict name -> (3,) m) -> float`` (lower is better), called on every
        candidate (canonical joints); the lowest wins. Without it the embedding cost wins (a candidate and its
        mirror tie there; the one whose toes point forward is listed first).
    max_candidates: distinct labellings kept (each with its mirror, so up to 2 x this many candidates);
    n_embed: the best labellings (by graph distances) that are embedded, refined and ranked by how well their
    bones cover the hull; max_extremities: branch tips considered as head / hands / feet.
    virtual_arms: also offer the best labelling with both arms found by a search of arm configurations
    instead of hand tips (arms touching the torso; ``candidate_info[i]["arms"] == "searched_arms"``).
    floor: height (m, along ``up``) of the floor; voxels below ``floor + floor_clearance`` are dropped
    (silhouette cones reach below the floor where no camera looks from beneath, and a shadow segmented with
    the person is a flat plate on the floor), unless the hull reaches more than ``FLOOR_SLAB_MAX`` below that
    cut (the world's zero height is not the floor, :mod:`warpfit.capture.up`); None keeps everything.
    masks, cameras: optional (K, H, W) 0/1 masks and K cameras the grid was carved from; with both, a coarse
    hull (a 4-camera carve's box spans the ring) is first carved again around the body (:func:`tight_hull`,
    with ``min_views`` (default K - 1) and ``tolerance``); ``diagnostics["recarved"]`` says whether it was.
    dedupe_m: a candidate whose canonical joints lie within this mean distance (m) of an earlier one's is
    dropped (with its mirror). arm_grid: "fine" | "coarse" grid of the arm search (``warpfit.hull.embedding``);
    None: "coarse" when ``cameras`` are given and fewer than 6 (a fat hull), else "fine".
    defer: the hull's inside distance (the only device work) is computed now and a function of no arguments is
    returned that does the rest (NumPy/SciPy only: it may run in a worker thread) and returns the result.
    Returns a :class:`SkeletonResult`. Raises InputError when the hull is empty or has fewer than five
    extremities (with ``defer``, those found after the distance transform when the function runs).
    """
    t0 = time.perf_counter()
    template = template or model_template()
    if arm_grid is None:
        arm_grid = arm_grid_for(cameras)
    if arm_grid not in ("fine", "coarse"):
        raise InputError(f"argument 'arm_grid' expects 'fine', 'coarse' or None but got {arm_grid!r}")
    recarved = False
    if masks is not None and cameras is not None:
        tight = tight_hull(grid, masks, cameras, min_views=min_views, tolerance=tolerance, device=device)
        recarved = tight is not grid
        grid = tight
    occ, origin, vs = _grid_arrays(grid)
    up = np.asarray(up, dtype=np.float64).reshape(3)
    up = up / np.linalg.norm(up)
    if not occ.any():
        raise InputError("argument 'grid' has an empty occupancy: no visual hull to extract a skeleton from")

    if floor is not None:
        iz, iy, ix = np.indices(occ.shape, sparse=True)
        h = (origin[0] + ix * vs) * up[0] + (origin[1] + iy * vs) * up[1] + (origin[2] + iz * vs) * up[2]
        below = float(np.broadcast_to(h, occ.shape)[occ].min())
        if floor + floor_clearance - below <= FLOOR_SLAB_MAX:  # else the zero height is not the floor: no cut
            occ = occ & (h >= floor + floor_clearance)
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
    rest = functools.partial(_embed_in_hull, dist, origin, vs, up, template, score_fn=score_fn,
                             max_candidates=max_candidates, max_extremities=max_extremities, n_embed=n_embed,
                             virtual_arms=virtual_arms, dedupe_m=dedupe_m, arm_grid=arm_grid, recarved=recarved,
                             time_distance_s=t_dist - t0)
    return rest if defer else rest()


def _embed_in_hull(dist, origin, vs, up, template: Template, *, score_fn, max_candidates, max_extremities, n_embed,
                   virtual_arms, dedupe_m, arm_grid, recarved, time_distance_s) -> SkeletonResult:
    """The host part of :func:`extract_skeleton` from the padded hull's inside distance ``dist`` on: medial
    spheres and their graph, labellings, embedding, refinement, arm search, candidates."""
    t_dist = time.perf_counter()
    t0 = t_dist - time_distance_s
    centres, radii = medial_spheres(dist)
    graph = sphere_graph(centres, radii, dist)
    graph, ncomp = connect_components(graph, centres)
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

    ext_nodes = [e for e, _ in exts]
    D = dijkstra(graph, directed=False, indices=ext_nodes)[:, ext_nodes]
    zc = centres @ up
    heights = centres[ext_nodes] @ up - zc.min() + radii[ext_nodes]
    span = float(zc.max() - zc.min() + 1.0)
    labellings = label_costs(D, heights, np.array([b for _, b in exts]), template, vs, span)
    t_label = time.perf_counter()

    # the extremity nearest the top of the hull: fused with raised or forward hands, a 4-camera head can sit
    # on a short branch that ghost bumps (a 'third leg' between the legs) outrank; its best labelling as the
    # head is always embedded too, and kept whatever its rank
    top_k = int(np.argmin(np.linalg.norm(centres[ext_nodes] - centres[top], axis=1)))
    to_embed = list(labellings[:n_embed])
    forced = next((lb for lb in labellings if lb[2][0] == top_k), None)
    if forced is not None and forced not in to_embed:
        to_embed.append(forced)
    # ... and the best labelling by bone ratios and up priors alone: the unexplained-branch term can rank a
    # right labelling far down when ghost limbs of a 4-camera hull are long (it is scored in full below)
    by_ratio = label_costs(D, heights, np.zeros(len(exts)), template, vs, span)
    ratio_lab = by_ratio[0][2] if by_ratio else None
    if ratio_lab is not None and all(lb[2] != ratio_lab for lb in to_embed):
        to_embed.append(next(lb for lb in labellings if lb[2] == ratio_lab))
    embedded = []
    for cost, ls, lab_e in to_embed:
        lab_nodes = tuple(ext_nodes[k] for k in lab_e)
        emb = embed(lab_nodes, graph, centres, template, math.exp(ls), vs)
        if emb is None:
            continue
        x0, _ = orient(emb[0], up)
        x, s, fcost = refine(x0, ls, template, dist, vs)
        x, conf = orient(x, up)
        cov = coverage(x, centres, radii, vs)
        embedded.append((cost + cov, cost, cov, fcost, s, x, conf, lab_nodes, "extremities"))
    embedded.sort(key=lambda e: e[0])
    top_node = ext_nodes[top_k]
    kept = embedded[:max_candidates]
    if not any(e[7][0] == top_node for e in kept):
        kept += [e for e in embedded[max_candidates:] if e[7][0] == top_node][:1]
    if ratio_lab is not None:
        ratio_nodes = tuple(ext_nodes[k] for k in ratio_lab)
        if not any(e[7] == ratio_nodes for e in kept):
            kept += [e for e in embedded if e[7] == ratio_nodes][:1]
    embedded = kept
    if virtual_arms and embedded:
        # one arm against the torso, the other free (one arm raised, a hand on the hip): the best labelling
        # keeps one arm from its hand tip and the other is searched (a hand tip of the fused arm, if any,
        # is usually a bump of the torso or the thigh)
        _total, cost, _cov, _fcost, s, x, _conf, lab_nodes, _arms = embedded[0]
        for side in ("left", "right"):
            xh = search_arms(x, template, s, dist, centres, radii, vs, sides=(side,), grid=arm_grid)
            xh, s_h, fcost_h = refine(xh, math.log(s), template, dist, vs, fixed_arms=(side,))
            xh, conf_h = orient(xh, up)
            cov = coverage(xh, centres, radii, vs)
            embedded.append((cost + cov, cost, cov, fcost_h, s_h, xh, conf_h, lab_nodes, f"searched_{side}_arm"))
    if virtual_arms:
        # arms touching the torso leave no hand tips: label head and feet only, search the arms
        heads = label_costs_no_hands(D, heights, np.array([b for _, b in exts]), template, vs, span)
        heads_top = [hd for hd in heads if hd[2][0] == top_k][:1]
        for cost, ls, lab_e in heads[:1] + [hd for hd in heads_top if hd not in heads[:1]]:
            lab_nodes = tuple(None if k is None else ext_nodes[k] for k in lab_e)
            emb = embed(lab_nodes, graph, centres, template, math.exp(ls), vs)
            if emb is None:
                continue
            x0, _ = orient(emb[0], up)
            x, s, fcost = refine(x0, ls, template, dist, vs, fixed_arms=True)
            xv = search_arms(x, template, s, dist, centres, radii, vs, grid=arm_grid)
            # arms fused with the torso: centring would pull them into it, so they keep the searched place
            xv, s, fcost = refine(xv, math.log(s), template, dist, vs, fixed_arms=True)
            xv, conf = orient(xv, up)
            cov = coverage(xv, centres, radii, vs)
            # the same labelling cost as the extremity candidates, the hands snapped to graph nodes
            hands = [int(np.argmin(np.linalg.norm(centres - xv[IDX[t]], axis=1))) for t in ("left_hand", "right_hand")]
            nodes = ext_nodes + hands
            D2 = dijkstra(graph, directed=False, indices=nodes)[:, nodes]
            h2 = np.r_[heights, centres[hands] @ up - zc.min() + radii[hands]]
            b2 = np.r_[np.array([b for _, b in exts]), 0.0, 0.0]
            # a hand snapped onto an extremity explains that branch
            for k, hn in enumerate(hands):
                if hn in ext_nodes:
                    b2[ext_nodes.index(hn)] = 0.0
            E = len(ext_nodes)
            fair = label_costs(D2, h2, b2, template, vs, span, only=(lab_e[0], E, E + 1, lab_e[3], lab_e[4]))
            if fair:
                cost = fair[0][0]
            lab_nodes = (lab_nodes[0], None, None) + lab_nodes[3:]
            embedded.append((cost + cov, cost, cov, fcost, s, xv, conf, lab_nodes, "searched_arms"))
        embedded.sort(key=lambda e: e[0])
    cands, info = [], []
    can_idx = [IDX[n] for n in CANONICAL]
    kept_worlds = []
    for total, cost, cov, fcost, s, x, conf, lab_nodes, arms in embedded:
        world = origin + unbias(x, vs, template.hull_bias) * vs
        # the labelling families often agree: a near-duplicate (canonical joints within dedupe_m on average)
        # adds nothing for the silhouette choice but its cost
        mirrored = mirror_points(world)
        if any(min(np.linalg.norm(world[can_idx] - w[can_idx], axis=1).mean(),
                   np.linalg.norm(mirrored[can_idx] - w[can_idx], axis=1).mean()) < dedupe_m for w in kept_worlds):
            continue
        kept_worlds.append(world)
        base = len(cands)
        for k, pts in enumerate((world, mirrored)):
            cands.append({n: pts[i].copy() for i, n in enumerate(NAMES)})
            info.append({
                "embedding_cost": float(total),
                "label_cost": float(cost),
                "coverage_cost": float(cov),
                "refine_cost": float(fcost),
                "scale": float(s),
                "tips": {t: [float(v) for v in origin + centres[lab_nodes[i]] * vs]
                         for i, t in enumerate(TIP_LABELS) if lab_nodes[i] is not None},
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
            "recarved": recarved,
            "arm_grid": arm_grid,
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
    """Write ``hull_skeleton.json`` atomically (``warpfit.fileio.write_json``)."""
    write_json(path, skeleton_to_json(result))
