"""Shared timing method for every benchmark: warm-up, device sync inside the timed region, median + IQR.

Each bench module exposes ``run(device: str, quick: bool) -> list[dict]`` whose rows are made by
:func:`row`; ``python -m bench`` collects them into one table and one JSON file.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time

import numpy as np


def sync(device: str | None = None) -> None:
    """Wait for all work on ``device`` (a no-op for pure host peers)."""
    if device is None or device == "host":
        return
    import warp as wp

    wp.synchronize_device(device)


def time_fn(fn, *, device: str | None = None, warmup: int = 2, repeats: int = 10, min_seconds: float = 0.0):
    """Median and IQR of ``fn()`` in milliseconds; the device is synchronised before reading the clock.

    Returns (median_ms, iqr_ms, repeats_done, samples_ms).
    """
    for _ in range(warmup):
        fn()
    sync(device)
    samples = []
    start_all = time.perf_counter()
    while len(samples) < repeats or (time.perf_counter() - start_all) < min_seconds:
        t0 = time.perf_counter()
        fn()
        sync(device)
        samples.append((time.perf_counter() - t0) * 1e3)
        if len(samples) >= 10 * repeats:
            break
    s = np.asarray(samples)
    q1, med, q3 = np.percentile(s, [25, 50, 75])
    return float(med), float(q3 - q1), len(samples), samples


def time_cuda_graph(launch, *, device: str, warmup: int = 3, repeats: int = 50, inner: int = 10):
    """Capture ``launch()`` into a CUDA graph once and time ``inner`` replays per sample with CUDA events.

    Returns (median_ms per replay, iqr_ms, samples). Falls back to ``time_fn`` on CPU.
    """
    import warp as wp

    dev = wp.get_device(device)
    if not dev.is_cuda:
        med, iqr, n, s = time_fn(launch, device=device, warmup=warmup, repeats=max(3, repeats // 10))
        return med, iqr, s
    launch()  # compile + allocate outside the capture
    with wp.ScopedCapture(device=dev) as cap:
        launch()
    graph = cap.graph
    for _ in range(warmup):
        wp.capture_launch(graph)
    wp.synchronize_device(dev)
    samples = []
    for _ in range(repeats):
        e0 = wp.Event(dev, enable_timing=True)
        e1 = wp.Event(dev, enable_timing=True)
        wp.record_event(e0)
        for _ in range(inner):
            wp.capture_launch(graph)
        wp.record_event(e1)
        wp.synchronize_event(e1)
        samples.append(wp.get_event_elapsed_time(e0, e1) / inner)
    s = np.asarray(samples)
    q1, med, q3 = np.percentile(s, [25, 50, 75])
    return float(med), float(q3 - q1), samples


def row(name: str, impl: str, median_ms: float, spread_ms: float, repeats: int, notes: str = "", **extra) -> dict:
    r = {"name": name, "impl": impl, "median_ms": round(float(median_ms), 4), "spread_ms": round(float(spread_ms), 4),
         "repeats": int(repeats), "notes": notes}
    r.update(extra)
    return r


def source_digest() -> str:
    """First 12 hex digits of SHA-256 over the package and kernel sources (paths and bytes, sorted)."""
    import hashlib

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha256()
    for sub in ("warpfit", "kernels"):
        for dirpath, dirnames, files in sorted(os.walk(os.path.join(root, sub))):
            # warpfit/kernels is a link to kernels/ in a bare copy (bench/gpu/gpu_env.sh): os.walk skips links
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            for f in sorted(files):
                if f.endswith(".py"):
                    path = os.path.join(dirpath, f)
                    h.update(os.path.relpath(path, root).encode())
                    with open(path, "rb") as fh:
                        h.update(fh.read())
    return h.hexdigest()[:12]


def _cpu_model() -> str | None:
    """The host CPU's model name (Linux), for the device name of CPU runs."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def metadata(device: str) -> dict:
    """Commit, versions and device name recorded with every JSON result."""
    meta = {"python": sys.version.split()[0], "platform": platform.platform(), "cpu_count": os.cpu_count(),
            "numpy": np.__version__, "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    try:
        meta["commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                        cwd=os.path.dirname(__file__), timeout=5).stdout.strip() or None
    except Exception:
        meta["commit"] = None
    # what actually ran: a copy of the tree (the GPU machine's) can carry a stale or no git HEAD
    meta["source_sha256"] = source_digest()
    try:
        import warp as wp

        from warpfit.runtime import warp

        warp()
        dev = wp.get_device(device)
        meta["warp"] = wp.__version__
        meta["device"] = dev.alias
        meta["device_name"] = dev.name if dev.is_cuda else (_cpu_model() or platform.processor() or "cpu")
    except Exception as exc:  # a peer-only run still reports
        meta["warp_error"] = str(exc)
    for mod in ("scipy", "cv2", "cupy", "torch"):
        try:
            meta[mod] = __import__(mod).__version__
        except Exception:
            pass
    return meta


def peer_ratio(best_peer_ms: float, median_ms: float) -> str:
    """'3.2x faster' / '1.5x slower': a warpfit figure against the best peer of the same case."""
    if best_peer_ms >= median_ms:
        return f"{best_peer_ms / median_ms:.1f}x faster"
    return f"{median_ms / best_peer_ms:.1f}x slower"


def print_table(rows: list[dict], file=sys.stdout) -> None:
    """One table: benchmark, implementation, median, spread, and the ratio to the best peer of the same case."""
    best_peer = {}
    for r in rows:
        if not r["impl"].startswith("warp"):
            b = best_peer.get(r["name"])
            best_peer[r["name"]] = r["median_ms"] if b is None else min(b, r["median_ms"])
    w = max([len(r["name"]) for r in rows] + [9])
    print(f"{'benchmark':<{w}}  {'impl':<22} {'median ms':>11} {'IQR ms':>9} {'n':>4}  vs best peer", file=file)
    for r in rows:
        ratio = ""
        if r["impl"].startswith("warp") and r["name"] in best_peer and r["median_ms"] > 0:
            ratio = peer_ratio(best_peer[r["name"]], r["median_ms"])
        print(f"{r['name']:<{w}}  {r['impl']:<22} {r['median_ms']:>11.4f} {r['spread_ms']:>9.4f} {r['repeats']:>4}  {ratio}",
              file=file)


def write_json(path: str, rows: list[dict], device: str) -> None:
    with open(path + ".tmp", "w") as f:
        json.dump({"metadata": metadata(device), "results": rows}, f, indent=1)
    os.replace(path + ".tmp", path)


def standalone(run, argv=None) -> int:
    """``main()`` of a bench script: ``--device``, ``--quick``, ``--json``."""
    import argparse

    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cpu")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    rows = run(a.device, a.quick)
    print_table(rows)
    if a.json:
        write_json(a.json, rows, a.device)
    return 0


def copy_bandwidth(device: str, nbytes: int = 1 << 28) -> dict:
    """Measured device copy bandwidth (bytes read + bytes written per second): the memory floor's denominator."""
    import warp as wp

    from warpfit.runtime import warp

    warp()
    dev = wp.get_device(device)
    n = nbytes // 4 if dev.is_cuda else nbytes // 16
    src = wp.zeros(n, dtype=wp.float32, device=dev)
    dst = wp.empty(n, dtype=wp.float32, device=dev)
    med, iqr, reps, _ = time_fn(lambda: wp.copy(dst, src), device=device, warmup=3, repeats=20)
    moved = 2 * 4 * n
    return row("memcpy", "warp.copy", med, iqr, reps, notes=f"{moved / (med * 1e-3) / 1e9:.0f} GB/s read+write",
               bytes=moved, bandwidth_gbs=moved / (med * 1e-3) / 1e9)
