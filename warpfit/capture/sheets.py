"""Contact sheets: a camera's masks drawn over its colour frames, a few frames side by side, for a person to
judge the masks at a glance (``warpfit masks`` writes one PNG per camera)."""

from __future__ import annotations

import numpy as np

from .masks import foreground_box

SHEET_FRAMES = 5  # frames on a sheet
TILE_HEIGHT = 480  # px of each frame on the sheet
TINT = np.array([40, 220, 60], np.float32)  # RGB of the person tint
EDGE = (255, 230, 0)  # RGB of the mask outline


def tile(image, mask, label: str = "", height: int = TILE_HEIGHT, crop=None) -> np.ndarray:
    """(h, w, 3) uint8 RGB: ``image`` ((H, W, 3) uint8 BGR, or None: grey) with ``mask`` ((H, W) 0/1) tinted and
    outlined, cut to ``crop`` (rows, cols slices) when given, scaled to ``height`` rows, ``label`` at the top left."""
    import cv2

    m = np.asarray(mask) != 0
    H, W = m.shape
    if image is None:
        rgb = np.full((H, W, 3), 96, np.uint8)
    else:
        rgb = np.ascontiguousarray(np.asarray(image)[:H, :W, 2::-1])
    if crop is not None:
        m, rgb = m[crop], np.ascontiguousarray(rgb[crop])
        H, W = m.shape
    scale = height / H
    size = (max(1, int(round(W * scale))), height)
    rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    small = cv2.resize(m.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    rgb[small] = 0.55 * rgb[small] + 0.45 * TINT
    out = np.clip(rgb, 0, 255).astype(np.uint8)
    contours, _ = cv2.findContours(small.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, EDGE, 1)
    if label:
        cv2.putText(out, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def contact_sheet(tiles) -> np.ndarray:
    """Tiles of one height side by side, 4 px apart, on black."""
    tiles = list(tiles)
    h = max(t.shape[0] for t in tiles)
    w = sum(t.shape[1] for t in tiles) + 4 * (len(tiles) - 1)
    out = np.zeros((h, w, 3), np.uint8)
    x = 0
    for t in tiles:
        out[: t.shape[0], x: x + t.shape[1]] = t
        x += t.shape[1] + 4
    return out


def person_box(masks, margin: float = 0.3):
    """(rows, cols) slices around every mask's person, grown by ``margin`` x its size on each side, at least
    a square; None when all masks are empty. masks: (H, W) masks of one camera."""
    boxes = [foreground_box(np.asarray(m) != 0) for m in masks]
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return None
    H, W = np.asarray(masks[0]).shape
    r0, r1 = min(b[0].start for b in boxes), max(b[0].stop for b in boxes)
    c0, c1 = min(b[1].start for b in boxes), max(b[1].stop for b in boxes)
    side = max(r1 - r0, c1 - c0)
    gr, gc = int(margin * side + (side - (r1 - r0)) / 2), int(margin * side + (side - (c1 - c0)) / 2)
    return slice(max(0, r0 - gr), min(H, r1 + gr)), slice(max(0, c0 - gc), min(W, c1 + gc))


def sheet_frames(frames, n: int = SHEET_FRAMES) -> list:
    """At most ``n`` of ``frames``, evenly spread, first and last included."""
    from .plates import spread

    return spread(frames, n)


def write_contact_sheets(capture, frames, folder, masks=None, n: int = SHEET_FRAMES, read=None) -> list:
    """One ``<folder>/contact_<cam>.png`` per camera of ``capture``: its masks over its colour frames for up to
    ``n`` of ``frames``. masks: optional ``{(frame, cam name): (H, W) mask}`` already made; read: optional
    ``read(frame, cam name) -> mask or None`` for the others; else ``capture.mask``. Returns the paths written."""
    from pathlib import Path

    from ..fileio import write_png

    chosen = sheet_frames(frames, n)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for cam in capture.cameras:
        got = []
        for f in chosen:
            m = masks.get((f, cam.name)) if masks else None
            if m is None and read is not None:
                m = read(f, cam.name)
            if m is None:
                m = capture.mask(f, cam.name)
            got.append(m)
        crop = person_box(got)  # the person large enough to judge the outline, with the scene around
        tiles = []
        for f, m in zip(chosen, got):
            img = capture.image(f, cam.name) if capture.has_images else None
            frac = 100.0 * float(np.count_nonzero(m)) / max(1, m.size)
            tiles.append(tile(img, m, f"{cam.name} {f:06d}  {frac:.1f}%", crop=crop))
        path = folder / f"contact_{cam.name}.png"
        write_png(path, contact_sheet(tiles))
        paths.append(path)
    return paths
