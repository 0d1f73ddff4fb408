"""Named body poses for synthetic captures, built by joint name from anatomical angles.

A pose is the model's ``(J, 3)`` axis-angle array of *local* rotations (``pose[0]`` rotates the root, the
pelvis). Kinds (:data:`POSE_KINDS`):

``apose``        arms ~45 deg from vertical, elbows nearly straight, legs as at rest
``arms_down``    arms hanging along the body
``arm_raised``   one arm (random side) raised above shoulder height, the other down
``elbows_bent``  upper arms down, forearms bent forward 70-110 deg
``stride``       a walking stride: one thigh forward, the other back, opposite arm swing
``crouch``       a slight crouch: trunk leaning forward, hips and knees flexed, arms forward

How they are built: limbs are *aimed* in the body frame (faces -y, left is +x, z up). For every aimed joint the
target world orientation is the smallest rotation taking the rest bone (joint -> child joint, at this body's
shape) onto the wanted direction; the local rotation is then ``G_parent^T W``, walking the chain in
topological order (the model composes ``G_j = G_parent L_j``, with rest frames aligned with the world, as
smplx does). Feet are kept flat (world orientation of the ankles unchanged). Angles get random jitter, and
every spine/neck/collar/wrist joint a small random rotation (``jitter_deg``), from a caller-given
``np.random.Generator``: nothing here holds global random state.

Yaw (rotation about world z) is composed onto ``pose[0]`` by :func:`with_yaw`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, ModelError
from .rotations import align, matrix_to_rotvec, rot_x, rot_z, rotvec_to_matrix

POSE_KINDS = ("apose", "arms_down", "arm_raised", "elbows_bent", "stride", "crouch")

# joints this module drives, by the model's joint names (warpfit/body/build.py JOINTS)
REQUIRED_JOINTS = (
    "pelvis", "spine1", "spine2", "spine3", "neck", "head",
    "left_collar", "left_shoulder", "left_elbow", "left_wrist",
    "right_collar", "right_shoulder", "right_elbow", "right_wrist",
    "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle",
)
# joints that get a small random rotation on top of the aimed limbs (the limbs get angle jitter instead)
JITTER_JOINTS = ("spine1", "spine2", "spine3", "neck", "head", "left_collar", "right_collar",
                 "left_wrist", "right_wrist")

FORWARD = np.array([0.0, -1.0, 0.0])  # the body's front, rest frame
BACKWARD = -FORWARD
UP = np.array([0.0, 0.0, 1.0])

GAIT_CYCLE_S = 1.1  # seconds per gait cycle (two steps) at ~1.2 m/s


def limb_direction(side: float, abduction_deg: float, flexion_deg: float) -> np.ndarray:
    """Unit direction of a limb hanging from its root joint, body frame.

    side: +1 left (+x), -1 right; abduction: angle from straight down towards the side (90 = horizontal,
    180 = straight up); flexion: angle towards the front (-y), negative = backwards.
    """
    a, f = np.radians(abduction_deg), np.radians(flexion_deg)
    return np.array([side * np.sin(a) * np.cos(f), -np.sin(f), -np.cos(a) * np.cos(f)])


def bend(direction, towards, deg: float) -> np.ndarray:
    """``direction`` turned by ``deg`` degrees in the plane it spans with ``towards`` (towards it)."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    axis = np.cross(d, towards)
    if np.linalg.norm(axis) < 1e-6:  # pointing along ``towards``: bend upwards instead
        axis = np.cross(d, UP if abs(d[2]) < 0.9 else BACKWARD)
    axis /= np.linalg.norm(axis)
    return rotvec_to_matrix(axis * np.radians(deg)) @ d


