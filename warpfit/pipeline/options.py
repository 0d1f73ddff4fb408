"""The pipeline's options: every default once, with the reason for it (the measurements: docs/DECISIONS.md)."""

from __future__ import annotations

import dataclasses
import inspect
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fitting.detail import DEFAULT_WEIGHT
from ..fitting.optimize import fit_frame
from ..validate import check_factor, check_fraction, check_shape_coefficients, is_whole

_CHOICES = {"skeleton_recarve": (False, True, "both"), "escape": (False, True, "auto"),
            "reinit_full": (False, True, "auto"), "hull_skeleton": ("first", "all")}
# fit_frame's keyword arguments the pipeline sets itself (what to fit, from where, on which device)
_SET_BY_THE_PIPELINE = ("shape", "pose", "translation", "phases", "optimize", "schedule", "device", "objectives",
                        "callback", "alternatives", "detail", "camera_weights")
_SOLVER_KEYWORDS = tuple(k for k, p in inspect.signature(fit_frame).parameters.items()
                         if p.kind == p.KEYWORD_ONLY and k not in _SET_BY_THE_PIPELINE)
# a first frame's robust fit (docs/DECISIONS.md "A fit robust to mask errors"): at the levels finer than the
# coarsest, observed contour points farther outside the model than 5 % of its size are left out and the residuals
# go through Geman-McClure; shape coefficients beyond 2 sigma are penalised. 1004 px, seeds 4001-4003, with
# hull_restore: shadow8 2.23 -> 1.17 mm, sync8 3.08 -> 1.28, missing8 14.53 -> 2.77, clean8 0.84 -> 1.00; the hands'
# and feet's model-to-image term saturating at 2 px (extremity_scale: a hand or foot the masks lost costs a
# constant instead of shrinking the body): hands8 8.40 -> 4.84, missing8 2.87 -> 1.29, shadow8 1.13 -> 1.32
FIRST_FRAME_SOLVER = {"outlier_distance": 0.05, "robust": {2: "gm", 1: "gm"}, "shape_excess_prior": 1e-3,
                      "extremity_scale": 2.0}
_FLAGS = ("hull_restore", "clean_masks", "camera_check", "track_predict", "overlays", "body_image", "evaluate",
          "camera_weights")


