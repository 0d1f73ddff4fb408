"""``warpfit.fit(capture, frames, ...)``: every frame of a capture through the stages, state carried between frames.

Frame 0 (the first one asked for) runs the whole first-frame pipeline (:mod:`warpfit.pipeline.first_frame`); each
later frame starts from the previous frame's pose and keeps its shape (:mod:`warpfit.pipeline.tracking`) unless
``independent=True``, which fits every frame on its own as the paper does. That shape is first fitted to the first
``shape_frames`` frames together (:mod:`warpfit.pipeline.shape_window`; they are held back until then). A subject's
known shape (option ``shape``, ``warpfit fit --shape-from``) is held through all of it: the IK solves with that body,
the fits move the pose alone, no shape window runs, and a lost frame is re-initialised from its skeleton only.

Outputs (docs/FORMATS.md) are written only when ``out`` is given, each file atomically and ``params.json`` last, so a
frame folder with a ``params.json`` is complete and ``resume=True`` skips it.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

from .. import __version__
from ..body.model import DEFAULT_SHAPE_COMPONENTS, BodyModel
from ..body.params import BodyParams
from ..capture.folder import Capture
from ..capture.frames import parse_frames
from ..capture.ground_truth import errors_against, read_ground_truth
from ..capture.memory import MemoryCapture
from ..errors import InputError, boundary
from ..fileio import read_shape, write_json
from ..hull.camera_check import precheck
from ..memory import release_host_memory
from ..output import files
from ..output.report import build_summary, write_report
from ..output.lock import RunLock
from ..output.motion import write_run_motion
from ..runtime import device_name, resolve_device
from . import frame as frame_stages
from . import quality, refine
from .options import FitOptions
from .records import FrameRecord, FrameResult, FrameSummary
from .resume import load_frame, read_start
from .shape_window import refit_shape
from .timer import FIRST_FRAME_STAGES, TRACKED_FRAME_STAGES, progress_bar
from .tracking import RECENT_FRAMES, predict_state


def fit(capture_or_path, frames=None, *, cameras=None, device=None, out=None, resume: bool = False,
        independent: bool = False, progress: bool = True, model=None, calibration=None, units=None, resized=None,
        up=None, masks=None, start=None, **options) -> list[FrameResult]:
    """Fit the body model to the silhouettes of ``frames`` of a capture.

    capture_or_path: a capture folder (FORMATS.md), an opened :class:`~warpfit.capture.folder.Capture`, or an
    in-memory capture (:class:`warpfit.synth.SynthCapture`); frames: None (all), a spec like ``"0:10"`` /
    ``"0,5,9"``, an int, or a list of ints; cameras: subset of camera names (list or ``"cam00,cam01"``);
    device: ``"cpu"``, ``"cuda"``, ... (None: Warp's default); out: output folder (nothing is written without
    it); resume: skip frames whose folder in ``out`` is complete (tracking continues from the last complete
    frame's params.json); independent: fit each frame on its own (the paper) instead of tracking one shape
    through the sequence; progress: a tqdm bar on stderr; model: a loaded :class:`~warpfit.body.model.BodyModel`
    (default: the bundled one); calibration / units / resized / up / masks: how a capture folder's calibration,
    up axis and masks are read (:meth:`warpfit.capture.folder.Capture.open`); start: a neighbouring frame's fit to
    track from (:func:`fit_iter`); options: the fields of :class:`~warpfit.pipeline.options.FitOptions`.

    Returns one :class:`FrameResult` per frame, in frame order. :func:`fit_iter` yields them one by one.
    """
    return list(fit_iter(capture_or_path, frames, cameras=cameras, device=device, out=out, resume=resume,
                         independent=independent, progress=progress, model=model, calibration=calibration,
                         units=units, resized=resized, up=up, masks=masks, start=start, **options))


@boundary
def fit_iter(capture_or_path, frames=None, *, cameras=None, device=None, out=None, resume: bool = False,
             independent: bool = False, progress: bool = True, model=None, calibration=None, units=None,
             resized=None, up=None, masks=None, start=None, write_summary: bool = True, **options):
    """Like :func:`fit`, but a generator: yields each frame's :class:`FrameResult` as soon as it is done, so a
    long sequence never holds every frame's meshes. Only the per-frame metrics are kept for summary.json and
    report.html, written (with ``out``) when the iteration ends, or stops early (``break``/``close()``: the
    report then covers the frames done). An exception leaves no summary (rerun with ``resume=True``).

    start: a neighbouring frame's fit to track the first frame from instead of the first-frame pipeline (a chunk
    of a long sequence started warm): a :class:`FrameResult` or its ``params.json``; its shape is the sequence's
    and its mean IoU the lost test's reference (a ``(start, reference)`` pair: the references of the run it
    continues, from the params.json of that run's first frame), and no shape window is fitted. write_summary: False writes the frame folders only (a piece of a
    run whose summary is merged later, :mod:`warpfit.pipeline.distributed`).

    Arguments are checked (and the capture opened) at the first ``next()``.
    """
    check_arguments(capture_or_path, frames, cameras=cameras, device=device, out=out, resume=resume,
                    independent=independent, progress=progress, model=model)
    opts = FitOptions.from_kwargs(options)
    if start is not None and independent:
        raise InputError("fit: 'start' tracks from a neighbouring frame, 'independent' fits every frame on its own: "
                         "give one of them")
    start_ref = start_recent = None
    if isinstance(start, tuple):  # (params.json, the reference frame's params.json[, the recent frames' IoUs])
        start, start_ref, *rest = start
        start_recent = check_recent(rest[0]) if rest else None
    start = None if start is None else read_start(start)
    capture = open_capture(capture_or_path, cameras, calibration=calibration, units=units, resized=resized, up=up,
                           masks=masks)
    frame_list = frames_of(capture, frames)
    if resume and out is None:
        raise InputError("fit: resume=True needs an output folder (out=...)")
    dev = resolve_device(device)
    if model is None:
        model = BodyModel.load(shape_components=opts.shape_components or DEFAULT_SHAPE_COMPONENTS)
    if opts.shape_components is not None:  # the model's first N components
        if opts.shape_components > model.num_shape:
            raise InputError(f"fit: option 'shape_components' is {opts.shape_components} but the body model "
                             f"'{model.path}' holds {model.num_shape} (see 'warpfit model info')")
        model = model.truncated(opts.shape_components)
    if isinstance(opts.shape, Path):
        opts = opts.replace(shape=read_shape(opts.shape, model))
    if opts.shape is not None and len(opts.shape) != int(model.num_shape):
        raise InputError(f"fit: option 'shape' has {len(opts.shape)} coefficients but the body model has "
                         f"{int(model.num_shape)}")
    # the output folder last: it is made (and probed) only once every input has been accepted, and locked for the run
    refine.check_names(opts, capture, start)
    lock = RunLock()
    out_dir = None if out is None else files.check_out_folder(out, capture, frames=frame_list, resume=resume,
                                                              overlays=opts.overlays, lock=lock)
    try:
        if opts.camera_check:  # the check's cheap part, so a bad camera is named before minutes of fitting
            for line in precheck(capture, frame_list[0], device=dev):
                warnings.warn(line, stacklevel=2)
        if out_dir is not None:
            files.sweep_temp_files(out_dir)  # a killed run's half-written files (never under a final name)
        run = _Run(capture, model, list(capture.cameras), opts, dev, out_dir, independent)
        run.cameras, run.refine = refine.start_cameras(out_dir, resume, run.cameras,
                                                       refine.refine_names(opts, capture, frame_list[0], dev))
        run.refine_frames = refine.spread_frames(frame_list, opts.refine_frames)
        if start is not None:
            run.start_from(*start)
            if start_ref is not None:
                run.ref_iou, run.ref_hull_iou = reference_ious(start_ref)
            if start_recent is not None:
                run.recent_ious = start_recent
        yield from run.frames(frame_list, resume, progress, write_summary)
    finally:
        lock.release()


def check_arguments(capture_or_path, frames, *, cameras, device, out, resume, independent, progress, model) -> None:
    """The types of :func:`fit_iter`'s arguments, before any work: an InputError naming the argument."""
    def bad(name, expected, value):
        return InputError(f"fit: argument '{name}' expects {expected} but got {type(value).__name__} {value!r}"[:300])

    if not isinstance(capture_or_path, (str, os.PathLike)) and not hasattr(capture_or_path, "cameras"):
        raise bad("capture_or_path", "a capture folder's path or an opened capture", capture_or_path)
    if isinstance(capture_or_path, str) and not capture_or_path.strip():
        raise InputError("fit: argument 'capture_or_path' is an empty path: give the capture folder")
    if isinstance(frames, (bool, float, dict, bytes)) or (
            frames is not None and not isinstance(frames, (str, int, np.integer)) and not hasattr(frames, "__iter__")):
        raise bad("frames", "None, a spec like '0:10', an int or a list of ints", frames)
    if isinstance(frames, (list, tuple, np.ndarray)) and not all(
            isinstance(f, (int, np.integer)) and not isinstance(f, bool) for f in frames):
        raise bad("frames", "a list of ints", frames)
    if cameras is not None and (not isinstance(cameras, (str, list, tuple)) or (
            not isinstance(cameras, str) and not all(isinstance(c, str) for c in cameras))):
        raise bad("cameras", "None, 'cam00,cam01' or a list of camera names", cameras)
    if device is not None and not isinstance(device, str) and type(device).__name__ != "Device":
        raise bad("device", "None, 'cpu', 'cuda' or 'cuda:N'", device)
    if out is not None and not isinstance(out, (str, os.PathLike)):
        raise bad("out", "None or an output folder's path", out)
    for name, value in (("resume", resume), ("independent", independent), ("progress", progress)):
        if not isinstance(value, (bool, np.bool_)):
            raise bad(name, "True or False", value)
    if model is not None and not (isinstance(model, BodyModel) or all(
            hasattr(model, a) for a in ("forward", "faces", "num_shape"))):
        raise bad("model", "None or a loaded BodyModel", model)


