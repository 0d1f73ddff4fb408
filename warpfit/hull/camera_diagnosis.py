"""What is wrong with a camera the others disagree with: the 2D similarity that best moves its silhouette onto
the silhouette the other cameras' hull predicts for it.

A small calibration error acts on a camera's image almost as a 2D transform: a turn about an axis across the
view (pan, tilt) or a sideways move shifts the silhouette, a turn about the viewing axis rotates it about the
principal point, a focal length error (or a move along the viewing axis) scales it about the principal point.
:func:`register` searches rotation and scale on a grid and the shift by cross-correlation (FFT) and
:func:`describe` names the part that moves the silhouette most, in pixels at the silhouette.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

ANGLES_DEG = np.arange(-6.0, 6.01, 2.0)  # the coarse grid; two finer passes refine around its best
SCALES = np.arange(0.94, 1.0601, 0.02)
MIN_EFFECT_PX = 0.75  # a part moving the silhouette less than this is not named
EXPLAINED = 0.7  # the move must leave at most this share of the disagreement
OUTSIDE_WEIGHT = 3.0  # a moved silhouette pixel outside the prediction costs this many inside it
FOREIGN = 0.3  # share of the silhouette outside the prediction that no move explains: masks of another view?
ONE_WAY = 0.1  # one figure below this share of the other: the disagreement goes one way (a mask's)
SYNC_PX = 6.0  # the best shift varying by more than this (image pixels) over the frames: out of step?


def _warp(mask, angle_deg, scale, centre):
    """``mask`` (float32) turned by ``angle_deg`` and scaled by ``scale`` about ``centre`` (x, y)."""
    M = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), float(angle_deg), float(scale))
    return cv2.warpAffine(mask, M, (mask.shape[1], mask.shape[0]), flags=cv2.INTER_LINEAR)


def _best_shift(moved, target_fft, shape, max_shift):
    """(score, dy, dx): the shift of ``moved`` that best matches the target (its FFT given), |shift| <= max_shift."""
    F = np.fft.rfft2(moved, shape)
    corr = np.fft.irfft2(np.conj(F) * target_fft, shape)
    H, W = shape
    dy = np.r_[0: max_shift + 1, -max_shift: 0]
    dx = np.r_[0: max_shift + 1, -max_shift: 0]
    window = corr[np.ix_(dy % H, dx % W)]
    i, j = np.unravel_index(int(np.argmax(window)), window.shape)
    return float(window[i, j]), int(dy[i]), int(dx[j])


def register(mask, predicted, centre, max_shift: int | None = None, fixed=None) -> dict:
    """The similarity (rotation about ``centre``, scale about it, then a shift) moving ``mask`` onto
    ``predicted``: both (H, W) bool of one camera (the same window), centre: (x, y) its principal point in the
    window. It maximises the pixels of the moved mask inside the prediction minus ``OUTSIDE_WEIGHT`` times
    those outside it (the prediction is larger than the person where the other cameras' hull is loose: what
    sticks out of it weighs more than what fills it), first on a grid at half the resolution, then on finer
    grids around the best.

    Returns {"angle_deg", "scale", "shift_px": (dx, dy), "iou_before", "iou_after" (of the mask and the
    prediction before and after the move), "outside_before", "outside_after" (the share of the mask outside
    the prediction)}. fixed: (angle_deg, scale) to keep, only the shift searched."""
    m = np.asarray(mask, np.float32)
    p = np.asarray(predicted, bool)
    H, W = m.shape
    max_shift = int(max_shift if max_shift is not None else max(H, W) // 3)

    def search(img, target, c, limit, angles, scales):
        shape = (img.shape[0] + limit + 1, img.shape[1] + limit + 1)
        spectrum = np.fft.rfft2(np.where(target, 1.0, -OUTSIDE_WEIGHT).astype(np.float32), shape)
        best = None
        for a in angles:
            for s in scales:
                score, dy, dx = _best_shift(_warp(img, a, s, c), spectrum, shape, limit)
                if best is None or score > best[0]:
                    best = (score, float(a), float(s), dx, dy)
        return best

    if fixed is not None:
        _, angle, scale, dx, dy = search(m, p, centre, max_shift, [fixed[0]], [fixed[1]])
        levels = ()
    else:
        half = cv2.resize(m, (max(W // 2, 1), max(H // 2, 1)), interpolation=cv2.INTER_AREA)
        half_p = cv2.resize(p.astype(np.float32), (half.shape[1], half.shape[0]), interpolation=cv2.INTER_AREA) > 0.5
        _, angle, scale, _, _ = search(half, half_p, (centre[0] / 2, centre[1] / 2), max_shift // 2 + 1, ANGLES_DEG,
                                       SCALES)
        levels = ((1.0, 0.01), (0.25, 0.0025))
    for da, ds in levels:
        for _ in range(4):  # re-centred while the best lies on the grid's edge
            _, a, s, dx, dy = search(m, p, centre, max_shift, angle + da * np.arange(-2, 3),
                                     scale + ds * np.arange(-2, 3))
            edge = abs(a - angle) > 1.5 * da or abs(s - scale) > 1.5 * ds
            angle, scale = a, s
            if not edge:
                break
    moved = _warp(m, angle, scale, centre)
    moved = np.roll(np.roll(moved, dy, axis=0), dx, axis=1) > 0.5
    return {"angle_deg": angle, "scale": scale, "shift_px": (dx, dy), "iou_before": _iou(m > 0.5, p),
            "iou_after": _iou(moved, p), "outside_before": _outside(m > 0.5, p), "outside_after": _outside(moved, p)}


def _outside(a, b) -> float:
    return float(np.count_nonzero(a & ~b)) / max(float(np.count_nonzero(a)), 1.0)


def _iou(a, b) -> float:
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b)) / union if union else 1.0


def describe(name: str, reg: dict, mask, centre, focal_px: float, factor: int = 1, unexplained: float = 0.0,
             cuts: float = 0.0) -> tuple[str, str]:
    """(what the silhouette shows, what to fix) from a :func:`register` result. mask: the camera's silhouette in
    the same window; focal_px: its focal length at the window's scale (converts a shift to degrees); factor:
    the window's downsampling (shifts are reported in the image's own pixels); unexplained, cuts: the camera's
    two figures (:mod:`warpfit.hull.camera_check`): a disagreement no move explains and that goes one way only
    is a mask's (foreground the others do not see, or a part missing), not a calibration's."""
    ys, xs = np.nonzero(mask)
    radius = float(np.sqrt(np.mean((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2))) if len(xs) else 0.0
    dx, dy = reg["shift_px"]
    parts = {"shift": math.hypot(dx, dy), "roll": abs(math.radians(reg["angle_deg"])) * radius,
             "scale": abs(reg["scale"] - 1.0) * radius}
    largest = max(parts, key=parts.get)
    # the move must take away a good part of the disagreement: of the silhouette outside the prediction, or of
    # 1 - IoU (the prediction stays a little larger than the person whatever the move: the hull of the others
    # holds some space the person does not fill)
    explained = (reg["outside_after"] <= EXPLAINED * reg["outside_before"]
                 or 1.0 - reg["iou_after"] <= EXPLAINED * (1.0 - reg["iou_before"]))
    if not explained or parts[largest] < MIN_EFFECT_PX:
        if reg["outside_before"] >= FOREIGN:
            shows = ("its silhouette does not match what the other cameras see, and no small turn, move or zoom "
                     "makes it")
            fix = f"check that the masks of {name} are its own (not another camera's or frame's), then re-run its " \
                  "calibration"
            return shows, fix
        if cuts <= ONE_WAY * unexplained:
            shows = "its silhouette holds foreground the other cameras do not see (no turn, move or zoom explains it)"
            return shows, f"check the masks of {name} for a shadow, a blob or a second person"
        if unexplained <= ONE_WAY * cuts:
            return ("its silhouette lacks parts the other cameras see (no turn, move or zoom explains it)",
                    f"check the masks of {name} for a limb or a part the segmentation lost")
        return ("no small turn, move or zoom of its image accounts for it",
                f"check the masks of {name}, then re-run its calibration (extrinsic first)")
    if largest == "scale":
        pct = 100.0 * (reg["scale"] - 1.0)
        way = "too long (or the calibration puts the camera too near)" if pct > 0 else \
            "too short (or the calibration puts the camera too far)"
        return (f"the other cameras predict its silhouette {abs(pct):.1f} % {'larger' if pct > 0 else 'smaller'}",
                f"focal length about {abs(pct):.1f} % {way}: re-run the intrinsic calibration of {name}")
    if largest == "roll":
        return (f"its silhouette is turned by {abs(reg['angle_deg']):.1f} deg about the principal point",
                f"rotated about its viewing axis: re-run the extrinsic calibration of {name}")
    deg = math.degrees(math.atan2(math.hypot(dx, dy), focal_px))
    shows = (f"its silhouette sits {factor * math.hypot(dx, dy):.0f} px off where the others put it (a turn of about "
             f"{deg:.1f} deg, or a move)")
    return shows, f"rotated or translated: re-run the extrinsic calibration of {name}"


def out_of_step(name: str, shifts, factor: int = 1):
    """(what it shows, what to fix) when the best shifts of one camera's frames ((F, 2) working pixels) differ
    from frame to frame, as a camera out of step with the others does on a moving person (a calibration error
    shifts every frame alike), else None."""
    d = np.asarray(shifts, float) * factor
    if len(d) < 2:
        return None
    spread = max(float(np.linalg.norm(a - b)) for a in d for b in d)
    if spread < max(SYNC_PX, 0.5 * float(np.linalg.norm(d, axis=1).max())):
        return None
    listed = ", ".join(f"({x:.0f}, {y:.0f})" for x, y in d)
    shows = (f"the shift that best moves its silhouette onto the others' prediction changes from frame to frame "
             f"({listed} px)")
    fix = (f"its frames are out of step with the others' (or its masks lag): check the synchronisation of {name}; "
           "if it is in step, re-run its extrinsic calibration")
    return shows, fix
