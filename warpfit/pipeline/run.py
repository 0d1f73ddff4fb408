"""The fitting pipeline: ``warpfit.fit(capture, frames, ...)`` runs every stage of every frame.

Stages of a frame (timed one by one, names as in ``metrics["timings_s"]``):

``masks``     silhouettes of the frame (:meth:`Capture.masks`), cleaned (:func:`warpfit.pipeline.stages.clean_masks`),
              cameras with an empty mask dropped (:func:`warpfit.validate.check_usable_masks`)
``hull``      visual hull: :func:`warpfit.ops.carve` + :func:`warpfit.hull.carve.hull_mesh`; then the masks' pieces
              the hull does not explain are dropped (:func:`warpfit.pipeline.stages.drop_unsupported_pieces`)
``skeleton``  joints embedded in the hull (:func:`warpfit.hull.skeleton.extract_skeleton`); a first frame whose hull
              is coarse (4 cameras) gets a second skeleton from the hull carved again around the body
              (``skeleton_recarve="both"``), and every stage below runs for each skeleton
``ik``        pose initialisation of the body model from the hull joints, left/right chosen by silhouette cost
``pose``      pose alone against the silhouettes, shape held, at the coarsest level, for the best IK candidate and
              close runners-up (corrects the IK pose before the shape is fitted)
``shape``     per surviving hypothesis (Eq. 5 after the pose within ``hypothesis_prune`` of the best; every one
              with two skeletons): shape fit with the pose held (the paper's Eq. 5 over the 20 PCA
              coefficients), then pose and shape together, both at the coarsest level; the lowest Eq. 5 is kept
``refine``    pose and shape together at the finer levels (:func:`warpfit.fitting.optimize.fit_frame`); with two
              skeletons each one's best is refined and the lower Eq. 5 at full size kept
``escape``    (a first frame whose mean IoU is below ``escape_iou``, or below the IoU pixel quantisation leaves
              a perfect fit if that is lower (small silhouettes); option ``escape``) restarts from the mean
              shape with both arms or one at rest, the trunk turned, the legs relabelled (:mod:`warpfit.fitting.escape`), in
              rounds at the coarsest level, then refined; kept only when its Eq. 5 at full size is lower
``track``     (later frames of a sequence) pose only, from the previous frame, one shape for the sequence (a
              full re-initialisation may replace it)
``sequence``  (once, on the last of a sequence's first ``shape_frames`` frames, which are held until then) one
              shape fitted to all of them together, each frame with its own pose (pose + shape, coarse to fine:
              :func:`warpfit.fitting.optimize.fit_sequence`), kept when their summed Eq. 5 is lower; the rest of the
              sequence is tracked with it
``outputs``   fitted silhouettes (IoU per camera), files, overlays

Sequences: frame 0 (the first one asked for) runs the whole pipeline; each later frame starts from the
previous frame's pose and keeps its shape (tracking) unless ``independent=True``, which fits every frame on
its own as the paper does. That shape is first fitted to the first ``shape_frames`` frames together (held back
until then, then written), since one frame's silhouettes determine it loosely. A tracked frame whose
silhouettes come out poorly explained (mean IoU more than ``reinit_drop`` below the first frame's) is
re-initialised from its own hull skeleton with the sequence's shape and (``reinit_full``) by the whole
first-frame pipeline, shape included; the lowest Eq. 5 is kept and tracked on, a re-initialisation only when
its Eq. 5 is below ``REINIT_GAIN`` x the tracked fit's.
A subject's known shape (option ``shape``, ``warpfit fit --shape-from``) is held through all of it: ``ik`` solves
with that body, ``shape`` does nothing, ``refine`` and the restarts fit the pose alone, no ``sequence`` runs, and a
lost frame is re-initialised from its skeleton only (``reinit_full="auto"``).
The stage functions live in :mod:`warpfit.pipeline.stages`; this module orders them, carries state between frames,
writes the outputs and resumes.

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

from . import stages
from ..errors import InputError, WarpfitError

FULL_STAGES = ("masks", "hull", "skeleton", "ik", "pose", "shape", "refine", "outputs")
# optimiser stages of a first (or independent) frame after the pose alone -> pipeline stage names. The pose
# alone first (at the coarsest level): the IK pose from the hull skeleton is some centimetres off, and a
# shape fitted to a wrong pose bends the body to explain it (seeds 1001/1004, 8 x 1004: surface error
# 9.6/12.6 mm -> 6.8/6.2 mm with this first step, at the time it was added).
FIRST_FRAME_FIT = {"shape": "shape", "pose_shape": "refine"}
# L-BFGS-B iterations of a first frame's stages at the coarsest level (per hypothesis); the finer levels: FINE_ITERS.
# fit_options["max_iter"] replaces all of them.
FIRST_FRAME_ITERS = {"pose": 40, "shape": 20, "pose_shape": 70}
# the finer levels of a first frame: at most FINE_ITERS[factor] iterations per level (at 8 x 1004 they still
# gain at 60; a frame is ~30 s on the 2-core CPU, so there is room). Every first-frame stage runs in
# ICP-style rounds (outline and correspondences frozen for up to RESELECT iterations, a third of the stage at
# most, then reselected): a selection that changes at every evaluation makes most L-BFGS-B line searches fail
# (3-7 evaluations per iteration, stages stalling after a few iterations); frozen rounds are smooth (~1.4).
# Measured from the same starts (seeds 1001/1004, 8 x 1004, shape + pose_shape at 4 then pose_shape at 2):
# Eq. 5 at level 2 0.0058/0.0043 with a selection per evaluation (~330 evaluations), 0.0066/0.0022 in rounds
# of 10, 0.0049/0.0017 in rounds of 20-25 (~200 evaluations).
FINE_ITERS, RESELECT = {2: 80, 1: 100}, 25  # per factor (others: 80)
# the escape step (option "escape"): at most this many rounds of restarts, each kept when its Eq. 5 at the
# coarsest level is below ESCAPE_GAIN x the current one (the 1001 sequence's first frame took two: yaw-, arms)
ESCAPE_ROUNDS, ESCAPE_GAIN = 3, 0.9
# a re-initialised fit of a lost tracked frame (options reinit_drop / reinit_full) replaces the tracked one only
# when its Eq. 5 is below REINIT_GAIN x the tracked fit's, as a restart must beat the escape's ESCAPE_GAIN: on
# noisy masks a few per cent of Eq. 5 is noise, and the whole first-frame pipeline (shape free) fits noise better
# than the tracked pose does (4-camera walk seed 1001 with realistic mask noise, frame 6: the floor shadow
# spread between the feet; tracked 2.88 mm at Eq. 5 0.01274, full re-initialisation 8.53 mm at 0.01179, the
# true body 0.01927)
REINIT_GAIN = 0.9
# a restart's pose stage reselects the outline and correspondences at every evaluation (not in RESELECT rounds):
# a limb put back at rest has to travel far, and correspondences frozen at its rest place hold it there (4-camera
# walk seed 7, the left arm at rest, mean shape: coarse Eq. 5 0.0118 in rounds of 25, 0.0058 reselected at every
# evaluation, against 0.0076 for the fit; 5 s instead of 3 s a start on the CPU)
ESCAPE_RESELECT = 0
TRACK_STAGES = ("masks", "hull", "skeleton", "track", "outputs")
# a tracked frame's pose fit: outline and correspondences frozen for rounds of up to TRACK_RESELECT iterations
# (as a first frame's stages); TRACK_ITERS over fit_frame's iteration defaults (60 at full size, not 30).
# TRACK_ITERS_NOTE: reselected at every evaluation instead (the earlier default), the stage stopped before 30
# full-size iterations on all 12 frames measured (30, 60 or 100 allowed: the same fits) and ended at a higher Eq. 5
# on 10: 4-camera walks (CPU, 1004 px), frames tracked after a six-frame window 1.25 -> 1.01 mm (seed 1001, frames
# 6-11) and 1.43 -> 1.41 (seed 1002); frames between a 100 fps window's, each from the same start, 1.07 -> 1.005
# and 1.29 -> 1.19 mm at 0.8-0.9x the time; 21-frame walks at 100 fps 3.15 -> 2.60 (seed 3), 1.10 -> 0.92 (1001);
# the window's own frames (refitted together afterwards) moved both ways by up to 0.2 mm
# (bench/results/*_s13.json: *_track_old_* before)
TRACK_RESELECT, TRACK_ITERS = 25, {1: 60}
# the joint shape fit over a sequence's first frames (option shape_frames): pyramid and L-BFGS-B iterations per
# level. SEQUENCE_SHAPE_NOTE: 6-frame walks (CPU, 1004 px), per-frame mean surface error without -> with: 4
# cameras seeds 3 / 4 / 5 2.96 / 2.24 / 2.36 -> 2.06 / 1.23 / 1.48 mm, seeds 1001 / 1002 1.47 / 1.50 -> 0.82 / 0.93;
# 8 cameras seed 1001 1.10 -> 0.70 (bench/results/accuracy_cpu_*_s12.json); 60 -> 120 iterations at full size:
# 0.74 -> 0.69 mm at 1.6x the time, 20: 0.88 mm
SEQUENCE_PYRAMID, SEQUENCE_ITERS = (4, 2, 1), 60
FRAME_FILES = ("visual_hull.ply", "hull_skeleton.json", "body.ply", "joints.json", "params.json")

# options of fit(**options): name -> default
DEFAULT_OPTIONS = {
    "hull_resolution": 128,  # voxels along the longest side of the hull's box
    "hull_tolerance": 0,  # cameras allowed to miss a hull voxel (noisy masks: 1)
    "hull_min_views": None,  # a hull voxel must be seen by this many cameras (None: K - 1, K for K < 3), so
    # ghost volumes near a camera, outside the others' fields of view, are not kept
    "skeleton_recarve": "both",  # a hull too coarse for the limbs (4 cameras: the carve's box spans the ring)
    # is carved again around the body for a second skeleton (what `warpfit hull` does); "both": the first frame is
    # fitted from each skeleton and the lower Eq. 5 kept; True: the re-carved one only; False: the hull's only.
    # 4 cameras, 1004 px (session 9): seeds 1001-1005 5.30 mm mean surface error (False) / 3.22 (True) / 3.16
    # ("both"), seeds 2001-2005 2.32 / 5.17 / 2.24; either skeleton alone ends in a wrong basin on some seed
    # (1005: 12.5 vs 2.2 mm; 2002: 3.0 vs 15.6 mm) and the final Eq. 5 told them apart on all ten. Cost: a
    # second skeleton, IK and fit on a 4-camera first frame (~+80 % on the CPU); 6-8 cameras are not re-carved
    "fit_options": None,  # extra keyword arguments of optimize.fit_frame for the shape + refine stages
    "track_options": None,  # ... for the pose-only tracking stage
    "clean_masks": True,  # fill small holes, drop small blobs apart from the person (stages.clean_masks()), and
    # after carving the pieces the visual hull does not explain (stages.drop_unsupported_pieces(): noisywalk4 seed
    # 1005, frame 2, a one-view blob at 5.1 % of the person passed the 5 % size test)
    "hypotheses": 3,  # IK candidates whose pose is aligned to the silhouettes before one is kept ...
    "hypothesis_ratio": 2.0,  # ... when its IK silhouette score is within this factor of the best one's. The IK
    # score (the mean shape's silhouettes at 1/4 size) misranks close starts: walk seed 7 (6 frames, frame 0) went
    # 4.98 -> 1.16 mm with its runner-up at 1.64x the best score aligned too, static seed 1004 1.92 -> 1.58 mm
    # with its third (was 2 and 1.3; seeds 2001-2005 and walk frames 1-9 unchanged; at most two more pose-only
    # alignments at the coarsest level, ~1-2 s of a 15 s CPU first frame)
    "hypothesis_prune": None,  # ... and those within this factor of the best Eq. 5 after the pose alone are
    # also shape-fitted and refined at the coarsest level before one is kept. None: 1.1 from one skeleton, every
    # one from two (a fat 4-camera hull, skeleton_recarve="both"), where the mean shape's Eq. 5 after the pose
    # misranks starts (walk4 seed 1002: the true pose 0.0198 vs a wrong start 0.0135, after the shape 0.0015 vs
    # 0.0073). Measured, 4 cameras, 1.1 -> all: seeds 1001-1005 3.16 -> 2.51 mm, 2001-2005 2.24 -> 2.22, walk
    # first frames 1-6 3.38 -> 2.21 (no seed worse by more than 0.12 mm), shape stage ~2x; with 8 cameras all
    # cost 5x the shape stage for 1.20 -> 1.16 mm (1001-1005), so 1.1 stays there
    "escape": "auto",  # restarts out of a wrong basin after a first frame (warpfit.fitting.escape: both arms or one
    # at rest, the trunk turned +-0.4 rad, the knees and ankles relabelled, each from the mean shape, at the
    # coarsest level, up to ESCAPE_ROUNDS rounds while one lowers Eq. 5 by 10 %; the refined result is kept only
    # when its Eq. 5 is lower): "auto" when the fit's mean IoU is below escape_iou, True always, False never.
    # 4-camera walk first frames (CPU): seeds 1001/1002 14.3 / 14.6 mm -> 1.3 / 2.25 mm, seed 7 6.85 -> 5.1 mm;
    # 20-40 s a round on the 2-core CPU; noisy masks (IoU 0.91-0.95) pay one round (8 cameras ~35 s) and came
    # out unchanged
    "escape_iou": 0.98,  # ... the "auto" threshold: most good fits on clean masks are at 0.982-0.992; 4-camera
    # fits in a wrong arm basin at 0.968-0.979 (walk 3: 4.68 -> 1.30 mm, clean4 1004: 4.75 -> 1.93, clean4 2002:
    # 2.98 -> 2.69 with the restarts; session 11, bench/results/accuracy_cpu_*_s11_*.json); the good fits below
    # it (clean8 2005, 0.969) pay one round for nothing. The gate is the lower of this and
    # warpfit.fitting.escape.quantisation_iou(masks) (a 4 x 160 px A-pose fitted to 3.7 mm: IoU 0.972, gate 0.954)
    "shape_frames": 6,  # tracking: the first this many frames are held, their shape fitted together (each frame
    # with its own pose, pose + shape over all of them, coarse to fine: warpfit.fitting.optimize.fit_sequence), kept when
    # their summed Eq. 5 is lower, and the rest of the sequence is tracked with that shape; 0 or 1: the first
    # frame's shape. One frame's silhouettes leave the shape loosely determined (4 cameras above all); six walk
    # frames at 25 fps fix it better (SEQUENCE_SHAPE_NOTE)
    "shape_stride": 1,  # ... taken every this many frames (frames 0, s, 2s, ...; those between them are tracked
    # after the joint fit, with its shape), for captures whose consecutive frames barely differ. 4-camera walks at
    # 100 fps (CPU, 1004 px, current tracking): seed 3 2.60 mm (stride 1) vs 2.64 (2); seed 1001 0.92 vs 0.96 (4);
    # with the earlier tracking 3.15 / 2.84 and 1.10 / 0.99 (README, bench/results/*100fps*_s13.json)
    "shape": None,  # the subject's shape, known from an earlier fit: (S,) PCA coefficients, or the path of that
    # fit's output folder, summary.json or a frame's params.json (`warpfit fit --shape-from`; refused when it
    # names another body model: warpfit.fileio.read_shape): held fixed; every frame fits the pose alone
    # (first frames: IK with that body, the pose coarse to fine, restarts from it) and no shape window is fitted
    "reinit_drop": 0.03,  # tracked frame whose mean IoU falls this far below the first frame's: re-initialise
    "reinit_full": "auto",  # ... from its own skeleton with the sequence's shape, and also by the whole
    # first-frame pipeline (shape included); the lowest Eq. 5 is kept and tracked on (a re-initialisation only
    # below REINIT_GAIN x the tracked fit's). "auto": the whole pipeline only when the shape is fitted, not with
    # a known one (option shape), where it is not part of what went wrong: 7 lost frames over 11 runs with one
    # (noisywalk4 1001-1005, noisy4 2001-2003; session 15), none kept it, 30-75 s each on the CPU; True / False:
    # always / never
    "track_predict": False,  # also try the pose extrapolated from the last two frames (constant velocity) as the
    # tracking start; the one with the lower Eq. 5 at the coarsest level is fitted. Off: on 10-frame walks (8 x 1004,
    # CPU) it chose the prediction every time (start Eq. 5 ~50x lower) but the tracked fits stopped sooner and ended
    # a little worse: seed 1001 1.06 vs 1.01 mm mean surface error at 13 % less time, seed 1002 1.47 vs 1.37 mm
    # (worst frame 1.77 vs 1.46) at the same time
    "overlays": True,  # write overlay/<cam>.png
    "overlay_size": 1004,  # longest side of an overlay, pixels
    "body_image": True,  # write body.png: the fitted body shaded, from its front and its left (warpfit.output.render)
    "evaluate": True,  # compare with the capture's gt/ when it has one (metrics["ground_truth"])
    "gt_samples": 20000,  # surface samples per mesh for the ground-truth surface distance
}


@dataclass
class FrameResult:
    """The fit of one frame.

    frame: frame number; vertices: (V, 3) float64 metres, world frame; faces: (F, 3) int32; joints: canonical
    16 joints, name -> (3,) metres; shape: (20,) PCA coefficients (units of sigma); pose: (J, 3) axis-angle
    local rotations (radians), pose[0] the root; translation: (3,) metres; metrics: dict with
    ``objective`` ({stage: {"smooth": E_smooth, "eq5": the paper's Eq. 5 on rasterized masks, "level": the
    pyramid factor both were taken at}}, stages ik, pose, shape, refine or track), ``iou`` ({camera: float}),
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

    def run_extra(self, name, fn, *args, **kwargs):
        """run() for a stage the bar's total did not count (one that runs only when needed)."""
        if self.bar is not None:
            self.bar.total += 1
            self.bar.refresh()
        return self.run(name, fn, *args, **kwargs)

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
    from ..validate import check_factor, check_fraction, is_whole

    for k in ("hypothesis_ratio", "hypothesis_prune"):
        if opts[k] is not None or k == "hypothesis_ratio":
            opts[k] = check_factor(f"fit: option '{k}'", opts[k])
    if opts["escape"] not in (False, True, "auto"):
        raise InputError(f"fit: option 'escape' expects False, True or 'auto' but got {opts['escape']!r}")
    opts["escape_iou"] = check_fraction("fit: option 'escape_iou'", opts["escape_iou"])
    for k, low in (("shape_frames", 0), ("shape_stride", 1)):
        if not is_whole(opts[k], low):
            raise InputError(f"fit: option '{k}' expects a whole number >= {low} but got {opts[k]!r}")
        opts[k] = int(opts[k])
    if isinstance(opts["shape"], (str, os.PathLike)):  # read once the model is loaded (read_shape checks it)
        opts["shape"] = Path(opts["shape"])
    elif opts["shape"] is not None:
        from ..validate import check_shape_coefficients

        opts["shape"] = check_shape_coefficients("fit: option 'shape'", opts["shape"])
    if opts["reinit_full"] not in (False, True, "auto"):
        raise InputError(f"fit: option 'reinit_full' expects False, True or 'auto' but got {opts['reinit_full']!r}")
    if opts["skeleton_recarve"] not in (False, True, "both"):
        raise InputError(f"fit: option 'skeleton_recarve' expects False, True or 'both' but got "
                         f"{opts['skeleton_recarve']!r}")
    return opts


