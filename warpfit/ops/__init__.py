"""Host launchers, one per kernel: each validates its arguments (``warpfit.validate``), allocates, launches
and returns. Pipeline code calls these and never ``wp.launch`` directly.

Modules by kernel family: ``skin``, ``raster``, ``distance``, ``carve``, ``contour`` (the objective's terms).
None of them imports Warp at import time (``warpfit.runtime.warp()`` and ``warpfit.runtime.kernels`` do, on the
first launch), so importing ``warpfit.ops`` stays cheap. The functions are imported eagerly on purpose: ``warpfit.ops.carve`` and
``warpfit.ops.skin`` name both a submodule and its launcher, and binding the launcher here, once, is what makes
``warpfit.ops.carve(...)`` the function however the submodule was imported.
"""

from .carve import VoxelGrid, carve
from .distance import (
    DistanceTransform,
    SilhouetteCost,
    distance_transform,
    silhouette_cost,
)
from .raster import project_points, rasterize_masks
from .contour import (
    accumulate_image_to_model,
    accumulate_model_to_image,
    bin_outline_edges,
    classify_faces,
    match_contour_points,
    project_vertices,
    select_outline_edges,
)
from .skin import blend_shapes, forward_kinematics, regress_points, skin

__all__ = [
    "VoxelGrid", "carve", "DistanceTransform", "SilhouetteCost", "distance_transform", "silhouette_cost",
    "project_points", "rasterize_masks", "accumulate_image_to_model", "accumulate_model_to_image",
    "bin_outline_edges", "classify_faces", "match_contour_points", "project_vertices", "select_outline_edges",
    "blend_shapes", "forward_kinematics", "regress_points", "skin",
]
