"""Where one evaluation of the silhouette objective spends its time on CUDA (bench_fit_iter's scene: 8 x 1004):
CUDA-graph replays of the selection alone, the terms forward (projection + both terms), the terms forward and
backward on the frozen selection, and the whole vertex-level step (selection + terms + backward), medians of
30. Run it from two checkouts in one call to compare builds.

    python3 bench/gpu/gpu_probe_objective_parts.py --device cuda:0 --json $OUT/objective_parts.json
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if _ROOT not in sys.path:  # run as a script: make ``bench`` and ``warpfit`` importable
    sys.path.insert(0, _ROOT)

from bench import _common  # noqa: E402


def run(device: str, repeats: int = 30) -> list[dict]:
    from bench.bench_fit_iter import SIZE, _scene, vertex_step_fn
    from warpfit.fitting.objective import Objective
    from warpfit.runtime import resolve_device, warp

    wp = warp()
    dev = resolve_device(device)
    model, cams, masks, shape, pose, trans = _scene(SIZE)
    obj = Objective(cams, masks, model.faces, model.num_vertices, device=dev)
    verts = model.forward(shape, pose, trans).vertices
    v = wp.array(verts.astype(np.float32), dtype=wp.vec3, device=dev, requires_grad=True)
    e, _ = obj.value_and_grad(verts)  # sizes the outline buffers

    def select():
        obj.select(v)

    def forward():
        obj.record(v)

    forward_backward = vertex_step_fn(obj, v, select=False)
    step = vertex_step_fn(obj, v)
    rows = []
    for name, fn in (("selection", select), ("terms forward", forward), ("terms forward + backward", forward_backward),
                     ("vertex step", step)):
        med, iqr, samples = _common.time_cuda_graph(fn, device=dev.alias, repeats=repeats)
        rows.append(_common.row(f"objective {len(cams)}x{SIZE}: {name}", "warp", med, iqr, len(samples),
                                f"CUDA graph replay; E={e:.6g}", device=dev.alias))
        print(f"{name:28s} {med:8.4f} ms  (IQR {iqr:.4f})", flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    rows = run(a.device)
    if a.json:
        _common.write_json(a.json, rows, a.device)
    return 0


if __name__ == "__main__":
    sys.exit(main())
