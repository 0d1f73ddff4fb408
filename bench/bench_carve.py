"""Visual-hull carving of 8 x 1004 x 1004 silhouettes: Warp (dense and coarse-to-fine) vs NumPy brute force.

Scene: a body-like union of boxes and a sphere (1.9 m tall), 8 cameras on a ring at 3 m, 1.2 m high,
focal 1000 px; the masks are exact ray-cast silhouettes. Bounds come from one automatic-bounds pass (not
timed in the carve rows). Rows:

- ``integral images``: the per-frame summed-area tables of the 8 masks (already on the device).
- ``carve dense N^3`` / ``carve c2f N^3``: the carve kernels alone on device-resident integral images and
  preallocated outputs (``carve_voxels``; c2f adds ``classify_cells`` of 4^3-voxel cells). On CUDA these are
  CUDA-graph replays timed with events, i.e. device time of the launches.
- ``carve() end-to-end 256^3``: the public ``warpfit.ops.carve`` from NumPy masks: upload, integral images,
  automatic bounds (a 32^3 carve + a download), c2f carve, download of the occupancy.
- ``numpy`` peer: the same conservative rule vectorised in NumPy (voxels in chunks, all 8 corners, one
  integral image per camera, each camera testing only the voxels that survived the previous ones), once at 128^3 (it takes seconds).

``python bench/bench_carve.py --device cuda --json out.json``
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``bench`` importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import _common  # noqa: E402

SIZE = 1004
K = 8


def scene(size=SIZE, k=K):
    """(cameras, masks (K, size, size) uint8)."""
    from warpfit.capture.cameras import look_at

    cams = []
    for i in range(k):
        a = 2 * np.pi * i / k + 0.1
        cams.append(look_at(f"cam{i:02d}", [3 * np.cos(a), 3 * np.sin(a), 1.2], [0, 0, 0.95], width=size,
                            height=size, focal=1000.0 * size / SIZE))
    boxes = [((-0.18, -0.1, 0.8), (0.18, 0.1, 1.5)), ((-0.15, -0.08, 0.0), (-0.03, 0.05, 0.8)),
             ((0.05, -0.08, 0.0), (0.15, 0.05, 0.8)), ((0.18, -0.05, 1.2), (0.7, 0.05, 1.3)),
             ((-0.7, -0.05, 1.2), (-0.18, 0.05, 1.3))]
    masks = np.zeros((k, size, size), np.uint8)
    for j, cam in enumerate(cams):
        v, u = np.indices((size, size)).reshape(2, -1).astype(np.float64)
        d = np.stack([u, v, np.ones_like(u)], 1) @ np.linalg.inv(cam.K).T @ cam.R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = cam.center
        hit = np.zeros(len(d), bool)
        oc = o - np.array([0.0, 0.0, 1.65])
        b = d @ oc
        hit |= b * b - (oc @ oc - 0.12**2) >= 0
        with np.errstate(divide="ignore", invalid="ignore"):
            for lo, hi in boxes:
                t1 = (np.asarray(lo) - o) / d
                t2 = (np.asarray(hi) - o) / d
                hit |= np.nanmax(np.minimum(t1, t2), 1) <= np.nanmin(np.maximum(t1, t2), 1)
        masks[j] = hit.reshape(size, size)
    return cams, masks


def numpy_carve(masks, cams, origin, h, dims, chunk=1 << 18):
    """Vectorised brute-force carve (same rule as the kernel), (nz, ny, nx) uint8."""
    nx, ny, nz = dims
    n = nx * ny * nz
    sats = []
    for m in masks:
        s = np.zeros((m.shape[0] + 1, m.shape[1] + 1), np.int32)
        s[1:, 1:] = np.cumsum(np.cumsum(m != 0, 0, dtype=np.int32), 1, dtype=np.int32)
        sats.append(s)
    offs = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], np.float64) * h
    out = np.zeros(n, np.uint8)
    for start in range(0, n, chunk):
        idx = np.arange(start, min(n, start + chunk))
        seen = np.zeros(len(idx), np.int32)
        for cam, sat in zip(cams, sats):  # a voxel missed once is dead: test only the survivors
            ix, iy, iz = idx % nx, (idx // nx) % ny, idx // (nx * ny)
            lo = origin + (np.stack([ix, iy, iz], 1) - 0.5) * h
            corners = (lo[:, None] + offs[None]).reshape(-1, 3)
            xc = corners @ cam.R.T + cam.t
            z = xc[:, 2].reshape(-1, 8)
            u = (cam.K[0, 0] * xc[:, 0] / xc[:, 2] + cam.K[0, 2]).reshape(-1, 8)
            v = (cam.K[1, 1] * xc[:, 1] / xc[:, 2] + cam.K[1, 2]).reshape(-1, 8)
            x0 = np.floor(u.min(1) + 0.5).astype(np.int64)
            x1 = np.floor(u.max(1) + 0.5).astype(np.int64)
            y0 = np.floor(v.min(1) + 0.5).astype(np.int64)
            y1 = np.floor(v.max(1) + 0.5).astype(np.int64)
            ok = (z > cam.near).all(1) & (x0 >= 0) & (y0 >= 0) & (x1 < cam.width) & (y1 < cam.height)
            x0, x1, y0, y1 = (np.where(ok, a, 0) for a in (x0, x1, y0, y1))
            s = sat[y1 + 1, x1 + 1] - sat[y0, x1 + 1] - sat[y1 + 1, x0] + sat[y0, x0]
            keep = ~(ok & (s == 0))
            idx, seen = idx[keep], (seen + ok)[keep]
        out[idx[seen >= 1]] = 1
    return out.reshape(nz, ny, nx)


def run(device: str, quick: bool) -> list[dict]:
    import warp as wp

    from warpfit.capture.cameras import camera_args
    from warpfit.ops.carve import (COARSE_FACTOR, VoxelGrid, auto_bounds, carve, carve_voxels, classify_cells,
                                   integral_images)
    from warpfit.runtime import resolve_device

    dev = resolve_device(device)
    size = 256 if quick and not dev.is_cuda else SIZE
    cams, masks = scene(size)
    rows = []
    masks_wp = wp.array(masks, dtype=wp.uint8, device=dev)
    sat = integral_images(masks_wp, cams, dev)
    cam_args = camera_args(cams, dev)
    active = wp.array(np.ones(K, np.int32), dtype=wp.int32, device=dev)
    bounds = auto_bounds(cam_args, active, sat, cams)
    note_scene = f"{K} cams {size}x{size}, box {np.round(bounds[1] - bounds[0], 3).tolist()} m"

    def timed(name, fn, repeats=20):
        if dev.is_cuda:
            try:
                med, iqr, s = _common.time_cuda_graph(fn, device=str(dev), repeats=repeats)
                return med, iqr, len(s), "CUDA graph replay"
            except Exception as exc:  # e.g. an allocation the capture refuses: time the launches instead
                med, iqr, n, _ = _common.time_fn(fn, device=str(dev), warmup=2, repeats=repeats)
                return med, iqr, n, f"launches (graph capture failed: {type(exc).__name__})"
        med, iqr, n, _ = _common.time_fn(fn, device=str(dev), warmup=1, repeats=max(3, repeats // 5))
        return med, iqr, n, "launches"

    def sat_launch():  # the launcher, on masks already on the device (graph-capturable: no host sync)
        integral_images(masks_wp, cams, dev)

    med, iqr, n, how = timed("sat", sat_launch)
    rows.append(_common.row("integral images", "warp", med, iqr, n, f"{note_scene}; {how}"))

    def carve_variants(g):
        """Buffers for grid ``g`` and its two carves: every voxel tested (dense) and coarse-to-fine (c2f)."""
        nx, ny, nz = g.dims
        occ = wp.empty((nz, ny, nx), dtype=wp.uint8, device=dev)
        cells = wp.empty((nz // COARSE_FACTOR, ny // COARSE_FACTOR, nx // COARSE_FACTOR), dtype=wp.uint8, device=dev)

        def dense():
            carve_voxels(cam_args, active, sat, g, cells, 0, out=occ)

        def c2f():
            classify_cells(cam_args, active, sat, g, COARSE_FACTOR, out=cells)
            carve_voxels(cam_args, active, sat, g, cells, COARSE_FACTOR, out=occ)

        return occ, cells, dense, c2f

    resolutions = [64, 128] if quick and not dev.is_cuda else [128, 256]
    occ_ref = {}
    for res in resolutions:
        g = VoxelGrid.from_bounds(bounds[0], bounds[1], res, multiple=COARSE_FACTOR)
        occ, cells, dense, c2f = carve_variants(g)
        med, iqr, n, how = timed("dense", dense)
        dense_occ = occ.numpy()
        rows.append(_common.row(f"carve dense {res}^3", "warp", med, iqr, n,
                                f"{note_scene}; dims {g.dims}; {how}; {int(dense_occ.sum())} occupied"))
        med, iqr, n, how = timed("c2f", c2f)
        c2f_occ = occ.numpy()
        c = cells.numpy()
        frac = float((c == 2).mean())
        rows.append(_common.row(f"carve c2f {res}^3", "warp", med, iqr, n,
                                f"{note_scene}; {how}; boundary cells {frac:.1%}; "
                                f"equals dense: {bool(np.array_equal(c2f_occ, dense_occ))}"))
        occ_ref[res] = (g, dense_occ)

    # a full cube of 256^3 (16.7 M voxels) around the body box: the cost of c2f grows with the surface
    res_cube = resolutions[-1]
    mid, side = bounds.mean(0), float((bounds[1] - bounds[0]).max())
    g = VoxelGrid.from_bounds(mid - side / 2, mid + side / 2, res_cube, multiple=COARSE_FACTOR)
    nx, ny, nz = g.dims
    _, _, dense_cube, c2f_cube = carve_variants(g)
    for label, fn in (("dense", dense_cube), ("c2f", c2f_cube)):
        med, iqr, n, how = timed(label, fn)
        rows.append(_common.row(f"carve {label} {res_cube}^3 cube", "warp", med, iqr, n,
                                f"{note_scene}; dims {g.dims} ({nx * ny * nz / 1e6:.1f} M voxels); {how}"))

    # end to end from NumPy masks (Python path, host round trips)
    res_e2e = resolutions[-1]
    med, iqr, n, _ = _common.time_fn(lambda: carve(masks, cams, resolution=res_e2e, device=dev), device=str(dev),
                                     warmup=1, repeats=3 if not dev.is_cuda else 10)
    rows.append(_common.row(f"carve() end-to-end {res_e2e}^3", "warp", med, iqr, n,
                            "upload + integral images + auto bounds + c2f + download"))

    # NumPy peer, once, at the smaller resolution
    res_np = resolutions[0]
    g, dense_occ = occ_ref[res_np]
    t0 = time.perf_counter()
    ref = numpy_carve(masks, cams, g.origin, g.voxel_size, g.dims)
    t = (time.perf_counter() - t0) * 1e3
    agree = float((ref == dense_occ).mean())
    for name in (f"carve dense {res_np}^3", f"carve c2f {res_np}^3"):
        rows.append(_common.row(name, "numpy", t, 0.0, 1, f"vectorised brute force, one run; voxel agreement "
                                f"with warp {agree:.5f}"))
    return rows


def main(argv=None) -> int:
    return _common.standalone(run, argv)


if __name__ == "__main__":
    sys.exit(main())
