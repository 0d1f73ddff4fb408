"""Host memory housekeeping for long runs (issue 9: resident memory flat over a 200-frame sequence).

Why this exists (measured, bench/longrun_memory.py and its notes): over a tracked sequence the bytes that
malloc hands out stay constant from frame to frame (glibc ``mallinfo2().uordblks`` ~57.5 MB after every frame at
4 x 128 px), yet the resident set grew by ~45 MB in steps, because glibc kept the freed memory. Each frame
makes large short-lived NumPy temporaries (the point-to-triangle distances of the ground-truth evaluation, the
hull and skeleton volumes: 1-5 MB arrays, ~120 MB at the evaluation's peak). glibc serves a block above
``M_MMAP_THRESHOLD`` with mmap and returns it on free, but freeing such a block raises the threshold (dynamic
adjustment, up to 32 MB), so from then on those temporaries come from the main heap; a small long-lived block
allocated above them pins the heap top, ``free()`` cannot trim it, and the freed space stays resident (mallinfo2's
``fordblks`` rose 22 -> 61 MB in 8 frames while ``uordblks`` stayed flat). ``malloc_trim(0)`` hands every whole
free page of the heap back to the kernel (``MADV_DONTNEED``), whatever sits above it.

:func:`release_host_memory` is called by :func:`warpfit.fit_iter` after every frame; it costs milliseconds
(page faults when the heap is reused) against seconds per frame. Elsewhere than glibc (macOS, musl, Windows)
it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["release_host_memory", "malloc_stats"]

_libc = None  # ctypes handle of glibc, False when not available


def _glibc():
    global _libc
    if _libc is None:
        _libc = False
        if sys.platform.startswith("linux"):
            try:
                lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
                lib.malloc_trim.argtypes = [ctypes.c_size_t]
                lib.malloc_trim.restype = ctypes.c_int
                _libc = lib
            except (OSError, AttributeError):  # not glibc (musl has no malloc_trim)
                _libc = False
    return _libc


def release_host_memory() -> bool | None:
    """Return the free pages of the C heap to the operating system (glibc ``malloc_trim(0)``).

    Returns True when glibc released memory, False when there was none to release, None when the platform has
    no ``malloc_trim`` (nothing done). Never raises.
    """
    lib = _glibc()
    if not lib:
        return None
    try:
        return bool(lib.malloc_trim(0))
    except Exception:  # a broken libc binding must never stop a fit
        return None


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]


def malloc_stats() -> dict | None:
    """glibc's view of the C heap (``mallinfo2``, glibc >= 2.33), bytes: ``heap`` (obtained with sbrk/arenas),
    ``mmapped`` (blocks served by mmap), ``in_use`` (handed out and not freed: what a leak grows),
    ``free`` (freed but kept by malloc), ``releasable`` (free at the heap top). None where unavailable."""
    lib = _glibc()
    if not lib or not hasattr(lib, "mallinfo2"):
        return None
    lib.mallinfo2.restype = _MallInfo2
    m = lib.mallinfo2()
    return {"heap": int(m.arena), "mmapped": int(m.hblkhd), "in_use": int(m.uordblks) + int(m.hblkhd),
            "free": int(m.fordblks), "releasable": int(m.keepcost)}
