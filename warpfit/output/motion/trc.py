"""joints.trc: the 16 canonical joints of every frame as an OpenSim / Pose2Sim marker file (docs/FORMATS.md,
"joints.trc").

Laid out as Pose2Sim writes TRC (five header lines, tab-separated, no blank line), metres, y up by Pose2Sim's own
z-up -> y-up turn ((x, y, z) -> (y, z, x) for a z-up capture; :data:`~warpfit.output.motion.sequence.Z_UP_TO_Y_UP_TRC`), so
warpfit's joints line up with Pose2Sim's markers of the same calibration. Marker names are the canonical joint
names; ``Frame#`` counts the rows from 1, ``Time`` is frame number / fps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...fileio import atomic_write
from .sequence import Z_UP_TO_Y_UP_TRC, Motion, up_rotation


def trc_text(motion: Motion, name: str = "joints.trc") -> str:
    names = list(motion.model.canonical_names)
    Q = up_rotation(motion.up, Z_UP_TO_Y_UP_TRC)
    points = np.round(motion.canonical_joints() @ Q.T, 6) + 0.0  # (N, 16, 3); + 0.0: no "-0.000000"
    frames = motion.frames
    step = int(np.gcd.reduce(np.diff(frames))) if len(frames) > 1 else 1
    rate = f"{motion.fps / step:g}"
    n = len(frames)
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{n}\t{len(names)}\tm\t{rate}\t{int(frames[0])}\t{n}",
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(names))),
    ]
    times = motion.times
    for k in range(n):
        lines.append(f"{k + 1}\t{times[k]:.6f}\t" + "\t".join(f"{x:.6f}" for x in points[k].reshape(-1)))
    return "\n".join(lines) + "\n"


def write_trc(path, motion: Motion) -> None:
    text = trc_text(motion, Path(path).name)
    with atomic_write(path, "w") as f:
        f.write(text)

