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


def _add_blob(m, person, area, rng, fraction=(0.02, 0.05)):
    """Draw a false-positive ellipse (``fraction`` of ``area`` pixels, default 2-5 %) into ``m``, away from the
    person's box (by 20 % of its height where the image has room)."""
    H, W = m.shape
    ys, xs = np.nonzero(person)
    box = (xs.min(), ys.min(), xs.max(), ys.max())
    blob_area = rng.uniform(*fraction) * area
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


# --- the harder presets: one kind of real mask error each, on otherwise clean masks ----------------------
PRESETS = ("shadow", "wobble", "holes", "blobs", "missing", "hands", "sync", "calib")

SHADOW_LENGTH_M = (0.3, 0.9)  # long axis of the floor shadow (along the light), short axis below
SHADOW_WIDTH_M = (0.15, 0.35)
SHADOW_DARKNESS = (0.35, 1.0)  # shadow strength at its core; light shadows are segmented over a smaller core
SHADOW_THRESHOLD = 0.3  # strength above which background subtraction calls a floor pixel foreground
WOBBLE_PX = (2.0, 4.0)  # contour wobble amplitude (on the signed distance) and its correlation length below
WOBBLE_SIGMA_PX = (4.0, 10.0)
HOLES = (6, 15)  # holes per view, their radii below
HOLE_RADIUS_PX = (2.5, 8.0)
BLOBS = (1, 4)  # false blobs in the one view, each this fraction of the person's area below
BLOB_FRACTION = (0.015, 0.06)
MISSING_PARTS = {  # body parts that can match the background, by the joints that dominate their skin
    "left_arm": ("left_shoulder", "left_elbow", "left_wrist"),
    "right_arm": ("right_shoulder", "right_elbow", "right_wrist"),
    "left_leg": ("left_hip", "left_knee", "left_ankle", "left_foot"),
    "right_leg": ("right_hip", "right_knee", "right_ankle", "right_foot"),
    "torso": ("spine1", "spine2", "spine3"),
}
EXTREMITIES = ("left_wrist", "right_wrist", "left_ankle", "left_foot", "right_ankle", "right_foot")  # hands, feet
EXTREMITY_KEEP = 0.25  # an under-segmented hand or foot keeps about this fraction of its pixels
SYNC_OFFSETS = (-2, -1, 1, 2)  # frames
CALIB_DEG = (0.4, 0.6)  # rotation error of the one miscalibrated camera


def draw_preset(kind: str, num_cameras: int, rng: np.random.Generator) -> dict:
    """The capture-wide draws of preset ``kind`` (the same for every frame): which cameras, parts, the
    shadow's geometry, the sync offset, the calibration error. JSON-ready."""
    if kind == "shadow":
        k = int(rng.integers(2, 5))
        return {"light_azimuth_rad": float(rng.uniform(-np.pi, np.pi)),
                "length_m": float(rng.uniform(*SHADOW_LENGTH_M)), "width_m": float(rng.uniform(*SHADOW_WIDTH_M)),
                "darkness": float(rng.uniform(*SHADOW_DARKNESS)),
                "outline_harmonics": rng.uniform(0.0, 0.12, k).tolist(),
                "outline_phases": rng.uniform(0.0, 2 * np.pi, k).tolist()}
    if kind == "wobble":
        return {"amplitude_px": float(rng.uniform(*WOBBLE_PX)), "sigma_px": float(rng.uniform(*WOBBLE_SIGMA_PX))}
    if kind == "blobs":
        return {"camera": int(rng.integers(num_cameras)), "count": int(rng.integers(*BLOBS))}
    if kind == "missing":
        n = int(min(num_cameras, rng.integers(1, 3)))
        return {"cameras": sorted(int(c) for c in rng.choice(num_cameras, n, replace=False)),
                "part": str(rng.choice(sorted(MISSING_PARTS)))}
    if kind == "sync":
        return {"camera": int(rng.integers(num_cameras)), "offset": int(rng.choice(SYNC_OFFSETS))}
    if kind == "calib":
        axis = rng.standard_normal(3)
        return {"camera": int(rng.integers(num_cameras)), "axis": (axis / np.linalg.norm(axis)).tolist(),
                "angle_deg": float(rng.uniform(*CALIB_DEG))}
    return {}


