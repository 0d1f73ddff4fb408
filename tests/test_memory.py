"""Issue 9, long runs: warpfit.memory (giving freed C-heap memory back) and the verdict of bench/longrun_memory.py.

The 200-frame measurement itself is bench/longrun_memory.py (tens of minutes); these tests check its pieces.
"""

import ctypes
import importlib.util
import sys
from pathlib import Path

import pytest

from warpfit import memory

ROOT = Path(__file__).resolve().parents[1]


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS")


glibc = pytest.mark.skipif(memory._glibc() is False or not hasattr(memory._glibc() or None, "mallinfo2"),
                           reason="needs glibc >= 2.33 (malloc_trim, mallinfo2)")


@glibc
def test_release_host_memory_returns_pinned_free_heap():
    """The situation of issue 9 in miniature: 64 MB of small heap blocks freed below one live block at the heap
    top stay resident (free() cannot trim past the live block); release_host_memory() must hand them back."""
    libc = memory._glibc()
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    n, size = 16384, 4096  # 4 KiB blocks: far below the mmap threshold, above tcache sizes (heap, coalesced)
    blocks = []
    for _ in range(n):
        ptr = libc.malloc(size)
        assert ptr
        ctypes.memset(ptr, 1, size)  # touch: resident
        blocks.append(ptr)
    pin = libc.malloc(64)  # a small live block above the others pins the heap top
    try:
        for ptr in blocks:
            libc.free(ptr)
        stats = memory.malloc_stats()
        assert stats["free"] >= 0.9 * n * size  # freed but kept by malloc
        before = _rss_mb()
        assert memory.release_host_memory() is True
        after = _rss_mb()
        # 64 MB freed; most of it must leave the resident set (the negative control is the state before the call)
        assert before - after > 0.75 * n * size / 2**20, (before, after)
        assert memory.malloc_stats()["free"] >= 0.9 * n * size  # still malloc's, only the pages went back
    finally:
        libc.free(pin)


def test_release_host_memory_without_glibc(monkeypatch):
    monkeypatch.setattr(memory, "_libc", False)
    assert memory.release_host_memory() is None
    assert memory.malloc_stats() is None


def _bench():
    spec = importlib.util.spec_from_file_location("longrun_memory", ROOT / "bench" / "longrun_memory.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["longrun_memory"] = mod
    spec.loader.exec_module(mod)
    return mod


def _samples(rss, arrays=330, nbytes=4_000_000):
    return [{"frame": i, "rss_mb": float(r), "warp_arrays": arrays if not callable(arrays) else arrays(i),
             "warp_bytes": nbytes, "malloc_in_use_mb": 50.0, "elapsed_s": float(i)} for i, r in enumerate(rss)]


def test_longrun_verdict():
    bench = _bench()
    warm = [300.0] * 5
    flat = bench.summarise(_samples(warm + [400.0] * 40 + [440.0] * 3 + [400.0] * 37), warmup=5)
    assert flat["flat"] and flat["rss_baseline_mb"] == 400.0 and flat["rss_median_last20_mb"] == 400.0
    assert flat["rss_peak_mb"] == 440.0 and flat["rss_growth_pct"] == 0.0
    # a rising baseline (a leak of 1 MB per frame) must fail
    leak = bench.summarise(_samples(warm + [400.0 + i for i in range(80)]), warmup=5)
    assert not leak["flat"] and leak["rss_growth_pct"] > 5
    # 4.9 % passes, 5.1 % fails
    assert bench.summarise(_samples(warm + [400.0] * 40 + [419.6] * 40), warmup=5)["flat"]
    assert not bench.summarise(_samples(warm + [400.0] * 40 + [420.4] * 40), warmup=5)["flat"]
    # Warp arrays that grow fail even with flat RSS
    grow = bench.summarise(_samples(warm + [400.0] * 80, arrays=lambda i: 330 + i), warmup=5)
    assert not grow["flat"] and grow["warp_arrays_growth"] > 0
