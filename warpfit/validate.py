"""Argument validation shared by every launcher and loader (kornia-style: one module, clear messages).

Each check raises a :class:`~warpfit.errors.WarpfitError` subclass whose message names the argument, what
was expected and what came, e.g. ``argument 'masks' expects shape (K, H, W) but got (3, 4)``.
Never use ``assert`` for user input: it disappears under ``python -O``.
"""

from __future__ import annotations

import re
from typing import Sequence

import numpy as np

from .errors import CalibrationError, InputError, ShapeError

CAMERA_NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def _fmt_shape(shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def check_ndim(name: str, arr, ndims: Sequence[int], layout: str = "") -> None:
    """``arr.ndim`` must be one of ``ndims``; ``layout`` (e.g. ``"(K, H, W)"``) goes into the message."""
    if arr.ndim not in ndims:
        want = layout or " or ".join(f"{n}-D" for n in ndims)
        raise ShapeError(f"argument '{name}' expects shape {want} but got {_fmt_shape(arr.shape)}")


def check_shape(name: str, arr, shape: Sequence[int | None]) -> None:
    """``arr.shape`` must match ``shape``, where ``None`` is any size."""
    arr_shape = tuple(arr.shape)
    if len(arr_shape) != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr_shape)):
        want = _fmt_shape("?" if s is None else s for s in shape)
        raise ShapeError(f"argument '{name}' expects shape {want} but got {_fmt_shape(arr_shape)}")


def check_finite(name: str, arr) -> None:
    """Every value of ``arr`` must be finite (no NaN, no inf)."""
    a = np.asarray(arr)
    if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
        bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        raise ShapeError(f"argument '{name}' must be finite but has {bad} NaN/inf value(s)")


def as_float_array(name: str, value, shape: Sequence[int | None] | None = None, dtype=np.float64) -> np.ndarray:
    """Convert ``value`` to a finite float NumPy array (optionally of ``shape``) or raise a ShapeError."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"argument '{name}' expects numbers but got {type(value).__name__}: {exc}") from None
    if shape is not None:
        check_shape(name, arr, shape)
    check_finite(name, arr)
    return arr


def check_camera_name(name, where: str = "cameras") -> str:
    """Camera names become folder names: only ``[A-Za-z0-9_-]{1,64}`` is accepted."""
    if not isinstance(name, str) or not CAMERA_NAME_RE.fullmatch(name):  # fullmatch: "$" matches before a final "\n"
        raise CalibrationError(
            f"{where}: camera name {name!r} is not allowed (use 1-64 of A-Z a-z 0-9 _ -; names become folder names)"
        )
    return name


def check_rotation(R: np.ndarray, where: str, tol: float = 1e-4) -> None:
    """``R`` must be orthonormal with determinant +1 to ``tol``."""
    det = float(np.linalg.det(R))
    ortho = float(np.abs(R @ R.T - np.eye(3)).max())
    if ortho > tol or abs(det - 1.0) > tol:
        raise CalibrationError(f"{where}: R is not a rotation (det = {det:.4g}, |R R^T - I| = {ortho:.2g})")


def check_mask_batch(name: str, masks, allow_2d: bool = True):
    """A mask batch is (K, H, W) (or (H, W) when ``allow_2d``); returns it as a NumPy array view."""
    a = np.asarray(masks)
    check_ndim(name, a, (2, 3) if allow_2d else (3,), "(H, W) or (K, H, W)" if allow_2d else "(K, H, W)")
    if a.size == 0:
        raise ShapeError(f"argument '{name}' must not be empty but got shape {_fmt_shape(a.shape)}")
    return a


def is_whole(value, minimum: int = 1) -> bool:
    """Whether ``value`` is an integer (not a bool) >= ``minimum``."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= minimum


def check_positive_int(name: str, value, maximum: int | None = None) -> int:
    if not is_whole(value):
        raise InputError(f"argument '{name}' expects a positive integer but got {value!r}")
    if maximum is not None and value > maximum:
        raise InputError(f"argument '{name}' expects at most {maximum} but got {value}")
    return int(value)