def reference_ious(path) -> tuple:
    """(mean IoU, mean hull IoU or None) of a frame's params.json: the lost test's references it sets."""
    try:
        p = json.loads(Path(path).read_text())
        return float(p["mean_iou"]), mean_hull_iou(p)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: cannot take the lost test's references from it ({exc}); give a frame's "
                         "params.json of warpfit fit") from None


def check_recent(recent) -> list:
    """fit_iter's start[2]: [(mean IoU, hull mean IoU or None), ...] of the frames before (the lost test's second
    reference, :func:`~warpfit.pipeline.tracking.lost_threshold`), checked."""
    try:
        out = [(float(i), None if h is None else float(h)) for i, h in recent]
    except (TypeError, ValueError):
        raise InputError(f"fit: start's third item expects [(mean IoU, hull IoU or None), ...] but got "
                         f"{recent!r}") from None
    return out[-RECENT_FRAMES:]


def recent_of(metrics: dict) -> tuple:
    """A frame's entry of the recent window: (mean IoU, hull mean IoU or None)."""
    return float(metrics["mean_iou"]), mean_hull_iou(metrics)


def mean_hull_iou(metrics: dict) -> float | None:
    """The mean over cameras of a frame's hull IoU (metrics["hull_iou"]), or None when it was not taken."""
    return quality.mean_over_views(metrics.get("hull_iou") or {})