def shadow_polygon(feet_xy, draw: dict, n: int = 96) -> np.ndarray:
    """The segmented floor shadow (n, 3) on z = 0: an ellipse cast from the feet along the light, its outline
    made irregular by a few angular harmonics, shrunk to the part darker than SHADOW_THRESHOLD."""
    az = draw["light_azimuth_rad"]
    a, b = 0.5 * draw["length_m"], 0.5 * draw["width_m"]
    core = np.sqrt(max(0.0, 1.0 - SHADOW_THRESHOLD / draw["darkness"]))  # strength d (1 - r^2) > threshold
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    r = core * (1.0 + sum(h * np.cos((i + 2) * t + ph) for i, (h, ph) in
                          enumerate(zip(draw["outline_harmonics"], draw["outline_phases"]))))
    x, y = a * r * np.cos(t) + 0.8 * a, b * r * np.sin(t)  # centred 0.8 a along the light: starts under the feet
    c, s = np.cos(az), np.sin(az)
    return np.stack([feet_xy[0] + c * x - s * y, feet_xy[1] + s * x + c * y, np.zeros(n)], axis=1)


def perturbed_camera(cam, draw: dict):
    """``cam`` turned by draw's angle about draw's axis through its optical centre (the calibration one would
    read for a camera that moved after calibrating)."""
    from ..capture.cameras import Camera

    rvec = np.asarray(draw["axis"], float) * np.deg2rad(draw["angle_deg"])
    dR, _ = cv2.Rodrigues(rvec)
    R = dR @ cam.R
    t = -R @ cam.center
    return Camera(cam.name, cam.width, cam.height, cam.K, R, t, cam.dist)


def face_parts(model, faces) -> np.ndarray:
    """The joint that dominates each face's skin (F,) int: the joint most of its three vertices follow most."""
    dom = model.skin_indices[np.arange(len(model.skin_indices)), np.argmax(model.skin_weights, axis=1)]
    per = dom[np.asarray(faces)]  # (F, 3)
    return np.where(per[:, 1] == per[:, 2], per[:, 1], per[:, 0])


