"""Mask noise of the synthetic captures: what background subtraction does to a silhouette."""

from __future__ import annotations

import cv2
import numpy as np

from ..fitting.objective import (
    signed_distance,  # + outside: negated below, so + inside (pixels into the person)
)

REFERENCE_SIZE = 1004  # noise amounts are in pixels at this image size; they scale with the size


def _floor_ellipse(centre_xy, a, b, angle, n=48):
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, s = np.cos(angle), np.sin(angle)
    x, y = a * np.cos(t), b * np.sin(t)
    return np.stack([centre_xy[0] + c * x - s * y, centre_xy[1] + s * x + c * y, np.zeros(n)], axis=1)


def add_realistic_noise(masks, cameras, rng: np.random.Generator, *, feet_xy=None, fp_camera=None, device=None):
    """Imitate background subtraction on clean masks (K, H, W) uint8 0/1; returns (noisy masks, record).

    Per camera: a shadow on the floor (one flattened ellipse around ``feet_xy`` (2,) metres, the same 3D
    blob projected into every camera), a false-positive blob (only camera index ``fp_camera``, 2-5 % of the
    person's area, away from the person), then dilation or erosion by 1-2 px with a ragged outline (smooth
    random noise of 0.5-1 px on the signed distance) and 2-6 small holes inside. Pixel amounts are at a 1004-pixel image
    and scale with the image size. Deterministic for the state of ``rng``; ``device``: where the signed distances
    are computed (exact on every device; None: Warp's default).
    """


    masks = np.asarray(masks, dtype=np.uint8)
    out = np.empty_like(masks)
    record = {"cameras": {}}
    shadow = None
    if feet_xy is not None:
        a, b = rng.uniform(0.12, 0.20), rng.uniform(0.05, 0.09)
        centre = np.asarray(feet_xy, float) + rng.uniform(-0.04, 0.04, 2)
        angle = rng.uniform(0.0, np.pi)
        shadow = _floor_ellipse(centre, a, b, angle)
        record["shadow"] = {"centre_xy": centre.tolist(), "axes_m": [float(a), float(b)], "angle_rad": float(angle)}
    for i, cam in enumerate(cameras):
        H, W = cam.height, cam.width
        s = W / REFERENCE_SIZE
        m = masks[i, :H, :W].copy()
        rec = {}
        if shadow is not None:
            uv, _ = cam.project(shadow)
            if np.all(np.isfinite(uv)):
                cv2.fillPoly(m, [np.round(uv * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
        area = int(masks[i].sum())
        if i == fp_camera and area:
            rec["false_positive"] = _add_blob(m, masks[i, :H, :W], area, rng)
        # dilation (+) or erosion (-) by 1-2 px, and a ragged outline; worked on the box around the
        # foreground (plus a margin wider than any change), where all the changes happen
        offset = float(rng.choice([-1.0, 1.0]) * rng.uniform(1.0, 2.0) * s)
        sigma = rng.uniform(1.5, 3.0) * max(s, 0.3)
        amp = rng.uniform(0.5, 1.0) * s
        ys, xs = np.nonzero(m)
        if len(ys):
            pad = int(np.ceil(abs(offset) + 5.0 * amp)) + 3
            y0, x0 = max(ys.min() - pad, 0), max(xs.min() - pad, 0)
            y1, x1 = min(ys.max() + pad + 1, H), min(xs.max() + pad + 1, W)
            crop = m[y0:y1, x0:x1]
            ragged = cv2.GaussianBlur(rng.standard_normal(crop.shape).astype(np.float32), (0, 0), sigma)
            ragged *= amp / max(float(ragged.std()), 1e-6)
            depth = -signed_distance(crop, device=device)
            crop = ((depth + offset + ragged) > 0).astype(np.uint8)
            # small holes well inside the person
            depth = -signed_distance(crop, device=device)
            holes = int(rng.integers(2, 7))
            radii = np.maximum(rng.uniform(1.5, 4.0, holes) * s, 1.0)
            cy, cx = np.nonzero(depth > radii.max() + 2.0)
            for r in radii if len(cy) else ():
                j = int(rng.integers(len(cy)))
                axes = (int(round(r)), max(1, int(round(r * rng.uniform(0.5, 1.0)))))
                cv2.ellipse(crop, (int(cx[j]), int(cy[j])), axes, float(rng.uniform(0, 180)), 0, 360, 0, -1)
            m[:] = 0
            m[y0:y1, x0:x1] = crop
            rec.update({"offset_px": offset, "ragged_px": float(amp), "holes": holes})
        out[i] = 0
        out[i, :H, :W] = m
        record["cameras"][cam.name] = rec
    if fp_camera is not None:
        record["false_positive_camera"] = cameras[fp_camera].name
    return out, record


def _add_blob(m, person, area, rng):
    """Draw a false-positive ellipse (2-5 % of ``area`` pixels) into ``m``, away from the person's box
    (by 20 % of its height where the image has room)."""
    H, W = m.shape
    ys, xs = np.nonzero(person)
    box = (xs.min(), ys.min(), xs.max(), ys.max())
    blob_area = rng.uniform(0.02, 0.05) * area
    ratio = rng.uniform(0.5, 1.0)
    a = np.sqrt(blob_area / (np.pi * ratio))
    b = a * ratio
    angle = rng.uniform(0, 180)
    margin = max(0.02 * W, 0.2 * (box[3] - box[1]))  # well clear of the person (and of its floor shadow)
    for _ in range(200):
        cx, cy = rng.uniform(a, W - a), rng.uniform(a, H - a)
        if (cx + a + margin < box[0] or cx - a - margin > box[2] or cy + a + margin < box[1]
                or cy - a - margin > box[3]):
            break
    cv2.ellipse(m, (int(round(cx)), int(round(cy))), (max(1, int(round(a))), max(1, int(round(b)))), angle,
                0, 360, 1, -1)
    return {"centre_px": [float(cx), float(cy)], "axes_px": [float(a), float(b)]}


# --- the public API --------------------------------------------------------------------------------------
