"""Shared by test_synth.py and test_synth_presets.py."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest


SIZE = 256


@pytest.fixture(scope="module")
def model():
    from warpfit.body.model import BodyModel

    return BodyModel.load()


def _read_mask(path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint8 and img.ndim == 2, path
    assert set(np.unique(img)) <= {0, 255}, f"{path}: a mask must hold only 0 and 255"
    return (img > 127).astype(np.uint8)


def _iou(a, b) -> float:
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    return float((a & b).sum() / max((a | b).sum(), 1))


def _tree_hashes(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}