class _Run:
    """One call of :func:`fit_iter`: the frames in order, the state carried between them, the files."""

    def __init__(self, capture, model, cameras, opts: FitOptions, device, out_dir, independent: bool):
        self.capture, self.model, self.cameras, self.opts = capture, model, cameras, opts
        self.device, self.out_dir, self.independent = device, out_dir, independent
        self.mode = "independent" if independent else "tracking"
        self.meta = {"mode": self.mode, "cameras": [c.name for c in cameras], "device": device_name(device),
                     "warpfit": __version__, "shape_source": "fitted" if opts.shape is None else "given",
                     "model": model.fingerprint}
        if getattr(capture, "up", None) is not None:  # the frame the fit ran in (FORMATS.md "Up axis and floor")
            self.meta["up"] = [float(x) for x in np.ravel(capture.up)]
            self.meta["up_source"] = getattr(capture, "up_source", "") or "from the capture"
        self.bar = None
        # tracking state: the last frame's parameters, the last two (frame, params) for the motion prediction,
        # the sequence's first mean IoU (the lost test's reference), the sequence's shape
        self.state, self.recent, self.ref_iou, self.first_shape = None, [], None, None
        self.rest_offsets = None  # the first frame's detail layer, carried with the state
        self.ref_hull_iou = None  # the hull's mean IoU at the reference frame (None: the lost test without it)
        self.recent_ious = []  # recent_of() of the last RECENT_FRAMES frames (the lost test's second reference)
        self.ref_camera_iou = None  # ({camera: fitted IoU}, frame) of the sequence's first frame (camera_drop flag)
        self.warm = False
        self.refine, self.corrections = None, {}  # cameras a first frame refines (option refine_cameras), the result
        self.refine_frames = ()  # the frames it refines them over (option refine_frames)

    def start_from(self, frame: int, params: BodyParams, mean_iou: float) -> None:
        """Track the first frame from a neighbouring frame's fit (option ``start`` of :func:`fit_iter`)."""
        self.state, self.recent, self.ref_iou = params, [(frame, params)], mean_iou
        self.first_shape, self.warm = params.shape, True

    def window(self, frame_list) -> list:
        """The shape window's frames: every shape_stride-th frame from the first, shape_frames of them (none
        for independent fits or a known shape)."""
        if self.independent or self.opts.shape is not None or self.warm:
            return []
        return frame_list[::self.opts.shape_stride][:self.opts.shape_frames]

    def fit_one(self, frame: int) -> FrameRecord:
        predicted = None
        if not self.independent and self.opts.track_predict:
            predicted = predict_state(self.recent, frame)
        state = None if self.independent else self.state
        record = frame_stages.fit_frame(self.capture, frame, self.model, self.cameras, self.opts, self.device,
                                        state=state, bar=self.bar, ref_iou=self.ref_iou,
                                        ref_hull_iou=self.ref_hull_iou, recent=self.recent_ious, predicted=predicted,
                                        refine=self.refine if state is None else None,
                                        refine_frames=self.refine_frames,
                                        rest_offsets=self.rest_offsets)
        corrected = refine.adopt(self.cameras, record, self.out_dir, self.capture)
        if corrected is not None:  # held for every later frame
            self.cameras, self.refine = corrected, None
            self.corrections = record.result.metrics["objective"]["cameras"]["corrections"]
        return record

    def follow(self, result: FrameResult) -> None:
        """The tracking state after ``result``."""
        self.state = BodyParams(result.shape, result.pose, result.translation)
        self.rest_offsets = result.rest_offsets  # the detail layer (option detail) goes on with the sequence
        self.recent = (self.recent + [(result.frame, self.state)])[-2:]

    def remember(self, metrics: dict) -> None:
        """The recent window after a frame (the lost test's second reference)."""
        self.recent_ious = (self.recent_ious + [recent_of(metrics)])[-RECENT_FRAMES:]

    def complete(self, record: FrameRecord) -> None:
        """Ground truth, then the frame's files (params.json last)."""
        r, timer = record.result, record.timer
        r.metrics["total_s"] = float(sum(timer.times.values()))
        # the flags of the final fit (the shape window may have refitted it since), and a pose jump since the frame
        # tracked before this one
        flags = quality.frame_flags(r.metrics["iou"], r.metrics.get("hull_iou") or {}, r.shape,
                                    shape_fixed=self.opts.shape is not None)
        r.metrics["quality_flags"] = flags
        if r.metrics.get("tracking") and self.recent:
            jump = quality.pose_jump_flag(r.pose, self.recent[-1][1].pose, self.recent[-1][0], self.model.joint_names)
            flags += [jump] if jump else []
        if r.metrics.get("tracking") and self.ref_camera_iou is not None:
            drop = quality.camera_drop_flag(r.metrics["iou"], *self.ref_camera_iou)
            flags += [drop] if drop else []
        if flags:
            warnings.warn(quality.warning_line(r.frame, flags), stacklevel=2)
        if self.opts.evaluate:
            gt = ground_truth(self.capture, r.frame)
            if gt is not None:
                t0 = time.perf_counter()
                r.metrics["ground_truth"] = errors_against(r.vertices, r.faces, r.joints, r.hull_vertices,
                                                           r.hull_faces, gt, self.opts.gt_samples)
                r.metrics["evaluate_s"] = time.perf_counter() - t0
        if self.out_dir is not None:
            timer.run("outputs", files.write_frame, self.out_dir, record, self.capture, self.opts, self.device)
            r.metrics["total_s"] = float(sum(timer.times.values()))
            write_json(self.out_dir / r.folder / "params.json", files.params_record(r, self.meta))  # frame complete
        elif self.bar is not None:
            self.bar.update(1)

    def fit_window(self, window) -> dict:
        """The window's frames fitted (the first in full, each next one tracked from the one before) and their
        shape fitted together; frame -> FrameRecord, written later in frame order."""
        held = []
        for f in window:
            held.append(self.fit_one(f))
            self.follow(held[-1].result)
            if self.ref_iou is None:
                self.ref_iou = held[-1].result.metrics["mean_iou"]
                self.ref_hull_iou = mean_hull_iou(held[-1].result.metrics)
            self.remember(held[-1].result.metrics)
        held[-1].timer.run("sequence", refit_shape, held, self.model, self.device)
        self.state, self.recent, self.ref_iou = None, [], None  # the pass that follows starts from the first frame
        self.ref_hull_iou, self.recent_ious = None, []
        return {rec.result.frame: rec for rec in held}

    def frames(self, frame_list, resume: bool, progress: bool, write_summary: bool = True):
        out_dir = self.out_dir
        done = {f for f in frame_list if resume and files.frame_complete(out_dir / f"{f:06d}")}
        # a run stopped before every window frame was written fits the window again on resume (the same
        # results as a run that was never stopped)
        window = self.window(frame_list)
        hold = len(window) > 1 and not all(f in done for f in window)
        if hold:
            done -= set(window)
        todo = [f for f in frame_list if f not in done]
        n_stages = sum(len(FIRST_FRAME_STAGES) if (self.independent or i == 0) else len(TRACKED_FRAME_STAGES)
                       for i, _ in enumerate(todo))
        self.bar = progress_bar(n_stages + int(hold), progress and bool(todo))
        summaries: list = []
        finished = False
        try:
            refitted = self.fit_window(window) if hold else {}
            for f in frame_list:
                if f in done:
                    r = load_frame(out_dir, f, self.model, self.meta)
                else:
                    record = refitted.pop(f, None) or self.fit_one(f)
                    self.complete(record)
                    r = record.result
                    del record
                    # glibc keeps a frame's freed NumPy/Warp temporaries resident; malloc_trim hands them back
                    release_host_memory()
                if not self.independent:
                    self.follow(r)
                    self.remember(r.metrics)
                if self.first_shape is None:
                    self.first_shape, self.ref_iou = r.shape, r.metrics["mean_iou"]
                    self.ref_hull_iou = mean_hull_iou(r.metrics)
                    self.ref_camera_iou = (dict(r.metrics["iou"]), r.frame)
                summaries.append(FrameSummary(r.frame, r.shape, r.translation, r.metrics))
                try:
                    yield r
                except GeneratorExit:  # the caller stopped early: still report what was done
                    finished = True
                    raise
                del r
            finished = True
        finally:
            if self.bar is not None:
                self.bar.close()
            if finished and out_dir is not None and summaries and write_summary:
                root = getattr(self.capture, "root", None)
                summary = build_summary(summaries, capture=str(Path(root).resolve()) if root is not None else "<memory>",
                                        out=str(out_dir), device=self.meta["device"], cameras=self.meta["cameras"],
                                        mode=self.mode, options=self.opts.as_dict(),
                                        sequence_shape=None if self.independent else self.first_shape,
                                        model=self.meta["model"])
                if self.corrections:
                    summary["camera_refinement"] = self.corrections
                    summary["warnings"] = list(summary.get("warnings") or []) + refine.summary_lines(self.corrections)
                write_report(out_dir, summary)
                write_run_motion(out_dir, self.capture, self.model, [s.frame for s in summaries])


