"""NumPy brute-force references for the carve family (same conservative rule as warpfit.kernels.carve).

Also the synthetic scenes the carve/hull/check tests share: a ring of look_at cameras and masks made by
projecting analytic shapes (a sphere, a box) pixel by pixel (ray casting, exact up to pixel centres).
"""

from __future__ import annotations

import numpy as np

from warpfit.capture.cameras import look_at


def integral_image(mask: np.ndarray) -> np.ndarray:
    """(H, W) -> (H + 1, W + 1) int64 summed-area table."""
    s = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), np.int64)
    s[1:, 1:] = np.cumsum(np.cumsum(mask != 0, axis=0), axis=1)
    return s


def voxel_boxes(cam, origin, h, dims, pad=0.0):
    """Footprint pixel boxes of every voxel: (state (N,), x0, y0, x1, y1 (N,) int) for voxels in [z, y, x]
    order (N = nz * ny * nx). state: 0 all corners behind, 1 some, 2 none."""
    nx, ny, nz = dims
    iz, iy, ix = np.indices((nz, ny, nx)).reshape(3, -1)
    lo = np.asarray(origin, np.float64) + (np.stack([ix, iy, iz], 1) - 0.5) * h
    offs = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], np.float64) * h
    corners = (lo[:, None, :] + offs[None]).reshape(-1, 3)
    xc = cam.to_camera(corners)
    z = xc[:, 2]
    behind = (z <= cam.near).reshape(-1, 8)
    uv, _ = cam.project(corners)
    uv = uv.reshape(-1, 8, 2)
    with np.errstate(invalid="ignore"):
        umin = np.nanmin(np.where(behind, np.inf, uv[..., 0]), 1)
        umax = np.nanmax(np.where(behind, -np.inf, uv[..., 0]), 1)
        vmin = np.nanmin(np.where(behind, np.inf, uv[..., 1]), 1)
        vmax = np.nanmax(np.where(behind, -np.inf, uv[..., 1]), 1)
    nb = behind.sum(1)
    state = np.where(nb == 8, 0, np.where(nb > 0, 1, 2))
    big = 1e6

    def r(a):
        return np.floor(np.clip(np.nan_to_num(a, nan=0.0), -big, big) + 0.5).astype(np.int64)

    return state, r(umin - pad), r(vmin - pad), r(umax + pad), r(vmax + pad)


def centre_boxes(cam, origin, h, dims):
    """Like voxel_boxes for the centre-only test: the one pixel nearest each projected voxel centre."""
    nx, ny, nz = dims
    iz, iy, ix = np.indices((nz, ny, nx)).reshape(3, -1)
    c = np.asarray(origin, np.float64) + np.stack([ix, iy, iz], 1) * h
    uv, z = cam.project(c)
    state = np.where(z <= cam.near, 0, 2)
    u = np.floor(np.nan_to_num(uv[:, 0]) + 0.5).astype(np.int64)
    v = np.floor(np.nan_to_num(uv[:, 1]) + 0.5).astype(np.int64)
    return state, u, v, u, v


def carve_reference(masks, cameras, origin, h, dims, tolerance=0, min_views=1, skip_empty=True,
                    centre_only=False, exclude=()):
    """Dense brute-force carve: (nz, ny, nx) uint8 with the rule of ``warpfit.kernels.carve``."""
    nx, ny, nz = dims
    n = nx * ny * nz
    misses = np.zeros(n, np.int64)
    seen = np.zeros(n, np.int64)
    for cam, mask in zip(cameras, masks):
        if (skip_empty and not np.any(mask)) or cam.name in exclude:
            continue
        sat = integral_image(mask[: cam.height, : cam.width])
        boxes = centre_boxes if centre_only else voxel_boxes
        state, x0, y0, x1, y1 = boxes(cam, origin, h, dims)
        ok = (state == 2) & (x0 >= 0) & (y0 >= 0) & (x1 <= cam.width - 1) & (y1 <= cam.height - 1)
        x0c, y0c = np.where(ok, x0, 0), np.where(ok, y0, 0)
        x1c, y1c = np.where(ok, x1, 0), np.where(ok, y1, 0)
        s = sat[y1c + 1, x1c + 1] - sat[y0c, x1c + 1] - sat[y1c + 1, x0c] + sat[y0c, x0c]
        seen += ok
        misses += ok & (s == 0)
    keep = (misses <= tolerance) & (seen >= min_views)
    return keep.reshape(nz, ny, nx).astype(np.uint8)


# ---------------------------------------------------------------------------------------------- scenes


def ring_cameras(n=8, radius=3.0, height=0.0, size=160, focal=None, target=(0.0, 0.0, 0.0), tilt=0.0):
    """n look_at cameras on a horizontal ring around ``target`` (z-up), square images of ``size`` pixels."""
    focal = focal if focal is not None else 1.6 * size
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = np.array([radius * np.cos(a), radius * np.sin(a), height + tilt * (i % 2)])
        cams.append(look_at(f"cam{i:02d}", eye, target, width=size, height=size, focal=focal))
    return cams


def pixel_rays(cam):
    """(H*W, 3) unit world directions through pixel centres (no distortion) and the camera centre."""
    v, u = np.indices((cam.height, cam.width)).reshape(2, -1).astype(np.float64)
    Kinv = np.linalg.inv(cam.K)
    d = np.stack([u, v, np.ones_like(u)], 1) @ Kinv.T @ cam.R  # camera -> world: R^T d
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return cam.center, d


def sphere_mask(cam, center, radius):
    o, d = pixel_rays(cam)
    oc = o - np.asarray(center)
    b = d @ oc
    disc = b * b - (oc @ oc - radius * radius)
    return (disc >= 0).reshape(cam.height, cam.width).astype(np.uint8)


def box_mask(cam, lo, hi):
    o, d = pixel_rays(cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.asarray(lo) - o) / d
        t2 = (np.asarray(hi) - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), 1)
    tmax = np.nanmin(np.maximum(t1, t2), 1)
    return ((tmax >= tmin) & (tmax > 0)).reshape(cam.height, cam.width).astype(np.uint8)


def masks_of(cameras, fn):
    return np.stack([fn(c) for c in cameras])


def write_capture(folder, cameras, masks, frames=(0,)):
    """A capture folder (cameras.json + masks/<cam>/<frame>.png) for CLI tests."""
    from warpfit.capture.calibration.warpfit_json import save_cameras_json
    from warpfit.fileio import write_png

    import os

    os.makedirs(folder, exist_ok=True)
    save_cameras_json(os.path.join(folder, "cameras.json"), cameras)
    for f in frames:
        for cam, m in zip(cameras, masks):
            write_png(f"{folder}/masks/{cam.name}/{f:06d}.png", (np.asarray(m) != 0).astype(np.uint8) * 255)
    return folder
