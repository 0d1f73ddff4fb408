"""Distance transform of 8 x 1004 x 1004 silhouettes: Warp vs OpenCV, SciPy (and CuPy on CUDA), one run.

Cases: ``blob`` (a body-like union of ellipses, ~20% fill, slightly different per camera) and ``noise``
(i.i.d. random pixels, 20% fill). Every implementation computes D(T): the distance of each pixel to the
nearest set pixel. Warp's timed region is the plan's ``run`` on masks already on the device (a CUDA graph
replay on CUDA): the device's default method (``lines`` on a CPU, ``pba`` on CUDA), with and without the
feature transform; host peers get NumPy masks. Accuracy vs SciPy goes into each row's notes.

``python bench/bench_distance.py --device cuda --json out.json``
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


def body_masks(k: int = K, size: int = SIZE, seed: int = 0) -> np.ndarray:
    """(k, size, size) uint8 0/1: a standing figure from ellipses (head, torso, arms, legs), ~20% fill."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:size, :size].astype(np.float32) / size
    out = np.zeros((k, size, size), np.uint8)
    parts = [  # (cy, cx, ry, rx) in image fractions
        (0.12, 0.50, 0.065, 0.05), (0.37, 0.50, 0.20, 0.11), (0.36, 0.33, 0.17, 0.035), (0.36, 0.67, 0.17, 0.035),
        (0.70, 0.44, 0.24, 0.05), (0.70, 0.56, 0.24, 0.05), (0.52, 0.50, 0.06, 0.12),
    ]
    for i in range(k):
        m = np.zeros((size, size), bool)
        sx = rng.uniform(0.85, 1.25)  # views differ in width
        for cy, cx, ry, rx in parts:
            cx = 0.5 + (cx - 0.5) * sx + rng.normal(0, 0.005)
            m |= ((yy - cy) / ry) ** 2 + ((xx - cx) / (rx * sx)) ** 2 < 1
        out[i] = m
    return out


def noise_masks(k: int = K, size: int = SIZE, seed: int = 1, fill: float = 0.2) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.random((k, size, size)) < fill).astype(np.uint8)


def _scipy_edt(masks):
    from scipy import ndimage

    return np.stack([ndimage.distance_transform_edt(m == 0) for m in masks])


def run(device: str, quick: bool) -> list[dict]:
    import warp as wp

    from warpfit.ops.distance import DistanceTransform
    from warpfit.runtime import resolve_device, warp

    warp()
    dev = resolve_device(device)
    repeats = 3 if quick else (30 if dev.is_cuda else 7)
    size = 256 if quick else SIZE
    rows = []
    for case, masks in (("blob", body_masks(size=size)), ("noise", noise_masks(size=size))):
        name = f"edt {case} {K}x{size}x{size}"
        fill = float(masks.mean())
        ref = _scipy_edt(masks)

        def err(d):
            return float(np.abs(np.asarray(d, np.float64) - ref).max())

        # --- warp: the preallocated plan (the device's default method), masks already on the device
        for with_idx in (False, True):
            plan = DistanceTransform(masks.shape, return_indices=with_idx, device=dev)
            wm = wp.array(masks, dtype=wp.uint8, device=dev)
            plan.run(wm)
            e = err(plan.distance.numpy())
            if dev.is_cuda:
                med, iqr, samples = _common.time_cuda_graph(lambda: plan.run(wm), device=dev.alias, repeats=repeats)
                n = len(samples)
                how = "CUDA graph replay"
            else:
                med, iqr, n, _ = _common.time_fn(lambda: plan.run(wm), device=dev.alias, repeats=repeats)
                how = "single-threaded Warp CPU"
            impl = "warp+indices" if with_idx else "warp"
            rows.append(_common.row(name, impl, med, iqr, n,
                                    f"{how}; method {plan.method}; fill {fill:.2f}; max err vs scipy {e:.2e} px",
                                    device=dev.alias))

        # --- SciPy, single-threaded, per mask
        med, iqr, n, _ = _common.time_fn(lambda: _scipy_edt(masks),
                                          repeats=max(3, repeats // 3 if dev.is_cuda else repeats))
        rows.append(_common.row(name, "scipy.ndimage", med, iqr, n, "distance_transform_edt per mask", device="host"))

        # --- OpenCV, per mask (exact EDT with DIST_MASK_PRECISE)
        try:
            import cv2

            inv = [np.ascontiguousarray((m == 0).astype(np.uint8)) for m in masks]

            def cv_run():
                return [cv2.distanceTransform(x, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) for x in inv]

            e = err(np.stack(cv_run()))
            threads = cv2.getNumThreads()
            for nt in sorted({threads, 1}, reverse=True):
                cv2.setNumThreads(nt)
                med, iqr, n, _ = _common.time_fn(cv_run, repeats=repeats)
                rows.append(_common.row(name, "opencv" if nt == threads else "opencv 1 thread", med, iqr, n,
                                        f"cv2 {cv2.__version__} DIST_MASK_PRECISE, {nt} thread(s); "
                                        f"max err {e:.2e} px", device="host"))
            cv2.setNumThreads(threads)
        except ImportError as exc:
            print(f"bench_distance: OpenCV skipped ({exc})", file=sys.stderr)

        # --- CuPy on CUDA
        if dev.is_cuda:
            try:
                import cupy as cp
                from cupyx.scipy import ndimage as cnd

                with cp.cuda.Device(dev.ordinal):
                    inv = cp.asarray(masks == 0)

                    def cp_run():
                        out = [cnd.distance_transform_edt(inv[i]) for i in range(len(masks))]
                        cp.cuda.get_current_stream().synchronize()
                        return out

                    e = err(cp.stack(cp_run()).get())
                    med, iqr, n, _ = _common.time_fn(cp_run, repeats=repeats)
                rows.append(_common.row(name, "cupy", med, iqr, n,
                                        f"cupyx.scipy.ndimage.distance_transform_edt per mask, cupy {cp.__version__}; "
                                        f"max err {e:.2e} px", device=dev.alias))
            except Exception as exc:  # cupy absent or broken: the Warp rows still stand
                print(f"bench_distance: CuPy skipped ({type(exc).__name__}: {exc})", file=sys.stderr)
    return rows


def main(argv=None) -> int:
    return _common.standalone(run, argv)


if __name__ == "__main__":
    sys.exit(main())
