"""The fitting pipeline: ``warpfit.fit(capture, frames, ...)`` runs every stage of every frame.

Stages of a frame (timed one by one, names as in ``metrics["timings_s"]``):

``masks``     silhouettes of the frame (:meth:`Capture.masks`)
``hull``      visual hull: :func:`warpfit.ops.carve` + :func:`warpfit.hull.hull_mesh`
``skeleton``  joints embedded in the hull (:func:`warpfit.skeleton.extract_skeleton`)
``ik``        pose initialisation of the body model from the hull joints, left/right chosen by silhouette cost
``shape``     shape fit with the pose held (the paper's Eq. 5 over the 20 PCA coefficients)
``refine``    pose and shape together (:func:`warpfit.optimize.fit_frame`)
``track``     (later frames of a sequence) pose only, from the previous frame, one shape for the sequence
``outputs``   fitted silhouettes (IoU per camera), files, overlays

Sequences: frame 0 (the first one asked for) runs the whole pipeline; each later frame starts from the
previous frame's pose and keeps its shape (tracking) unless ``independent=True``, which fits every frame on
its own as the paper does. A tracked frame whose silhouettes come out poorly explained (mean IoU below
``reinit_iou``) is re-initialised from its own hull skeleton and the better of the two kept.

Outputs (FORMATS.md) are written only when ``out`` is given; each file atomically; ``params.json`` last, so
a frame folder with a ``params.json`` is complete and ``resume=True`` skips it.
"""

from __future__ import annotations

import json
import os
import sys
import time
import types
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, WarpfitError

FULL_STAGES = ("masks", "hull", "skeleton", "ik", "shape", "refine", "outputs")
TRACK_STAGES = ("masks", "hull", "skeleton", "track", "outputs")
FRAME_FILES = ("visual_hull.ply", "hull_skeleton.json", "body.ply", "joints.json", "params.json")

# options of fit(**options): name -> default
DEFAULT_OPTIONS = {
    "hull_resolution": 128,  # voxels along the longest side of the hull's box
    "hull_tolerance": 0,  # cameras allowed to miss a hull voxel (noisy masks: 1)
    "hull_min_views": None,  # a hull voxel must be seen by this many cameras (None: K - 1, K for K < 3), so
    # ghost volumes near a camera, outside the others' fields of view, are not kept
    "fit_options": None,  # extra keyword arguments of optimize.fit_frame for the shape + refine stages
    "track_options": None,  # ... for the pose-only tracking stage
    "clean_masks": True,  # fill small holes, drop small blobs apart from the person (clean_masks())
    "reinit_iou": 0.93,  # tracked frame below this mean IoU: re-initialise from its own skeleton too
    "overlays": True,  # write overlay/<cam>.png
    "overlay_size": 1004,  # longest side of an overlay, pixels
    "evaluate": True,  # compare with the capture's gt/ when it has one (metrics["ground_truth"])
    "gt_samples": 20000,  # surface samples per mesh for the ground-truth surface distance
}


@dataclass
class FrameResult:
    """The fit of one frame.

    frame: frame number; vertices: (V, 3) float64 metres, world frame; faces: (F, 3) int32; joints: canonical
    16 joints, name -> (3,) metres; shape: (20,) PCA coefficients (units of sigma); pose: (J, 3) axis-angle
    local rotations (radians), pose[0] the root; translation: (3,) metres; metrics: dict with
    ``objective`` ({stage: {"smooth": float | None, "eq5": float}}), ``iou`` ({camera: float}),
    ``mean_iou``, ``timings_s`` ({stage: seconds}), ``total_s``, ``tracking`` (bool), ``ground_truth``
    (dict or None), ``resumed`` (bool); hull_vertices (N, 3) / hull_faces (M, 3): the visual hull mesh;
    hull_skeleton: name -> (3,) joints extracted from the hull.
    """

    frame: int
    vertices: np.ndarray
    faces: np.ndarray
    joints: dict
    shape: np.ndarray
    pose: np.ndarray
    translation: np.ndarray
    metrics: dict
    hull_vertices: np.ndarray
    hull_faces: np.ndarray
    hull_skeleton: dict = field(default_factory=dict)

    @property
    def folder(self) -> str:
        return f"{int(self.frame):06d}"


