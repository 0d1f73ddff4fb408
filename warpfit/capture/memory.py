"""An in-memory capture (a synthetic one) seen through the capture-folder interface."""

from __future__ import annotations

import numpy as np

from ..errors import InputError


class MemoryCapture:
    """An in-memory capture (e.g. :class:`warpfit.synth.SynthCapture`: ``.cameras``, ``.frames``,
    ``.masks[frame]`` (K, H, W), optional ``.gt[frame]`` with ``.vertices``, ``.faces``, ``.joints``) seen
    through the :class:`~warpfit.capture.folder.Capture` interface; ``cameras`` picks a subset by name."""

    has_images = False
    root = None

    def __init__(self, source, cameras=None):
        self.source = source
        names = [c.name for c in source.cameras]
        if cameras is None:
            self._idx = list(range(len(names)))
        else:
            unknown = [c for c in cameras if c not in names]
            if unknown:
                raise InputError(f"argument 'cameras': no camera named {unknown[0]!r} (have {', '.join(names)})")
            self._idx = [names.index(c) for c in sorted(dict.fromkeys(cameras))]
        self.cameras = [source.cameras[i] for i in self._idx]
        self.frames = [int(f) for f in source.frames]
        self.up = getattr(source, "up", None)

    def _pos(self, frame) -> int:
        if int(frame) not in self.frames:
            raise InputError(f"frame {int(frame):06d} is not in this capture ({len(self.frames)} frames)")
        return self.frames.index(int(frame))

    def masks(self, frame) -> np.ndarray:
        m = np.asarray(self.source.masks[self._pos(frame)])
        return np.ascontiguousarray(m[self._idx]).astype(np.uint8)

    def image(self, frame, cam):
        return None

    def ground_truth(self, frame):
        gt = getattr(self.source, "gt", None)
        if not gt:
            return None
        g = gt[self._pos(frame)]
        return np.asarray(g.vertices, np.float64), np.asarray(g.faces), dict(g.joints)
