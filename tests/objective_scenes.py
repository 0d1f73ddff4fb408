"""Shared by test_objective.py and test_objective_adjoints.py."""

import numpy as np
from warpfit.capture.cameras import look_at
from warpfit.fitting.objective import (
    Objective,
)

import ref_objective as ref


def _wp():
    import warpfit.runtime as rt

    return rt.warp()


def _ring(n, size=(64, 72), radius=3.0, focal=70.0, dist=None):
    w, h = size
    return [look_at(f"c{i}", [radius * np.cos(a), radius * np.sin(a), 1.2], [0, 0, 1.0], width=w, height=h,
                    focal=focal, dist=dist)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.4)]


def _scene(device, n_cams=3, robust="l2", dist=None, **kw):
    """An ellipsoid fitted against the silhouettes of a displaced, stretched copy."""
    from warpfit.ops import rasterize_masks

    V, F = ref.ellipsoid_mesh(n_lat=9, n_lon=14)
    target = V * [1.2, 0.9, 1.05] + [0.04, -0.02, 0.0]
    cams = _ring(n_cams, dist=dist)
    obs = rasterize_masks(target, F, cams)
    obj = Objective(cams, obs, F, len(V), device=device, robust=robust, **kw)
    return V, F, cams, obs, obj


def _grad_error(g, fd):
    return float(np.linalg.norm(g - fd) / max(np.linalg.norm(fd), 1e-30))
