"""The stages of one frame, as :func:`warpfit.fit` calls them (each wraps the module that does the work).

``clean_masks`` (segmentation clean-up) -> ``stage_hull`` (warpfit.ops.carve + warpfit.hull.carve) ->
``stage_skeleton`` (warpfit.hull.skeleton) -> ``stage_ik`` (warpfit.fitting.ik: every skeleton candidate, chosen by the
silhouette cost) -> ``stage_optimize`` (warpfit.fitting.optimize.fit_frame: shape, then pose + shape; or pose only
when tracking) -> ``evaluate_against`` (ground truth, when the capture has it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def jsonable_joints(joints: dict) -> dict:
    """name -> (3,) array -> name -> [x, y, z] floats (JSON)."""
    return {k: [float(x) for x in np.asarray(v, np.float64).reshape(3)] for k, v in joints.items()}


def _foreground_box(mask: np.ndarray):
    """(rows, cols) slices of the bounding box of a (H, W) bool mask's set pixels; None when it has none."""
    rows = np.flatnonzero(mask.any(axis=1))
    if not len(rows):
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def clean_masks(masks, *, max_hole: float = 0.005, min_blob: float = 0.05) -> np.ndarray:
    """Segmentation clean-up before carving: holes and specks are what background subtraction adds.

    masks: (K, H, W) 0/1 -> (K, H, W) uint8. Per view: background regions enclosed by the person smaller than
    ``max_hole`` x the person's area are filled (a hole carves a tunnel through the hull; real gaps such as
    between an arm and the torso are far larger); foreground pieces smaller than ``min_blob`` x the largest
    piece are removed (a false-positive blob away from the person). 8-connected foreground.
    """
    import cv2

    m = np.asarray(masks) != 0
    out = np.zeros(m.shape, np.uint8)
    for k in range(m.shape[0]):
        # the person's bounding box holds every piece and every hole: the background outside it is one region
        # with the image border, and a background pixel on the box's edge is 4-adjacent to it
        box = _foreground_box(m[k])
        if box is None:
            continue
        fg = np.ascontiguousarray(m[k][box]).view(np.uint8)
        area = int(fg.sum())
        n, lab, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
        if n > 2:  # label 0 is the background
            sizes = stats[1:, cv2.CC_STAT_AREA]
            keep = np.zeros(n, np.uint8)
            keep[1:] = sizes >= min_blob * sizes.max()
            fg = keep[lab]
        nb, bg, bstats, _ = cv2.connectedComponentsWithStats(1 - fg, connectivity=4)
        if nb > 1:  # label 0: the person; a hole is a background region not touching the box's edge
            small = bstats[:, cv2.CC_STAT_AREA] <= max_hole * area
            small[0] = False
            small[np.concatenate([bg[0], bg[-1], bg[:, 0], bg[:, -1]])] = False
            fg = fg | small[bg].astype(np.uint8)
        out[k][box] = fg
    return out


