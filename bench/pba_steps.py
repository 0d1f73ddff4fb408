"""Serial step counts of parallel banding (the pba last pass) on the bench's body-like masks, by band count.

A NumPy/Python emulation of ``edt_line_pba``'s phases on sampled rows of ``bench_distance.body_masks`` after the
1D column pass, for B bands per line: phase 1 (FH per band; the warp waits for its slowest band, so the count is
the largest number of pushes + pops over the bands), phase 2 (pairwise bridge merges: per round the longest walk,
summed over the log2(B) rounds) and the size of the merged envelope. No GPU needed; the counts times each
phase's SASS instructions per step (``bench/kernel_report.py --loops``) give the instructions a line costs.

    python bench/pba_steps.py --bands 8 16 32 --rows 30
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)


def column_distances(mask: np.ndarray) -> np.ndarray:
    """Vertical distance to the nearest set pixel of the same column, -1 where the column has none."""
    h = mask.shape[0]
    out = np.full(mask.shape, -1, np.int64)
    pos = np.arange(h)
    for j in range(mask.shape[1]):
        idx = np.flatnonzero(mask[:, j])
        if idx.size:
            k = np.searchsorted(idx, pos)
            lo = idx[np.clip(k - 1, 0, idx.size - 1)]
            hi = idx[np.clip(k, 0, idx.size - 1)]
            out[:, j] = np.minimum(np.abs(pos - lo), np.abs(pos - hi))
    return out


def hidden(l, fl, t, ft, r, fr) -> bool:
    """Is site t off the lower envelope of the parabolas at l < t < r (the kernels' hull_hidden)?"""
    return ((fr - ft) + (r - t) * (r + t)) * (t - l) <= ((ft - fl) + (t - l) * (t + l)) * (r - t)


def line_steps(f: list, bands: int) -> tuple[int, int, int]:
    """(phase-1 steps of the slowest band, summed longest merge walk per round, envelope size) of one line."""
    n = len(f)
    m = -(-n // bands)
    stacks, p1 = [], 0
    for b in range(bands):
        st, ops = [], 0
        for q in range(b * m, min(n, (b + 1) * m)):
            ops += 1
            if f[q] is None:
                continue
            while len(st) >= 2 and hidden(st[-2], f[st[-2]], st[-1], f[st[-1]], q, f[q]):
                st.pop()
                ops += 1
            st.append(q)
        stacks.append(st)
        p1 = max(p1, ops)
    groups, p2 = stacks, 0
    while len(groups) > 1:
        merged, longest = [], 0
        for a in range(0, len(groups), 2):
            left, right = groups[a], groups[a + 1]
            if not (left and right):
                merged.append(left + right)
                continue
            tl, hr, walk = len(left) - 1, 0, 0
            while True:
                if tl > 0 and hidden(left[tl - 1], f[left[tl - 1]], left[tl], f[left[tl]], right[hr], f[right[hr]]):
                    tl, walk = tl - 1, walk + 1
                elif hr < len(right) - 1 and hidden(left[tl], f[left[tl]], right[hr], f[right[hr]],
                                                    right[hr + 1], f[right[hr + 1]]):
                    hr, walk = hr + 1, walk + 1
                else:
                    break
            merged.append(left[:tl + 1] + right[hr:])
            longest = max(longest, walk)
        groups, p2 = merged, p2 + longest + 1
    return p1, p2, len(groups[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bands", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--rows", type=int, default=30, help="rows sampled per mask")
    ap.add_argument("--size", type=int, default=1004)
    a = ap.parse_args(argv)
    from bench.bench_distance import body_masks

    masks = body_masks(size=a.size)
    rng = np.random.default_rng(0)
    lines = []
    for mask in masks:
        g = column_distances(mask != 0)
        for i in rng.choice(mask.shape[0], min(a.rows, mask.shape[0]), replace=False):
            lines.append([int(x) ** 2 if x >= 0 else None for x in g[i]])
    print(f"{len(lines)} rows of {len(masks)} x {a.size}^2 body masks; mean / max over rows")
    for b in a.bands:
        s = np.array([line_steps(f, b) for f in lines])
        print(f"B = {b:3d}: phase-1 steps {s[:, 0].mean():6.1f} / {s[:, 0].max():4d}   merge steps "
              f"{s[:, 1].mean():6.1f} / {s[:, 1].max():4d}   envelope {s[:, 2].mean():6.1f} / {s[:, 2].max():4d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