def open_capture(capture_or_path, cameras, **calibration_options):
    """A capture folder opened (with ``calibration``, ``units``, ``resized`` as :meth:`Capture.open` takes them),
    an opened one as it is, an in-memory one (synth) wrapped; cameras: a subset."""
    if isinstance(cameras, str):
        cameras = [c.strip() for c in cameras.split(",") if c.strip()]
    if isinstance(capture_or_path, (str, os.PathLike)):
        return Capture.open(capture_or_path, cameras=cameras, **calibration_options)
    if any(v is not None for v in calibration_options.values()):
        raise InputError("arguments 'calibration', 'units' and 'resized' apply to a capture folder, not an opened "
                         "capture: pass the folder's path")
    cap = capture_or_path
    if not hasattr(cap, "masks") or not hasattr(cap, "cameras") or not hasattr(cap, "frames"):
        raise InputError(f"argument 'capture_or_path' expects a capture folder or a Capture but got "
                         f"{type(capture_or_path).__name__}")
    if not callable(cap.masks):  # masks held in memory (synth)
        return MemoryCapture(cap, cameras)
    if cameras is not None:
        if getattr(cap, "root", None) is None:
            raise InputError("argument 'cameras' needs a capture opened from a folder")
        return Capture.open(cap.root, cameras=cameras, **getattr(cap, "open_options", {}))
    return cap


def frames_of(capture, frames) -> list[int]:
    """The frame numbers asked for, sorted, each in the capture."""
    if frames is None:
        return list(capture.frames)
    if isinstance(frames, str):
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


def ground_truth(capture, frame):
    """(vertices, faces, joints) of the capture's ground truth for ``frame``, or None."""
    if hasattr(capture, "ground_truth"):
        return capture.ground_truth(frame)
    if getattr(capture, "root", None) is not None:
        return read_ground_truth(capture.root, frame)
    return None