# --- a pose as anatomical angles ---------------------------------------------------------------------------
def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def pose_angles(kind: str, rng: np.random.Generator) -> dict:
    """Anatomical angles (degrees) of one pose ``kind`` with random variation.

    Keys (all optional): ``{side}_arm`` (abduction, flexion) of the upper arm, ``{side}_elbow`` flexion,
    ``{side}_leg`` (abduction, flexion) of the thigh, ``{side}_knee`` flexion, ``lean`` (trunk, forward),
    ``raised`` (which arm, for ``arm_raised``). ``side`` is ``left`` / ``right``.
    """
    if kind not in POSE_KINDS:
        raise InputError(f"pose kind must be one of {', '.join(POSE_KINDS)} but got {kind!r}")
    a: dict = {}
    if kind == "apose":
        for s in ("left", "right"):
            a[f"{s}_arm"] = (_u(rng, 38, 52), _u(rng, -5, 10))
            a[f"{s}_elbow"] = _u(rng, 5, 20)
    elif kind == "arms_down":
        for s in ("left", "right"):
            a[f"{s}_arm"] = (_u(rng, 6, 12), _u(rng, -5, 8))
            a[f"{s}_elbow"] = _u(rng, 0, 12)
    elif kind == "arm_raised":
        up, down = ("left", "right") if rng.random() < 0.5 else ("right", "left")
        a[f"{up}_arm"] = (_u(rng, 135, 170), _u(rng, -10, 25))
        a[f"{up}_elbow"] = _u(rng, 0, 25)
        a[f"{down}_arm"] = (_u(rng, 8, 40), _u(rng, -5, 10))
        a[f"{down}_elbow"] = _u(rng, 5, 30)
        a["raised"] = up
    elif kind == "elbows_bent":
        for s in ("left", "right"):
            a[f"{s}_arm"] = (_u(rng, 10, 25), _u(rng, 0, 25))
            a[f"{s}_elbow"] = _u(rng, 70, 110)
    elif kind == "stride":
        lead, back = ("left", "right") if rng.random() < 0.5 else ("right", "left")
        a[f"{lead}_leg"] = (_u(rng, 2, 6), _u(rng, 18, 28))
        a[f"{lead}_knee"] = _u(rng, 3, 12)
        a[f"{back}_leg"] = (_u(rng, 2, 6), -_u(rng, 12, 20))
        a[f"{back}_knee"] = _u(rng, 10, 25)
        a[f"{lead}_arm"] = (_u(rng, 6, 12), -_u(rng, 10, 20))  # arms swing against the legs
        a[f"{back}_arm"] = (_u(rng, 6, 12), _u(rng, 10, 20))
        for s in ("left", "right"):
            a[f"{s}_elbow"] = _u(rng, 10, 30)
        a["lead"] = lead
    elif kind == "crouch":
        a["lean"] = _u(rng, 8, 20)
        for s in ("left", "right"):
            a[f"{s}_leg"] = (_u(rng, 5, 12), _u(rng, 20, 40))
            a[f"{s}_knee"] = _u(rng, 35, 60)
            a[f"{s}_arm"] = (_u(rng, 10, 25), _u(rng, 15, 40))
            a[f"{s}_elbow"] = _u(rng, 20, 50)
    return a


def gait_angles(phase: float, *, amplitude: float = 1.0, arm_abduction: float = 9.0) -> dict:
    """Anatomical angles of a walking gait at ``phase`` in [0, 1) (0 = left heel strike).

    Hip flexion ``10 + 20 cos(2 pi p)`` deg, knee flexion with a loading bump (~15 deg at 15 %) and a swing
    peak (~60 deg at 72 %), arms swinging against the legs (+-15 deg), elbows 20-30 deg; right side half a
    cycle later. ``amplitude`` scales the swings (a per-sequence variation).
    """

    def bump(p, centre, width):
        d = (p - centre + 0.5) % 1.0 - 0.5  # circular distance
        return np.exp(-0.5 * (d / width) ** 2)

    a: dict = {"lean": 3.0}
    for side, shift in (("left", 0.0), ("right", 0.5)):
        p = (phase + shift) % 1.0
        c = np.cos(2 * np.pi * p)
        a[f"{side}_leg"] = (3.0, 10.0 + 20.0 * amplitude * c)
        a[f"{side}_knee"] = 5.0 + amplitude * (15.0 * bump(p, 0.15, 0.07) + 55.0 * bump(p, 0.72, 0.1))
        a[f"{side}_arm"] = (arm_abduction, 3.0 - 15.0 * amplitude * c)
        a[f"{side}_elbow"] = 20.0 + 10.0 * amplitude * (1.0 - c) / 2.0
    a["pelvis_yaw"] = 4.0 * amplitude * np.sin(2 * np.pi * phase)
    return a


# --- angles -> local axis-angle rotations -----------------------------------------------------------------
def _index(model) -> dict:
    names = list(model.joint_names)
    missing = [n for n in REQUIRED_JOINTS if n not in names]
    if missing:
        raise ModelError(f"body model lacks joint(s) {', '.join(missing)} needed by warpfit.body.poses "
                         f"(model joints: {', '.join(names)})")
    return {n: i for i, n in enumerate(names)}


def _topological(parents) -> list[int]:
    parents = [int(p) for p in parents]
    order, seen = [], set()

    def visit(j):
        if j in seen:
            return
        if parents[j] >= 0:
            visit(parents[j])
        seen.add(j)
        order.append(j)

    for j in range(len(parents)):
        visit(j)
    return order


