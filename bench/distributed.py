"""Throughput of ``warpfit fit --workers N --chunk C --spine-stride K`` (frames per minute; chunks started from the
chunk before (K 1) or from the spine) and how far the chunked frames lie from a serial run's.

Method: a synthetic ``walk`` capture (4 cameras, 96 px, seed 11, ``--fps`` frames a second), the real pipeline (no
stand-ins) with the CPU test settings (hull 48, no escape, 2 shape-window frames, no ground truth, overlays or body
picture; a lost frame is not re-fitted by the whole pipeline, which bounds the run time); a serial ``warpfit.fit``
of the same frames, then ``fit_distributed`` on an embedded LocalCluster of N processes (one thread each) at spine
stride K, for each ``--runs N:K``. Wall time from the call to the merged outputs, cluster start included. Per frame
the chunked fit is compared with the serial one: largest joint-rotation change (rad), translation and mean vertex
distance (mm), mean-IoU change. One BLAS thread (OMP_NUM_THREADS=1), as the workers have, for identical arithmetic.

``OMP_NUM_THREADS=1 python bench/distributed.py [--device cpu] [--frames 8] [--fps 100] [--chunk 3] [--runs 2:1,2:4]
[--captures N] [--json bench/results/distributed_cpu.json]``

``--captures N`` (N > 1): a batch instead, the throughput of several captures in flight (what the workers of one
GPU share): N walks of the seed's subject at frame rates fps, fps - 10, ... (different frames of one person, so
the shape fitted once suits all), each run ``fit_distributed`` of the whole batch with the runs' worker counts;
no serial peer and no per-frame comparison (the batch's shape comes from its best capture, not capture 0's own).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``bench`` importable, and not this file as ``distributed``
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != here]
    sys.path.insert(0, os.path.dirname(here))

from bench import _common  # noqa: E402

OPTS = {"hull_resolution": 48, "escape": False, "shape_frames": 2, "evaluate": False, "overlays": False,
        "body_image": False, "reinit_full": False}


def _params(out: Path, f: int):
    p = json.loads((out / f"{f:06d}" / "params.json").read_text())
    return [np.asarray(p[k], np.float64) for k in ("shape", "pose", "translation")] + [p["mean_iou"]]


def compare(serial: Path, chunked: Path, frames, model) -> list[dict]:
    """Per frame: how far the chunked fit lies from the serial one."""
    rows = []
    for f in frames:
        a, b = _params(serial, f), _params(chunked, f)
        va = model.forward(shape=a[0], pose=a[1], translation=a[2]).vertices
        vb = model.forward(shape=b[0], pose=b[1], translation=b[2]).vertices
        rows.append({"frame": f, "identical": bool(all(np.array_equal(x, y) for x, y in zip(a[:3], b[:3]))),
                     "max_joint_rad": float(np.max(np.linalg.norm(a[1] - b[1], axis=1))),
                     "translation_mm": float(np.linalg.norm(a[2] - b[2]) * 1e3),
                     "vertex_mean_mm": float(np.mean(np.linalg.norm(np.asarray(va) - np.asarray(vb), axis=1)) * 1e3),
                     "mean_iou_serial": a[3], "mean_iou_chunked": b[3]})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cpu")
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--chunk", type=int, default=3)
    p.add_argument("--fps", type=float, default=100.0)
    p.add_argument("--runs", default="2:1,2:4", help="WORKERS:SPINE_STRIDE, comma-separated")
    p.add_argument("--json", default=None)
    p.add_argument("--reuse", default=None, metavar="DIR",
                   help="a folder of an earlier run of this script: its capture and serial fit (the serial time is "
                        "then the sum of its frames' times, no start-up)")
    p.add_argument("--captures", type=int, default=1, help="N > 1: a batch of N captures (see the module doc)")
    a = p.parse_args(argv)
    if a.captures > 1:
        return batch(a)
    import warpfit
    from warpfit.body.model import BodyModel
    from warpfit.synth import synthesize

    frames = list(range(a.frames))
    if a.reuse and (Path(a.reuse) / "serial" / "summary.json").is_file():
        tmp = Path(a.reuse)
        cap = tmp / "cap"
        serial_s = json.loads((tmp / "serial" / "summary.json").read_text())["totals"]["seconds"]
        how = "sum of frame times (reused)"
    else:
        tmp = Path(tempfile.mkdtemp(prefix="warpfit-bench-dist-"))
        cap = synthesize(tmp / "cap", cameras=4, size=96, frames=a.frames, seed=11, motion="walk", fps=a.fps)
        t0 = time.perf_counter()
        warpfit.fit(cap, device=a.device, out=tmp / "serial", progress=False, **OPTS)
        serial_s = time.perf_counter() - t0
        how = "wall"
    rows = [_common.row("distributed/serial", "warpfit.fit", serial_s * 1e3, 0.0, 1,
                        notes=f"{a.frames / serial_s * 60:.2f} frames/min ({how})",
                        frames_per_min=a.frames / serial_s * 60, frames=a.frames, fps=a.fps, options=OPTS)]
    model = BodyModel.load()
    rows += _timed_runs(a, [cap], tmp, lambda n, k: f"distributed/{n} workers, spine stride {k}",
                        lambda out: {"versus_serial": compare(tmp / "serial", out, frames, model)})
    _common.print_table(rows)
    for r in rows[1:]:
        for c in r["versus_serial"]:
            print(f"{r['workers']}w k{r['spine_stride']} frame {c['frame']}: identical={c['identical']} joint "
                  f"{c['max_joint_rad']:.4f} rad t {c['translation_mm']:.2f} mm vertices {c['vertex_mean_mm']:.2f} mm IoU "
                  f"{c['mean_iou_serial']:.4f} -> {c['mean_iou_chunked']:.4f}")
    if a.json:
        _common.write_json(a.json, rows, a.device)
    return 0


def batch(a) -> int:
    """--captures N: the batch's throughput at each run's worker count (frames of all captures per minute)."""
    from warpfit.synth import synthesize

    tmp = Path(tempfile.mkdtemp(prefix="warpfit-bench-batch-"))
    caps = [synthesize(tmp / f"cap{i}", cameras=4, size=96, frames=a.frames, seed=11, motion="walk",
                       fps=a.fps - 10 * i) for i in range(a.captures)]
    rows = _timed_runs(a, caps, tmp, lambda n, k: f"batch/{a.captures} captures, {n} workers",
                       lambda out: {"captures": a.captures})
    _common.print_table(rows)
    if a.json:
        _common.write_json(a.json, rows, a.device)
    return 0


def _timed_runs(a, caps, tmp, name, extra) -> list:
    """One row per ``--runs`` entry WORKERS:STRIDE: ``fit_distributed`` of ``caps`` into tmp/w<N>k<K>, timed from
    the call to the merged outputs; name(n, k): the row's name; extra(out): more fields of the row."""
    from warpfit.pipeline.distributed import fit_distributed

    total = a.frames * len(caps)
    rows = []
    for n, k in ([int(x) for x in r.split(":")] for r in a.runs.split(",")):
        out = tmp / f"w{n}k{k}"
        t0 = time.perf_counter()
        fit_distributed(caps, out=out, workers=n, chunk=a.chunk, spine_stride=k, device=a.device, progress=True,
                        **OPTS)
        s = time.perf_counter() - t0
        rows.append(_common.row(name(n, k), f"fit_distributed chunk {a.chunk}", s * 1e3, 0.0, 1,
                                notes=f"{total / s * 60:.2f} frames/min", frames_per_min=total / s * 60, workers=n,
                                spine_stride=k, chunk=a.chunk, frames=a.frames, fps=a.fps, options=OPTS,
                                **extra(out)))
        print(f"{name(n, k)}: {s:.0f} s, {total / s * 60:.2f} frames/min", file=sys.stderr, flush=True)
    return rows


if __name__ == "__main__":
    sys.exit(main())
