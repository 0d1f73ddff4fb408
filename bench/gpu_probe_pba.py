"""GPU probe for build-time variants of the distance kernels: the same ``DistanceTransform`` plan run with a
copy of ``kernels/distance.py`` (or another kernel file) whose module constants are overridden, side by side.

A variant is ``LABEL=PATH[:NAME=VALUE,...]``: the file at PATH (relative to the repository root; ``-``: the
package's own kernels/distance.py) is loaded as its own Python module (so Warp builds it as its own module,
with its own cache entry), each ``NAME = wp.constant(...)`` line named is rewritten to the value given, and the
plan's kernel module is swapped for it; a name ``plan.ATTR`` sets that plan attribute instead (an int or bool,
e.g. ``plan._column_words=0``). Every variant is checked against SciPy on 2 of the 8 masks and timed as
CUDA-graph replays (median, IQR), with per-kernel GPU times, as in ``gpu_probe_distance.py``. ``--ncu`` runs
each variant's plan a few times without timing, for ``ncu -k regex:edt_`` to profile warm launches. Writes
``$OUT/pba_probe.json``.

    python3 bench/gpu_probe_pba.py --device cuda:0 --variant s3=- \\
        --variant b16=-:PBA_BANDS=16,TILE_ROWS=2,plan._column_words=1
    python3 bench/gpu_probe_pba.py --device cpu --size 64   # smoke test here
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import re
import sys
import tempfile
import time
import traceback

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from bench.gpu_probe_distance import _check, _import_warpfit, _kernel_times, _scipy, write_rows  # noqa: E402


def parse_variant(spec: str):
    """``LABEL=PATH[:NAME=VALUE,...]`` -> (label, path, {name: value})."""
    label, _, rest = spec.partition("=")
    path, _, consts = rest.partition(":")
    over = {}
    for item in filter(None, consts.split(",")):
        name, _, value = item.partition("=")
        over[name.strip()] = value.strip()
    return label, path or "-", over


CONSTANT_LINE = r"^{name} = wp\.constant\(.*?\)(?P<c>\s*#.*)?$"  # a kernel module constant (and its comment)


def rewrite_lines(src: str, assigns: dict, pattern: str = CONSTANT_LINE, fmt: str = "{name} = wp.constant({value})",
                  where: str = "-") -> str:
    """``src`` with the first line matching ``pattern`` (``{name}`` filled in) of each name in ``assigns``
    replaced by ``fmt`` (``{name}``, ``{value}``), its trailing comment kept; ValueError naming ``where`` if a
    name has no such line."""
    for name, value in assigns.items():
        pat = re.compile(pattern.format(name=re.escape(name)), re.M)
        if not pat.search(src):
            raise ValueError(f"{where}: no line for '{name}'")
        src = pat.sub(lambda m: fmt.format(name=name, value=value) + (m.group("c") or ""), src, count=1)
    return src


def load_variant(label: str, path: str, over: dict):
    """The kernel file at ``path`` with its ``NAME = wp.constant(...)`` lines rewritten, as a fresh module
    (one per file and set of constants, so variants that differ only in plan attributes share a build)."""
    key = path + "".join(f",{k}={v}" for k, v in sorted(over.items()))
    mod_name = "warpfit_probe_" + hashlib.sha1(key.encode()).hexdigest()[:10]
    if mod_name in sys.modules:
        return sys.modules[mod_name]
    src = open(os.path.join(_ROOT, "kernels/distance.py" if path == "-" else path)).read()
    src = rewrite_lines(src, over, where=path)
    tmp = os.path.join(tempfile.mkdtemp(prefix="pba_probe_"), mod_name + ".py")
    with open(tmp, "w") as f:
        f.write(src)
    spec = importlib.util.spec_from_file_location(mod_name, tmp)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = mod
    spec.loader.exec_module(mod)
    return mod


def _plan(cls, shape, idx_on, dev, module):
    """A pba plan built against ``module`` in place of warpfit.kernels.distance (its structs, its kernels)."""
    import warpfit.kernels as pkg
    from warpfit.kernels import distance as base

    if module is not None:
        pkg.distance = module
    try:
        return cls(shape, return_indices=idx_on, method="pba", device=dev)
    finally:
        pkg.distance = base


def probe(device: str, size: int, repeats: int, variants, with_idx: bool, ncu: bool, path=None) -> dict:
    _import_warpfit()
    import warp as wp

    from bench import _common
    from bench.bench_distance import body_masks, noise_masks
    from warpfit.ops.distance import DistanceTransform
    from warpfit.runtime import resolve_device, warp

    warp()
    dev = resolve_device(device)
    rows = []
    cases = [("blob", body_masks(size=size))] + ([] if ncu else [("noise", noise_masks(size=size))])
    for case, masks in cases:
        ref = _scipy(masks)
        wm = wp.array(masks, dtype=wp.uint8, device=dev)
        for label, src, over in variants:  # (not `path`: that is where the rows go)
            for idx_on in ((False, True) if with_idx else (False,)):
                row = {"case": case, "variant": label, "path": src, "constants": over, "indices": idx_on}
                t0 = time.perf_counter()
                try:
                    consts = {k: v for k, v in over.items() if not k.startswith("plan.")}
                    plan = _plan(DistanceTransform, masks.shape, idx_on, dev,
                                 None if src == "-" and not consts else load_variant(label, src, consts))
                    for k, v in over.items():
                        if k.startswith("plan."):
                            setattr(plan, k[5:], type(getattr(plan, k[5:]))(int(v)))
                    plan.run(wm)  # compiles
                    d = plan.distance.numpy()
                    idx = plan.indices.numpy().reshape(masks.shape + (2,)) if idx_on else None
                    err, idx_err, idx_ok = _check(masks, ref, d, idx)
                    row.update(max_err_px=err, exact=bool(err <= 1e-3 and idx_ok and idx_err <= 1e-3))
                    if ncu:
                        for _ in range(3):
                            plan.run(wm)
                        wp.synchronize_device(dev)
                    elif dev.is_cuda:
                        med, iqr, samples = _common.time_cuda_graph(lambda: plan.run(wm), device=dev.alias,
                                                                    repeats=repeats)
                        row.update(graph_ms=round(med, 4), graph_iqr_ms=round(iqr, 4), graph_samples=len(samples))
                        row["kernels_ms"] = _kernel_times(wp, lambda: plan.run(wm), dev)
                    else:
                        med, iqr, n, _ = _common.time_fn(lambda: plan.run(wm), device=dev.alias, warmup=1, repeats=2)
                        row.update(plain_ms=round(med, 4))
                except Exception as exc:
                    traceback.print_exc()
                    row.update(error=f"{type(exc).__name__}: {exc}", exact=False)
                row["probe_s"] = round(time.perf_counter() - t0, 2)
                rows.append(row)
                if path:  # after every row, so a run cut short by its time limit keeps what it measured
                    with open(path, "w") as f:
                        json.dump({"metadata": _common.metadata(dev.alias), "size": size, "rows": rows}, f, indent=1)
                ms = row.get("graph_ms", row.get("plain_ms", float("nan")))
                tag = label + ("+idx" if idx_on else "")
                print(f"{case:5s} {tag:18s} {ms:9.4f} ms  exact={row.get('exact')}  err={row.get('max_err_px')}  "
                      f"kernels={row.get('kernels_ms', '')}  {row.get('error', '')}", flush=True)
    return {"metadata": _common.metadata(dev.alias), "size": size, "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--size", type=int, default=1004)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--variant", action="append", default=[],
                    help="LABEL=PATH[:NAME=VALUE,...]; PATH '-' is the installed kernels (default: base only)")
    ap.add_argument("--indices", action="store_true", help="also each variant with the feature transform")
    ap.add_argument("--ncu", action="store_true", help="run each plan a few times, untimed (for ncu)")
    ap.add_argument("--lineinfo", action="store_true", help="build with line info (wp.config.lineinfo), for ncu")
    ap.add_argument("--json", default=None, help="output path (default: $OUT/pba_probe.json)")
    a = ap.parse_args(argv)
    variants = [parse_variant(v) for v in (a.variant or ["base=-"])]
    if a.lineinfo:
        import warp as wp

        wp.config.lineinfo = True
    path = a.json or os.path.join(os.environ.get("OUT", "."), "pba_probe.json")
    res = probe(a.device, a.size, max(a.repeats, 1), variants, a.indices, a.ncu, path)
    return write_rows(res, path)


if __name__ == "__main__":
    sys.exit(main())
