"""motion.bvh: the skeleton's motion as Biovision hierarchy (docs/FORMATS.md, "motion.bvh").

Centimetres, y up (capture -> BVH by :func:`~warpfit.output.motion.sequence.up_rotation`, as in motion.glb). Joint offsets
are the reference shape's rest joints; every joint's rest frame is aligned with the axes, so a channel's Euler
angles are the joint's local rotation, ``Zrotation Xrotation Yrotation`` (R = Rz Rx Ry, degrees). The root has
position channels (the pelvis joint's position; its OFFSET is zero). When frames have different shapes every
joint also has position channels (its offset of that frame). BVH frames are evenly spaced: the step is the
greatest common divisor of the frame-number gaps, and a frame number without a fitted frame repeats the one
before it.
"""

from __future__ import annotations

import numpy as np

from ...body.rotations import rodrigues
from ...fileio import atomic_write
from .sequence import Motion, up_rotation

CENTIMETRES = 100.0
ROTATION_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


def euler_zxy(R) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) angles (z, x, y) in radians with R = Rz(z) Rx(x) Ry(y); at x = +-90 deg
    (gimbal lock) z is taken as 0."""
    R = np.asarray(R, np.float64)
    x = np.arcsin(np.clip(R[..., 2, 1], -1.0, 1.0))
    locked = np.abs(R[..., 2, 1]) > 1.0 - 1e-12
    z = np.where(locked, 0.0, np.arctan2(-R[..., 0, 1], R[..., 1, 1]))
    y = np.where(locked, np.arctan2(R[..., 0, 2], R[..., 0, 0]), np.arctan2(-R[..., 2, 0], R[..., 2, 2]))
    return np.stack([z, x, y], axis=-1)


def frame_grid(frames) -> tuple[int, np.ndarray]:
    """(step, rows): the BVH frames' step in frame numbers and, per BVH frame, the index of the fitted frame
    it shows (the last one at or before it)."""
    frames = np.asarray(frames, np.int64)
    step = int(np.gcd.reduce(np.diff(frames))) if len(frames) > 1 else 1
    grid = np.arange(frames[0], frames[-1] + 1, step)
    return step, np.searchsorted(frames, grid, side="right") - 1


def end_sites(model, shape, joints) -> dict:
    """Leaf joint -> end-site point (capture frame): twice the way from the joint to the centroid of the vertices
    it moves most (the top of the head, the fingertips' side of the hand, the toes' tips)."""
    verts = model.rest_vertices(shape)
    main = model.skin_indices[np.arange(len(verts)), np.argmax(model.skin_weights, axis=1)]
    out = {}
    for j in range(model.num_joints):
        if j in model.parents:
            continue
        own = verts[main == j]
        if len(own):
            out[j] = joints[j] + 2.0 * (own.mean(0) - joints[j])
        else:  # no vertex of its own: half the parent bone onwards
            out[j] = joints[j] + 0.5 * (joints[j] - joints[model.parents[j]])
    return out


def bvh_text(motion: Motion) -> str:
    m = motion.model
    Q = up_rotation(motion.up)
    parents = [int(p) for p in m.parents]
    ref = motion.shape
    rest = m.rest_joints(ref)
    varying = motion.varying_shape
    ends = end_sites(m, ref, rest)
    lines = ["HIERARCHY"]
    order = []  # joints in the order their channels appear

    def fmt(v):
        return " ".join(f"{x:.6f}" for x in np.round(v, 6) + 0.0)  # + 0.0: no "-0.000000"

    def joint(j, depth):
        pad = "\t" * depth
        order.append(j)
        head = "ROOT" if parents[j] < 0 else "JOINT"
        offset = np.zeros(3) if parents[j] < 0 else Q @ (rest[j] - rest[parents[j]]) * CENTIMETRES
        channels = (POSITION_CHANNELS if (parents[j] < 0 or varying) else ()) + ROTATION_CHANNELS
        lines.extend([f"{pad}{head} {m.joint_names[j]}", f"{pad}{{", f"{pad}\tOFFSET {fmt(offset)}",
                      f"{pad}\tCHANNELS {len(channels)} {' '.join(channels)}"])
        children = [c for c, p in enumerate(parents) if p == j]
        for c in children:
            joint(c, depth + 1)
        if not children:
            tip = Q @ (ends[j] - rest[j]) * CENTIMETRES
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {fmt(tip)}", f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    joint(0, 0)
    step, rows = frame_grid(motion.frames)
    J0, _, P = motion.kinematics()
    R = np.einsum("ab,njbc,dc->njad", Q, _matrices(motion.poses), Q)  # local rotations in the BVH frame
    angles = np.degrees(np.unwrap(euler_zxy(R), axis=0))  # (N, J, 3) continuous tracks
    columns = []
    for j in order:
        if parents[j] < 0:
            columns.append(P[:, 0] @ Q.T * CENTIMETRES)
        elif varying:
            columns.append((J0[:, j] - J0[:, parents[j]]) @ Q.T * CENTIMETRES)
        columns.append(angles[:, j])
    values = np.round(np.concatenate(columns, axis=1)[rows], 6) + 0.0
    lines += ["MOTION", f"Frames: {len(rows)}", f"Frame Time: {step / motion.fps:.8f}"]
    lines += [" ".join(f"{x:.6f}" for x in row) for row in values]
    return "\n".join(lines) + "\n"


def _matrices(poses) -> np.ndarray:
    return rodrigues(poses.reshape(-1, 3)).reshape(poses.shape + (3,))


def write_bvh(path, motion: Motion) -> None:
    text = bvh_text(motion)
    with atomic_write(path, "w") as f:
        f.write(text)
