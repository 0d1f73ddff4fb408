"""Host memory housekeeping for long runs: the resident set stays flat over a long tracked sequence.

glibc keeps freed heap memory resident: once its dynamic mmap threshold has risen (up to 32 MB), each frame's
large short-lived NumPy temporaries (the ground-truth evaluation's distances, the hull and skeleton volumes) come
from the main heap, and a small long-lived block above them pins the heap top, so ``free()`` cannot trim it.
``malloc_trim(0)`` hands every whole free page of the heap back to the kernel, whatever sits above it.
:func:`release_host_memory` runs after every frame of a fit (milliseconds against seconds a frame); elsewhere
than glibc (macOS, musl, Windows) it does nothing. Measurements: docs/DECISIONS.md.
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