@dataclass(frozen=True)
class FitOptions:
    """Options of :func:`warpfit.fit` (``warpfit.fit(capture, **options)`` builds one; unknown names and bad
    values are refused here, naming the option, before any work)."""

    # --- hull ---
    hull_resolution: int = 128  # voxels along the longest side of the hull's box: limbs several voxels thick
    hull_tolerance: int = 0  # cameras allowed to miss a hull voxel (noisy masks: 1)
    hull_min_views: int | None = None  # cameras that must see a voxel; None: K - 1 (K for K < 3), drops ghosts
    hull_restore: bool = True  # 6+ cameras: carve back a part one view lost (missing8 14.5 -> 2.8 mm with the
    # robust first-frame fit)
    clean_masks: bool = True  # fill small holes and drop specks, then the pieces the hull does not explain
    # the fit's masks are downsampled by the smallest whole factor that brings every image's longest side to at
    # most this many pixels (None: full size): real masks are several pixels off at full HD, and a fit's time
    # grows with the pixels (the 8 x 1004 reference rig is fitted at full size)
    work_size: int | None = 1400
    camera_check: bool = True  # warn before fitting about a camera the others' hull does not explain (~1 s)
    # small extrinsic corrections fitted with the first frame's body, then held: False (off), "auto" (the cameras
    # the camera check flags; every one when none is), "all", or camera names ("cam01,cam03" or a list)
    refine_cameras: object = False
    # ... refitted over this many frames spread over the run's frames, each with its own pose (a moving person
    # tells a camera's rotation from its sideways translation a little better: 8 cams, 320 px, 1 deg + 2 cm off,
    # rotation left 0.23-0.49 -> 0.19-0.36 deg, the centre still ~20 mm off, at 10-70x the stage's time): 1 the
    # first frame alone
    refine_frames: int = 1
    # --- skeleton and IK ---
    skeleton_recarve: bool | str = "both"  # a coarse 4-camera hull is carved again around the body: both fitted
    hypotheses: int = 3  # IK candidates aligned to the silhouettes: the IK score misranks close starts ...
    hypothesis_ratio: float = 2.0  # ... those within this factor of the best IK score
    hypothesis_prune: float | None = None  # shape-fitted: within this factor of the best posed Eq. 5 (None: 1.1,
    # every one with two skeletons, whose mean-shape Eq. 5 misranks starts)
    # --- optimiser ---
    # keyword arguments of fitting.optimize.fit_frame for a first frame, on top of FIRST_FRAME_SOLVER
    fit_options: dict = field(default_factory=dict)
    track_options: dict = field(default_factory=dict)  # ... for the pose-only tracking stage
    # a first frame's fits weigh a camera the camera check finds displaced at 0.25 (pipeline.first_frame CAMERA_WEIGHT;
    # 500 px, seeds 1001-1003: sync4 10.25 -> 4.30 mm, calib4 7.13 / 5.31 -> 3.27 / 2.57 on the seeds it weighs)
    camera_weights: bool = True
    escape: bool | str = "auto"  # restarts out of a wrong basin on a first frame: "auto" below escape_iou
    escape_iou: float = 0.98  # good clean fits reach 0.982-0.992; wrong arm basins 0.968-0.979
    # the detail layer (fitting.detail) after a first frame, skipped where the masks disagree: True, False or its
    # prior weight (off-family bodies 3.86 -> 2.06 mm, IoU 0.955 -> 0.983; clean8 0.99 -> 0.58; noisy masks gated)
    detail: bool | float = True
    # --- sequences ---
    shape_frames: int = 6  # one shape fitted to the first frames together: one frame determines it loosely
    shape_stride: int = 1  # ... taken every this many frames (captures whose frames barely differ)
    shape: object = None  # a subject's known shape ((S,) or an earlier fit's folder / summary / params): held
    shape_components: int | None = None  # fit the model's first N shape components (None: BodyModel.load's 20)
    reinit_drop: float = 0.03  # a tracked frame whose mean IoU falls this far below the first's is lost
    reinit_full: bool | str = "auto"  # a lost frame is also fitted by the whole pipeline ("auto": shape fitted)
    # the hull skeleton of a tracked frame is extracted only when tracking is lost (its re-initialisation starts
    # from it): "first"; "all" extracts it on every frame for hull_skeleton.json (a GPU frame's largest host cost)
    hull_skeleton: str = "first"
    track_predict: bool = False  # a constant-velocity start too: chosen every time, yet ended a little worse
    # --- outputs ---
    overlays: bool = True  # write overlay/<cam>.png
    overlay_size: int = 1004  # longest side of an overlay, pixels
    body_image: bool = True  # write body.png: the fitted body shaded from its front and its left
    evaluate: bool = True  # compare with the capture's gt/ when it has one
    gt_samples: int = 20000  # surface samples per mesh for the ground-truth surface distance

    def __post_init__(self):
        set_ = object.__setattr__
        for name in _FLAGS:
            value = getattr(self, name)
            if not (isinstance(value, (bool, np.bool_)) or (is_whole(value, 0) and int(value) in (0, 1))):
                raise InputError(f"fit: option '{name}' expects True or False but got {value!r}")
            set_(self, name, bool(value))
        for name, choices in _CHOICES.items():
            value = getattr(self, name)
            if not any(value is c or (isinstance(c, str) and value == c) for c in choices):
                listed = ", ".join(repr(c) if isinstance(c, str) else str(c) for c in choices)
                raise InputError(f"fit: option '{name}' expects one of {listed} but got {value!r}")
        for name, low in (("hull_resolution", 1), ("hypotheses", 1), ("overlay_size", 1), ("gt_samples", 1),
                          ("hull_tolerance", 0), ("shape_frames", 0), ("shape_stride", 1), ("refine_frames", 1)):
            if not is_whole(getattr(self, name), low):
                raise InputError(f"fit: option '{name}' expects a whole number >= {low} but got "
                                 f"{getattr(self, name)!r}")
            set_(self, name, int(getattr(self, name)))
        if self.work_size is not None:
            if not is_whole(self.work_size, 64):
                raise InputError(f"fit: option 'work_size' expects None or a whole number of pixels >= 64 but got "
                                 f"{self.work_size!r}")
            set_(self, "work_size", int(self.work_size))
        if self.shape_components is not None:
            if not is_whole(self.shape_components, 1):
                raise InputError(f"fit: option 'shape_components' expects None or a whole number >= 1 but got "
                                 f"{self.shape_components!r}")
            set_(self, "shape_components", int(self.shape_components))
        if self.hull_min_views is not None:
            if not is_whole(self.hull_min_views, 1):
                raise InputError(f"fit: option 'hull_min_views' expects None or a whole number >= 1 but got "
                                 f"{self.hull_min_views!r}")
            set_(self, "hull_min_views", int(self.hull_min_views))
        set_(self, "hypothesis_ratio", check_factor("fit: option 'hypothesis_ratio'", self.hypothesis_ratio))
        if self.hypothesis_prune is not None:
            set_(self, "hypothesis_prune", check_factor("fit: option 'hypothesis_prune'", self.hypothesis_prune))
        set_(self, "escape_iou", check_fraction("fit: option 'escape_iou'", self.escape_iou))
        set_(self, "detail", _check_detail(self.detail))
        set_(self, "reinit_drop", check_fraction("fit: option 'reinit_drop'", self.reinit_drop))
        for name in ("fit_options", "track_options"):
            set_(self, name, _check_solver_keywords(name, getattr(self, name)))
        set_(self, "fit_options", {**FIRST_FRAME_SOLVER, "robust": dict(FIRST_FRAME_SOLVER["robust"]),
                                   **self.fit_options})
        set_(self, "refine_cameras", _check_refine_cameras(self.refine_cameras))
        if isinstance(self.shape, (str, os.PathLike)):  # read once the model is loaded (read_shape checks it)
            set_(self, "shape", Path(self.shape))
        elif self.shape is not None:
            set_(self, "shape", check_shape_coefficients("fit: option 'shape'", self.shape))

    @classmethod
    def from_kwargs(cls, options: dict) -> "FitOptions":
        """FitOptions from ``warpfit.fit``'s keyword arguments; an unknown name is refused, naming the known ones."""
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise InputError(f"fit: unknown option(s) {', '.join(unknown)} (known: {', '.join(known)})")
        return cls(**options)

    def replace(self, **changes) -> "FitOptions":
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        """The options by name (summary.json's "options")."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def _check_refine_cameras(value):
    """refine_cameras: False / None (off), "auto", "all", or camera names -> False, "auto", "all" or a tuple of
    names (checked against the capture's cameras when it is open)."""
    if value is None or value is False or (isinstance(value, str) and value.strip().lower() in ("", "off", "none")):
        return False
    if value is True:
        return "auto"
    if isinstance(value, str) and value.strip().lower() in ("auto", "all"):
        return value.strip().lower()
    names = [n.strip() for n in value.split(",")] if isinstance(value, str) else value
    if (isinstance(names, (list, tuple)) and names and all(isinstance(n, str) and n for n in names)):
        return tuple(dict.fromkeys(names))
    raise InputError(f"fit: option 'refine_cameras' expects False, 'auto', 'all' or camera names ('cam01,cam03') "
                     f"but got {value!r}")


def _check_detail(value) -> float:
    """option detail: False / 0 (off), True (the default weight) or a prior weight > 0; returns the weight."""
    if value is True or value is False or isinstance(value, np.bool_):
        return DEFAULT_WEIGHT if value else 0.0
    if isinstance(value, (int, float, np.number)) and np.isfinite(value) and value >= 0:
        return float(value)
    raise InputError(f"fit: option 'detail' expects True, False or a prior weight >= 0 (default "
                     f"{DEFAULT_WEIGHT:g}) but got {value!r}")


def _check_solver_keywords(name: str, value) -> dict:
    """fit_options / track_options: a dict whose keys are keyword arguments of fit_frame (None: {})."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise InputError(f"fit: option '{name}' expects a dict of fit_frame keyword arguments but got {value!r}")
    known = _SOLVER_KEYWORDS
    unknown = sorted(k for k in value if k not in known)
    if unknown:
        raise InputError(f"fit: option '{name}' has unknown key(s) {', '.join(map(str, unknown))} "
                         f"(known: {', '.join(known)})")
    return dict(value)