# --- small helpers -----------------------------------------------------------------------------------------

class _Stages:
    """Times the stages of one frame and drives the progress bar."""

    def __init__(self, bar, frame: int):
        self.bar, self.frame, self.times = bar, frame, {}

    def run(self, name, fn, *args, **kwargs):
        if self.bar is not None:
            self.bar.set_description(f"frame {self.frame:06d} {name:<8}")
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0
        if self.bar is not None:
            self.bar.update(1)
        return out


def _progress_bar(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # the GPU machine may lack tqdm: run without a bar
        return None
    return tqdm(total=total, file=sys.stderr, unit="stage", leave=True, dynamic_ncols=True)


def _check_options(options: dict) -> dict:
    unknown = sorted(set(options) - set(DEFAULT_OPTIONS))
    if unknown:
        raise InputError(f"fit: unknown option(s) {', '.join(unknown)} (known: {', '.join(DEFAULT_OPTIONS)})")
    opts = dict(DEFAULT_OPTIONS)
    opts.update(options)
    for k in ("fit_options", "track_options"):
        if opts[k] is None:
            opts[k] = {}
        elif not isinstance(opts[k], dict):
            raise InputError(f"fit: option '{k}' expects a dict of fit_frame keyword arguments but got {opts[k]!r}")
    return opts


def _frames_of(capture, frames) -> list[int]:
    if frames is None:
        return list(capture.frames)
    if isinstance(frames, str):
        from .frames import parse_frames

        wanted = list(parse_frames(frames, capture.frames))
    elif isinstance(frames, (int, np.integer)) and not isinstance(frames, bool):
        wanted = [int(frames)]
    else:
        try:
            wanted = [int(f) for f in frames]
        except (TypeError, ValueError):
            raise InputError(f"argument 'frames' expects a spec like '0:10', an int or a list of ints but got {frames!r}") from None
    have = set(capture.frames)
    missing = [f for f in wanted if f not in have]
    if missing:
        raise InputError(f"{capture.root}: frame {missing[0]:06d} is not in this capture "
                         f"(frames {capture.frames[0]:06d}..{capture.frames[-1]:06d})")
    if not wanted:
        raise InputError(f"argument 'frames' {frames!r} selects no frame")
    return sorted(dict.fromkeys(wanted))


class MemoryCapture:
    """An in-memory capture (e.g. :class:`warpfit.synth.SynthCapture`: ``.cameras``, ``.frames``,
    ``.masks[frame]`` (K, H, W), optional ``.gt[frame]`` with ``.vertices``, ``.faces``, ``.joints``) seen
    through the :class:`~warpfit.capture.Capture` interface; ``cameras`` picks a subset by name."""

    has_images = False
    root = None

    def __init__(self, source, cameras=None):
        self.source = source
        names = [c.name for c in source.cameras]
        if cameras is None:
            self._idx = list(range(len(names)))
        else:
            unknown = [c for c in cameras if c not in names]
            if unknown:
                raise InputError(f"argument 'cameras': no camera named {unknown[0]!r} (have {', '.join(names)})")
            self._idx = [names.index(c) for c in sorted(dict.fromkeys(cameras))]
        self.cameras = [source.cameras[i] for i in self._idx]
        self.frames = [int(f) for f in source.frames]
        self.up = getattr(source, "up", None)

    def _pos(self, frame) -> int:
        if int(frame) not in self.frames:
            raise InputError(f"frame {int(frame):06d} is not in this capture ({len(self.frames)} frames)")
        return self.frames.index(int(frame))

    def masks(self, frame) -> np.ndarray:
        m = np.asarray(self.source.masks[self._pos(frame)])
        return np.ascontiguousarray(m[self._idx]).astype(np.uint8)

    def image(self, frame, cam):
        return None

    def ground_truth(self, frame):
        gt = getattr(self.source, "gt", None)
        if not gt:
            return None
        g = gt[self._pos(frame)]
        return np.asarray(g.vertices, np.float64), np.asarray(g.faces), dict(g.joints)


def _open_capture(capture_or_path, cameras):
    from .capture import Capture

    if isinstance(cameras, str):
        cameras = [c.strip() for c in cameras.split(",") if c.strip()]
    if isinstance(capture_or_path, (str, os.PathLike)):
        return Capture.open(capture_or_path, cameras=cameras)
    cap = capture_or_path
    if not hasattr(cap, "masks") or not hasattr(cap, "cameras") or not hasattr(cap, "frames"):
        raise InputError(f"argument 'capture_or_path' expects a capture folder or a Capture but got "
                         f"{type(capture_or_path).__name__}")
    if not callable(cap.masks):  # masks held in memory (synth)
        return MemoryCapture(cap, cameras)
    if cameras is not None:
        if getattr(cap, "root", None) is None:
            raise InputError("argument 'cameras' needs a capture opened from a folder")
        return Capture.open(cap.root, cameras=cameras)
    return cap


def _ground_truth(capture, frame):
    """(vertices, faces, joints) of the capture's ground truth for ``frame``, or None."""
    if hasattr(capture, "ground_truth"):
        return capture.ground_truth(frame)
    if getattr(capture, "root", None) is not None:
        return _read_gt(capture.root, frame)
    return None


def check_out_folder(out, capture) -> Path:
    """Refuse an output folder inside the capture's masks/ or images/ (it would mix results into the input)."""
    out = Path(out).resolve()
    root = getattr(capture, "root", None)
    if root is not None:
        for sub in ("masks", "images", "background", "gt"):
            protected = (Path(root) / sub).resolve()
            if out == protected or protected in out.parents:
                raise InputError(f"--out {out} lies inside the capture's {sub}/ folder ({protected}): "
                                 "choose an output folder outside the capture's inputs")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, expected a folder")
    return out


def sweep_temp_files(out: Path) -> int:
    """Remove temporary files an interrupted run left in ``out`` (``.NAME.XXXX.tmp`` of
    :func:`warpfit.outputs.atomic_write`) in OUT/, OUT/<frame>/ and OUT/<frame>/overlay/. Returns the count."""
    import re

    pattern = re.compile(r"^\..+\.tmp$")
    removed = 0
    if not out.is_dir():
        return 0
    folders = [out] + [d for d in out.iterdir() if d.is_dir() and re.fullmatch(r"\d{6}", d.name)]
    folders += [d / "overlay" for d in folders[1:] if (d / "overlay").is_dir()]
    for d in folders:
        for f in d.iterdir():
            if f.is_file() and pattern.match(f.name):
                try:
                    f.unlink()
                    removed += 1
                except OSError:
                    pass
    return removed


def _jsonable_joints(joints: dict) -> dict:
    return {k: [float(x) for x in np.asarray(v, np.float64).reshape(3)] for k, v in joints.items()}


def _mean_iou(iou: dict) -> float:
    return float(np.mean(list(iou.values()))) if iou else 0.0


# --- stages ------------------------------------------------------------------------------------------------

def clean_masks(masks, *, max_hole: float = 0.005, min_blob: float = 0.05) -> np.ndarray:
    """Segmentation clean-up before carving: holes and specks are what background subtraction adds.

    masks: (K, H, W) 0/1 -> (K, H, W) uint8. Per view: background regions enclosed by the person smaller than
    ``max_hole`` x the person's area are filled (a hole carves a tunnel through the hull; real gaps such as
    between an arm and the torso are far larger); foreground pieces smaller than ``min_blob`` x the largest
    piece are removed (a false-positive blob away from the person). 8-connected foreground.
    """
    from scipy import ndimage

    m = np.asarray(masks) != 0
    out = np.zeros(m.shape, np.uint8)
    eight = np.ones((3, 3), bool)
    for k in range(m.shape[0]):
        fg = m[k]
        area = int(fg.sum())
        if area == 0:
            continue
        lab, n = ndimage.label(fg, structure=eight)
        if n > 1:
            sizes = np.bincount(lab.ravel())[1:]
            keep = np.flatnonzero(sizes >= min_blob * sizes.max()) + 1
            fg = np.isin(lab, keep)
        bg, nb = ndimage.label(~fg)  # 4-connected background: a hole is a region not touching the border
        if nb > 1:
            sizes = np.bincount(bg.ravel())
            border = np.unique(np.concatenate([bg[0], bg[-1], bg[:, 0], bg[:, -1]]))
            small = sizes <= max_hole * area
            small[0] = False
            small[border] = False
            fg = fg | small[bg]
        out[k] = fg
    return out


def _stage_hull(masks, cameras, opts, device):
    from .ops import carve

    k = len(cameras)
    min_views = opts["hull_min_views"] if opts["hull_min_views"] is not None else (k - 1 if k >= 3 else k)
    grid = carve(masks, cameras, resolution=int(opts["hull_resolution"]), tolerance=int(opts["hull_tolerance"]),
                 min_views=int(min_views), device=device)
    try:
        import trimesh  # noqa: F401  (the GPU machine has none: then the raw marching-cubes mesh)

        from .hull import hull_mesh

        mesh = hull_mesh(grid, device=device)
        v, f = mesh.vertices, mesh.faces
    except ImportError:
        from .hull import marching_cubes_grid

        v, f = marching_cubes_grid(grid, device=device)
    return grid, np.asarray(v, np.float64), np.asarray(f, np.int64)


def _stage_skeleton(grid, up, device):
    from .skeleton import extract_skeleton

    return extract_skeleton(grid, up=(0.0, 0.0, 1.0) if up is None else up, device=device)


def _skeleton_doc(skel) -> dict:
    """hull_skeleton.json content: canonical joints (+ "_meta" when the skeleton module provides it)."""
    try:
        from .skeleton import skeleton_to_json

        return skeleton_to_json(skel)
    except (ImportError, AttributeError, KeyError, TypeError):
        return _jsonable_joints(_skeleton_joints(skel))


def _skeleton_joints(skel) -> dict:
    """name -> (3,) from what extract_skeleton returns (SkeletonResult.joints or a dict)."""
    joints = getattr(skel, "joints", skel)
    return {k: np.asarray(v, np.float64).reshape(3) for k, v in dict(joints).items() if not k.startswith("_")}


def _stage_ik(model, skel, masks, cameras, device, shape=None):
    """Pose initialisation from the hull skeleton: IK of every candidate joint set the skeleton offers (its
    labellings and their left/right mirrors), the one whose body explains the silhouettes best (exact Eq. 5,
    :func:`warpfit.ik.choose_assignment`). Returns ((shape, pose, translation), info dict)."""
    from .ik import choose_assignment

    candidates = list(getattr(skel, "candidates", None) or [_skeleton_joints(skel)])
    index, results, scores = choose_assignment(model, candidates, cameras, masks, shape=shape, device=device)
    r = results[index]
    params = tuple(np.asarray(x, np.float64).copy() for x in (r.shape, r.pose, r.translation))
    info = {"candidate": int(index), "candidates": len(candidates), "scores": [float(x) for x in scores],
            "skeleton_choice": int(getattr(skel, "chosen", 0)), "joint_error_m": float(r.joint_error_m),
            "joints": {k: np.asarray(v, np.float64) for k, v in candidates[index].items() if k in r.joints}}
    return params, info


def _stage_optimize(model, masks, cameras, params, stages, extra: dict, device):
    """warpfit.optimize.fit_frame over ``stages`` from params = (shape, pose, translation) -> FitResult."""
    from .optimize import fit_frame

    kwargs = {"stages": stages, "device": device}
    kwargs.update(extra)
    return fit_frame(model, cameras, masks, init=tuple(params), **kwargs)


def _split_history(res, names: dict) -> tuple[dict, dict]:
    """Per pipeline stage (names: optimiser stage -> pipeline stage) from a FitResult's history:
    ({stage: {"smooth", "eq5", "level"}} at its last level, {stage: seconds})."""
    objective, seconds = {}, {}
    for rec in getattr(res, "history", []):
        name = names.get(rec.stage, rec.stage)
        objective[name] = {"smooth": float(rec.smooth_end), "eq5": float(rec.eq5_end), "level": int(rec.level)}
        seconds[name] = seconds.get(name, 0.0) + float(rec.seconds)
    return objective, seconds


def _params_of(res) -> tuple:
    return (np.asarray(res.shape, np.float64).copy(), np.asarray(res.pose, np.float64).copy(),
            np.asarray(res.translation, np.float64).copy())


def _read_gt(root: Path, frame: int):
    d = Path(root) / "gt" / f"{frame:06d}"
    if not (d / "body.ply").is_file():
        return None
    from .outputs import read_ply

    v, f = read_ply(d / "body.ply")
    joints = None
    if (d / "joints.json").is_file():
        joints = json.loads((d / "joints.json").read_text())
        joints = joints.get("joints", joints)
    return v, f, joints


def evaluate_against(vertices, faces, joints, hull_v, hull_f, gt, samples: int = 20000) -> dict:
    """Errors of a fit against ground truth gt = (vertices, faces, joints dict or None); millimetres."""
    from .metrics import joint_errors, surface_distance, vertex_error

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


# --- one frame ---------------------------------------------------------------------------------------------

def _fit_frame(capture, frame, model, cameras, device, opts, state, bar):
    """Run the stages of one frame. state: None (full pipeline) or (shape, pose, translation) to track from.

    Returns (FrameResult, cameras used, observed masks (K', H, W), fitted masks (K', H, W), skeleton document,
    stage timer); cameras with an empty mask this frame are left out (warpfit.checks.check_usable_masks).
    """
    from .checks import check_usable_masks
    from .metrics import iou as mask_iou
    from .ops import rasterize_masks

    st = _Stages(bar, frame)

    def load():
        m = capture.masks(frame)
        if opts["clean_masks"]:
            m = clean_masks(m)
        keep, warns = check_usable_masks(m, [c.name for c in cameras], where=f"frame {frame:06d}")
        for w in warns:
            warnings.warn(w, stacklevel=4)
        if len(keep) < len(cameras):
            return m[keep], [cameras[i] for i in keep], warns
        return m, list(cameras), warns

    masks, cameras, frame_warnings = st.run("masks", load)
    grid, hull_v, hull_f = st.run("hull", _stage_hull, masks, cameras, opts, device)
    up = getattr(capture, "up", None)

    def skeleton():
        try:
            return _stage_skeleton(grid, up, device)
        except WarpfitError as exc:
            if state is None:
                raise
            warnings.warn(f"frame {frame:06d}: hull skeleton failed ({exc}); tracking goes on without it",
                          stacklevel=3)
            return None

    skel = st.run("skeleton", skeleton)
    objective = {}

    if state is None:
        p0, ik_info = st.run("ik", _stage_ik, model, skel, masks, cameras, device)
        # one optimiser call: shape (pose held, the paper's Sec. 5) then pose + shape, coarse to fine; its
        # history splits the time and the objective values between the two pipeline stages
        if bar is not None:
            bar.set_description(f"frame {frame:06d} {'shape':<8}")
        t0 = time.perf_counter()
        res = _stage_optimize(model, masks, cameras, p0, ("shape", "pose_shape"), opts["fit_options"], device)
        wall = time.perf_counter() - t0
        if bar is not None:
            bar.update(1)
        obj, secs = _split_history(res, {"shape": "shape", "pose_shape": "refine"})
        hist = getattr(res, "history", [])
        if hist:
            objective["ik"] = {"smooth": float(hist[0].smooth_start), "eq5": float(hist[0].eq5_start),
                               "level": int(hist[0].level)}
        objective.update(obj)
        objective.setdefault("ik", {})["assignment"] = {k: v for k, v in ik_info.items() if k != "joints"}
        extra = max(0.0, wall - sum(secs.values()))  # set-up outside the stages: count it to the shape fit
        st.times["shape"] = secs.get("shape", 0.0) + extra
        st.times["refine"] = secs.get("refine", 0.0)
        if bar is not None:
            bar.update(1)
        params = _params_of(res)
        tracking = False
    else:
        def track():
            res = _stage_optimize(model, masks, cameras, state, ("pose",), opts["track_options"], device)
            obj, _ = _split_history(res, {"pose": "track"})
            best, best_obj = res, obj
            if skel is not None and float(np.mean(res.iou)) < float(opts["reinit_iou"]):
                # tracking lost (fast motion, a bad frame): start again from this frame's own skeleton with the
                # sequence's shape, keep whichever explains the silhouettes better
                p0, ik_info = _stage_ik(model, skel, masks, cameras, device, shape=state[0])
                p0 = (state[0], p0[1], p0[2])
                res2 = _stage_optimize(model, masks, cameras, p0, ("pose",), opts["track_options"], device)
                if res2.eq5 < res.eq5:
                    best, best_obj = res2, {"track": {**_split_history(res2, {"pose": "track"})[0]["track"],
                                                      "reinitialised": True}}
            return best, best_obj

        res, obj = st.run("track", track)
        objective.update(obj)
        params = _params_of(res)
        tracking = True

    shape, pose, trans = params
    body = model.forward(shape=shape, pose=pose, translation=trans)
    fitted = rasterize_masks(body.vertices, model.faces, cameras, device=device)
    if fitted.shape != masks.shape:  # cameras of different sizes: compare on the padded frame
        pad = np.zeros(masks.shape, np.uint8)
        pad[:, : fitted.shape[1], : fitted.shape[2]] = fitted[:, : masks.shape[1], : masks.shape[2]]
        fitted = pad
    ious = mask_iou(fitted, masks)
    hull_joints, doc = {}, {"error": "no skeleton (extraction failed on this frame)"}
    if skel is not None:
        hull_joints = _skeleton_joints(skel)
        chosen = getattr(skel, "chosen", None)
        if state is None:
            pick = ik_info["candidate"]
        else:  # tracking: the candidate labelled like the tracked body (left stays left through the sequence)
            cands = list(getattr(skel, "candidates", None) or [hull_joints])
            fitted_j = body.canonical_joints
            pick = int(np.argmin([np.mean([np.linalg.norm(np.asarray(c[n]) - fitted_j[n]) for n in fitted_j if n in c])
                                  for c in cands]))
        if chosen is not None and getattr(skel, "candidates", None) and pick != chosen:
            import dataclasses

            cand = skel.candidates[pick]
            skel = dataclasses.replace(skel, chosen=pick, chosen_by="silhouette" if state is None else "tracking",
                                       points=cand, joints={n: cand[n] for n in skel.joints})
            hull_joints = _skeleton_joints(skel)
        doc = _skeleton_doc(skel)
    result = FrameResult(
        frame=int(frame), vertices=np.asarray(body.vertices, np.float64), faces=np.asarray(model.faces),
        joints={k: np.asarray(v, np.float64) for k, v in body.canonical_joints.items()},
        shape=shape, pose=pose, translation=trans,
        metrics={"objective": objective, "iou": {c.name: float(v) for c, v in zip(cameras, ious)},
                 "mean_iou": float(np.mean(ious)), "timings_s": st.times, "total_s": None,
                 "tracking": tracking, "ground_truth": None, "resumed": False, "warnings": frame_warnings},
        hull_vertices=hull_v, hull_faces=hull_f, hull_skeleton=hull_joints,
    )
    return result, cameras, masks, fitted, doc, st


def _write_frame(out: Path, result: FrameResult, capture, cameras, masks, fitted, skeleton_doc, opts) -> None:
    """OUT/<frame>/... except params.json (the caller writes it last: the frame's completion marker)."""
    from .outputs import write_json, write_ply, write_png
    from .report import overlay

    d = out / result.folder
    d.mkdir(parents=True, exist_ok=True)
    marker = d / "params.json"
    if marker.exists():  # rewriting a frame: it is not complete until its new params.json lands
        marker.unlink()
    write_ply(d / "visual_hull.ply", result.hull_vertices, result.hull_faces)
    write_json(d / "hull_skeleton.json", skeleton_doc)
    write_ply(d / "body.ply", result.vertices, result.faces)
    write_json(d / "joints.json", _jsonable_joints(result.joints))
    if opts["overlays"]:
        for k, cam in enumerate(cameras):
            img = capture.image(result.frame, cam.name) if getattr(capture, "has_images", False) else None
            if img is not None:
                img = img[..., ::-1]  # BGR (OpenCV) -> RGB
            h, w = cam.height, cam.width
            write_png(d / "overlay" / f"{cam.name}.png",
                      overlay(masks[k, :h, :w], fitted[k, :h, :w], img, max_size=int(opts["overlay_size"])))


def params_record(result: FrameResult, meta: dict) -> dict:
    """params.json of a frame: everything needed to rebuild its FrameResult (floats at full precision)."""
    return {
        "frame": int(result.frame),
        "shape": [float(x) for x in np.ravel(result.shape)],
        "pose": np.asarray(result.pose, np.float64).tolist(),
        "translation": [float(x) for x in np.ravel(result.translation)],
        "objective": result.metrics["objective"],
        "iou": result.metrics["iou"],
        "mean_iou": result.metrics["mean_iou"],
        "timings_s": result.metrics["timings_s"],
        "total_s": result.metrics["total_s"],
        "tracking": result.metrics["tracking"],
        "ground_truth": result.metrics["ground_truth"],
        "warnings": result.metrics.get("warnings", []),
        **meta,
    }


def _frame_complete(d: Path) -> bool:
    return all((d / name).is_file() for name in FRAME_FILES)


def _load_frame(out: Path, frame: int, model, meta: dict) -> FrameResult:
    """Rebuild a FrameResult from a complete frame folder (resume)."""
    from .outputs import read_ply

    d = out / f"{frame:06d}"
    try:
        p = json.loads((d / "params.json").read_text())
        for key in ("mode", "cameras"):
            if key in meta and p.get(key) != meta[key]:
                raise InputError(f"{d / 'params.json'}: written with {key} = {p.get(key)!r} but this run uses "
                                 f"{meta[key]!r}: rerun without --resume or use another --out")
        shape, pose, trans = (np.asarray(p[k], np.float64) for k in ("shape", "pose", "translation"))
        hv, hf = read_ply(d / "visual_hull.ply")
        skel = {k: v for k, v in json.loads((d / "hull_skeleton.json").read_text()).items()
                if not k.startswith("_") and isinstance(v, list) and len(v) == 3}
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{d}: cannot resume from this frame folder ({exc}); delete it or rerun without --resume") from None
    body = model.forward(shape=shape, pose=pose, translation=trans)
    metrics = {k: p.get(k) for k in ("objective", "iou", "mean_iou", "timings_s", "total_s", "tracking", "ground_truth",
                                     "warnings")}
    metrics["resumed"] = True
    return FrameResult(
        frame=frame, vertices=np.asarray(body.vertices, np.float64), faces=np.asarray(model.faces),
        joints={k: np.asarray(v, np.float64) for k, v in body.canonical_joints.items()},
        shape=shape, pose=pose, translation=trans, metrics=metrics,
        hull_vertices=hv, hull_faces=hf, hull_skeleton={k: np.asarray(v, np.float64) for k, v in skel.items()},
    )


# --- the public call ---------------------------------------------------------------------------------------

def fit_iter(capture_or_path, frames=None, *, cameras=None, device=None, out=None, resume: bool = False,
             independent: bool = False, progress: bool = True, model=None, **options):
    """Like :func:`fit`, but a generator: yields each frame's :class:`FrameResult` as soon as it is done, so a
    long sequence never holds every frame's meshes. Only the per-frame metrics are kept for summary.json and
    report.html, written (with ``out``) when the iteration ends, or stops early (``break``/``close()``: the
    report then covers the frames done). An exception leaves no summary (rerun with ``resume=True``).

    Arguments are checked (and the capture opened) at the first ``next()``.
    """
    from . import __version__
    from .model import BodyModel
    from .runtime import device_name, resolve_device

    opts = _check_options(options)
    capture = _open_capture(capture_or_path, cameras)
    frame_list = _frames_of(capture, frames)
    if resume and out is None:
        raise InputError("fit: resume=True needs an output folder (out=...)")
    out_dir = None if out is None else check_out_folder(out, capture)
    dev = resolve_device(device)
    model = BodyModel.load() if model is None else model
    if out_dir is not None:
        sweep_temp_files(out_dir)  # a killed run's half-written files (never under a final name)
    cams = list(capture.cameras)
    mode = "independent" if independent else "tracking"
    meta = {"mode": mode, "cameras": [c.name for c in cams], "device": device_name(dev), "warpfit": __version__}

    done = {f for f in frame_list if resume and _frame_complete(out_dir / f"{f:06d}")}
    todo = [f for f in frame_list if f not in done]
    n_stages = sum(len(FULL_STAGES) if (independent or i == 0) else len(TRACK_STAGES) for i, _ in enumerate(todo))
    bar = _progress_bar(n_stages, progress and bool(todo))
    light: list = []  # what the summary needs of each frame (no meshes)
    first_shape = None
    state = None
    finished = False
    try:
        for f in frame_list:
            if f in done:
                r = _load_frame(out_dir, f, model, meta)
            else:
                r, used, masks, fitted, doc, st = _fit_frame(capture, f, model, cams, dev, opts,
                                                            None if independent else state, bar)
                r.metrics["total_s"] = float(sum(st.times.values()))
                if opts["evaluate"]:
                    gt = _ground_truth(capture, f)
                    if gt is not None:
                        t0 = time.perf_counter()
                        r.metrics["ground_truth"] = evaluate_against(r.vertices, r.faces, r.joints, r.hull_vertices,
                                                                     r.hull_faces, gt, int(opts["gt_samples"]))
                        r.metrics["evaluate_s"] = time.perf_counter() - t0
                if out_dir is not None:
                    from .outputs import write_json

                    st.run("outputs", _write_frame, out_dir, r, capture, used, masks, fitted, doc, opts)
                    r.metrics["total_s"] = float(sum(st.times.values()))
                    write_json(out_dir / r.folder / "params.json", params_record(r, meta))  # last: frame complete
                elif bar is not None:
                    bar.update(1)
                del masks, fitted
            if not independent:
                state = (r.shape, r.pose, r.translation)
            if first_shape is None:
                first_shape = r.shape
            light.append(_Light(r.frame, r.shape, r.translation, r.metrics))
            try:
                yield r
            except GeneratorExit:  # the caller stopped early: still report what was done
                finished = True
                raise
            del r
        finished = True
    finally:
        if bar is not None:
            bar.close()
        if finished and out_dir is not None and light:
            from .report import build_summary, write_report

            summary = build_summary(light, capture=str(getattr(capture, "root", None) or "<memory>"),
                                    out=str(out_dir), device=meta["device"], cameras=meta["cameras"], mode=mode,
                                    options=dict(opts), sequence_shape=None if independent else first_shape)
            write_report(out_dir, summary)


@dataclass
class _Light:
    """A frame's result without its meshes (what summary.json needs)."""

    frame: int
    shape: np.ndarray
    translation: np.ndarray
    metrics: dict


def fit(capture_or_path, frames=None, *, cameras=None, device=None, out=None, resume: bool = False,
        independent: bool = False, progress: bool = True, model=None, **options) -> list[FrameResult]:
    """Fit the body model to the silhouettes of ``frames`` of a capture.

    capture_or_path: a capture folder (FORMATS.md), an opened :class:`~warpfit.capture.Capture`, or an
    in-memory capture (:class:`warpfit.synth.SynthCapture`); frames: None (all), a spec like ``"0:10"`` /
    ``"0,5,9"``, an int, or a list of ints; cameras: subset of camera names (list or ``"cam00,cam01"``);
    device: ``"cpu"``, ``"cuda"``, ... (None: Warp's default); out: output folder (nothing is written without
    it); resume: skip frames whose folder in ``out`` is complete (tracking continues from the last complete
    frame's params.json); independent: fit each frame on its own (the paper) instead of tracking one shape
    through the sequence; progress: a tqdm bar on stderr; model: a loaded :class:`~warpfit.model.BodyModel`
    (default: the bundled one); options: see ``DEFAULT_OPTIONS``.

    Returns one :class:`FrameResult` per frame, in frame order. :func:`fit_iter` yields them one by one.
    """
    return list(fit_iter(capture_or_path, frames, cameras=cameras, device=device, out=out, resume=resume,
                         independent=independent, progress=progress, model=model, **options))


class _CallableModule(types.ModuleType):
    """``warpfit.fit`` is this module's name and the public function's: importing ``warpfit.fit`` (the
    module) binds the module to the package attribute, so the module itself forwards calls to :func:`fit`."""

    def __call__(self, *args, **kwargs):
        return fit(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
