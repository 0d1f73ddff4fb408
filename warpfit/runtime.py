"""Lazy access to Warp: importing warpfit never imports or initialises Warp; the first kernel call does."""

from __future__ import annotations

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
        wp.init()
        _initialised = True
    return wp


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
    try:
        return wp.get_device(device)
    except Exception as exc:  # Warp raises RuntimeError/ValueError for unknown aliases
        names = ", ".join(d.alias for d in wp.get_devices())
        raise DeviceError(f"device '{device}' is not available (available: {names})") from exc


def device_name(device) -> str:
    """A human-readable device name for reports: ``'cuda:0 (NVIDIA H100 80GB HBM3)'`` or ``'cpu'``."""
    dev = resolve_device(device)
    if dev.is_cuda:
        return f"{dev.alias} ({dev.name})"
    return "cpu"
