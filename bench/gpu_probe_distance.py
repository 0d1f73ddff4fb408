"""GPU probe for the distance-transform variants: exactness and graph-replay time of each, side by side.

For every variant (``DistanceTransform(method=..., band=...)``) on 8 x 1004 x 1004 masks (the bench's
body-like blobs and 20 % noise): checks the result against SciPy on 2 of the 8 masks (and the feature
transform, where asked, points at a site at the reported distance), times ``plan.run`` as CUDA-graph replays
(``wp.ScopedCapture``; warm-up, median and IQR of >= 50 samples of 10 replays, CUDA events), times one plain
launch sequence, and lists per-kernel GPU times (``wp.ScopedTimer(cuda_filter=wp.TIMING_KERNEL)``, medians
over 5 runs). A variant that fails (compile error, wrong result) is reported and the others still run.
Needs only warp, numpy and scipy. Writes ``$OUT/distance_probe.json`` (or ``--json PATH``).

    python3 bench/gpu_probe_distance.py --device cuda:0          # on the GPU machine, < 60 s
    python3 bench/gpu_probe_distance.py --device cpu --size 128  # smoke test here
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)


def _import_warpfit():
    """warpfit with warpfit.kernels: an install maps kernels/ there; a bare checkout gets an alias."""
    try:
        import warpfit.kernels  # noqa: F401
    except ImportError:
        import kernels

        sys.modules["warpfit.kernels"] = kernels
        import warpfit

        warpfit.kernels = kernels


# (label, method, band, return_indices, also on the noise case, tile band or None = auto ~ n / 31): the
# candidates, "pba" (parallel-banding last pass; ignores the tile band) right after the current CUDA default.
# band = chunk of the 1D pass (tiles/pba: <= 32 reads the mask once, via chunk bit masks); tile band = queries
# per thread in the shared-memory pass of tiles/tilescan (auto: 33 for n = 1004).
VARIANTS = [
    ("bands", "bands", 32, False, True, None),
    ("tiles", "tiles", 32, False, True, None),
    ("pba", "pba", 32, False, True, None),
    ("tilescan", "tilescan", 32, False, True, None),
    ("tiles chunk16", "tiles", 16, False, False, None),
    ("tilescan chunk16", "tilescan", 16, False, False, None),
    ("tiles chunk64", "tiles", 64, False, False, None),
    ("tiles tb16", "tiles", 32, False, False, 16),
    ("tilescan tb16", "tilescan", 32, False, False, 16),
    ("tiles tb64", "tiles", 32, False, False, 64),
    ("tilescan tb64", "tilescan", 32, False, False, 64),
    ("bands+idx", "bands", 32, True, False, None),
    ("tiles+idx", "tiles", 32, True, False, None),
    ("pba+idx", "pba", 32, True, False, None),
    ("tilescan+idx", "tilescan", 32, True, False, None),
    ("lines", "lines", 32, False, False, None),
]
BUDGET_S = 50.0  # stop starting variants after this (the probe must finish in < 60 s)
CHECK = (0, 5)  # masks compared with SciPy


def _scipy(masks):
    from scipy import ndimage

    return {i: ndimage.distance_transform_edt(masks[i] == 0) for i in CHECK}


def _check(masks, ref, d, idx):
    """Max |d - scipy| over the checked masks; with idx, the worst |dist(idx) - d| and whether idx hits sites."""
    err = 0.0
    idx_err = 0.0
    idx_ok = True
    h, w = masks.shape[1:]
    yy, xx = np.mgrid[:h, :w]
    for i in CHECK:
        err = max(err, float(np.abs(d[i].astype(np.float64) - ref[i]).max()))
        if idx is not None:
            r, c = idx[i, ..., 0], idx[i, ..., 1]
            if (r < 0).any() or (c < 0).any() or (r >= h).any() or (c >= w).any():
                idx_ok = False
                continue
            idx_ok &= bool(masks[i][r, c].all())
            idx_err = max(idx_err, float(np.abs(np.hypot(r - yy, c - xx) - d[i]).max()))
    return err, idx_err, idx_ok


def _kernel_times(wp, fn, dev, runs=5):
    """Median GPU time per kernel name (ms) over ``runs`` plain launch sequences."""
    per = {}
    for _ in range(runs):
        with wp.ScopedTimer("probe", print=False, synchronize=True, cuda_filter=wp.TIMING_KERNEL) as t:
            fn()
        seen = {}
        for r in t.timing_results:
            name = r.name.split("(")[0].replace("forward kernel ", "").strip()
            seen[name] = seen.get(name, 0.0) + r.elapsed
        for k, v in seen.items():
            per.setdefault(k, []).append(v)
    return {k: round(float(np.median(v)), 4) for k, v in per.items()}


def probe(device: str, size: int, repeats: int, variants=None) -> dict:
    _import_warpfit()
    import warp as wp

    from bench import _common
    from bench.bench_distance import K, body_masks, noise_masks
    from warpfit.ops.distance import DistanceTransform
    from warpfit.runtime import resolve_device, warp

    warp()
    dev = resolve_device(device)
    rows = []
    start = time.perf_counter()
    for case, masks in (("blob", body_masks(size=size)), ("noise", noise_masks(size=size))):
        ref = _scipy(masks)
        wm = wp.array(masks, dtype=wp.uint8, device=dev)
        for label, method, band, with_idx, on_noise, tile_band in variants or VARIANTS:
            if case != "blob" and not on_noise:
                continue
            row = {"case": case, "variant": label, "method": method, "band": band, "indices": with_idx,
                   "tile_band": tile_band, "shape": list(masks.shape)}
            if time.perf_counter() - start > BUDGET_S:
                row.update(error="skipped: probe time budget spent", exact=None)
                rows.append(row)
                print(f"{case:5s} {label:16s} skipped (time budget)", flush=True)
                continue
            t0 = time.perf_counter()
            try:
                plan = DistanceTransform(masks.shape, return_indices=with_idx, method=method, band=band, device=dev)
                if tile_band is not None and getattr(plan, "_tile_last", False):
                    plan._tile_band = int(tile_band)  # queries per thread of the shared-memory pass (>= 4)
                row["tile_band_used"] = getattr(plan, "_tile_band", None)
                out = plan.run(wm)  # compiles
                d = plan.distance.numpy()
                idx = plan.indices.numpy().reshape(masks.shape + (2,)) if with_idx else None
                err, idx_err, idx_ok = _check(masks, ref, d, idx)
                row.update(max_err_px=err, exact=bool(err <= 1e-3 and idx_ok and idx_err <= 1e-3))
                if with_idx:
                    row.update(index_dist_err_px=idx_err, index_hits_site=idx_ok)
                row["tiled_last_pass"] = bool(getattr(plan, "_tile_last", False))
                med, iqr, n, _ = _common.time_fn(lambda: plan.run(wm), device=dev.alias, warmup=2,
                                                  repeats=10 if dev.is_cuda else 2)
                row.update(plain_ms=round(med, 4), plain_iqr_ms=round(iqr, 4))
                if dev.is_cuda:
                    med, iqr, samples = _common.time_cuda_graph(lambda: plan.run(wm), device=dev.alias,
                                                                repeats=repeats)
                    row.update(graph_ms=round(med, 4), graph_iqr_ms=round(iqr, 4), graph_samples=len(samples))
                    row["kernels_ms"] = _kernel_times(wp, lambda: plan.run(wm), dev)
                del out
            except Exception as exc:
                traceback.print_exc()
                row.update(error=f"{type(exc).__name__}: {exc}", exact=False)
            row["probe_s"] = round(time.perf_counter() - t0, 2)
            rows.append(row)
            ms = row.get("graph_ms", row.get("plain_ms", float("nan")))
            print(f"{case:5s} {label:16s} {ms:9.4f} ms  exact={row.get('exact')}  err={row.get('max_err_px')}  "
                  f"kernels={row.get('kernels_ms', '')}  {row.get('error', '')}", flush=True)
    return {"metadata": _common.metadata(dev.alias), "masks": f"{K} x {size} x {size}", "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--size", type=int, default=1004)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--only", default="", help="comma-separated variant labels (default: all)")
    ap.add_argument("--json", default=None, help="output path (default: $OUT/distance_probe.json)")
    a = ap.parse_args(argv)
    variants = [v for v in VARIANTS if not a.only or v[0] in a.only.split(",")]
    res = probe(a.device, a.size, max(a.repeats, 1), variants)
    path = a.json or os.path.join(os.environ.get("OUT", "."), "distance_probe.json")
    return write_rows(res, path)


def write_rows(res: dict, path: str) -> int:
    """Write a probe's result as JSON; exit status 1 if any row was not exact."""
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    print(f"wrote {path}")
    return 0 if all(r.get("exact") is not False for r in res["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
