"""Host launchers, one per kernel: each validates its arguments (``warpfit.checks``), allocates, launches
and returns. Pipeline code calls these and never ``wp.launch`` directly.

Modules by kernel family: ``skin``, ``raster``, ``distance``, ``carve``, ``silhouette`` (objective terms).
Names are imported lazily so ``import warpfit.ops`` does not import Warp.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    # name: submodule
    "blend_shapes": "skin",
    "skin": "skin",
    "regress_points": "skin",
    "forward_kinematics": "skin",
    "project_points": "raster",
    "rasterize_masks": "raster",
    "distance_transform": "distance",
    "silhouette_cost": "distance",
    "DistanceTransform": "distance",
    "SilhouetteCost": "distance",
    "carve": "carve",
    "project_vertices": "silhouette",
    "classify_faces": "silhouette",
    "select_outline_edges": "silhouette",
    "bin_outline_edges": "silhouette",
    "match_contour_points": "silhouette",
    "accumulate_model_to_image": "silhouette",
    "accumulate_image_to_model": "silhouette",
}


def __getattr__(name):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'warpfit.ops' has no attribute '{name}'")
    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)


def __dir__():
    return sorted(list(globals()) + list(_EXPORTS))
