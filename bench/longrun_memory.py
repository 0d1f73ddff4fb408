"""Long-run memory check (issue 9): a 200-frame synthetic walk fitted in tracking mode at reduced resolution,
resident memory and live Warp allocations sampled after every frame.

``python bench/longrun_memory.py [--frames 200] [--size 200] [--cameras 4] [--device cpu] [--json OUT]``
Prints per-10-frame samples and the verdict: RSS growth after the warm-up frames (must stay within 5 %) and the
number of live ``wp.array`` objects (must not grow).
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import tempfile
import time
from pathlib import Path


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def live_warp_arrays() -> tuple[int, int]:
    import warp as wp

    gc.collect()
    arrays = [o for o in gc.get_objects() if isinstance(o, wp.array)]
    return len(arrays), sum(int(a.capacity or 0) for a in arrays if getattr(a, "capacity", None))


def summarise(samples: list[dict], warmup: int) -> dict:
    """Growth of the resident-memory baseline: the median RSS of the last 20 frames against the median of the 20
    frames after the warm-up (a frame that re-initialises from its skeleton has a transient peak that the
    allocator hands back; the peak is reported too, but a leak is a rising baseline), and live Warp arrays."""
    import numpy as np

    after = samples[warmup:]
    early = float(np.median([s["rss_mb"] for s in after[:20]]))
    late = float(np.median([s["rss_mb"] for s in after[-20:]]))
    peak = max(s["rss_mb"] for s in after)
    arrays_growth = after[-1]["warp_arrays"] - after[0]["warp_arrays"]
    growth = (late - early) / early
    return {"frames": len(samples), "rss_median_after_warmup_mb": early, "rss_median_last20_mb": late,
            "rss_baseline_growth_pct": round(100 * growth, 2), "rss_peak_after_warmup_mb": peak,
            "rss_peak_over_baseline_pct": round(100 * (peak - early) / early, 2),
            "warp_arrays_after_warmup": after[0]["warp_arrays"], "warp_arrays_last": after[-1]["warp_arrays"],
            "warp_bytes_after_warmup": after[0]["warp_bytes"], "warp_bytes_last": after[-1]["warp_bytes"],
            "seconds": samples[-1]["elapsed_s"], "flat": growth <= 0.05 and arrays_growth <= 0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--size", type=int, default=200)
    p.add_argument("--cameras", type=int, default=4)
    p.add_argument("--device", default="cpu")
    p.add_argument("--warmup-frames", type=int, default=10)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)

    import warpfit
    from warpfit.synth import synthesize

    with tempfile.TemporaryDirectory() as tmp:
        cap = Path(tmp) / "cap"
        t0 = time.perf_counter()
        synthesize(cap, cameras=a.cameras, size=a.size, frames=a.frames, seed=4242, motion="walk")
        print(f"synthesised {a.frames} frames in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        samples = []
        t0 = time.perf_counter()
        for i, res in enumerate(warpfit.fit_iter(cap, device=a.device, out=Path(tmp) / "out", progress=False)):
            del res
            n, nbytes = live_warp_arrays()
            s = {"frame": i, "rss_mb": round(rss_mb(), 1), "warp_arrays": n, "warp_bytes": nbytes,
                 "elapsed_s": round(time.perf_counter() - t0, 1)}
            try:
                import warp as wp

                if wp.get_device(a.device).is_cuda:
                    s["mempool_bytes"] = int(wp.get_mempool_used_mem_current(a.device))
            except Exception:
                pass
            samples.append(s)
            if i % 10 == 0 or i == a.frames - 1:
                print(json.dumps(s), file=sys.stderr, flush=True)
    verdict = summarise(samples, a.warmup_frames)
    print(json.dumps(verdict, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps({"verdict": verdict, "samples": samples}, indent=1))
    return 0 if verdict["flat"] else 1


if __name__ == "__main__":
    sys.exit(main())
