"""The pipeline: ``warpfit.fit`` runs every frame of a capture through the stages, in data-flow order.

``run``          fit / fit_iter: frames in order, the state carried between them, resume, the summary
``frame``        one frame: masks -> hull -> skeleton -> first-frame fit or tracking -> fitted silhouettes
``first_frame``  a frame fitted from scratch (IK, pose, shape, refinement, restarts)
``tracking``     a later frame from the previous one (and what happens when tracking is lost)
``shape_window`` one shape fitted to a sequence's first frames together
``options``      FitOptions, every option with its default and the reason for it
``records``      FrameResult (the public result) and what the pipeline keeps of a frame
"""

from .options import FitOptions
from .records import FrameResult, final_eq5
from .run import fit, fit_iter

__all__ = ["FitOptions", "FrameResult", "final_eq5", "fit", "fit_iter"]
