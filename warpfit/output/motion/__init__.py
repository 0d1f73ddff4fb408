"""The fitted motion as files: a skinned glTF (gltf), BVH (bvh), OpenSim TRC (trc) and one sequence file (sequence:
also the motion read from an output folder, its kinematics and axes). FORMATS.md, "Motion files"."""

from __future__ import annotations

import warnings
from pathlib import Path

from ...errors import InputError
from . import bvh, gltf, trc
from .sequence import (
    FILE_NAMES,
    FORMATS,
    NOMINAL_FPS,
    SEQUENCE_FORMAT,
    Motion,
    capture_fps,
    folder_frames,
    read_motion,
    stored_settings,
    write_sequence,
)

__all__ = ["FILE_NAMES", "FORMATS", "NOMINAL_FPS", "SEQUENCE_FORMAT", "Motion", "folder_frames", "read_motion",
           "stored_settings", "write_motion", "write_run_motion"]


def write_motion(out_dir, motion: Motion, formats=FORMATS) -> dict:
    """Write the motion files of ``formats`` into ``out_dir`` (atomically); returns {format: Path}."""
    out = Path(out_dir)
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise InputError(f"--format: unknown format {unknown[0]!r} (formats: {', '.join(FORMATS)})")
    writers = {"glb": gltf.write_glb, "bvh": bvh.write_bvh, "trc": trc.write_trc,
               "npz": write_sequence}
    paths = {}
    for f in dict.fromkeys(formats):
        paths[f] = out / FILE_NAMES[f]
        writers[f](paths[f], motion)
    return paths


def write_run_motion(out_dir, capture, model, frames) -> dict:
    """The motion files of a finished ``warpfit fit`` run (its ``frames``), with the capture's rate and up."""
    motion = read_motion(out_dir, model, frames, fps=capture_fps(capture), up=getattr(capture, "up", None))
    if not motion.fps_known and motion.count > 1:
        warnings.warn(f"{out_dir}: the capture's frame rate is unknown: the motion files are timed at a nominal "
                      f"{NOMINAL_FPS:g} fps (rewrite them with 'warpfit export {out_dir} --fps RATE')", stacklevel=2)
    return write_motion(out_dir, motion)
