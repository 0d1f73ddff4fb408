"""Work model of the banded distance-transform scans (``tiles``/``tilescan``/``bands``) on the bench's masks.

The last parabola pass of those methods (see ``warpfit.ops.distance``) finds the nearest site's position at every
band start by an outward search (steps: the distance found + 1), then scans each query from the previous query's
argmin up to the band end's argmin, stopping once the query-to-candidate offset alone exceeds the best value.
This script counts those steps per pixel with SciPy's exact feature transform standing in for the argmins, under
two mappings of a warp's 32 lanes:

- ``bands of one line`` (``tilescan``, ``tiles``): each step costs the slowest of the line's bands;
- ``adjacent lines`` (a transposed hand-over, not built): lanes are 32 adjacent lines at the same band.

``python bench/scan_steps.py [--size 1004] [--band 32]`` prints search and scan steps per pixel for the bench's
body-like blobs and 20 % noise (``bench/bench_distance.py``). No GPU needed; a model, not a timing.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench.bench_distance import body_masks, noise_masks  # noqa: E402


def steps(mask: np.ndarray, band: int):
    """Per line and band: (search steps at the band start, scan steps per query), lines along the last axis."""
    from scipy import ndimage

    d, (_, p) = ndimage.distance_transform_edt(mask == 0, return_indices=True)
    h, w = mask.shape
    starts = np.arange(0, w, band)
    search = np.ceil(d[:, starts]) + 1  # (H, bands)
    prev = np.concatenate([p[:, :1], p[:, :-1]], axis=1)  # the previous query's argmin
    hi = p[:, np.minimum((np.arange(w) // band + 1) * band, w - 1)]  # the band end's argmin
    scan = np.maximum(np.minimum(hi, np.arange(w)[None] + np.ceil(d)) - prev + 1, 1)  # (H, W)
    per_band = np.zeros((h, len(starts), band))
    for b, s in enumerate(starts):
        seg = scan[:, s:s + band]
        per_band[:, b, :seg.shape[1]] = seg
    return search, per_band


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1004)
    ap.add_argument("--band", type=int, default=32)
    ap.add_argument("--masks", type=int, default=2, help="masks of each kind (the bench uses 8)")
    a = ap.parse_args(argv)
    lanes = 32  # a warp
    print(f"{'case':6s} {'lanes':18s} {'search/px':>10s} {'scan/px':>9s}")
    for name, masks in (("blob", body_masks(k=a.masks, size=a.size)), ("noise", noise_masks(k=a.masks, size=a.size))):
        tot = {"bands of one line": [0.0, 0.0], "adjacent lines": [0.0, 0.0]}
        for m in masks:
            search, per_band = steps(m, a.band)
            # bands of one line in lock-step: the slowest band of the line, per search and per query index
            tot["bands of one line"][0] += search.max(1).sum() * lanes
            tot["bands of one line"][1] += per_band.max(1).sum() * lanes
            # 32 adjacent lines at one band: the slowest line of the group
            n = (len(m) // lanes) * lanes
            tot["adjacent lines"][0] += search[:n].reshape(-1, lanes, search.shape[1]).max(1).sum() * lanes
            sums = per_band.sum(2)[:n]
            tot["adjacent lines"][1] += sums.reshape(-1, lanes, sums.shape[1]).max(1).sum() * lanes
        px = masks[0].size * len(masks)
        for k, (s, q) in tot.items():
            print(f"{name:6s} {k:18s} {s / px:10.2f} {q / px:9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