def build_pose(model, rest_joints, angles: dict, *, rng: np.random.Generator | None = None,
               jitter_deg: float = 0.0) -> np.ndarray:
    """Local rotations (J, 3) axis-angle (radians) realising ``angles`` on a body with ``rest_joints``.

    rest_joints: (J, 3) rest joint positions of this body (``model.rest_joints(shape)``), metres;
    angles: as from :func:`pose_angles` / :func:`gait_angles`; jitter_deg: standard deviation of a random
    rotation added to each of :data:`JITTER_JOINTS` (needs ``rng``).
    """
    idx = _index(model)
    parents = np.asarray(model.parents, dtype=int)
    J = len(parents)
    rest = np.asarray(rest_joints, dtype=np.float64).reshape(J, 3)

    world: dict[int, np.ndarray] = {}  # joint -> wanted world orientation (relative to rest)
    local: dict[int, np.ndarray] = {}  # joint -> fixed local rotation

    def aim(joint, child, direction):
        world[idx[joint]] = align(rest[idx[child]] - rest[idx[joint]], direction)

    lean = float(angles.get("lean", 0.0))
    if lean:
        for j in ("spine1", "spine2", "spine3"):
            local[idx[j]] = rot_x(lean / 3.0)
        world[idx["neck"]] = rot_x(0.4 * lean)  # the head comes back most of the way up
    if angles.get("pelvis_yaw"):
        local[idx["pelvis"]] = rot_z(np.radians(angles["pelvis_yaw"]))
        local[idx["spine3"]] = rot_z(-np.radians(angles["pelvis_yaw"])) @ local.get(idx["spine3"], np.eye(3))
    for side, sgn in (("left", 1.0), ("right", -1.0)):
        arm = angles.get(f"{side}_arm")
        if arm is not None:
            upper = limb_direction(sgn, *arm)
            aim(f"{side}_shoulder", f"{side}_elbow", upper)
            elbow = angles.get(f"{side}_elbow", 0.0)
            aim(f"{side}_elbow", f"{side}_wrist", bend(upper, FORWARD, elbow))
        leg = angles.get(f"{side}_leg")
        if leg is not None:
            thigh = limb_direction(sgn, *leg)
            aim(f"{side}_hip", f"{side}_knee", thigh)
            knee = angles.get(f"{side}_knee", 0.0)
            aim(f"{side}_knee", f"{side}_ankle", bend(thigh, BACKWARD, knee))
            world[idx[f"{side}_ankle"]] = np.eye(3)  # foot flat on the floor

    if rng is not None and jitter_deg > 0:
        for name in JITTER_JOINTS:
            j = idx[name]
            jit = rotvec_to_matrix(rng.normal(0.0, np.radians(jitter_deg), 3))
            local[j] = jit @ local.get(j, np.eye(3))

    G = [np.eye(3)] * J
    L = np.tile(np.eye(3), (J, 1, 1))
    for j in _topological(parents):
        Gp = G[parents[j]] if parents[j] >= 0 else np.eye(3)
        L[j] = Gp.T @ world[j] if j in world else local.get(j, np.eye(3))
        G[j] = Gp @ L[j]
    return matrix_to_rotvec(L)


def with_yaw(pose, yaw: float) -> np.ndarray:
    """``pose`` (J, 3) with the whole body turned by ``yaw`` radians about world z (composed on the root)."""
    out = np.array(pose, dtype=np.float64, copy=True)
    out[0] = matrix_to_rotvec(rot_z(yaw) @ rotvec_to_matrix(out[0]))
    return out


def rest_joints_of(model, shape=None) -> np.ndarray:
    """(J, 3) rest joint positions of the body of ``shape`` (sigma units), metres."""
    if hasattr(model, "rest_joints"):
        return np.asarray(model.rest_joints(shape), dtype=np.float64)
    return np.asarray(model.forward(shape=shape).joints, dtype=np.float64)


def make_pose(model, kind: str, rng: np.random.Generator, shape=None, *, jitter_deg: float = 2.0):
    """A random pose of ``kind`` for the body of ``shape`` (sigma units; None = mean body).

    Returns ``(pose (J, 3) axis-angle radians, angles dict)``; no yaw (see :func:`with_yaw`).
    """
    angles = pose_angles(kind, rng)
    rest = rest_joints_of(model, shape)
    return build_pose(model, rest, angles, rng=rng, jitter_deg=jitter_deg), angles


def gait_pose(model, phase: float, shape=None, *, amplitude: float = 1.0, rest_joints=None) -> np.ndarray:
    """The walking pose (J, 3) at gait ``phase`` in [0, 1) (see :func:`gait_angles`); no yaw."""
    rest = rest_joints_of(model, shape) if rest_joints is None else rest_joints
    return build_pose(model, rest, gait_angles(phase, amplitude=amplitude))
