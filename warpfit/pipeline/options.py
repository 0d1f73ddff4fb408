"""The pipeline's options: every default once, with the reason for it (the measurements: docs/DECISIONS.md)."""

from __future__ import annotations

import dataclasses
import inspect
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fitting.optimize import fit_frame
from ..validate import check_factor, check_fraction, check_shape_coefficients, is_whole

_CHOICES = {"skeleton_recarve": (False, True, "both"), "escape": (False, True, "auto"),
            "reinit_full": (False, True, "auto")}
# fit_frame's keyword arguments the pipeline sets itself (what to fit, from where, on which device)
_SET_BY_THE_PIPELINE = ("shape", "pose", "translation", "phases", "optimize", "schedule", "device", "objectives",
                        "callback", "alternatives")
_SOLVER_KEYWORDS = tuple(k for k, p in inspect.signature(fit_frame).parameters.items()
                         if p.kind == p.KEYWORD_ONLY and k not in _SET_BY_THE_PIPELINE)
_FLAGS = ("clean_masks", "camera_check", "track_predict", "overlays", "body_image", "evaluate")


@dataclass(frozen=True)
class FitOptions:
    """Options of :func:`warpfit.fit` (``warpfit.fit(capture, **options)`` builds one; unknown names and bad
    values are refused here, naming the option, before any work)."""

    # --- hull ---
    hull_resolution: int = 128  # voxels along the longest side of the hull's box: limbs several voxels thick
    hull_tolerance: int = 0  # cameras allowed to miss a hull voxel (noisy masks: 1)
    hull_min_views: int | None = None  # cameras that must see a voxel; None: K - 1 (K for K < 3), drops ghosts
    clean_masks: bool = True  # fill small holes and drop specks, then the pieces the hull does not explain
    camera_check: bool = True  # warn before fitting about a camera the others' hull does not explain (~1 s)
    # --- skeleton and IK ---
    skeleton_recarve: bool | str = "both"  # a coarse 4-camera hull is carved again around the body: both fitted
    hypotheses: int = 3  # IK candidates aligned to the silhouettes: the IK score misranks close starts ...
    hypothesis_ratio: float = 2.0  # ... those within this factor of the best IK score
    hypothesis_prune: float | None = None  # shape-fitted: within this factor of the best posed Eq. 5 (None: 1.1,
    # every one with two skeletons, whose mean-shape Eq. 5 misranks starts)
    # --- optimiser ---
    fit_options: dict = field(default_factory=dict)  # keyword arguments of fitting.optimize.fit_frame (first frame)
    track_options: dict = field(default_factory=dict)  # ... for the pose-only tracking stage
    escape: bool | str = "auto"  # restarts out of a wrong basin on a first frame: "auto" below escape_iou
    escape_iou: float = 0.98  # good clean fits reach 0.982-0.992; wrong arm basins 0.968-0.979
    # --- sequences ---
    shape_frames: int = 6  # one shape fitted to the first frames together: one frame determines it loosely
    shape_stride: int = 1  # ... taken every this many frames (captures whose frames barely differ)
    shape: object = None  # a subject's known shape ((S,) or an earlier fit's folder / summary / params): held
    reinit_drop: float = 0.03  # a tracked frame whose mean IoU falls this far below the first's is lost
    reinit_full: bool | str = "auto"  # a lost frame is also fitted by the whole pipeline ("auto": shape fitted)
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
                raise InputError(f"fit: option '{name}' expects False, True or {choices[2]!r} but got {value!r}")
        for name, low in (("hull_resolution", 1), ("hypotheses", 1), ("overlay_size", 1), ("gt_samples", 1),
                          ("hull_tolerance", 0), ("shape_frames", 0), ("shape_stride", 1)):
            if not is_whole(getattr(self, name), low):
                raise InputError(f"fit: option '{name}' expects a whole number >= {low} but got "
                                 f"{getattr(self, name)!r}")
            set_(self, name, int(getattr(self, name)))
        if self.hull_min_views is not None:
            if not is_whole(self.hull_min_views, 1):
                raise InputError(f"fit: option 'hull_min_views' expects None or a whole number >= 1 but got "
                                 f"{self.hull_min_views!r}")
            set_(self, "hull_min_views", int(self.hull_min_views))
        set_(self, "hypothesis_ratio", check_factor("fit: option 'hypothesis_ratio'", self.hypothesis_ratio))
        if self.hypothesis_prune is not None:
            set_(self, "hypothesis_prune", check_factor("fit: option 'hypothesis_prune'", self.hypothesis_prune))
        set_(self, "escape_iou", check_fraction("fit: option 'escape_iou'", self.escape_iou))
        set_(self, "reinit_drop", check_fraction("fit: option 'reinit_drop'", self.reinit_drop))
        for name in ("fit_options", "track_options"):
            set_(self, name, _check_solver_keywords(name, getattr(self, name)))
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