def drop_unsupported_pieces(masks, cameras, hull_vertices, hull_faces, device=None, *, min_support: float = 0.5,
                            grow_px: int = 2) -> np.ndarray:
    """Drop the foreground pieces that the visual hull does not explain: a false positive in one view (a blob
    larger than clean_masks' ``min_blob``, a passer-by) carves no volume with the others, so it is not in the
    hull's silhouette there, while every piece of the person is.

    masks: (K, H, W) 0/1 as carved; hull_vertices (N, 3) metres, hull_faces (M, 3): the hull's mesh. A view
    with several 8-connected pieces keeps those with at least ``min_support`` of their pixels inside the hull's
    silhouette grown by ``grow_px`` pixels (the mesh's surface lies up to a voxel inside the carved volume); a
    view where no piece qualifies is left as it is. Returns (K, H, W) uint8 (``masks`` itself when nothing
    changes).
    """
    import cv2
    from scipy import ndimage

    m = np.asarray(masks) != 0
    labelled = []  # per view: (labels of the person's bounding box, pieces, box), as in clean_masks
    for k in range(m.shape[0]):
        box = _foreground_box(m[k])
        if box is None:
            labelled.append((None, 0, None))
            continue
        n, lab = cv2.connectedComponents(np.ascontiguousarray(m[k][box]).view(np.uint8), connectivity=8)
        labelled.append((lab, n - 1, box))  # label 0: the background
    if hull_faces is None or not len(hull_faces) or all(n < 2 for _, n, _ in labelled):
        return masks
    from ..ops import rasterize_masks

    hull = rasterize_masks(np.asarray(hull_vertices, np.float32), np.asarray(hull_faces, np.int32), cameras,
                           device=device)[:, : m.shape[1], : m.shape[2]] != 0
    out, changed = np.asarray(masks, np.uint8).copy(), False
    for k, (lab, n, box) in enumerate(labelled):
        if n < 2:
            continue
        grown = ndimage.binary_dilation(hull[k], structure=np.ones((3, 3), bool), iterations=int(grow_px))[box]
        sizes = np.bincount(lab.ravel(), minlength=n + 1)
        inside = np.bincount(lab.ravel(), weights=grown.ravel(), minlength=n + 1)
        keep = inside[1:] >= min_support * sizes[1:]
        if keep.any() and not keep.all():
            piece = np.zeros(n + 1, np.uint8)
            piece[1:] = keep
            out[k] = 0
            out[k][box] = piece[lab]
            changed = True
    return out if changed else masks


def stage_hull(masks, cameras, opts, device):
    """Visual hull of one frame: (VoxelGrid, vertices (N, 3) float64 metres, faces (M, 3) int64).

    A voxel must be seen by K - 1 cameras (K for K < 3) unless ``opts["hull_min_views"]`` says otherwise: a
    ghost volume close to one camera, outside the others' fields of view, would otherwise survive.
    """
    from ..ops import carve

    min_views = hull_min_views(opts, len(cameras))
    grid = carve(masks, cameras, resolution=int(opts["hull_resolution"]), tolerance=int(opts["hull_tolerance"]),
                 min_views=int(min_views), device=device)
    try:
        import trimesh  # noqa: F401  (the GPU machine has none: then the raw marching-cubes mesh)

        from ..hull.carve import hull_mesh

        mesh = hull_mesh(grid, device=device)
        v, f = mesh.vertices, mesh.faces
    except ImportError:
        from ..hull.carve import marching_cubes_grid

        v, f = marching_cubes_grid(grid, device=device)
    return grid, np.asarray(v, np.float64), np.asarray(f, np.int64)


def hull_min_views(opts, k: int) -> int:
    """Cameras that must see a hull voxel: ``opts["hull_min_views"]``, else K - 1 (K for K < 3)."""
    return int(opts["hull_min_views"]) if opts["hull_min_views"] is not None else (k - 1 if k >= 3 else k)


def stage_skeleton(grid, up, device, masks=None, cameras=None, opts=None, arm_grid=None):
    """Template skeleton embedded in the hull (:class:`warpfit.hull.skeleton.SkeletonResult`); up: (3,) or None.

    With the frame's (cleaned) masks, cameras and options, a hull whose voxels are too coarse for the limbs (the
    automatic box of a 4-camera ring spans the ring) is carved again around the body first, with the hull's
    own min_views and tolerance (:func:`warpfit.hull.skeleton.tight_hull`). arm_grid: as extract_skeleton's."""
    from ..hull.skeleton import extract_skeleton

    up = (0.0, 0.0, 1.0) if up is None else up
    if masks is None or cameras is None or opts is None:
        return extract_skeleton(grid, up=up, device=device, arm_grid=arm_grid)
    return extract_skeleton(grid, up=up, device=device, masks=masks, cameras=cameras,
                            min_views=hull_min_views(opts, len(cameras)), tolerance=int(opts["hull_tolerance"]))


