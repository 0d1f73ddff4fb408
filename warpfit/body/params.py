"""The body model's parameters as one record."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class BodyParams(NamedTuple):
    """shape: (S,) PCA coefficients, sigma units; pose: (J, 3) local axis-angle rotations, radians, pose[0] the
    root; translation: (3,) metres, world frame. A tuple, so ``shape, pose, translation = params`` works."""

    shape: np.ndarray
    pose: np.ndarray
    translation: np.ndarray

    @classmethod
    def of(cls, fit) -> "BodyParams":
        """float64 copies of anything with ``.shape``, ``.pose``, ``.translation`` (a fit result, a frame)."""
        return cls(np.asarray(fit.shape, np.float64).copy(), np.asarray(fit.pose, np.float64).copy(),
                   np.asarray(fit.translation, np.float64).copy())

    def copy(self) -> "BodyParams":
        return BodyParams(*(np.asarray(x, np.float64).copy() for x in self))

    def with_shape(self, shape) -> "BodyParams":
        return BodyParams(np.asarray(shape, np.float64), self.pose, self.translation)
