"""The one exception tree of warpfit.

Every error a user can cause derives from :class:`WarpfitError`; the CLI prints its message as one line
(``warpfit: error: <message>``) and exits with status 2. Messages name the file or argument, what was
expected and what came.
"""

from __future__ import annotations


class WarpfitError(Exception):
    """Base class of every error warpfit raises on bad input or a failed stage."""


class ShapeError(WarpfitError, ValueError):
    """An array argument has the wrong shape, dtype or length."""


class InputError(WarpfitError, ValueError):
    """A file or folder a user gave cannot be used (missing, unreadable, inconsistent)."""


class CalibrationError(InputError):
    """A camera calibration is invalid (non-rotation R, negative focal length, NaN, wrong units)."""


class ModelError(WarpfitError):
    """The body model file is missing, corrupt or of another version."""


class DeviceError(WarpfitError):
    """The requested compute device is not available."""


class OutputError(InputError):
    """The output folder cannot take the run's files (not writable, full, a file, a system folder)."""


class ResourceError(WarpfitError):
    """An input would need more memory or time than warpfit allows (a huge image, a deeply nested file)."""


# what to do about an OS error, by errno name
_OS_FIXES = {
    "EACCES": "permission denied: fix the permissions or choose another path",
    "EPERM": "operation not permitted: fix the permissions or choose another path",
    "ENOSPC": "no space left on the device: free some space or choose another --out",
    "EDQUOT": "disk quota exceeded: free some space or choose another --out",
    "EROFS": "read-only file system: choose another --out",
    "ENOTDIR": "a part of the path is a file, not a folder: choose another path",
    "EISDIR": "is a folder, expected a file",
    "ENOENT": "does not exist",
    "ENAMETOOLONG": "the path is too long: choose a shorter one",
    "ELOOP": "too many symbolic links (a link loop?)",
    "EMFILE": "too many open files: raise the limit (ulimit -n)",
    "EIO": "input/output error: check the disk",
}


def as_warpfit_error(exc: BaseException) -> WarpfitError | None:
    """The one-line :class:`WarpfitError` for an OS, decode, memory or parse failure that escaped a stage, naming
    the file where the exception knows it and the fix; None for an exception that is not such a failure (a bug:
    let it show its traceback)."""
    import errno as _errno

    if isinstance(exc, WarpfitError):
        return exc
    if isinstance(exc, OSError) and not isinstance(exc, BrokenPipeError):
        name = _errno.errorcode.get(exc.errno or 0, "")
        where = exc.filename if exc.filename is not None else "a file"
        fix = _OS_FIXES.get(name, exc.strerror or str(exc) or type(exc).__name__)
        cls = OutputError if name in ("ENOSPC", "EDQUOT", "EROFS") else InputError
        return cls(f"{where}: {fix}" + (f" ({name})" if name else ""))
    if isinstance(exc, MemoryError):
        return ResourceError("out of memory: an input is larger than this machine can hold (an image's size, a "
                             "--frames range, a file that never ends?); check the capture or use a smaller input")
    if isinstance(exc, RecursionError):
        return ResourceError("an input file nests too deeply to read (a JSON nested thousands of levels?): "
                             "check the calibration and parameter files")
    if isinstance(exc, UnicodeError):
        obj = getattr(exc, "object", b"")
        return InputError(f"a text input is not UTF-8 ({exc.reason} at byte {getattr(exc, 'start', '?')} of "
                          f"{len(obj)}): save the file as UTF-8")
    if type(exc).__name__ == "JSONDecodeError":
        return InputError(f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}: fix the file")
    if type(exc).__name__ == "error" and type(exc).__module__ == "cv2":
        detail = " ".join(str(getattr(exc, "err", "") or exc).split())[:200]
        return InputError(f"OpenCV could not decode or process an input ({detail}): check the image and video "
                          f"files")
    return None


def boundary(fn):
    """Decorate a public entry point (a function or a generator function): an OS, decode, memory or parse
    failure inside it leaves as the :class:`WarpfitError` of :func:`as_warpfit_error` (the cause chained)."""
    import functools
    import inspect

    if inspect.isgeneratorfunction(fn):
        @functools.wraps(fn)
        def gen(*args, **kwargs):
            try:
                return (yield from fn(*args, **kwargs))
            except Exception as exc:
                err = as_warpfit_error(exc)
                if err is None or err is exc:
                    raise
                raise err from exc
        return gen

    @functools.wraps(fn)
    def call(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:
            err = as_warpfit_error(exc)
            if err is None or err is exc:
                raise
            raise err from exc
    return call