def _number(value) -> float:
    """float(value), NaN when it is not a number (so every range test below fails on it)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def check_weight(name: str, value) -> float:
    """A finite number >= 0 (the weight of a prior term)."""
    w = _number(value)
    if not (np.isfinite(w) and w >= 0.0):
        raise InputError(f"argument '{name}' expects a finite weight >= 0 but got {value!r}")
    return w


def check_factor(name: str, value) -> float:
    """A number >= 1, inf allowed (a ratio to the best candidate's score within which others are kept)."""
    f = _number(value)
    if not f >= 1.0:  # NaN fails too
        raise InputError(f"{name} expects a factor >= 1 (inf: keep all) but got {value!r}")
    return f


def check_fraction(name: str, value) -> float:
    """A number in [0, 1] (e.g. an IoU threshold)."""
    f = _number(value)
    if not 0.0 <= f <= 1.0:  # NaN fails too
        raise InputError(f"{name} expects a number in [0, 1] but got {value!r}")
    return f


SHAPE_LIMIT_SIGMA = 10.0  # fits stay within +-3 sigma (optimize.fit_frame's shape_bound); far beyond: wrong units


def check_shape_coefficients(name: str, value) -> np.ndarray:
    """Body shape coefficients (sigma units): a non-empty 1-D list of finite numbers, none beyond
    SHAPE_LIMIT_SIGMA -> (S,) float64."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} expects a list of shape coefficients (numbers) but got {value!r}") from None
    if arr.ndim != 1 or arr.size == 0:
        raise InputError(f"{name} expects a list of shape coefficients, shape (S,), but got shape {_fmt_shape(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} has NaN/inf shape coefficients")
    worst = float(np.abs(arr).max())
    if worst > SHAPE_LIMIT_SIGMA:
        raise InputError(f"{name} has a coefficient of {worst:g} sigma (at most {SHAPE_LIMIT_SIGMA:g}; fits stay "
                         "within 3): not shape coefficients in units of sigma")
    return arr


FULL_MASK_FRACTION = 0.98  # a silhouette covering this much of the image is a failed segmentation, not a person
MIN_USABLE_CAMERAS = 3  # below this a visual hull and a silhouette fit are not constrained in depth


def check_usable_masks(masks, names, where: str = "") -> tuple[list[int], list[str]]:
    """Decide which cameras of one frame can be used.

    masks: (K, H, W) uint8 0/1 silhouettes; names: K camera names; where: context for messages (e.g. the frame).
    Returns (indices of usable cameras, warning strings). A camera whose mask is empty is dropped with a warning
    (the person left its view or segmentation failed: carving with it would remove everything). A mask that is
    (nearly) all foreground is refused: it carves nothing and would be fitted as a wall. Fewer than
    ``MIN_USABLE_CAMERAS`` usable cameras is an error.
    """
    m = np.asarray(masks)
    check_ndim("masks", m, (3,), "(K, H, W)")
    if len(names) != m.shape[0]:
        raise ShapeError(f"argument 'names' expects {m.shape[0]} names but got {len(names)}")
    prefix = f"{where}: " if where else ""
    keep, warnings = [], []
    for k, name in enumerate(names):
        frac = float(np.count_nonzero(m[k])) / max(1, m[k].size)
        if frac == 0.0:
            warnings.append(f"{prefix}camera '{name}' has an empty mask (no person pixel): camera dropped")
            continue
        if frac >= FULL_MASK_FRACTION:
            raise InputError(
                f"{prefix}mask of camera '{name}' is all foreground ({100 * frac:.0f}% of the image): "
                "segmentation failed; fix or remove this camera's masks (or use --cameras to leave it out)"
            )
        keep.append(k)
    if len(keep) < MIN_USABLE_CAMERAS:
        raise InputError(
            f"{prefix}only {len(keep)} usable camera(s) ({', '.join(names[k] for k in keep) or 'none'}); "
            f"at least {MIN_USABLE_CAMERAS} are needed to carve a hull and fit a body"
        )
    return keep, warnings


def check_max_iter(name: str, value: dict, phases) -> dict:
    """An iteration budget {factor: n, (phase, factor): n} checked: factors whole numbers >= 1, phases from
    ``phases``, n whole numbers >= 1 -> a copy with int values (a key "1" read from JSON would match no
    pyramid level and silently change nothing)."""
    out = {}
    for k, v in value.items():
        if not (is_whole(k) or (isinstance(k, tuple) and len(k) == 2 and k[0] in phases and is_whole(k[1]))):
            raise InputError(f"argument '{name}' expects keys that are pyramid factors (whole numbers >= 1) or "
                             f"(phase, factor) but got {k!r}")
        if not is_whole(v):
            raise InputError(f"argument '{name}'[{k!r}] expects a whole number of iterations >= 1 but got {v!r}")
        out[k] = int(v)
    return out
