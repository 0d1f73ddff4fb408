"""Independent references for the synth tests: OpenCV re-rendering of a mesh (no warpfit code involved)."""

from __future__ import annotations

import json

import numpy as np


def read_cameras_json(path) -> dict:
    """cameras.json -> {name: dict(K (3,3), dist (5,), R (3,3), t (3,), width, height)} (metres), plain json."""
    doc = json.loads(open(path).read())
    assert doc["units"] == "m"
    out = {}
    for name, c in doc["cameras"].items():
        out[name] = {"K": np.array(c["K"], float), "dist": np.array(c.get("dist", [0.0] * 5), float),
                     "R": np.array(c["R"], float), "t": np.array(c["t"], float),
                     "width": int(c["width"]), "height": int(c["height"])}
    return out


def render_silhouette(vertices, faces, cam: dict, supersample: int = 61) -> np.ndarray:
    """(H, W) uint8 0/1 silhouette: cv2.projectPoints (with distortion) + cv2.fillConvexPoly per triangle.

    cv2 also fills the pixels its outline passes through (about half a pixel too generous), so triangles are
    filled at ``supersample`` (odd) times the resolution, over the mesh's bounding box only, and each output
    pixel takes the high-resolution pixel at its centre: pixel-centre sampling to ~0.5 / supersample px.
    """
    import cv2

    s = int(supersample)
    assert s % 2 == 1
    rvec = cv2.Rodrigues(cam["R"])[0]
    uv, _ = cv2.projectPoints(np.asarray(vertices, np.float64).reshape(-1, 1, 3), rvec, cam["t"].reshape(3, 1),
                              cam["K"], cam["dist"])
    uv = uv.reshape(-1, 2)
    H, W = cam["height"], cam["width"]
    out = np.zeros((H, W), np.uint8)
    # low-res pixel window holding the mesh (clipped to the image)
    u0, v0 = max(int(np.floor(uv[:, 0].min())) - 1, 0), max(int(np.floor(uv[:, 1].min())) - 1, 0)
    u1, v1 = min(int(np.ceil(uv[:, 0].max())) + 1, W - 1), min(int(np.ceil(uv[:, 1].max())) + 1, H - 1)
    if u1 < u0 or v1 < v0:
        return out
    # low-res pixel centre (u, v) -> high-res pixel centre (s (u - u0) + c, s (v - v0) + c)
    c = (s - 1) // 2
    hi = (uv - [u0, v0]) * s + c
    img = np.zeros(((v1 - v0 + 1) * s, (u1 - u0 + 1) * s), np.uint8)
    fixed = np.round(hi * 16.0).astype(np.int32)  # 4 fractional bits (shift=4)
    for f in np.asarray(faces):
        cv2.fillConvexPoly(img, fixed[f], 1, lineType=cv2.LINE_8, shift=4)
    out[v0:v1 + 1, u0:u1 + 1] = img[c::s, c::s]
    return out
