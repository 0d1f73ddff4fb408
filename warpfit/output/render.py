"""Pictures of a fitted body (``OUT/<frame>/body.png``): the mesh shaded, seen from its front and its left side.

A picture for people, not a measurement: each view is the mesh's nearest triangle per pixel
(:func:`warpfit.ops.rasterize_masks` with triangle ids, through a distant camera: near-orthographic) at twice
the size, each triangle Lambert-shaded from a light over the viewer's shoulder, averaged down (anti-aliasing).
The views follow the body, not the capture's cameras: "front" looks at the subject's face (the direction from
its hips' and up's cross product), "side" at its left flank, so a walk seen from any rig reads the same.
"""

from __future__ import annotations

import numpy as np

from ..capture.cameras import Camera
from ..errors import ShapeError
from ..ops import rasterize_masks
from ..validate import as_float_array

SUPERSAMPLE = 2  # drawn at this many times the size, then averaged down
BODY_RGB = np.array([196.0, 170.0, 150.0])  # a neutral skin tone
BACKGROUND_RGB = (255, 255, 255)


def view_axes(joints: dict | None, up=(0.0, 0.0, 1.0)) -> dict:
    """The body's own viewing frames: {"front": (right, down, depth), "side": (...)}, each three (3,) unit
    vectors (image x, image y, away from the viewer). joints: canonical joints (name -> (3,)) or None; the
    subject's left is ``left_hip - right_hip`` made horizontal (world x when it is missing or vertical)."""
    u = np.asarray(up, np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    left = None
    if joints and "left_hip" in joints and "right_hip" in joints:
        left = np.asarray(joints["left_hip"], np.float64) - np.asarray(joints["right_hip"], np.float64)
        left = left - u * float(left @ u)
        if not np.linalg.norm(left) > 1e-9:
            left = None
    if left is None:
        left = np.array([1.0, 0.0, 0.0]) - u * u[0]
        if not np.linalg.norm(left) > 1e-9:
            left = np.array([0.0, 1.0, 0.0]) - u * u[1]
    left = left / np.linalg.norm(left)
    forward = np.cross(left, u)  # where the subject faces
    # front: the viewer stands ahead of the subject, looking back at it (its left on the viewer's right)
    # side: the viewer stands at its left, looking at its left flank (its front on the viewer's left)
    return {"front": (left, -u, -forward), "side": (-forward, -u, -left)}


def render_view(vertices, faces, axes, *, height: int = 480, margin: float = 0.06, device=None) -> np.ndarray:
    """One view of a triangle mesh as (height, width, 3) uint8 RGB.

    vertices: (V, 3) metres; faces: (F, 3) int, counter-clockwise seen from outside; axes: (right, down, depth)
    unit vectors (:func:`view_axes`). The mesh is scaled to fill ``height`` less ``margin`` on each side; the
    width follows its extent. An empty mesh gives a blank square."""
    v = as_float_array("vertices", vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ShapeError(f"argument 'vertices' expects shape (V, 3) but got {v.shape}")
    if f.size and (f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v)):
        raise ShapeError(f"argument 'faces' expects (F, 3) indices into {len(v)} vertices")
    h = int(height)
    if len(v) == 0 or f.size == 0:
        return np.full((h, h, 3), BACKGROUND_RGB, np.uint8)
    R = np.stack([np.asarray(a, np.float64) for a in axes])
    local = v @ R.T  # (right, down, depth) coordinates
    lo, hi = local.min(axis=0), local.max(axis=0)
    extent = max(float(hi[1] - lo[1]), float(hi[0] - lo[0]) * 1e-3, 1e-6)
    scale = h * (1.0 - 2.0 * margin) / extent  # pixels per metre at the mesh's centre depth
    w = max(int(np.ceil((hi[0] - lo[0]) * scale + 2.0 * margin * h)), 1)
    # a distant camera (a long lens: near-orthographic) looking along depth at the mesh's centre
    s = SUPERSAMPLE
    centre = 0.5 * (lo + hi)
    dist = 20.0 * max(extent, float(hi[2] - lo[2]), float(hi[0] - lo[0]))
    eye_local = np.array([centre[0], centre[1], lo[2] - dist])
    focal = scale * (centre[2] - eye_local[2]) * s
    K = np.array([[focal, 0.0, (w * s - 1) / 2.0], [0.0, focal, (h * s - 1) / 2.0], [0.0, 0.0, 1.0]])
    cam = Camera("body", w * s, h * s, K, R, -eye_local, near=1e-3)
    _, ids = rasterize_masks(v, f, [cam], return_triangle_ids=True, device=device)
    ids = ids[0]
    a, b, c = (v[f[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    light = -R[2] - 0.5 * R[1] + 0.3 * R[0]  # towards the light: the viewer's side, above, to the right
    light /= np.linalg.norm(light)
    shade = 0.3 + 0.7 * np.clip(n @ light, 0.0, 1.0)  # a face seen from behind: the ambient part only
    img = np.empty(ids.shape + (3,), np.float64)
    img[...] = BACKGROUND_RGB
    hit = ids >= 0
    img[hit] = BODY_RGB[None, :] * shade[ids[hit], None]
    img = img.reshape(h, s, w, s, 3).mean(axis=(1, 3))  # anti-aliasing
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def body_picture(vertices, faces, joints=None, up=(0.0, 0.0, 1.0), *, height: int = 480, device=None) -> np.ndarray:
    """The fitted body from its front and its left side, side by side: (height, W, 3) uint8 RGB."""
    axes = view_axes(joints, up)
    views = [render_view(vertices, faces, axes[k], height=height, device=device) for k in ("front", "side")]
    gap = np.full((int(height), max(int(height) // 40, 2), 3), 235, np.uint8)
    return np.concatenate([views[0], gap, views[1]], axis=1)
