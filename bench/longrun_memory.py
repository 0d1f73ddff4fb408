"""Long-run memory check: a synthetic walk fitted in tracking mode (``warpfit.fit_iter``, outputs written)
at reduced resolution; resident memory, glibc's heap counters and live Warp allocations sampled after every frame.

``python bench/longrun_memory.py [--frames 200] [--size 128] [--cameras 4] [--device cpu] [--json OUT]
[--no-release]``

Verdict (printed as JSON, written with ``--json`` together with every frame's sample and the metadata):

* baseline: median RSS of the 20 frames after the ``--warmup-frames`` first ones (kernel loading, first-frame
  fit, caches filling); ``rss_median_last20_mb``: median of the last 20 frames; growth % between the two
  (the acceptance: at most 5 %); the peak after the warm-up (and over the last 20 frames) is reported beside it;
* ``malloc_in_use``: bytes glibc's malloc has handed out and not got back (``mallinfo2``), the number a leak in
  C/NumPy allocations grows, next to ``malloc_free`` (freed but kept by the allocator);
* live ``wp.array`` objects and their bytes after each frame (must not grow);
* per frame also: the peak RSS during the frame (``rss_frame_peak_mb``, VmHWM reset after each sample), the RSS
  just before the release (``rss_before_release_mb``) and the release's cost (``release_ms``).
Partial results (``<json stem>.partial.json``) are saved every 10 frames and removed when the run completes.

``--no-release`` turns off :func:`warpfit.memory.release_host_memory` (glibc ``malloc_trim`` after each frame)
to measure the run without the fix. Exit status 0 when flat, 1 otherwise.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def proc_status_mb() -> dict:
    """VmRSS / RssAnon / VmHWM of this process, MB."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            key = line.split(":")[0]
            if key in ("VmRSS", "RssAnon", "VmHWM"):
                out[key] = int(line.split()[1]) / 1024.0
    return out


def reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (``/proc/self/clear_refs`` = 5), so the next VmHWM is the peak of one frame."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def live_warp_arrays() -> tuple[int, int]:
    """(count, bytes) of the live ``wp.array`` objects (after a full garbage collection)."""
    import warp as wp

    gc.collect()
    arrays = [o for o in gc.get_objects() if isinstance(o, wp.array)]
    return len(arrays), sum(int(a.capacity or 0) for a in arrays if getattr(a, "capacity", None))


def _median(xs):
    import numpy as np

    return float(np.median(xs)) if len(xs) else float("nan")


def summarise(samples: list[dict], warmup: int) -> dict:
    """Verdict over per-frame samples (keys rss_mb, warp_arrays, warp_bytes, optional malloc_in_use_mb, elapsed_s).

    Growth of the resident-memory baseline: median RSS of the last 20 frames against the median of the 20 frames
    after ``warmup`` (single frames with a transient step are not a trend; the peak is reported too), and
    growth in live Warp arrays between the first frame after the warm-up and the last one."""
    after = samples[warmup:] if len(samples) > warmup else samples
    rss = [s["rss_mb"] for s in after]
    base = _median(rss[:20])
    late = _median(rss[-20:])
    peak_i = max(range(len(rss)), key=lambda i: rss[i])
    growth = (late - base) / base
    arrays_growth = int(after[-1]["warp_arrays"] - after[0]["warp_arrays"])
    bytes_growth = int(after[-1]["warp_bytes"] - after[0]["warp_bytes"])
    out = {
        "frames": len(samples), "warmup_frames": int(warmup),
        "rss_baseline_mb": round(base, 1), "rss_median_last20_mb": round(late, 1),
        "rss_growth_pct": round(100.0 * growth, 2),
        "rss_peak_mb": round(rss[peak_i], 1), "rss_peak_frame": int(after[peak_i]["frame"]),
        "rss_peak_over_baseline_pct": round(100.0 * (rss[peak_i] - base) / base, 2),
        "rss_max_last20_mb": round(max(rss[-20:]), 1),
        "warp_arrays_after_warmup": int(after[0]["warp_arrays"]), "warp_arrays_last": int(after[-1]["warp_arrays"]),
        "warp_arrays_max": int(max(s["warp_arrays"] for s in after)), "warp_arrays_growth": arrays_growth,
        "warp_bytes_after_warmup": int(after[0]["warp_bytes"]), "warp_bytes_last": int(after[-1]["warp_bytes"]),
        "warp_bytes_growth": bytes_growth,
        "seconds": samples[-1].get("elapsed_s"),
    }
    peaks = [s.get("rss_frame_peak_mb") for s in after]
    if peaks and all(x is not None for x in peaks):
        out.update({"rss_frame_peak_max_mb": round(max(peaks), 1),
                    "rss_frame_peak_baseline_mb": round(_median(peaks[:20]), 1),
                    "rss_frame_peak_last20_mb": round(_median(peaks[-20:]), 1)})
    if all("malloc_in_use_mb" in s for s in after):
        mu = [s["malloc_in_use_mb"] for s in after]
        out.update({"malloc_in_use_baseline_mb": round(_median(mu[:20]), 2),
                    "malloc_in_use_last20_mb": round(_median(mu[-20:]), 2),
                    "malloc_in_use_growth_mb": round(_median(mu[-20:]) - _median(mu[:20]), 2)})
    if all("malloc_free_mb" in s for s in after):
        mf = [s["malloc_free_mb"] for s in after]
        out.update({"malloc_free_baseline_mb": round(_median(mf[:20]), 2),
                    "malloc_free_last20_mb": round(_median(mf[-20:]), 2)})
    out["flat"] = bool(growth <= 0.05 and arrays_growth <= 0 and bytes_growth <= 0)
    return out


