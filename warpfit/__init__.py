"""warpfit: fit an open PCA body model to calibrated multi-view silhouettes with NVIDIA Warp kernels.

Public API (imported lazily, so ``import warpfit`` is instant and never initialises Warp)::

    import warpfit
    model = warpfit.BodyModel.load()
    out = model.forward(shape=..., pose=..., translation=...)
    results = warpfit.fit("capture/", frames="0:10", device="cuda")
"""

from __future__ import annotations

import importlib

from .errors import WarpfitError

__version__ = "0.1.0"

_EXPORTS = {
    "BodyModel": "body.model",
    "Camera": "capture.cameras",
    "load_cameras": "capture.calibration",
    "Capture": "capture.folder",
    "fit": "pipeline",
    "fit_iter": "pipeline",
    "FitOptions": "pipeline",
    "FrameResult": "pipeline",
    "Views": "capture.views",
    "BodyParams": "body.params",
    "ops": None,
}


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'warpfit' has no attribute '{name}'")
    mod = _EXPORTS[name]
    if mod is None:
        return importlib.import_module(f"{__name__}.{name}")
    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)


__all__ = ["WarpfitError", "__version__", *_EXPORTS]
