"""Restarts that move a first-frame fit out of a wrong basin (the pipeline's ``escape`` step).

A fit from a poor skeleton can settle where the silhouettes are explained by the wrong limbs: an upper arm
folded across the chest, legs crossed into each other's places, the trunk turned 20-40 degrees with the hips
compensating. The shape then adapts to that pose and locks it in, so restarting the pose alone does not get out.
Each start here therefore goes back to the **mean shape** and changes one group of joints of the fitted pose
(:func:`escape_starts`):

``arms``   both arms at rest (collars, shoulders, elbows, wrists zero);
``left-arm`` / ``right-arm``   that arm alone at rest, the other kept: for one forearm folded the wrong way while
           the other arm is right (both arms at rest would lose the right one too);
``yaw-`` / ``yaw+``   the trunk turned by -/+ ``yaw`` radians about the world up axis through the pelvis, the hips
           counter-rotated so the legs keep their world orientation, the spine straight and the arms at rest;
``legs``   the fitted body's knees and ankles relabelled left <-> right and solved again by IK (the caller's
           ``ik``), for legs that crossed into each other's places;
``left-swing-`` / ``left-swing+`` (and ``right-``)   that arm turned by -/+ ``swing`` about the line from its
           shoulder to its wrist: the wrist stays, the elbow goes round its circle (an upper arm that hangs beside
           the trunk with the forearm forward merges with the trunk in the hull, and the skeleton's elbow lands in
           front of the chest: the fit then bends the arm through the trunk with the hand in the right place).

The pipeline fits each start at the coarsest pyramid level (pose alone, reselecting the correspondences at every
evaluation, then shape and pose + shape), takes the lowest Eq. 5 when it is clearly lower than the fit's, and
repeats from there for a few rounds (what it gained: docs/DECISIONS.md).
"""

from __future__ import annotations

import numpy as np

from ..body.rotations import matrix_to_rotvec, rotvec_to_matrix
from ..metrics import outline

ARM_JOINTS = ("collar", "shoulder", "elbow", "wrist")
SPINE_JOINTS = ("spine1", "spine2", "spine3")
RELABELLED = ("knee", "ankle")  # the canonical leg joints ``legs`` exchanges (the hips stay with the pelvis)


def _indices(model, names) -> list[int]:
    return [model.joint_index(n) for n in names if n in model.joint_names]


def arms_at_rest(model, pose, sides=("left", "right")) -> np.ndarray:
    """pose (J, 3) with the collar, shoulder, elbow and wrist rotations of the arms of ``sides`` zero (a copy)."""
    out = np.array(pose, dtype=np.float64, copy=True)
    out[_indices(model, [f"{s}_{j}" for s in sides for j in ARM_JOINTS])] = 0.0
    return out


