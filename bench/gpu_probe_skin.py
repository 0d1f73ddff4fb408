"""GPU probe for issue 8's skinning goal (forward + backward <= 0.05 ms at batch 1 on an H100).

Times every body-model launch sequence of ``warpfit.ops.skin`` side by side on the packaged model (13 380
vertices, 22 joints, 20 shape coefficients), batch 1 and 64:

- ``staged``: ``BODY_PATH = "staged"`` with the hand-written adjoints (the current default);
- ``staged-autoadj``: the same with Warp's automatic adjoints (``CUSTOM_ADJOINTS = False``);
- ``fused`` / ``fused-b128`` / ``fused-b64``: ``BODY_PATH = "fused"`` (``ops.posed_body``) with 256 / 128 / 64
  threads per block in the backward's entry pass (``ENTRY_BLOCK``).

For each: the forward, forward + backward exactly as ``bench/bench_skin.py`` times it (the inputs' gradients
zeroed, a fresh ``wp.Tape``, backward seeded on the vertices), the same without zeroing (the lower bound), and
the session-2 bench protocol (one tape reused with ``tape.zero(); tape.reset()``, captured at the 25th call as
the bench did: ``Tape.reset`` keeps ``tape.gradients``, so the capture zeroes every earlier call's
buffers), each as CUDA-graph replays (``wp.ScopedCapture``; warm-up, CUDA events, median and IQR of >= 50
samples of 10 replays) with the number of memsets in the capture (``memsets_captured``; on CPU
``*_memsets_per_call``);
the per-kernel / memset / memcpy times of one plain (not captured) forward + backward
(``wp.ScopedTimer(cuda_filter=wp.TIMING_ALL)``, median of 5 runs); and the gradients w.r.t. shape, pose and
translation (seeds on vertices, joints and canonical joints) against ``staged`` (max abs difference over max
abs value, must be <= 1e-4). A failing variant is recorded and the others still run. Needs warp + numpy only.

``python bench/gpu_probe_skin.py --device cuda:0`` writes ``$OUT/skin_probe.json`` (or ``--json PATH``) and
prints a table; ``--device cpu --quick`` is a smoke test.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import subprocess
import sys
import time
import traceback

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if os.path.dirname(HERE) not in sys.path:
    sys.path.insert(0, os.path.dirname(HERE))

VARIANTS = {  # in run order (the time budget cuts from the end)
    # name: (BODY_PATH, CUSTOM_ADJOINTS, ENTRY_BLOCK)
    "staged": ("staged", True, 256),
    "fused": ("fused", True, 256),
    "fused-b128": ("fused", True, 128),
    "staged-autoadj": ("staged", False, 256),
    "fused-b64": ("fused", True, 64),
}
REFERENCE = "staged"
OLD_BENCH_CALLS = 23  # the session-2 bench_skin's plain calls on its tape before time_cuda_graph (3 warm-up + 20
# timed); the graph helper's own plain call is then the 24th and the capture the 25th, as there


def _stats(samples):
    s = np.asarray(samples, dtype=np.float64)
    q1, med, q3 = np.percentile(s, [25, 50, 75])
    return {"median_ms": float(med), "iqr_ms": float(q3 - q1), "samples": len(s)}


def _time_graph(wp, dev, fn, repeats, inner=10):
    """Capture ``fn`` once (after one plain call for compilation and caches) and time graph replays
    (``inner`` replays per sample, fewer for slow graphs so that the probe stays short)."""
    fn()
    wp.synchronize_device(dev)
    with wp.ScopedCapture(device=dev) as cap:
        memsets = _count_memsets(wp, fn)
    for _ in range(5):
        wp.capture_launch(cap.graph)
    wp.synchronize_device(dev)
    t0 = time.perf_counter()
    for _ in range(3):
        wp.capture_launch(cap.graph)
    wp.synchronize_device(dev)
    est_ms = (time.perf_counter() - t0) * 1e3 / 3
    inner = int(max(1, min(inner, 2.0 / max(est_ms, 1e-3))))
    samples = []
    for _ in range(repeats):
        e0 = wp.Event(dev, enable_timing=True)
        e1 = wp.Event(dev, enable_timing=True)
        wp.record_event(e0)
        for _ in range(inner):
            wp.capture_launch(cap.graph)
        wp.record_event(e1)
        wp.synchronize_event(e1)
        samples.append(wp.get_event_elapsed_time(e0, e1) / inner)
    return {**_stats(samples), "memsets_captured": memsets}


def _count_memsets(wp, fn):
    """Run ``fn()`` once, counting ``wp.array.zero_`` calls (tape.zero and gradient allocations: one memset
    each, a memset node when captured)."""
    orig = wp.array.zero_
    count = [0]

    def zero_(self):
        count[0] += 1
        return orig(self)

    wp.array.zero_ = zero_
    try:
        fn()
    finally:
        wp.array.zero_ = orig
    return count[0]


def _time_plain(wp, dev, fn, repeats):
    fn()
    wp.synchronize_device(dev)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(dev)
        samples.append((time.perf_counter() - t0) * 1e3)
    return _stats(samples)


def _kernel_profile(wp, dev, fn, runs=5):
    """Per-activity GPU times of one plain ``fn()`` (median over ``runs``), in launch order."""
    fn()
    wp.synchronize_device(dev)
    lists = []
    for _ in range(runs):
        with wp.ScopedTimer("probe", print=False, cuda_filter=wp.TIMING_ALL, synchronize=True,
                            report_func=lambda results, indent="": None) as timer:
            fn()
        lists.append([(r.name, int(r.filter), float(r.elapsed)) for r in timer.timing_results])
    n = min(len(x) for x in lists)
    out = []
    for k in range(n):
        out.append({"name": lists[0][k][0], "kind": {1: "kernel", 2: "kernel", 4: "memcpy", 8: "memset",
                                                      16: "graph"}.get(lists[0][k][1], str(lists[0][k][1])),
                    "ms": float(np.median([x[k][2] for x in lists]))})
    return out


def run_variant(name, model, ops, dev, B, repeats, inputs):
    import warp as wp

    path, custom, block = VARIANTS[name]
    ops.BODY_PATH, ops.CUSTOM_ADJOINTS, ops.ENTRY_BLOCK = path, custom, block
    a, p, t, seeds = inputs
    sh = wp.array(a.astype(np.float32), dtype=wp.float32, device=dev, requires_grad=True)
    po = wp.array(p.astype(np.float32), dtype=wp.vec3, device=dev, requires_grad=True)
    tr = wp.array(t.astype(np.float32), dtype=wp.vec3, device=dev, requires_grad=True)
    seed_v, seed_j, seed_c = (wp.array(s, dtype=wp.vec3, device=dev) for s in seeds)
    res = {"variant": name, "batch": B, "BODY_PATH": path, "CUSTOM_ADJOINTS": custom, "ENTRY_BLOCK": block}

    # gradients (plain launches), seeds on all three outputs
    tape = wp.Tape()
    with tape:
        outs = model.forward_warp(sh, po, tr, dev)
    for o, s in zip(outs, (seed_v, seed_j, seed_c)):
        o.grad.assign(s.reshape(o.shape))
    tape.backward()
    res["_values"] = [o.numpy().copy() for o in outs] + [x.grad.numpy().copy() for x in (sh, po, tr)]
    res["recorded"] = {"kernel_launches": sum(not callable(x) for x in tape.launches),
                       "functions": sum(callable(x) for x in tape.launches), "gradients": len(tape.gradients)}
    tape.reset()

    def fwd():
        model.forward_warp(sh, po, tr, dev)

    keep = {}

    def fwd_bwd():  # bench/bench_skin.py's protocol (as warpfit.fitting.optimize evaluates): zero inputs' grads, fresh tape
        for x in (sh, po, tr):
            x.grad.zero_()
        tape = wp.Tape()
        with tape:
            verts, _, _ = model.forward_warp(sh, po, tr, dev)
        tape.backward(grads={verts: seed_v.reshape(verts.shape)})
        keep["fwd_bwd"] = tape  # buffers made in a capture live with its graph

    def fwd_bwd_nozero():  # the same without zeroing the inputs' gradients (they accumulate): the lower bound
        tape = wp.Tape()
        with tape:
            verts, _, _ = model.forward_warp(sh, po, tr, dev)
        tape.backward(grads={verts: seed_v.reshape(verts.shape)})
        keep["fwd_bwd_nozero"] = tape

    otape = wp.Tape()

    def fwd_bwd_oldbench():  # the session-2 bench_skin protocol: one tape reused, zero() + reset() per call;
        with otape:  # Tape.reset keeps tape.gradients, so every call adds its buffers and zeroes all earlier ones
            verts, _, _ = model.forward_warp(sh, po, tr, dev)
        otape.backward(grads={verts: seed_v.reshape(verts.shape)})
        otape.zero()
        otape.reset()

    for key, fn in (("fwd", fwd), ("fwd_bwd", fwd_bwd), ("fwd_bwd_nozero", fwd_bwd_nozero),
                    ("fwd_bwd_oldbench", fwd_bwd_oldbench)):
        try:
            if key == "fwd_bwd_oldbench":  # the plain calls bench_skin made before its graph helper (3 + 20)
                for _ in range(OLD_BENCH_CALLS):
                    fn()
                res["oldbench_tape_gradients_before"] = len(otape.gradients)
            if wp.get_device(dev).is_cuda:
                res[key + "_graph"] = _time_graph(wp, dev, fn, repeats)
            elif key != "fwd":  # CPU: count what a capture would contain (after the same one plain call)
                fn()
                res[key + "_memsets_per_call"] = _count_memsets(wp, fn)
            if key != "fwd_bwd_oldbench":  # its plain time grows with every call
                res[key + "_plain"] = _time_plain(wp, dev, fn, max(5, repeats // 5))
        except Exception as exc:  # keep the other measurements
            res[key + "_error"] = f"{type(exc).__name__}: {exc}"
    if wp.get_device(dev).is_cuda:
        try:
            prof = _kernel_profile(wp, dev, fwd_bwd)
            res["profile_fwd_bwd"] = prof
            res["profile_totals_ms"] = {k: float(sum(x["ms"] for x in prof if x["kind"] == k))
                                        for k in ("kernel", "memset", "memcpy")}
            res["profile_counts"] = {k: sum(x["kind"] == k for x in prof) for k in ("kernel", "memset", "memcpy")}
        except Exception as exc:
            res["profile_error"] = f"{type(exc).__name__}: {exc}"
    return res


def _metadata(dev):
    import warp as wp

    meta = {"python": platform.python_version(), "numpy": np.__version__, "warp": wp.config.version,
            "device": str(dev), "device_name": wp.get_device(dev).name,
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    try:
        meta["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=os.path.dirname(HERE), capture_output=True,
                                        text=True, timeout=5).stdout.strip() or None
    except Exception:
        meta["commit"] = None
    return meta


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--json", default=None, help="output path (default $OUT/skin_probe.json, else ./skin_probe.json)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated subset of " + ", ".join(VARIANTS))
    ap.add_argument("--batches", default="1,64")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--budget-s", type=float, default=50.0, help="skip what is left after this many seconds")
    ap.add_argument("--quick", action="store_true", help="batch 1, 5 repeats (CPU smoke test)")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()

    import warp as wp

    wp.config.quiet = True
    from warpfit.body.model import BodyModel
    from warpfit.runtime import resolve_device, warp

    warp()
    dev = resolve_device(args.device)
    ops = importlib.import_module("warpfit.ops.skin")
    defaults = (ops.BODY_PATH, ops.CUSTOM_ADJOINTS, ops.ENTRY_BLOCK)
    model = BodyModel.load()
    S, J, V = model.num_shape, model.num_joints, model.num_vertices
    batches = [1] if args.quick else [int(x) for x in args.batches.split(",")]
    repeats = 5 if args.quick else max(50, args.repeats)
    names = [n.strip() for n in args.variants.split(",") if n.strip()]
    if REFERENCE in names:  # the reference first, so every other variant can be compared with it
        names.remove(REFERENCE)
        names.insert(0, REFERENCE)
    out = {"metadata": _metadata(dev), "model": {"vertices": V, "joints": J, "shape": S}, "results": [],
           "note": "times in ms; *_graph: CUDA-graph replay; *_plain: host-timed plain launches, device synced"}
    for B in batches:
        rng = np.random.default_rng(B)
        a = rng.normal(size=(B, S))
        p = np.stack([model.pose_preset("apose")] * B) + rng.normal(scale=0.2, size=(B, J, 3))
        t = rng.normal(scale=0.5, size=(B, 3))
        seeds = [rng.normal(size=(B, n, 3)).astype(np.float32) for n in (V, J, 16)]
        ref_vals = None
        for name in names:
            elapsed = time.perf_counter() - t_start
            if elapsed > args.budget_s:
                out["results"].append({"variant": name, "batch": B, "skipped": f"time budget ({elapsed:.0f} s)"})
                continue
            t0 = time.perf_counter()
            try:
                res = run_variant(name, model, ops, dev, B, repeats, (a, p, t, seeds))
            except Exception as exc:
                res = {"variant": name, "batch": B, "error": f"{type(exc).__name__}: {exc}",
                       "traceback": traceback.format_exc()[-2000:]}
            finally:
                ops.BODY_PATH, ops.CUSTOM_ADJOINTS, ops.ENTRY_BLOCK = defaults
            res["wall_s"] = round(time.perf_counter() - t0, 2)
            vals = res.pop("_values", None)
            if vals is not None:
                if name == REFERENCE:
                    ref_vals = vals
                elif ref_vals is not None:
                    keys = ("vertices", "joints", "canonical", "grad_shape", "grad_pose", "grad_translation")
                    rel = {k: float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-30))
                           for k, x, y in zip(keys, vals, ref_vals)}
                    res["rel_diff_vs_" + REFERENCE] = rel
                    res["grads_agree_1e-4"] = bool(max(rel[k] for k in keys[3:]) <= 1e-4)
            out["results"].append(res)
            _print_row(res)
    out["wall_s"] = round(time.perf_counter() - t_start, 2)
    path = args.json or os.path.join(os.environ.get("OUT", "."), "skin_probe.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print(f"wrote {path} ({out['wall_s']} s)")
    return 0


def _fmt(res, key):
    v = res.get(key)
    return f"{v['median_ms']:.4f}" if v else "-"


def _print_row(res):
    if "error" in res or "skipped" in res:
        print(f"{res['variant']:>15} B={res['batch']:<3} {res.get('error') or res.get('skipped')}")
        return
    agree = res.get("grads_agree_1e-4", "ref")
    print(f"{res['variant']:>15} B={res['batch']:<3} fwd graph {_fmt(res, 'fwd_graph')} "
          f"plain {_fmt(res, 'fwd_plain')} | "
          f"fwd+bwd graph {_fmt(res, 'fwd_bwd_graph')} (no zero {_fmt(res, 'fwd_bwd_nozero_graph')}, "
          f"old bench protocol {_fmt(res, 'fwd_bwd_oldbench_graph')}) "
          f"plain {_fmt(res, 'fwd_bwd_plain')} ms | grads agree: {agree} | {res['wall_s']} s")
    mem = [(k, res[k + "_graph"]["memsets_captured"]) for k in ("fwd_bwd", "fwd_bwd_nozero", "fwd_bwd_oldbench")
           if k + "_graph" in res]
    mem += [(k[: -len("_memsets_per_call")], v) for k, v in res.items() if k.endswith("_memsets_per_call")]
    if mem:
        held = res.get("oldbench_tape_gradients_before")
        print(f"{'':>15} memsets per call (captured as graph nodes): " + ", ".join(f"{k} {v}" for k, v in mem)
              + f" (old bench tape: {held} gradients after {OLD_BENCH_CALLS} calls)")
    for k in ("fwd_error", "fwd_bwd_error", "fwd_bwd_nozero_error", "fwd_bwd_oldbench_error", "profile_error"):
        if k in res:
            print(f"{'':>15} {k}: {res[k]}")
    if "rel_diff_vs_" + REFERENCE in res:
        rel = res["rel_diff_vs_" + REFERENCE]
        print(f"{'':>15} rel diff vs {REFERENCE}: " + ", ".join(f"{k} {v:.1e}" for k, v in rel.items()))
    if "profile_fwd_bwd" in res:
        tot = res["profile_totals_ms"]
        cnt = res["profile_counts"]
        print(f"{'':>15} plain fwd+bwd activity: " + ", ".join(f"{cnt[k]} {k} {tot[k]:.4f} ms" for k in tot))
        for x in res["profile_fwd_bwd"]:
            print(f"{'':>17} {x['ms']:.4f} ms  {x['kind']:<7} {x['name']}")


if __name__ == "__main__":
    sys.exit(main())