def _frames_of(capture, frames) -> list[int]:
    if frames is None:
        return list(capture.frames)
    if isinstance(frames, str):
        from ..capture.frames import parse_frames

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
    through the :class:`~warpfit.capture.folder.Capture` interface; ``cameras`` picks a subset by name."""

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
    from ..capture.folder import Capture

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
        return stages.read_gt(capture.root, frame)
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
    :func:`warpfit.fileio.atomic_write`) in OUT/, OUT/<frame>/ and OUT/<frame>/overlay/. Returns the count."""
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


# --- one frame ---------------------------------------------------------------------------------------------

def final_eq5(objective: dict):
    """Eq. 5 at the end of a frame's last optimiser stage, from ``FrameResult.metrics["objective"]`` (None when
    the frame has none)."""
    for stage in ("sequence", "refine", "shape", "pose", "track"):
        if (objective.get(stage) or {}).get("eq5") is not None:
            return float(objective[stage]["eq5"])
    return None


def _fit_first_frame(model, masks, cameras, skels, opts, device, st, up=None):
    """The whole first-frame pipeline on one frame's masks (K, H, W) and K cameras from its skeletons (one or,
    with skeleton_recarve="both", two): IK, the pose alone, shape, pose + shape, coarse to fine, then (option
    ``escape``) restarts out of a wrong basin, timed by ``st`` (:class:`_Stages`); up: (3,) world up or None.
    Returns (the skeleton kept, its IK info, metrics["objective"], (shape, pose,
    translation))."""
    objective = {}
    # option shape (a subject's known shape): IK with that body, the pose alone at every level, restarts too
    known = opts["shape"]
    iks = st.run("ik", lambda: [stages.stage_ik(model, sk, masks, cameras, device, shape=known,
                                                fit_shape=known is None) for sk in skels])
    # pose alone at the coarsest level, from the best IK candidate and from close runners-up (a left/right or
    # labelling ambiguity the IK score cannot settle); the lowest Eq. 5 goes on to the shape fit (pose held,
    # the paper's Sec. 5) and the pose + shape refinement, coarse to fine. With two skeletons (the option
    # skeleton_recarve="both") each one's hypotheses go through the coarsest level on their own.
    fit_opts = dict(opts["fit_options"])
    levels = tuple(fit_opts.pop("pyramid", (4, 2, 1)))

    def hypotheses(p0, ik_info):
        ranked = ik_info.get("ranked") or [(ik_info.get("candidate", 0), None, p0)]
        best_score = ranked[0][1]
        return [ranked[0]] + [c for c in ranked[1:int(opts["hypotheses"])] if best_score is not None
                              and c[1] <= best_score * float(opts["hypothesis_ratio"])]

    shared = {}  # per-level objectives (distance fields, buffers) shared by every call on this frame
    coarse = levels[:1]
    user_iters = "max_iter" in fit_opts

    def extra(stage_iters, **kw):
        e = {"reselect_every": RESELECT, **fit_opts, "objectives": shared, **kw}
        if not user_iters:
            e["max_iter"] = stage_iters
        return e

    c0 = int(levels[0])

    def pose_fit(params0, reselect=None):  # the pose alone, at the coarsest level (reselect: see ESCAPE_RESELECT)
        kw = {} if reselect is None or "reselect_every" in fit_opts else {"reselect_every": reselect}
        return stages.stage_optimize(model, masks, cameras, params0, ("pose",),
                                     extra({("pose", c0): FIRST_FRAME_ITERS["pose"]}, pyramid=coarse, **kw), device)

    def shape_fit(params0):  # shape, then pose + shape, at the coarsest level
        return stages.stage_optimize(model, masks, cameras, params0, tuple(FIRST_FRAME_FIT),
                                     extra({("shape", c0): FIRST_FRAME_ITERS["shape"],
                                            ("pose_shape", c0): FIRST_FRAME_ITERS["pose_shape"]},
                                           pyramid=coarse), device)

    def align(hyps):  # the pose alone of every hypothesis
        tried = []
        for cand, score, params0 in hyps:
            r = pose_fit(params0)
            tried.append((float(r.eq5), cand, r))
        tried.sort(key=lambda x: x[0])
        return tried

    tries = st.run("pose", lambda: [align(hypotheses(*ik)) for ik in iks])
    # every hypothesis whose aligned pose explains the silhouettes about as well as the best one gets the
    # shape fit and the pose + shape refinement at the coarsest level too, and the lowest Eq. 5 after that
    # goes on: which start ends in the better minimum is only clear once the shape has moved (seed 1004:
    # Eq. 5 0.0260 vs 0.0250 after the pose alone, 0.0048 vs 0.0072 after the coarse refinement)

    def shape_fits(tried):
        out = []
        for e_pose, c, r in [x for x in tried if x[0] <= tried[0][0] * prune]:
            r2 = r if known is not None else shape_fit(stages.params_of(r))
            out.append((float(r2.eq5), c, r, r2))
        out.sort(key=lambda x: x[0])
        return out

    refine_stage = "pose_shape" if known is None else "pose"
    prune = opts["hypothesis_prune"]
    prune = float(prune) if prune is not None else (np.inf if len(skels) > 1 else 1.1)
    refines = st.run("shape", lambda: [shape_fits(tried) for tried in tries])  # known shape: nothing to do

    def finish(res_coarse):  # pose + shape at the finer levels, from a coarse fit
        if len(levels) < 2:
            return res_coarse
        kw = {"pyramid": levels[1:], "step_reference": c0, "report_start": False}
        iters = {int(lv): FINE_ITERS.get(int(lv), 80) for lv in levels[1:]}
        return stages.stage_optimize(model, masks, cameras, stages.params_of(res_coarse), (refine_stage,),
                                     extra(iters, **kw), device)

    # with two skeletons both best starts are refined and the lower Eq. 5 at the finest level is kept: the
    # coarsest level's Eq. 5 picked the worse one on two of ten 4-camera seeds (2005: 0.0038 vs 0.0041 at
    # 1/4 size, 0.00037 vs 0.00028 at full size), the finest one's matched the surface error on all ten
    finals = st.run("refine", lambda: [finish(r[0][3]) for r in refines])
    best = int(np.argmin([float(r.eq5) for r in finals]))
    skel, (p0, ik_info), tried, refined, res = skels[best], iks[best], tries[best], refines[best], finals[best]
    if len(skels) > 1:  # reported with the IK assignment (metrics["objective"]["ik"]["assignment"])
        ik_info = {**ik_info, "skeleton": "recarved" if best else "hull",
                   "skeleton_eq5": {"hull": float(finals[0].eq5), "recarved": float(finals[1].eq5)}}
    _, cand, res_pose, res_coarse = refined[0]

    def coarse_fit(params0):  # a restart goes through the coarsest level as a hypothesis does: (pose, shape) fits
        if known is not None:  # from the known shape, not the mean one
            r_pose = pose_fit((np.asarray(known, np.float64).copy(), *params0[1:]), ESCAPE_RESELECT)
            return r_pose, r_pose
        r_pose = pose_fit(params0, ESCAPE_RESELECT)
        return r_pose, shape_fit(stages.params_of(r_pose))

    def ik(joints):
        return stages.stage_ik(model, types.SimpleNamespace(joints=joints), masks, cameras, device, shape=known,
                               fit_shape=known is None)[0]

    def escape():  # rounds of restarts from the fit (warpfit.fitting.escape), then the finer levels from the best
        from ..fitting.escape import escape_starts

        current, e_cur, found, rounds = stages.params_of(res), float(refined[0][0]), None, []
        for _ in range(ESCAPE_ROUNDS):
            fits = [(name, *coarse_fit(p)) for name, p in escape_starts(model, current, ik=ik, up=up)]
            tried = sorted(((float(r.eq5), name, r) for name, _, r in fits), key=lambda x: x[0])
            rounds.append({"eq5_start": e_cur, "tried": {name: e for e, name, _ in tried},
                           "tried_pose": {name: float(r.eq5) for name, r, _ in fits}})
            if not tried[0][0] < ESCAPE_GAIN * e_cur:
                break
            e_cur, found = tried[0][0], tried[0][2]
            rounds[-1]["taken"] = tried[0][1]
            current = stages.params_of(found)
        info = {"rounds": rounds, "taken": [r["taken"] for r in rounds if "taken" in r], "eq5_before": float(res.eq5)}
        if found is None:
            return None, {**info, "eq5_after": None, "kept": False, "eq5": None}
        final = finish(found)
        kept = bool(final.eq5 < res.eq5)  # "eq5": the frame's Eq. 5 after this step (the report's column)
        return final, {**info, "eq5_after": float(final.eq5), "kept": kept, "eq5": float(final.eq5) if kept else None}

    escape_info, gate = None, None
    if opts["escape"] is not False:  # escape=False: no gate to compute
        from ..fitting.escape import quantisation_iou

        gate = min(float(opts["escape_iou"]), quantisation_iou(masks))  # small silhouettes: a lower IoU is good
    if opts["escape"] is True or (opts["escape"] == "auto" and float(np.mean(res.iou)) < gate):
        escaped, escape_info = st.run_extra("escape", escape)
        escape_info["gate_iou"] = gate
        if escape_info["kept"]:
            res = escaped
    objective["ik"] = {"smooth": None, "eq5": None, "level": None}
    hist = getattr(res_pose, "history", [])
    if hist:
        objective["ik"] = {"smooth": float(hist[0].smooth_start), "eq5": float(hist[0].eq5_start),
                           "level": int(hist[0].level)}
    objective["pose"] = {**stages.split_history(res_pose, {"pose": "pose"})[0].get("pose", {}),
                         "hypotheses": [{"candidate": c, "eq5": e} for e, c, _ in tried],
                         "refined": [{"candidate": c, "eq5": e} for e, c, _, _ in refined]}
    if cand != ik_info.get("candidate"):
        ik_info = {**ik_info, "candidate": cand, "joints": None}
    if known is None:
        objective.update(stages.split_history(res_coarse, FIRST_FRAME_FIT)[0])
    objective["ik"]["assignment"] = {k: v for k, v in ik_info.items() if k not in ("joints", "ranked")}
    if res is not res_coarse:
        objective.update(stages.split_history(res, {refine_stage: "refine"})[0])
    if escape_info is not None:  # after the stages it follows (the report's columns keep the stage order)
        objective["escape"] = escape_info
    return skel, ik_info, objective, stages.params_of(res)