def turned_trunk(model, pose, angle: float, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """pose (J, 3) with the root turned by ``angle`` radians about ``up`` (world), the root's leg children
    (joints named ``*_hip``) counter-rotated so their world orientation is unchanged, the spine straight and the
    arms at rest (a copy)."""
    p = np.array(pose, dtype=np.float64, copy=True)
    u = np.asarray(up, np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    r0 = rotvec_to_matrix(p[0])
    r1 = rotvec_to_matrix(u * float(angle)) @ r0
    p[0] = matrix_to_rotvec(r1)
    for j, parent in enumerate(model.parents):
        if parent == 0 and model.joint_names[j].endswith("_hip"):
            # world orientation G = R_root L_hip kept: L' = R1^T R0 L
            p[j] = matrix_to_rotvec(r1.T @ r0 @ rotvec_to_matrix(p[j]))
    p[_indices(model, SPINE_JOINTS)] = 0.0
    return arms_at_rest(model, p)


def swung_arm(model, params, side: str, angle: float) -> np.ndarray:
    """pose (J, 3) of ``params`` = (shape, pose, translation) with the ``side`` arm's shoulder turned by ``angle``
    radians about the world line from that shoulder to its wrist (a copy): the wrist keeps its place, the elbow
    moves round the circle it can take for it (the forearm's own bend unchanged)."""
    shape, pose, trans = (np.asarray(x, np.float64) for x in params)
    out = np.array(pose, dtype=np.float64, copy=True)
    s_i, w_i = model.joint_index(f"{side}_shoulder"), model.joint_index(f"{side}_wrist")
    body = model.forward(shape=shape, pose=pose, translation=trans)
    axis = np.asarray(body.joints[w_i] - body.joints[s_i], np.float64)
    if not np.linalg.norm(axis) > 1e-9:
        return out
    turn = rotvec_to_matrix(axis / np.linalg.norm(axis) * float(angle))
    parent = np.eye(3)  # the shoulder's parent's world rotation: the local rotations from the root down
    chain, j = [], int(model.parents[s_i])
    while j >= 0:
        chain.append(j)
        j = int(model.parents[j])
    for j in reversed(chain):
        parent = parent @ rotvec_to_matrix(out[j])
    # world G' = turn G: local L' = P^T turn P L
    out[s_i] = matrix_to_rotvec(parent.T @ turn @ parent @ rotvec_to_matrix(out[s_i]))
    return out


def relabelled_legs(joints: dict) -> dict:
    """Canonical joints (name -> (3,)) with the knees and ankles exchanged between left and right."""
    out = dict(joints)
    for j in RELABELLED:
        if f"left_{j}" in joints and f"right_{j}" in joints:
            out[f"left_{j}"], out[f"right_{j}"] = joints[f"right_{j}"], joints[f"left_{j}"]
    return out


def quantisation_iou(masks) -> float:
    """The mean IoU to which pixel quantisation alone lowers even a perfect fit of ``masks`` (K, H, W) 0/1:
    1 - mean over the non-empty cameras of P / (4 A) (P: outline pixels, A: silhouette pixels), as an outline at
    a uniformly random sub-pixel position costs a quarter pixel of area per outline pixel on average. Small
    silhouettes sit far below 1 (160-px images: ~0.95; 1004 px: ~0.99), so the ``escape`` gate takes the lower
    of this and ``escape_iou``."""
    m = np.asarray(masks) != 0
    if m.ndim == 2:
        m = m[None]
    area = m.sum(axis=(1, 2)).astype(np.float64)
    edge = outline(m, axes=(1, 2)).sum(axis=(1, 2)).astype(np.float64)
    seen = area > 0
    return float(1.0 - np.mean(edge[seen] / (4.0 * area[seen]))) if seen.any() else 1.0


def escape_starts(model, params, *, ik=None, up=None, yaw: float = 0.4,
                  swing: float = np.pi / 2) -> list[tuple[str, tuple]]:
    """The restarts of a fit ``params`` = (shape (S,), pose (J, 3), translation (3,)): [(name, (shape, pose,
    translation))], every shape the mean (zeros). ik: None or ``ik(joints: dict) -> (shape, pose, translation)``
    for the ``legs`` start (left out without it); up: (3,) world up (default z); swing: the arm swings' angle,
    radians (0: none)."""
    shape, pose, trans = (np.asarray(x, np.float64) for x in params)
    mean = np.zeros_like(shape)
    up = (0.0, 0.0, 1.0) if up is None else up
    starts = [("arms", (mean, arms_at_rest(model, pose), trans.copy())),
              *[(f"{side}-arm", (mean, arms_at_rest(model, pose, (side,)), trans.copy())) for side in ("left", "right")],
              ("yaw-", (mean, turned_trunk(model, pose, -yaw, up), trans.copy())),
              ("yaw+", (mean, turned_trunk(model, pose, yaw, up), trans.copy()))]
    if swing:
        starts += [(f"{side}-swing{sign}", (mean, swung_arm(model, params, side, float(f"{sign}1") * swing),
                                            trans.copy()))
                   for side in ("left", "right") for sign in ("-", "+")]
    if ik is not None:
        body = model.forward(shape=shape, pose=pose, translation=trans)
        _, p2, t2 = ik(relabelled_legs(body.canonical_joints))
        starts.append(("legs", (mean, np.asarray(p2, np.float64), np.asarray(t2, np.float64))))
    return starts
