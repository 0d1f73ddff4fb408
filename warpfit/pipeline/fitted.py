"""The fitted body's silhouettes in a frame's views, and how well they match."""

from __future__ import annotations

import numpy as np

from ..capture.views import Views
from ..metrics import iou
from ..ops import rasterize_masks


def fitted_masks(body, model, views: Views, device=None):
    """The posed body's silhouettes (K, H, W) uint8 on the frame of ``views.masks`` and their IoU (K,) with them.
    body: what :meth:`BodyModel.forward` returns."""
    masks = views.masks
    fitted = rasterize_masks(body.vertices, model.faces, list(views.cameras), device=device)
    if fitted.shape != masks.shape:  # cameras of different sizes: compare on the padded frame
        pad = np.zeros(masks.shape, np.uint8)
        pad[:, : fitted.shape[1], : fitted.shape[2]] = fitted[:, : masks.shape[1], : masks.shape[2]]
        fitted = pad
    return fitted, iou(fitted, masks)