def _fit_frame(capture, frame, model, cameras, device, opts, state, bar, ref_iou=None, predicted=None):
    """Run the stages of one frame. state: None (full pipeline) or (shape, pose, translation) to track from;
    ref_iou: the sequence's first mean IoU (a tracked frame far below it is re-initialised); predicted: None or
    a second tracking start (see :func:`predict_state`), fitted instead of ``state`` when it explains the
    silhouettes better at the coarsest level.

    Returns (FrameResult, cameras used, observed masks (K', H, W), fitted masks (K', H, W), skeleton document,
    stage timer); cameras with an empty mask this frame are left out (warpfit.validate.check_usable_masks).
    """
    from ..validate import check_usable_masks

    st = _Stages(bar, frame)

    def load():
        m = capture.masks(frame)
        if opts["clean_masks"]:
            m = stages.clean_masks(m)
        keep, warns = check_usable_masks(m, [c.name for c in cameras], where=f"frame {frame:06d}")
        for w in warns:
            warnings.warn(w, stacklevel=4)
        if len(keep) < len(cameras):
            return m[keep], [cameras[i] for i in keep], warns
        return m, list(cameras), warns

    masks, cameras, frame_warnings = st.run("masks", load)

    def hull():  # and, with clean_masks, the masks' pieces the hull does not explain dropped (a one-view blob)
        grid, v, f = stages.stage_hull(masks, cameras, opts, device)
        kept = stages.drop_unsupported_pieces(masks, cameras, v, f, device) if opts["clean_masks"] else masks
        return grid, v, f, kept

    grid, hull_v, hull_f, masks = st.run("hull", hull)
    up = getattr(capture, "up", None)

    def skeleton():
        try:
            return stages.stage_skeletons(grid, up, device, masks, cameras, opts, first=state is None)
        except WarpfitError as exc:
            if state is None:
                raise
            warnings.warn(f"frame {frame:06d}: hull skeleton failed ({exc}); tracking goes on without it",
                          stacklevel=3)
            return [None]

    skels = st.run("skeleton", skeleton)
    skel = skels[0]
    objective = {}

    if state is None:
        skel, ik_info, objective, params = _fit_first_frame(model, masks, cameras, skels, opts, device, st, up)
        tracking = False
    else:
        # tracking starts next to the answer: the stop rules it was timed with (15 s a frame vs ~50 s for a first
        # frame), i.e. the absolute ftol test and no evaluation cap; in reselect rounds (TRACK_ITERS_NOTE)
        track_opts = {"normalize": False, "eval_factor": None, "reselect_every": TRACK_RESELECT,
                      "max_iter": dict(TRACK_ITERS), **opts["track_options"]}

        def track():
            opts_t = dict(track_opts)
            if predicted is not None:
                opts_t["alternatives"] = [predicted]
            res = stages.stage_optimize(model, masks, cameras, state, ("pose",), opts_t, device)
            obj, _ = stages.split_history(res, {"pose": "track"})
            if predicted is not None:
                obj["track"]["start"] = "predicted" if getattr(res, "start", 0) == 1 else "previous"
            best, best_obj = res, obj
            lost = ref_iou is not None and float(np.mean(res.iou)) < ref_iou - float(opts["reinit_drop"])
            if skel is not None and lost:
                # tracking lost (fast motion, a bad frame): start again from this frame's own skeleton with the
                # sequence's shape, keep whichever explains the silhouettes better (by REINIT_GAIN)
                p0, ik_info = stages.stage_ik(model, skel, masks, cameras, device, shape=state[0],
                                              fit_shape=opts["shape"] is None)
                p0 = (state[0], p0[1], p0[2])
                res2 = stages.stage_optimize(model, masks, cameras, p0, ("pose",), track_opts, device)
                e_tracked = float(res.eq5)
                tried = {"eq5_tracked": e_tracked, "eq5_skeleton": float(res2.eq5), "eq5_full": None}
                if res2.eq5 < REINIT_GAIN * e_tracked:
                    best, best_obj = res2, {"track": {**stages.split_history(res2, {"pose": "track"})[0]["track"],
                                                      "reinitialised": True}}
                if opts["reinit_full"] is True or (opts["reinit_full"] == "auto" and opts["shape"] is None):
                    # and the whole first-frame pipeline on this frame, shape included: after a poor first frame
                    # the sequence's shape is part of what went wrong (4-camera walk seed 1002, frame 3: 5.2 mm
                    # re-initialised with it, 1.9 mm fitted on its own); the later frames track the one kept
                    # (this frame's masks, hull and skeleton as they are; the re-carved skeleton too, as on a
                    # first frame)
                    try:
                        skels_full = stages.stage_skeletons(grid, up, device, masks, cameras, opts, first=True,
                                                            tracked_skeleton=skel)
                        _, _, full_obj, full_params = _fit_first_frame(model, masks, cameras, skels_full, opts,
                                                                       device, _Stages(None, frame), up)
                        e = final_eq5(full_obj)
                    except WarpfitError as exc:  # e.g. an optimiser failure: keep the tracked fit
                        warnings.warn(f"frame {frame:06d}: full re-initialisation failed ({exc})", stacklevel=3)
                        e = None
                    tried["eq5_full"] = e
                    if e is not None and e < min(float(best.eq5), REINIT_GAIN * e_tracked):
                        best = types.SimpleNamespace(shape=full_params[0], pose=full_params[1],
                                                     translation=full_params[2], eq5=e)
                        best_obj = {"track": {**(full_obj.get("refine") or {}), "eq5": e, "reinitialised": "full"}}
                best_obj["track"]["lost"] = tried  # what the re-initialisations reached (kept or not)
            return best, best_obj

        res, obj = st.run("track", track)
        objective.update(obj)
        params = stages.params_of(res)
        tracking = True

    shape, pose, trans = params
    body = model.forward(shape=shape, pose=pose, translation=trans)
    fitted, ious = _fitted_masks(body, model, cameras, masks, device)
    hull_joints, doc = {}, {"error": "no skeleton (extraction failed on this frame)"}
    if skel is not None:
        hull_joints = stages.skeleton_joints(skel)
        chosen = getattr(skel, "chosen", None)
        if state is None:
            pick = ik_info["candidate"]
        else:  # tracking: the candidate labelled like the tracked body (left stays left through the sequence)
            cands = list(getattr(skel, "candidates", None) or [hull_joints])
            fitted_j = body.canonical_joints
            pick = int(np.argmin([np.mean([np.linalg.norm(np.asarray(c[n]) - fitted_j[n]) for n in fitted_j if n in c]
                                          or [np.inf]) for c in cands]))
        if chosen is not None and getattr(skel, "candidates", None) and pick != chosen:
            import dataclasses

            cand = skel.candidates[pick]
            skel = dataclasses.replace(skel, chosen=pick, chosen_by="silhouette" if state is None else "tracking",
                                       points=cand, joints={n: cand[n] for n in skel.joints})
            hull_joints = stages.skeleton_joints(skel)
        doc = stages.skeleton_doc(skel)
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


