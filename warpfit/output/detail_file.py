"""A frame's detail layer file (docs/FORMATS.md): OUT/<frame>/rest_offsets.npy, named by its params.json."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import fileio
from ..errors import InputError

REST_OFFSETS = "rest_offsets.npy"  # the detail layer of a frame (option detail): (V, 3) float32 metres


def write_rest_offsets(d: Path, offsets) -> None:
    """OUT/<frame>/rest_offsets.npy when the frame has a detail layer (an earlier run's copy removed otherwise)."""
    path = Path(d) / REST_OFFSETS
    if offsets is None:
        path.unlink(missing_ok=True)
        return
    with fileio.atomic_write(path) as f:
        np.save(f, np.asarray(offsets, np.float32))


def read_rest_offsets(d: Path, params: dict, model):
    """A frame folder's detail layer (V, 3) float64, or None when its params.json names none."""
    name = params.get("rest_offsets")
    if name is None:
        return None
    path = Path(d) / str(name)
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable detail layer ({exc}): fit the frame again (delete the folder {d}, "
                         "then rerun with --resume)") from None
    if a.shape != (int(model.num_vertices), 3) or not np.all(np.isfinite(a)):
        raise InputError(f"{path}: expected finite ({model.num_vertices}, 3) offsets but got {a.shape}: fit the frame "
                         f"again (delete the folder {d}, then rerun with --resume)")
    return a.astype(np.float64)
