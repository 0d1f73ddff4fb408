"""Lazy access to Warp: importing warpfit never imports or initialises Warp; the first kernel call does."""

from __future__ import annotations

import importlib.util
import os
import sys

from .errors import DeviceError

_initialised = False


def warp():
    """Return the ``warp`` module, initialised once, quietly."""
    global _initialised
    import warp as wp

    if not _initialised:
        # Warp >= 1.10 logs through config.log_level (config.quiet is gone): keep warnings, drop the banner and
        # per-module load lines that would interleave with progress bars
        if hasattr(wp, "LOG_WARNING"):
            wp.config.log_level = max(getattr(wp.config, "log_level", 0), wp.LOG_WARNING)
        else:
            wp.config.quiet = True
        _init_without_driver_notice(wp)
        _initialised = True
    return wp


def kernels(family: str):
    """The kernel module ``warpfit.kernels.<family>``, loaded at its first attribute access: the launchers in
    :mod:`warpfit.ops` name their kernels at module level without importing Warp when they are imported (the
    one place where imports stay lazy below the CLI, which itself imports each command's modules on use)."""
    name = f"{__package__}.kernels.{family}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    loader = importlib.util.LazyLoader(spec.loader)
    spec.loader = loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    loader.exec_module(module)
    return module


# printed by Warp's native library on every machine without an NVIDIA driver, where the CPU is the expected
# device (an absent --device cuda is a DeviceError that names the devices there are)
_NO_DRIVER_NOTICE = "Could not find or load the NVIDIA CUDA driver"


def _init_without_driver_notice(wp) -> None:
    """wp.init() with the native "no CUDA driver" line dropped from stderr (fd 2); anything else it prints
    goes through."""
    import os
    import sys
    import tempfile

    try:
        saved = os.dup(2)
    except OSError:  # no usable fd 2: nothing to filter
        wp.init()
        return
    with tempfile.TemporaryFile() as tmp:
        try:
            sys.stderr.flush()
        except (AttributeError, ValueError, OSError):
            pass
        os.dup2(tmp.fileno(), 2)
        try:
            wp.init()
        finally:  # also when init fails: what it printed before is passed on
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            kept = [line for line in tmp.read().decode("utf-8", errors="replace").splitlines()
                    if _NO_DRIVER_NOTICE not in line]
            if kept:
                sys.stderr.write("\n".join(kept) + "\n")


def active_tape():
    """The ``wp.Tape`` recording now, or None: a launcher with a hand-written adjoint records it on this tape
    (``Tape.record_func``) instead of letting Warp record the forward kernel."""
    return warp()._src.context.runtime.tape


_WORKERS: dict = {}  # (process id, name) -> a one-thread executor, made on first use (a forked child makes its own)


def worker(name: str):
    """This process's one-thread executor called ``name`` (host work overlapping the main thread's: only NumPy and
    SciPy there, Warp is called from the main thread alone)."""
    from concurrent.futures import ThreadPoolExecutor

    key = (os.getpid(), name)
    if key not in _WORKERS:
        _WORKERS[key] = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"warpfit-{name}")
    return _WORKERS[key]


def resolve_device(device=None):
    """Turn ``None`` / ``"cpu"`` / ``"cuda"`` / ``"cuda:1"`` / a ``wp.context.Device`` into a Warp device.

    ``None`` means Warp's preferred device (CUDA when present, else CPU). An unknown or absent device is a
    :class:`DeviceError` naming the devices there are.
    """
    wp = warp()
    if device is None:
        return wp.get_device()
    if not isinstance(device, str):
        return wp.get_device(device)
    if device.startswith("cuda") and not wp.is_cuda_available():  # asking Warp would print native errors first
        cause, why = None, "no CUDA device here; "
    else:
        try:
            return wp.get_device(device)
        except Exception as exc:  # Warp raises RuntimeError/ValueError for unknown aliases
            cause, why = exc, ""
    names = ", ".join(d.alias for d in wp.get_devices())
    raise DeviceError(f"device '{device}' is not available ({why}available: {names})") from cause


def device_name(device) -> str:
    """A human-readable device name for reports: ``'cuda:0 (NVIDIA H100 80GB HBM3)'`` or ``'cpu'``."""
    dev = resolve_device(device)
    if dev.is_cuda:
        return f"{dev.alias} ({dev.name})"
    return "cpu"
