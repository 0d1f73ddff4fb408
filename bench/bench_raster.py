"""Mesh silhouettes into 8 x 1004 x 1004 masks: Warp vs per-triangle cv2.fillConvexPoly, one run.

Mesh: the packaged body model (``warpfit.body.model.BodyModel``, 26 756 triangles, mean shape, rest pose).
Eight cameras on a ring at 3 m, slight lens distortion.
Warp's timed region is ``RasterPlan.run`` on vertices already on the device (projection + clear + raster;
a CUDA graph replay on CUDA); the ``+ids`` row adds the nearest-triangle id buffer. OpenCV gets the vertices
projected by ``cv2.projectPoints`` and fills each triangle with ``fillConvexPoly`` (sub-pixel shift 8; one
call per triangle, since one ``fillPoly`` over many triangles fills by parity). Pixel agreement vs OpenCV
goes into the notes (OpenCV's fill includes every pixel an edge touches, ours the pixel centres inside).

``python bench/bench_raster.py --device cuda --json out.json``
"""

from __future__ import annotations

import os
import sys

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``bench`` importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import _common  # noqa: E402

SIZE = 1004
K = 8


def body_mesh():
    """(vertices (V, 3) metres, faces (F, 3) int32, description): the packaged body model, mean shape, rest pose."""
    from warpfit.body.model import BodyModel

    m = BodyModel.load()
    return np.asarray(m.forward().vertices), np.asarray(m.faces, np.int32), f"BodyModel {m.num_vertices} verts"


def ring_cameras(size=SIZE, k=K):
    from warpfit.capture.cameras import look_at

    return [look_at(f"cam{i}", [3.0 * np.cos(2 * np.pi * i / k), 3.0 * np.sin(2 * np.pi * i / k), 1.2],
                    [0.0, 0.0, 0.9], width=size, height=size, focal=1.05 * size,
                    dist=[-0.03, 0.01, 0.0, 0.0, 0.0]) for i in range(k)]


def opencv_masks(vertices, faces, cams, shift=8):
    import cv2

    out = np.zeros((len(cams), cams[0].height, cams[0].width), np.uint8)
    s = float(1 << shift)
    for k, c in enumerate(cams):
        rvec = cv2.Rodrigues(np.ascontiguousarray(c.R))[0]
        uv, _ = cv2.projectPoints(vertices, rvec, c.t, c.K, c.dist)
        tri = np.round(uv[:, 0] * s).astype(np.int32)[faces]
        m = out[k]
        for pts in tri:
            cv2.fillConvexPoly(m, pts, 1, cv2.LINE_8, shift)
    return out


def run(device: str, quick: bool) -> list[dict]:
    import warp as wp

    from warpfit.ops.raster import RasterPlan
    from warpfit.runtime import resolve_device, warp

    warp()
    dev = resolve_device(device)
    size = 256 if quick else SIZE
    repeats = 3 if quick else (50 if dev.is_cuda else 5)
    verts, faces, what = body_mesh()
    cams = ring_cameras(size)
    name = f"raster {len(faces)} tris {K}x{size}x{size}"
    rows = []
    vw = wp.array(verts.astype(np.float32), dtype=wp.vec3, device=dev)
    ref = None
    try:
        import cv2

        ref = opencv_masks(verts, faces, cams)
        med, iqr, n, _ = _common.time_fn(lambda: opencv_masks(verts, faces, cams), repeats=max(3, min(repeats, 5)))
        rows.append(_common.row(name, "opencv", med, iqr, n,
                                f"cv2 {cv2.__version__} projectPoints + fillConvexPoly per triangle; {what}",
                                device="host"))
    except ImportError as exc:
        print(f"bench_raster: OpenCV skipped ({exc})", file=sys.stderr)
    for with_ids in (False, True):
        plan = RasterPlan(cams, faces, len(verts), return_triangle_ids=with_ids, device=dev)
        out = plan.run(vw)
        masks = (out[0] if with_ids else out).numpy()
        note = f"{what}; fill {masks.mean():.3f}"
        if ref is not None:
            note += f"; {100 * (masks == ref).mean():.3f}% pixels equal to OpenCV"
        if dev.is_cuda:
            med, iqr, samples = _common.time_cuda_graph(lambda: plan.run(vw), device=dev.alias, repeats=repeats)
            n, how = len(samples), "CUDA graph replay"
        else:
            med, iqr, n, _ = _common.time_fn(lambda: plan.run(vw), device=dev.alias, repeats=repeats)
            how = "single-threaded Warp CPU"
        rows.append(_common.row(name, "warp+ids" if with_ids else "warp", med, iqr, n, f"{how}; {note}",
                                device=dev.alias))
    return rows


def main(argv=None) -> int:
    return _common.standalone(run, argv)


if __name__ == "__main__":
    sys.exit(main())