def stage_skeletons(grid, up, device, masks, cameras, opts, first: bool = True, tracked_skeleton=None) -> list:
    """The skeletons a frame starts from, per ``opts["skeleton_recarve"]``: False, [the hull's]; True, [the
    re-carved tight hull's] (:func:`stage_skeleton` with masks); "both", on a first frame whose hull is coarse
    enough to be carved again (:func:`warpfit.hull.skeleton.tight_hull`), [the hull's, the tight hull's], else [the
    hull's] (a tracked frame, ``first=False``, only uses the hull's). A skeleton that fails is left out when the
    other one is found; when every one fails, the hull's error is raised. tracked_skeleton: what this call
    gave with ``first=False`` on the same frame (a tracked frame fitted again from scratch), not extracted again.
    """
    mode = opts["skeleton_recarve"]
    if tracked_skeleton is not None and (mode != "both" or not first):
        return [tracked_skeleton]
    if mode is True:
        return [stage_skeleton(grid, up, device, masks=masks, cameras=cameras, opts=opts)]
    if mode != "both" or not first:
        return [stage_skeleton(grid, up, device)]
    from ..errors import WarpfitError
    from ..hull.skeleton import arm_grid_for, tight_hull

    tight = tight_hull(grid, masks, cameras, min_views=hull_min_views(opts, len(cameras)),
                       tolerance=int(opts["hull_tolerance"]), device=device)
    # the tight hull is extracted as it is (not handed the masks, which would re-run tight_hull on it), with
    # the arm search a re-carved extraction picks
    runs = [(grid, None)] + ([] if tight is grid else [(tight, arm_grid_for(cameras))])
    out, error = [], None
    for g, arms in runs:
        try:
            if arms is None and tracked_skeleton is not None:
                sk = tracked_skeleton
            else:
                sk = stage_skeleton(g, up, device, **({} if arms is None else {"arm_grid": arms}))
        except WarpfitError as exc:
            error = error or exc
            continue
        if arms is not None and isinstance(getattr(sk, "diagnostics", None), dict):
            sk.diagnostics["recarved"] = True  # carved again here, before extract_skeleton saw it
        out.append(sk)
    if not out:
        raise error
    return out


def skeleton_doc(skel) -> dict:
    """hull_skeleton.json content: canonical joints (+ "_meta" when the skeleton module provides it)."""
    try:
        from ..hull.skeleton import skeleton_to_json

        return skeleton_to_json(skel)
    except (ImportError, AttributeError, KeyError, TypeError):
        return jsonable_joints(skeleton_joints(skel))


def skeleton_joints(skel) -> dict:
    """name -> (3,) from what extract_skeleton returns (SkeletonResult.joints or a dict)."""
    joints = getattr(skel, "joints", skel)
    return {k: np.asarray(v, np.float64).reshape(3) for k, v in dict(joints).items() if not k.startswith("_")}


def stage_ik(model, skel, masks, cameras, device, shape=None, fit_shape: bool = True):
    """Pose initialisation from the hull skeleton: IK of every candidate joint set the skeleton offers (its
    labellings and their left/right mirrors), the one whose body explains the silhouettes best (exact Eq. 5,
    :func:`warpfit.fitting.ik.choose_assignment`; fit_shape=False keeps ``shape`` as given). Returns ((shape, pose,
    translation), info dict)."""
    from ..fitting.ik import choose_assignment

    candidates = list(getattr(skel, "candidates", None) or [skeleton_joints(skel)])
    index, results, scores = choose_assignment(model, candidates, cameras, masks, shape=shape, device=device,
                                               fit_shape=fit_shape)
    r = results[index]
    params = tuple(np.asarray(x, np.float64).copy() for x in (r.shape, r.pose, r.translation))
    order = [int(i) for i in np.argsort(scores)]
    info = {"candidate": int(index), "candidates": len(candidates), "scores": [float(x) for x in scores],
            "skeleton_choice": int(getattr(skel, "chosen", 0)), "joint_error_m": float(r.joint_error_m),
            "joints": {k: np.asarray(v, np.float64) for k, v in candidates[index].items() if k in r.joints},
            # every candidate's IK result, best first: (candidate index, Eq. 5 score, (shape, pose, translation))
            "ranked": [(i, float(scores[i]), tuple(np.asarray(x, np.float64).copy() for x in
                                                  (results[i].shape, results[i].pose, results[i].translation)))
                       for i in order]}
    return params, info