def _metadata(a, device) -> dict:
    import warp as wp

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    from warpfit.runtime import device_name

    return {"script": "bench/longrun_memory.py", "args": vars(a), "warp": wp.config.version,
            "device": device_name(device), "commit": commit, "python": platform.python_version(),
            "libc": " ".join(platform.libc_ver()), "host": platform.node(),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def measure(frames: int, size: int, cameras: int, device: str = "cpu", *, seed: int = 4242, release: bool = True,
            options: dict | None = None, workdir: str | None = None, log_every: int = 10,
            on_sample=None) -> list[dict]:
    """Synthesise a ``frames``-frame walk (``cameras`` x ``size`` px), fit it with ``warpfit.fit_iter`` writing
    outputs, and return one sample per frame (RSS, glibc heap counters, live Warp arrays, timings).
    on_sample(samples so far) is called after every frame (e.g. to save partial results)."""
    import warpfit.memory as wmem

    # fit_iter looks release_host_memory up after every frame: wrap it to record the RSS just before it runs (what
    # the frame left resident) and its cost; --no-release (the run without the fix) records and does nothing
    original, last = wmem.release_host_memory, {}

    def traced_release():
        last["rss_before_release_mb"] = round(proc_status_mb()["VmRSS"], 1)
        t = time.perf_counter()
        out = original() if release else None
        last["release_ms"] = round(1e3 * (time.perf_counter() - t), 2)
        return out

    wmem.release_host_memory = traced_release
    try:
        return _measure(frames, size, cameras, device, seed, options, workdir, log_every, last, on_sample)
    finally:
        wmem.release_host_memory = original


def _measure(frames, size, cameras, device, seed, options, workdir, log_every, last, on_sample) -> list[dict]:
    import warpfit
    import warpfit.memory as wmem
    from warpfit.synth import synthesize

    if workdir is not None:
        os.makedirs(workdir, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        cap = Path(tmp) / "cap"
        t0 = time.perf_counter()
        synthesize(cap, cameras=cameras, size=size, frames=frames, seed=seed, motion="walk")
        print(f"synthesised {frames} frames in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        samples = []
        hwm_ok = reset_peak_rss()
        t0 = t_prev = time.perf_counter()
        it = warpfit.fit_iter(cap, device=device, out=Path(tmp) / "out", progress=False, **(options or {}))
        for i, res in enumerate(it):
            track = res.metrics.get("objective", {}).get("track", {})
            tracking, reinit = bool(res.metrics.get("tracking")), bool(track.get("reinitialised", False))
            del res, track
            n, nbytes = live_warp_arrays()  # gc.collect() first
            st = proc_status_mb()
            now = time.perf_counter()
            s = {"frame": i, "rss_mb": round(st["VmRSS"], 1), "rss_anon_mb": round(st["RssAnon"], 1),
                 # peak RSS during this frame (VmHWM since the reset after the previous sample) when resettable
                 "rss_frame_peak_mb": round(st["VmHWM"], 1) if hwm_ok else None,
                 "warp_arrays": n, "warp_bytes": nbytes, "tracking": tracking, "reinitialised": reinit,
                 "frame_s": round(now - t_prev, 2), "elapsed_s": round(now - t0, 1)}
            t_prev = now
            s.update(last)
            last.clear()
            ms = wmem.malloc_stats()
            if ms is not None:
                s.update({"malloc_in_use_mb": round(ms["in_use"] / 2**20, 2),
                          "malloc_free_mb": round(ms["free"] / 2**20, 2), "malloc_heap_mb": round(ms["heap"] / 2**20, 1)})
            try:
                import warp as wp

                if wp.get_device(device).is_cuda:
                    s["mempool_bytes"] = int(wp.get_mempool_used_mem_current(device))
            except Exception:
                pass
            samples.append(s)
            hwm_ok = reset_peak_rss()
            if log_every and (i % log_every == 0 or i == frames - 1):
                print(json.dumps(s), file=sys.stderr, flush=True)
            if on_sample is not None:
                on_sample(samples)
    return samples


def run(device: str, quick: bool) -> list[dict]:
    """``python -m bench`` entry: a short walk (quick: 24 frames at 96 px), rows of frame time and RSS growth."""
    frames, size = (24, 96) if quick else (60, 128)
    samples = measure(frames, size, 4, device, log_every=0)
    v = summarise(samples, warmup=2 if quick else 10)
    import numpy as np

    ft = np.asarray([s["frame_s"] for s in samples[1:]]) * 1e3
    q1, med, q3 = np.percentile(ft, [25, 50, 75])
    note = (f"{frames} frames 4x{size}px; RSS growth {v['rss_growth_pct']} % (baseline {v['rss_baseline_mb']} MB, "
            f"peak {v['rss_peak_mb']} MB); warp arrays +{v['warp_arrays_growth']}")
    return [{"name": f"longrun_tracked_frame_{size}px", "impl": "warpfit", "median_ms": float(med),
             "spread_ms": float(q3 - q1), "repeats": len(ft), "notes": note}]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--size", type=int, default=128, help="image side, pixels (reduced resolution)")
    p.add_argument("--cameras", type=int, default=4)
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=4242)
    p.add_argument("--warmup-frames", type=int, default=10)
    p.add_argument("--no-release", action="store_true",
                   help="do not call warpfit.memory.release_host_memory after frames (the run without the fix)")
    p.add_argument("--options", default="{}", help="JSON dict of warpfit.fit options (default: the pipeline's)")
    p.add_argument("--workdir", default=None, help="folder for the temporary capture and outputs")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.frames < a.warmup_frames + 20:
        p.error(f"--frames must be at least --warmup-frames + 20 ({a.warmup_frames + 20})")

    def save(samples, path, complete):
        doc = {"complete": complete, "verdict": summarise(samples, a.warmup_frames) if len(samples) > a.warmup_frames
               else None, "meta": _metadata(a, a.device), "samples": samples}
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(doc, indent=1))
        tmp.replace(path)  # atomic: a reader never sees half a file
        return doc

    partial = None
    if a.json:  # partial results every 10 frames beside the final file (a long run cut short still says something)
        partial = Path(a.json).with_name(Path(a.json).stem + ".partial.json")
    samples = measure(a.frames, a.size, a.cameras, a.device, seed=a.seed, release=not a.no_release,
                      options=json.loads(a.options), workdir=a.workdir,
                      on_sample=None if partial is None else
                      (lambda ss: save(ss, partial, False) if len(ss) % 10 == 0 else None))
    verdict = summarise(samples, a.warmup_frames)
    print(json.dumps(verdict, indent=1))
    if a.json:
        save(samples, a.json, True)
        partial.unlink(missing_ok=True)
    return 0 if verdict["flat"] else 1


if __name__ == "__main__":
    sys.exit(main())