def _fitted_masks(body, model, cameras, masks, device):
    """The fitted body's silhouettes (K, H, W) uint8 on the frame of ``masks`` and their IoU (K,) with them."""
    from ..metrics import iou as mask_iou
    from ..ops import rasterize_masks

    fitted = rasterize_masks(body.vertices, model.faces, cameras, device=device)
    if fitted.shape != masks.shape:  # cameras of different sizes: compare on the padded frame
        pad = np.zeros(masks.shape, np.uint8)
        pad[:, : fitted.shape[1], : fitted.shape[2]] = fitted[:, : masks.shape[1], : masks.shape[2]]
        fitted = pad
    return fitted, mask_iou(fitted, masks)


def _refit_shape(held, model, device):
    """The joint shape fit of option ``shape_frames`` over the held frames [(FrameResult, cameras, masks, fitted,
    skeleton document, stage timer)]: pose + shape of all of them together (warpfit.fitting.optimize.fit_sequence), kept
    when the frames' summed Eq. 5 at full size is lower. Updates the results (and their fitted masks) in place
    and records metrics["objective"]["sequence"] in each."""
    frames = [(used, masks, stages.params_of(r)) for r, used, masks, *_ in held]
    numbers = [int(h[0].frame) for h in held]
    try:
        fit = stages.stage_sequence(model, frames, SEQUENCE_PYRAMID, SEQUENCE_ITERS, device)
    except WarpfitError as exc:  # e.g. an optimiser failure: the frames as tracked
        warnings.warn(f"frames {numbers[0]:06d}-{numbers[-1]:06d}: joint shape fit failed ({exc}); "
                      "the frames stay as tracked", stacklevel=3)
        for r, *_ in held:
            r.metrics["objective"]["sequence"] = {"frames": numbers, "kept": False, "eq5": None,
                                                  "error": " ".join(str(exc).split())}
        return
    before, after = float(np.sum(fit.eq5_start)), float(np.sum(fit.eq5))
    kept = bool(after < before)
    info = {"frames": numbers, "kept": kept, "eq5_frames_before": before, "eq5_frames_after": after,
            "level": int(SEQUENCE_PYRAMID[-1])}
    for i, item in enumerate(held):
        r, used, masks = item[0], item[1], item[2]
        r.metrics["objective"]["sequence"] = {**info, "eq5_before": float(fit.eq5_start[i]),
                                              "eq5": float(fit.eq5[i]) if kept else None}
        if not kept:
            continue
        r.shape, r.pose, r.translation = fit.shape.copy(), fit.poses[i].copy(), fit.translations[i].copy()
        body = model.forward(shape=r.shape, pose=r.pose, translation=r.translation)
        r.vertices = np.asarray(body.vertices, np.float64)
        r.joints = {k: np.asarray(v, np.float64) for k, v in body.canonical_joints.items()}
        fitted, ious = _fitted_masks(body, model, used, masks, device)
        item[3] = fitted
        r.metrics["iou"] = {c.name: float(v) for c, v in zip(used, ious)}
        r.metrics["mean_iou"] = float(np.mean(ious))


