"""One fitting iteration: forward + adjoint of the smooth silhouette objective, 8 cameras x 1004 x 1004.

Rows (same scene, one run):

* ``warp`` vertex level: the objective's selection (projection, facing, model raster, outline selection,
  outline binning, contour matching) + both terms + the adjoint w.r.t. the vertices (``Objective``); on CUDA
  one CUDA graph replay.
* ``warp`` model level: the same plus the body model (blend shapes, skinning) under the tape and the adjoint
  w.r.t. shape, pose and translation, including the host copies of the parameters in and of the value and
  gradients out (what one L-BFGS-B evaluation costs; ``ModelObjective.value_and_grad``), with plain launches
  and, on CUDA, as the fitter runs it: its captured graph replayed.
* ``numpy+scipy+cv2`` peer: the same objective and vertex gradient written with NumPy (projection, facing,
  outline test), OpenCV ``fillConvexPoly`` per triangle for the model mask, ``scipy.spatial.cKDTree`` for the
  contour matching (8 nearest edge midpoints, then exact point-to-segment) and analytic NumPy adjoints.

Observed-side precomputation (signed distance maps, contour points; once per frame and pyramid level) is not
part of an iteration. Cameras have no lens distortion here (the NumPy peer's projection Jacobian is pinhole).

``python bench/bench_fit_iter.py --device cuda --json out.json``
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


def _scene(size):
    from warpfit.capture.cameras import look_at
    from warpfit.body.model import BodyModel
    from warpfit.ops import rasterize_masks

    model = BodyModel.load()
    cams = [look_at(f"cam{i}", [3.0 * np.cos(a), 3.0 * np.sin(a), 1.2], [0.0, 0.0, 0.9], width=size, height=size,
                    focal=1.05 * size) for i, a in enumerate(np.linspace(0, 2 * np.pi, K, endpoint=False))]
    rng = np.random.default_rng(0)
    truth = np.zeros(model.num_shape)
    truth[:4] = [1.5, -1.0, 0.8, 0.5]
    pose = model.pose_preset("apose")
    masks = rasterize_masks(model.forward(truth, pose).vertices, model.faces, cams)
    shape = truth + rng.normal(0, 0.3, truth.shape)  # an iterate near, not at, the solution
    return model, cams, masks, shape, pose, np.array([0.01, -0.01, 0.0])


# --- NumPy / SciPy / OpenCV peer ------------------------------------------------------------------------------

class NumpyObjective:
    """E_smooth (one-sided, L2, 2 samples per edge) and dE/dvertices with NumPy, SciPy and OpenCV."""

    def __init__(self, obj):
        self.cams = obj.cameras
        self.faces = obj.faces_np
        self.edges, self.edge_faces = obj.edges_np, obj.edge_faces_np
        self.dist = obj.dist.numpy()
        self.weights = obj.weights_np.astype(np.float64)
        pts = obj.points.numpy()
        self.points = [pts[k, : obj.point_counts_np[k]].astype(np.float64) for k in range(obj.K)]
        self.offset = obj.outline_offset

    def _mask(self, uv, h, w):
        import cv2

        m = np.zeros((h, w), np.uint8)
        tri = np.round(uv * 256.0).astype(np.int32)[self.faces]
        for pts in tri:
            cv2.fillConvexPoly(m, pts, 1, cv2.LINE_8, 8)
        return m

    def value_and_grad(self, V):
        from scipy.spatial import cKDTree

        V = np.asarray(V, np.float64)
        total = 0.0
        grad = np.zeros_like(V)
        E = self.edges
        for k, cam in enumerate(self.cams):
            xc = V @ cam.R.T + cam.t
            z = xc[:, 2]
            fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
            uv = np.stack([fx * xc[:, 0] / z + cx, fy * xc[:, 1] / z + cy], 1)
            guv = np.zeros_like(uv)
            f = self.faces
            a, b, c = uv[f[:, 0]], uv[f[:, 1]], uv[f[:, 2]]
            s = np.where((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) >= 0, 1, -1)
            cand = np.flatnonzero(s[self.edge_faces[:, 0]] != s[self.edge_faces[:, 1]])
            ea, eb = uv[E[cand, 0]], uv[E[cand, 1]]
            ab = eb - ea
            ln = np.linalg.norm(ab, axis=1)
            ok = ln > 1e-9
            cand, ea, eb, ab, ln = cand[ok], ea[ok], eb[ok], ab[ok], ln[ok]
            n = np.stack([-ab[:, 1], ab[:, 0]], 1) / ln[:, None]
            mid = 0.5 * (ea + eb)
            h, w = self.dist.shape[1:]
            mask = self._mask(uv, h, w)

            def bg(p):
                x = np.floor(p[:, 0] + 0.5).astype(int)
                y = np.floor(p[:, 1] + 0.5).astype(int)
                inside = (x >= 0) & (y >= 0) & (x < w) & (y < h)
                out = np.ones(len(p), bool)
                out[inside] = mask[y[inside], x[inside]] == 0
                return out

            plus = bg(mid + self.offset * n)
            keep = plus | bg(mid - self.offset * n)
            sel, side = cand[keep], np.where(plus[keep], 1.0, -1.0)
            ea, eb, ab, ln = ea[keep], eb[keep], ab[keep], ln[keep]
            wk = self.weights[k]
            D = self.dist[k]
            # model -> image: 2 midpoint samples per edge, bilinear D, one-sided
            for t in (0.25, 0.75):
                m = ea + t * ab
                onimg = (m[:, 0] >= -0.5) & (m[:, 1] >= -0.5) & (m[:, 0] <= w - 0.5) & (m[:, 1] <= h - 0.5)
                u = np.clip(m[:, 0], 0, w - 1)
                v = np.clip(m[:, 1], 0, h - 1)
                x0 = np.clip(np.floor(u).astype(int), 0, w - 2)
                y0 = np.clip(np.floor(v).astype(int), 0, h - 2)
                gx, gy = u - x0, v - y0
                d00, d01, d10, d11 = D[y0, x0], D[y0, x0 + 1], D[y0 + 1, x0], D[y0 + 1, x0 + 1]
                d = (d00 * (1 - gx) + d01 * gx) * (1 - gy) + (d10 * (1 - gx) + d11 * gx) * gy
                use = onimg & (d > 0)
                ddu = ((d01 - d00) * (1 - gy) + (d11 - d10) * gy) * ((m[:, 0] > 0) & (m[:, 0] < w - 1))
                ddv = ((d10 - d00) * (1 - gx) + (d11 - d01) * gx) * ((m[:, 1] > 0) & (m[:, 1] < h - 1))
                val = wk * ln / 2 * d * d
                total += val[use].sum()
                gm = (wk * ln / 2 * 2 * d)[:, None] * np.stack([ddu, ddv], 1)
                gl = (wk * d * d / 2)[:, None] * ab / ln[:, None]  # d len / d b
                ga = (1 - t) * gm - gl
                gb = t * gm + gl
                np.add.at(guv, E[sel[use], 0], ga[use])
                np.add.at(guv, E[sel[use], 1], gb[use])
            # image -> model: nearest outline edge (kd-tree on midpoints, exact among 8), one-sided
            P = self.points[k]
            if len(sel) and len(P):
                tree = cKDTree(0.5 * (ea + eb))
                _, cand8 = tree.query(P, k=min(8, len(sel)))
                cand8 = cand8.reshape(len(P), -1)
                A, AB = ea[cand8], ab[cand8]
                l2 = np.maximum((AB * AB).sum(-1), 1e-12)
                tt = np.clip(((P[:, None] - A) * AB).sum(-1) / l2, 0, 1)
                r = P[:, None] - (A + tt[..., None] * AB)
                d2 = (r * r).sum(-1)
                j = np.argmin(d2, axis=1)
                rows = np.arange(len(P))
                e = cand8[rows, j]
                t1, r1, d21 = tt[rows, j], r[rows, j], d2[rows, j]
                ABe, Ae = ab[e], ea[e]
                cross = ABe[:, 0] * (P[:, 1] - Ae[:, 1]) - ABe[:, 1] * (P[:, 0] - Ae[:, 0])
                use = side[e] * cross > 0
                total += wk * d21[use].sum()
                g = -2 * wk * r1  # d/dq of |p - q|^2, q = a + t (b - a), t held where clamped
                # interior t: dq/da = (1 - t) I minus the t-derivative term, which cancels at the optimum t
                np.add.at(guv, E[sel[e[use]], 0], ((1 - t1) * 1.0)[use, None] * g[use])
                np.add.at(guv, E[sel[e[use]], 1], t1[use, None] * g[use])
            # chain to the vertices through the pinhole projection
            iz = 1.0 / z
            dxc = np.stack([guv[:, 0] * fx * iz, guv[:, 1] * fy * iz,
                            -(guv[:, 0] * fx * xc[:, 0] + guv[:, 1] * fy * xc[:, 1]) * iz * iz], 1)
            grad += dxc @ cam.R
        return total, grad


def vertex_step_fn(obj, v, select: bool = True):
    """One vertex-level evaluation of ``obj`` (an ``Objective``) at ``v`` ((V,) vec3, requires_grad): the
    selection (unless ``select`` is False: the frozen one), both terms on a tape and the adjoint."""
    from warpfit.runtime import warp

    wp = warp()

    def step():
        obj.zero_grad()
        v.grad.zero_()
        if select:
            obj.select(v)
        tape = wp.Tape()
        with tape:
            obj.record(v)
        tape.backward(obj.total)

    return step


def run(device: str, quick: bool) -> list[dict]:
    from warpfit.fitting.model_objective import ModelObjective
    from warpfit.runtime import resolve_device, warp

    wp = warp()
    dev = resolve_device(device)
    size = 256 if quick else SIZE
    repeats = 3 if quick else (30 if dev.is_cuda else 5)
    model, cams, masks, shape, pose, trans = _scene(size)
    obj = ModelObjective(model, cams, masks, device=dev, use_graph=False).objective
    name = f"fit iteration {K}x{size}x{size}"
    verts_np = model.forward(shape, pose, trans).vertices
    v = wp.array(verts_np.astype(np.float32), dtype=wp.vec3, device=dev, requires_grad=True)
    rows = []
    e_warp, g_warp = obj.value_and_grad(verts_np)
    counts = obj.counts.numpy()
    note_sel = f"outline edges/camera {int(counts.mean())}, contour points/camera {int(obj.point_counts_np.mean())}"

    vertex_step = vertex_step_fn(obj, v)
    how = "single-threaded Warp CPU"
    if dev.is_cuda:
        try:
            med, iqr, samples = _common.time_cuda_graph(vertex_step, device=dev.alias, repeats=repeats)
            n, how = len(samples), "CUDA graph replay"
        except Exception as exc:  # capture unsupported: plain launches
            print(f"bench_fit_iter: graph capture failed ({exc}); timing plain launches", file=sys.stderr)
            med, iqr, n, _ = _common.time_fn(vertex_step, device=dev.alias, repeats=repeats)
            how = "plain launches"
    else:
        med, iqr, n, _ = _common.time_fn(vertex_step, device=dev.alias, repeats=repeats)
    rows.append(_common.row(name + " (vertices)", "warp", med, iqr, n, f"{how}; {note_sel}; E={e_warp:.5g}",
                            device=dev.alias))

    # model level: what one L-BFGS-B evaluation costs (parameters in, value + gradients out); plain launches,
    # then on CUDA the fitter's captured graph (``use_graph``, replayed from the second evaluation on)
    variants = [("warp", False, "plain launches")]
    if dev.is_cuda:
        variants.append(("warp graph", True, "CUDA graph replay"))
    for impl, use_graph, how in variants:
        m = ModelObjective(model, cams, masks, device=dev, use_graph=use_graph)
        med, iqr, n, _ = _common.time_fn(lambda: m.value_and_grad(shape, pose, trans), device=dev.alias,
                                         repeats=repeats)
        if use_graph and not m.use_graph:  # the capture failed (ModelObjective warned): plain launches ran
            how = "plain launches (graph capture failed)"
        rows.append(_common.row(name + " (model, one L-BFGS-B evaluation)", impl, med, iqr, n,
                                f"{how}; body model + objective + adjoints; host copies in/out included",
                                device=dev.alias))

    try:
        peer = NumpyObjective(obj)
        e_np, g_np = peer.value_and_grad(verts_np)
        rel = float(np.linalg.norm(g_np - g_warp) / max(np.linalg.norm(g_warp), 1e-30))
        med, iqr, n, _ = _common.time_fn(lambda: peer.value_and_grad(verts_np), repeats=max(3, min(repeats, 3)),
                                         warmup=1)
        rows.append(_common.row(name + " (vertices)", "numpy+scipy+cv2", med, iqr, n,
                                f"E={e_np:.5g} (warp {e_warp:.5g}); |g_np - g_warp| / |g_warp| = {rel:.3g}",
                                device="host"))
    except ImportError as exc:
        print(f"bench_fit_iter: NumPy peer skipped ({exc})", file=sys.stderr)
    return rows


def main(argv=None) -> int:
    return _common.standalone(run, argv)


if __name__ == "__main__":
    sys.exit(main())
