"""The one exception tree of warpfit.

Every error a user can cause derives from :class:`WarpfitError`; the CLI prints its message as one line
(``warpfit: error: <message>``) and exits with status 2. Messages name the file or argument, what was
expected and what came.
"""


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
