"""One frame's views: the cameras with their silhouettes, held together so their order cannot part."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ShapeError
from ..validate import check_mask_batch


@dataclass(frozen=True)
class Views:
    """K cameras and their masks.

    cameras: K :class:`~warpfit.capture.cameras.Camera` (full resolution); masks: (K, H, W) uint8 0/1, view k
    seen by camera k (cameras of different sizes share the padded frame H x W, each using its top-left corner).
    """

    cameras: tuple
    masks: np.ndarray

    def __post_init__(self):
        cameras = tuple(self.cameras)
        masks = check_mask_batch("masks", self.masks, allow_2d=False)
        if masks.shape[0] != len(cameras):
            raise ShapeError(f"argument 'masks' expects one mask per camera ({len(cameras)}) but got {masks.shape[0]}")
        object.__setattr__(self, "cameras", cameras)
        object.__setattr__(self, "masks", masks)

    def __len__(self) -> int:
        return len(self.cameras)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def subset(self, keep) -> "Views":
        """The views at indices ``keep`` (in that order)."""
        keep = [int(i) for i in keep]
        return Views(tuple(self.cameras[i] for i in keep), self.masks[keep])

    def with_masks(self, masks) -> "Views":
        """The same cameras with other masks (cleaned, pieces dropped): (K, H, W)."""
        return self if masks is self.masks else Views(self.cameras, masks)