def _write_frame(out: Path, result: FrameResult, capture, cameras, masks, fitted, skeleton_doc, opts,
                 device=None) -> None:
    """OUT/<frame>/... except params.json (the caller writes it last: the frame's completion marker)."""
    from ..fileio import write_json, write_ply, write_png
    from ..output.report import overlay

    d = out / result.folder
    d.mkdir(parents=True, exist_ok=True)
    marker = d / "params.json"
    if marker.exists():  # rewriting a frame: it is not complete until its new params.json lands
        marker.unlink()
    write_ply(d / "visual_hull.ply", result.hull_vertices, result.hull_faces)
    write_json(d / "hull_skeleton.json", skeleton_doc)
    write_ply(d / "body.ply", result.vertices, result.faces)
    write_json(d / "joints.json", stages.jsonable_joints(result.joints))
    if opts["body_image"]:
        from ..output.render import body_picture

        up = getattr(capture, "up", None)
        write_png(d / "body.png", body_picture(result.vertices, result.faces, result.joints,
                                               (0.0, 0.0, 1.0) if up is None else up, device=device))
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
    from ..fileio import read_ply

    d = out / f"{frame:06d}"
    try:
        p = json.loads((d / "params.json").read_text())
        for key in ("mode", "cameras", "shape_source", "model"):
            default = {"shape_source": "fitted", "model": meta.get("model")}.get(key)  # files from before the keys
            if key in meta and p.get(key, default) != meta[key]:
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
    from .. import __version__
    from ..body.model import BodyModel
    from ..runtime import device_name, resolve_device

    opts = _check_options(options)
    capture = _open_capture(capture_or_path, cameras)
    frame_list = _frames_of(capture, frames)
    if resume and out is None:
        raise InputError("fit: resume=True needs an output folder (out=...)")
    out_dir = None if out is None else check_out_folder(out, capture)
    dev = resolve_device(device)
    model = BodyModel.load() if model is None else model
    if isinstance(opts["shape"], Path):
        from ..fileio import read_shape

        opts["shape"] = read_shape(opts["shape"], model)
    if opts["shape"] is not None and len(opts["shape"]) != int(model.num_shape):
        raise InputError(f"fit: option 'shape' has {len(opts['shape'])} coefficients but the body model has "
                         f"{int(model.num_shape)}")
    if out_dir is not None:
        sweep_temp_files(out_dir)  # a killed run's half-written files (never under a final name)
    cams = list(capture.cameras)
    mode = "independent" if independent else "tracking"
    meta = {"mode": mode, "cameras": [c.name for c in cams], "device": device_name(dev), "warpfit": __version__,
            "shape_source": "fitted" if opts["shape"] is None else "given", "model": model.fingerprint}

    done = {f for f in frame_list if resume and _frame_complete(out_dir / f"{f:06d}")}
    # options shape_frames / shape_stride: the window's frames (every stride-th frame from the first) are fitted
    # first (the first in full, each next one tracked from the one before), their shape fitted together, and
    # then the sequence goes in frame order from the first: the window's frames written as refitted, the frames
    # between them tracked from their predecessor with the new shape. A run stopped before every window frame
    # was written fits the window again on resume (the same results as a run that was never stopped).
    window = [] if independent or opts["shape"] is not None else \
        frame_list[::int(opts["shape_stride"])][:int(opts["shape_frames"])]
    hold = len(window) > 1 and not all(f in done for f in window)
    if hold:
        done -= set(window)
    todo = [f for f in frame_list if f not in done]
    n_stages = sum(len(FULL_STAGES) if (independent or i == 0) else len(TRACK_STAGES) for i, _ in enumerate(todo))
    bar = _progress_bar(n_stages + int(hold), progress and bool(todo))
    light: list = []  # what the summary needs of each frame (no meshes)
    first_shape = ref_iou = None
    state = None
    recent: list = []  # (frame, state) of the last two frames fitted or loaded, for the motion prediction
    refitted: dict = {}  # frame -> [FrameResult, cameras, masks, fitted, skeleton doc, stage timer] of the window
    finished = False

    def complete(r, used, masks, fitted, doc, st):  # ground truth, then the frame's files (params.json last)
        r.metrics["total_s"] = float(sum(st.times.values()))
        if opts["evaluate"]:
            gt = _ground_truth(capture, r.frame)
            if gt is not None:
                t0 = time.perf_counter()
                r.metrics["ground_truth"] = stages.evaluate_against(r.vertices, r.faces, r.joints, r.hull_vertices,
                                                                    r.hull_faces, gt, int(opts["gt_samples"]))
                r.metrics["evaluate_s"] = time.perf_counter() - t0
        if out_dir is not None:
            from ..fileio import write_json

            st.run("outputs", _write_frame, out_dir, r, capture, used, masks, fitted, doc, opts, dev)
            r.metrics["total_s"] = float(sum(st.times.values()))
            write_json(out_dir / r.folder / "params.json", params_record(r, meta))  # last: frame complete
        elif bar is not None:
            bar.update(1)

    def follow(r, recent):  # the tracking state after frame r, and the last two frames for the prediction
        state = (r.shape, r.pose, r.translation)
        return state, (recent + [(r.frame, state)])[-2:]

    def fit_one(f, state, recent, ref_iou):
        predicted = None
        if not independent and opts["track_predict"]:
            predicted = predict_state(recent, f)
        return list(_fit_frame(capture, f, model, cams, dev, opts, None if independent else state, bar, ref_iou,
                               predicted=predicted))

    try:
        if hold:
            held: list = []
            for f in window:  # each held frame tracks from the one before as fitted
                held.append(fit_one(f, state, recent, ref_iou))
                state, recent = follow(held[-1][0], recent)
                if ref_iou is None:
                    ref_iou = held[-1][0].metrics["mean_iou"]
            held[-1][5].run("sequence", _refit_shape, held, model, dev)
            refitted = {item[0].frame: item for item in held}
            del held
            state, recent, ref_iou = None, [], None  # the pass below follows the frames in order from the first
        for f in frame_list:
            if f in done:
                r = _load_frame(out_dir, f, model, meta)
            else:
                item = refitted.pop(f, None) or fit_one(f, state, recent, ref_iou)
                complete(*item)
                r = item[0]
                del item
                # glibc keeps a frame's freed NumPy/Warp temporaries resident (RSS steps of
                # ~45 MB over a sequence, malloc's bytes in use flat); malloc_trim(0) hands them back, ~ms/frame
                from ..memory import release_host_memory

                release_host_memory()
            if not independent:
                state, recent = follow(r, recent)
            if first_shape is None:
                first_shape, ref_iou = r.shape, r.metrics["mean_iou"]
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
            from ..output.report import build_summary, write_report

            root = getattr(capture, "root", None)
            summary = build_summary(light, capture=str(Path(root).resolve()) if root is not None else "<memory>",
                                    out=str(out_dir), device=meta["device"], cameras=meta["cameras"], mode=mode,
                                    options=dict(opts), sequence_shape=None if independent else first_shape,
                                    model=meta["model"])
            write_report(out_dir, summary)