def stage_optimize(model, masks, cameras, params, stages, extra: dict, device):
    """warpfit.fitting.optimize.fit_frame over ``stages`` from params = (shape, pose, translation) -> FitResult."""
    from ..fitting.optimize import fit_frame

    kwargs = {"stages": stages, "device": device}
    kwargs.update(extra)
    return fit_frame(model, cameras, masks, init=tuple(params), **kwargs)


def stage_sequence(model, frames, pyramid, max_iter, device):
    """warpfit.fitting.optimize.fit_sequence over frames [(cameras, masks, (shape, pose, translation))] -> SequenceFit."""
    from ..fitting.optimize import fit_sequence

    return fit_sequence(model, frames, pyramid=pyramid, max_iter=max_iter, device=device)


def split_history(res, names: dict) -> tuple[dict, dict]:
    """Per pipeline stage (names: optimiser stage -> pipeline stage) from a FitResult's history:
    ({stage: {"smooth", "eq5", "level"}} at its last level, {stage: seconds})."""
    objective, seconds = {}, {}
    for rec in getattr(res, "history", []):
        name = names.get(rec.stage, rec.stage)
        objective[name] = {"smooth": float(rec.smooth_end), "eq5": float(rec.eq5_end), "level": int(rec.level)}
        seconds[name] = seconds.get(name, 0.0) + float(rec.seconds)
    return objective, seconds


def params_of(res) -> tuple:
    """(shape (S,), pose (J, 3), translation (3,)) float64 copies of a FitResult."""
    return (np.asarray(res.shape, np.float64).copy(), np.asarray(res.pose, np.float64).copy(),
            np.asarray(res.translation, np.float64).copy())


def read_gt(root: Path, frame: int):
    """Ground truth of a capture folder's frame: (vertices, faces, joints dict or None), or None without gt/."""
    d = Path(root) / "gt" / f"{frame:06d}"
    if not (d / "body.ply").is_file():
        return None
    from ..fileio import read_ply

    v, f = read_ply(d / "body.ply")
    joints = None
    if (d / "joints.json").is_file():
        joints = json.loads((d / "joints.json").read_text())
        joints = joints.get("joints", joints)
    return v, f, joints


def evaluate_against(vertices, faces, joints, hull_v, hull_f, gt, samples: int = 20000) -> dict:
    """Errors of a fit against ground truth gt = (vertices, faces, joints dict or None); millimetres."""
    from ..metrics import joint_errors, surface_distance, vertex_error

    gv, gf, gj = gt
    sd = surface_distance(vertices, faces, gv, gf, samples=samples)
    out = {"surface_mean_mm": 1e3 * sd["mean"], "surface_p95_mm": 1e3 * sd["p95"], "surface_max_mm": 1e3 * sd["max"]}
    if gj:
        je = joint_errors(joints, gj)
        out["joint_mean_mm"] = 1e3 * je["mean"]
        out["joint_max_mm"] = 1e3 * je["max"]
    if len(gv) == len(vertices):
        out["vertex_mean_mm"] = 1e3 * vertex_error(vertices, gv)["mean"]
    if hull_v is not None and len(hull_f):
        hd = surface_distance(hull_v, hull_f, gv, gf, samples=samples)
        out["hull_surface_mean_mm"] = 1e3 * hd["mean"]
        out["hull_surface_p95_mm"] = 1e3 * hd["p95"]
    return out
