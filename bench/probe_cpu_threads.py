"""Do Warp CPU launches run concurrently from Python threads (does a launch release the GIL)? Times T launches
of one busy kernel one after the other and then from T threads (median of --repeats), on the CPU device. If
the threaded time is near one launch's, per-camera launches in a thread pool would use more cores (Warp runs a
CPU kernel on one thread). The module is loaded before any thread starts (loading is not meant to race).
Caution: the probe's kernel uses no tiles. On x86-64 Warp keeps the CPU's shared-tile storage pointer in a
static (warp/native/tile.h, 1.20.1), so tile kernels (the tiles/pba distance kernels, the fused skinning
adjoint) must not be launched from several threads at once.

    python bench/probe_cpu_threads.py --threads 2 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import threading
import time

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--work", type=int, default=20000, help="loop steps per element (2000 elements a launch)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    import warp as wp

    from bench import _common

    wp.config.quiet = True

    @wp.kernel
    def busy_kernel(x: wp.array(dtype=float), steps: int):
        i = wp.tid()
        s = float(0.0)
        for k in range(steps):
            s = s + wp.sin(float(k) * 0.001 + x[i])
        x[i] = s

    arrs = [wp.zeros(2000, dtype=float, device="cpu") for _ in range(a.threads)]
    wp.launch(busy_kernel, dim=1, inputs=[arrs[0], 1], device="cpu")  # compile and load first

    def one(x):
        wp.launch(busy_kernel, dim=x.shape[0], inputs=[x, a.work], device="cpu")

    def serial():
        for x in arrs:
            one(x)

    def threaded():
        th = [threading.Thread(target=one, args=(x,)) for x in arrs]
        for t in th:
            t.start()
        for t in th:
            t.join()

    res = {}
    for name, fn in (("one", lambda: one(arrs[0])), ("serial", serial), ("threaded", threaded)):
        ts = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        res[name] = statistics.median(ts)
    speedup = res["serial"] / res["threaded"]
    print(f"{a.threads} launches: one {res['one']:.3f} s, serial {res['serial']:.3f} s, threaded "
          f"{res['threaded']:.3f} s ({speedup:.2f}x; {os.cpu_count()} CPUs)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"metadata": _common.metadata("cpu"), "threads": a.threads, "seconds": res,
                       "speedup": speedup}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