# per-joint change (radians of axis-angle) between two frames above which that joint is not extrapolated: axis-angle
# differences stop being rotation rates near the pi wrap and for large motions
_PREDICT_MAX_STEP = 0.5


def predict_state(history, frame):
    """Constant-velocity prediction of the body at ``frame`` from the last two tracked frames.

    history: [(frame, (shape (S,), pose (J, 3), translation (3,))), ...] (the last two used). Returns (shape,
    pose, translation) with pose and translation extrapolated linearly in the frame number (the shape kept), or
    None when there are fewer than two frames or the frames are not evenly spaced (a gap, a restart).
    Joints whose axis-angle moved more than ``_PREDICT_MAX_STEP`` rad keep their last value."""
    if len(history) < 2:
        return None
    (f0, (_, p0, t0)), (f1, (a1, p1, t1)) = history[-2], history[-1]
    if not f1 - f0 > 0 or frame - f1 != f1 - f0:
        return None
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    dp = p1 - p0
    dp[np.linalg.norm(dp, axis=1) > _PREDICT_MAX_STEP] = 0.0
    t1 = np.asarray(t1, np.float64)
    return (np.asarray(a1, np.float64).copy(), p1 + dp, t1 + (t1 - np.asarray(t0, np.float64)))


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

    capture_or_path: a capture folder (FORMATS.md), an opened :class:`~warpfit.capture.folder.Capture`, or an
    in-memory capture (:class:`warpfit.synth.SynthCapture`); frames: None (all), a spec like ``"0:10"`` /
    ``"0,5,9"``, an int, or a list of ints; cameras: subset of camera names (list or ``"cam00,cam01"``);
    device: ``"cpu"``, ``"cuda"``, ... (None: Warp's default); out: output folder (nothing is written without
    it); resume: skip frames whose folder in ``out`` is complete (tracking continues from the last complete
    frame's params.json); independent: fit each frame on its own (the paper) instead of tracking one shape
    through the sequence; progress: a tqdm bar on stderr; model: a loaded :class:`~warpfit.body.model.BodyModel`
    (default: the bundled one); options: see ``DEFAULT_OPTIONS``.

    Returns one :class:`FrameResult` per frame, in frame order. :func:`fit_iter` yields them one by one.
    """
    return list(fit_iter(capture_or_path, frames, cameras=cameras, device=device, out=out, resume=resume,
                         independent=independent, progress=progress, model=model, **options))