def add_preset_noise(kind: str, masks, cameras, rng: np.random.Generator, draw: dict, *, feet_xy=None,
                     triangle_ids=None, face_joint=None, joint_names=None, sync_mask=None, device=None):
    """One preset's error on clean masks (K, H, W) uint8 0/1; returns (noisy masks, record).

    draw: :func:`draw_preset`'s capture-wide draws; feet_xy (shadow): the feet's floor position (2,) metres;
    triangle_ids (missing, hands): (K, H, W) the frontmost triangle per pixel, face_joint (F,) the joint
    dominating each face, joint_names; sync_mask (sync): the sync camera's clean mask of the neighbouring frame.
    ``calib`` changes no mask (the written calibration is perturbed). Pixel amounts are at a 1004-pixel image
    and scale with the image size; deterministic for the state of ``rng``.
    """
    masks = np.asarray(masks, dtype=np.uint8)
    out = masks.copy()
    record = {"views": {}, **_jsonable_draw(draw)}  # views: per camera name, what was done there
    names = [c.name for c in cameras]
    if kind == "shadow":
        poly = shadow_polygon(np.asarray(feet_xy, float), draw)
        record["polygon_xy"] = poly[:, :2].tolist()
        for i, cam in enumerate(cameras):
            uv, _ = cam.project(poly)
            if np.all(np.isfinite(uv)):
                m = out[i, :cam.height, :cam.width].copy()
                cv2.fillPoly(m, [np.round(uv * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
                out[i, :cam.height, :cam.width] = m
    elif kind in ("wobble", "holes"):
        for i, cam in enumerate(cameras):
            s = cam.width / REFERENCE_SIZE
            m = out[i, :cam.height, :cam.width]
            if not m.any():
                continue
            if kind == "wobble":
                out[i, :cam.height, :cam.width] = _wobble(m, s * draw["amplitude_px"],
                                                          max(s * draw["sigma_px"], 1.0), rng, device)
            else:
                record["views"][cam.name] = {"holes": _holes(m, s, rng, device)}
    elif kind == "blobs":
        i = draw["camera"]
        cam = cameras[i]
        m = out[i, :cam.height, :cam.width]
        area = int(m.sum())
        if area:
            person = masks[i, :cam.height, :cam.width]
            record["blobs"] = [_add_blob(m, person, area, rng, BLOB_FRACTION) for _ in range(draw["count"])]
        record["camera"] = names[i]
    elif kind in ("missing", "hands"):
        joints = MISSING_PARTS[draw["part"]] if kind == "missing" else EXTREMITIES
        wanted = np.isin(face_joint, [joint_names.index(j) for j in joints])
        views = draw["cameras"] if kind == "missing" else range(len(cameras))
        for i in views:
            ids = triangle_ids[i]
            part = (ids >= 0) & wanted[np.maximum(ids, 0)]
            if kind == "hands":  # under-segmented: a hand or foot keeps about EXTREMITY_KEEP of it, in smooth patches
                s = cameras[i].width / REFERENCE_SIZE
                field = cv2.GaussianBlur(rng.standard_normal(part.shape).astype(np.float32), (0, 0), max(2.0 * s, 1.0))
                if part.any():
                    part &= field > np.quantile(field[part], EXTREMITY_KEEP)
            out[i][part] = 0
            record["views"][names[i]] = {"removed_px": int(part.sum())}
    elif kind == "sync":
        i = draw["camera"]
        out[i] = sync_mask
        record["camera"] = names[i]
    elif kind == "calib":
        record["camera"] = names[draw["camera"]]
    return out, record


def _jsonable_draw(draw: dict) -> dict:
    return {k: v for k, v in draw.items() if k not in ("cameras", "camera")}


def _wobble(m, amp, sigma, rng, device):
    """The outline moved in and out by smooth noise of ``amp`` px (correlation ``sigma`` px)."""
    H, W = m.shape
    ys, xs = np.nonzero(m)
    pad = int(np.ceil(4.0 * amp)) + 3
    y0, x0 = max(ys.min() - pad, 0), max(xs.min() - pad, 0)
    y1, x1 = min(ys.max() + pad + 1, H), min(xs.max() + pad + 1, W)
    crop = m[y0:y1, x0:x1]
    field = cv2.GaussianBlur(rng.standard_normal(crop.shape).astype(np.float32), (0, 0), sigma)
    field *= amp / max(float(field.std()), 1e-6)
    depth = -signed_distance(crop, device=device)
    res = np.zeros_like(m)
    res[y0:y1, x0:x1] = (depth + field) > 0
    return res


def _holes(m, s, rng, device) -> int:
    """Punch holes well inside the person of ``m`` (in place); returns their count."""
    depth = -signed_distance(m, device=device)
    holes = int(rng.integers(*HOLES))
    radii = np.maximum(rng.uniform(*HOLE_RADIUS_PX, holes) * s, 1.0)
    cy, cx = np.nonzero(depth > radii.max() + 2.0)
    if not len(cy):
        return 0
    for r in radii:
        j = int(rng.integers(len(cy)))
        axes = (int(round(r)), max(1, int(round(r * rng.uniform(0.5, 1.0)))))
        cv2.ellipse(m, (int(cx[j]), int(cy[j])), axes, float(rng.uniform(0, 180)), 0, 360, 0, -1)
    return holes
