"""Empty-scene plates for captures that have none (``--masks median``): a per-camera temporal median.

Where the person moves, each pixel shows the scene behind them in most frames, and the per-pixel median of
those frames is the empty scene. The frames are chosen to differ most from each other (greedy farthest-point
on small grey thumbnails, from frames spread over the whole recording), so a person who stands still for a
while does not outvote the scene. Where the person never leaves a pixel the plate shows the person, and the
subtraction misses it there: the contact sheets (``warpfit masks``) show it.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError


def _background_maps(image: np.ndarray, background: np.ndarray):
    img = image.astype(np.float32)
    bg = background.astype(np.float32)
    # brightness-normalised chromaticity: a shadow scales r, g, b alike, so chromaticity barely moves;
    # the offset keeps dark, noisy pixels from producing large chroma differences.
    offset = 24.0
    s_img = img.sum(axis=2, keepdims=True) + offset
    s_bg = bg.sum(axis=2, keepdims=True) + offset
    chroma = np.abs(img / s_img - bg / s_bg).sum(axis=2) * 255.0
    ratio = (s_img / s_bg)[..., 0]
    return chroma, ratio


def background_subtract(image, background, *, chroma_threshold: float = 24.0, shadow_min: float = 0.35,
                        bright_max: float = 1.4, kernel: int | None = None, largest_component: bool = True,
                        fill_holes: bool = True) -> np.ndarray:
    """Silhouette of what is in ``image`` but not in the empty-scene ``background`` plate.

    image, background: (H, W, 3) uint8 BGR (grey (H, W) accepted). Returns (H, W) uint8 0/1.

    A pixel is foreground when its chromaticity (rgb / (r + g + b)) differs from the plate's by more than
    ``chroma_threshold`` (x 255), or when its brightness ratio to the plate is below ``shadow_min`` (darker than
    a cast shadow gets) or above ``bright_max``. Shadows and soft lighting changes only scale brightness, so
    they stay background. Then: median filter, morphological open + close (``kernel`` px, default ~1/200
    of the image size), the largest connected component, holes filled.
    """
    import cv2

    image = np.asarray(image)
    background = np.asarray(background)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if background.ndim == 2:
        background = np.repeat(background[..., None], 3, axis=2)
    if image.shape[:2] != background.shape[:2]:
        raise InputError(
            f"background plate is {background.shape[1]}x{background.shape[0]} but the image is "
            f"{image.shape[1]}x{image.shape[0]}"
        )
    image, background = image[..., :3], background[..., :3]
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if background.dtype == np.uint16:
        background = (background >> 8).astype(np.uint8)
    chroma, ratio = _background_maps(image, background)
    fg = ((chroma > chroma_threshold) | (ratio < shadow_min) | (ratio > bright_max)).astype(np.uint8)
    h, w = fg.shape
    k = kernel if kernel is not None else max(3, int(round(min(h, w) / 200)) | 1)
    if min(h, w) >= 5:  # speckle noise of the sensor
        fg = (cv2.medianBlur(fg * 255, 5) > 127).astype(np.uint8)
    se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, se)
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, se)
    if largest_component:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
        if n > 1:
            best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            fg = (labels == best).astype(np.uint8)
    if fill_holes and fg.any():
        contours, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = np.zeros_like(fg)
        cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
        fg = filled
    return fg.astype(np.uint8)


PLATE_FRAMES = 15  # frames the median is taken over (odd: the median is one of them)
CANDIDATES = 120  # frames looked at to choose them, spread over the recording
THUMB = 64  # thumbnail width for choosing


def spread(frames, n: int) -> list:
    """At most ``n`` of ``frames`` (sorted ints), evenly spaced, first and last included."""
    frames = sorted(int(f) for f in frames)
    if len(frames) <= n:
        return frames
    idx = np.unique(np.round(np.linspace(0, len(frames) - 1, n)).astype(int))
    return [frames[i] for i in idx]


def _thumb(img) -> np.ndarray:
    import cv2

    g = img if img.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_BGR2GRAY)
    h, w = g.shape
    return cv2.resize(g, (THUMB, max(1, int(round(THUMB * h / w)))), interpolation=cv2.INTER_AREA).astype(np.float32)


def moving_frames(read, frames, n: int = PLATE_FRAMES, candidates: int = CANDIDATES) -> list:
    """``n`` frames (sorted) that differ most from each other among ``candidates`` spread over ``frames``;
    read(frame) -> (H, W, 3) image. Greedy: start from the first, add the frame farthest (mean absolute thumbnail
    difference) from all chosen so far."""
    pool = spread(frames, candidates)
    if len(pool) <= n:
        return pool
    thumbs = np.stack([_thumb(read(f)) for f in pool])
    chosen = [0]
    dist = np.abs(thumbs - thumbs[0]).mean(axis=(1, 2))
    while len(chosen) < n:
        nxt = int(np.argmax(dist))
        if dist[nxt] <= 0:
            break
        chosen.append(nxt)
        dist = np.minimum(dist, np.abs(thumbs - thumbs[nxt]).mean(axis=(1, 2)))
    return sorted(pool[i] for i in chosen)


def median_plate(images) -> np.ndarray:
    """Per-pixel, per-channel median of equally sized uint8 images (a lower median for an even count)."""
    images = list(images)
    if not images:
        raise InputError("a median plate needs at least one frame")
    stack = np.stack([np.asarray(i) for i in images])
    if stack.dtype != np.uint8:
        raise InputError(f"a median plate needs 8-bit frames but got {stack.dtype}")
    k = (len(images) - 1) // 2
    out = np.empty(stack.shape[1:], np.uint8)
    rows = max(1, (1 << 24) // max(1, stack[0].size // stack.shape[1] * len(images)))  # ~16 MB at a time
    for r in range(0, stack.shape[1], rows):
        out[r:r + rows] = np.partition(stack[:, r:r + rows], k, axis=0)[k]
    return out


def plate_for_camera(read, frames, n: int = PLATE_FRAMES, where: str = "camera") -> tuple[np.ndarray, list]:
    """(plate, the frames it is the median of) of one camera; read(frame) -> (H, W, 3) uint8 BGR."""
    if len(frames) < 3:
        raise InputError(f"{where}: --masks median needs frames where the person moved but the capture has "
                         f"{len(frames)} frame(s): use --masks segment, or give background/ plates")
    used = moving_frames(read, frames, n)
    return median_plate(read(f) for f in used), used


def subtract_plate(image, plate, *, threshold: float = 24.0) -> np.ndarray:
    """The person in ``image`` against a median ``plate``: plate subtraction
    (:func:`background_subtract`, every piece and hole kept) then the person's clean-up
    (:func:`~warpfit.capture.masks.clean_person`). Returns (H, W) uint8 0/1."""
    from .masks import clean_person

    return clean_person(background_subtract(image, plate, chroma_threshold=threshold, largest_component=False,
                                            fill_holes=False))
