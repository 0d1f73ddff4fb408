"""The arm search of the skeleton embedding: arm configurations whose bones stay inside the hull and best cover it
(arms held against the torso leave no branch tip for the hand)."""

from __future__ import annotations

import numpy as np

from .embedding import _ARM, _BONES, IDX, _body_frame
from .medial import sample_field
from .template import Template


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (N, S) from points p (N, 3) to segments a -> b (S, 3).

    |p - a - t ab|^2 = |p - a|^2 - 2 t (p - a).ab + t^2 |ab|^2 with t the clamped projection: two (N, 3) x (3, S)
    products and (N, S) temporaries instead of (N, S, 3) ones (the arm search takes ~2000 segments)."""
    p = np.asarray(p, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    ab = np.asarray(b, dtype=np.float64) - a
    ab2 = (ab * ab).sum(1)
    pa_ab = p @ ab.T - (a * ab).sum(1)  # (p - a) . ab
    pa2 = (p * p).sum(1)[:, None] - 2.0 * (p @ a.T) + (a * a).sum(1)  # |p - a|^2
    t = np.clip(pa_ab / np.maximum(ab2, 1e-9), 0.0, 1.0)
    return np.sqrt(np.maximum(pa2 - t * (2.0 * pa_ab - t * ab2), 0.0))


def _arm_coverage(pts: np.ndarray, centres: np.ndarray, radii: np.ndarray, d_rest: np.ndarray, margin: float):
    """Coverage cost of each arm configuration, up to one constant shared by all: sum over medial spheres of
    r * max(0, min(d_rest, d_arm) - r - margin)^2. pts: (C, 4, 3) shoulder, elbow, wrist, hand of every
    configuration, voxels (all with the same shoulder and bone lengths, as :func:`search_arms` makes them);
    centres (M, 3), radii (M,), d_rest (M,) the distance to the rest of the body.

    Only spheres the rest leaves unexplained and some arm can reach tell configurations apart: the others
    contribute the same to every one (0, or their distance to the rest, as no point of an arm lies further from
    the shoulder than the arm is long), so they are left out. pts may be (C, K, 3) for any K >= 2; a bone shared
    by several configurations (the upper arm of every elbow angle) is measured once."""
    reach = float(np.linalg.norm(pts[0, 1:] - pts[0, :-1], axis=1).sum())
    open_ = (d_rest - radii - margin > 0) & (np.linalg.norm(centres - pts[0, 0], axis=1) - reach < d_rest)
    c_open, r_open = centres[open_], radii[open_, None]
    C, K = pts.shape[:2]
    ends = np.concatenate([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 6)  # every bone's two ends
    unique, inverse = np.unique(ends, axis=0, return_inverse=True)
    seg = _seg_dist(c_open, unique[:, :3], unique[:, 3:])[:, inverse.ravel()].reshape(len(c_open), C, K - 1)
    d = np.minimum(d_rest[open_, None], seg.min(2))  # (M', C)
    return (r_open * np.maximum(0.0, d - r_open - margin) ** 2).sum(0)


def _arm_grid(kind: str = "fine"):
    """Arm configurations searched by :func:`search_arms`: (abduction, forward flexion, elbow flexion), deg.

    "fine": 640 of them, abduction up to 55 (an arm further out leaves a hand tip), flexion from -45 (swung
    back in a stride) to 60, the elbow up to 130, steps of 5-20 degrees; "coarse": 180, steps of 6-30
    degrees. The coarse grid suits the fat hulls of few cameras: a fine one finds arms that fill their ghost
    volume (on 4-camera captures it put more wrists beyond 15 cm)."""
    if kind == "coarse":
        return [(a, f, e) for a in (4, 10, 18, 28, 40, 55) for f in (-30, -12, 0, 12, 30, 55)
                for e in (0, 25, 50, 80, 105)]
    return [(a, f, e) for a in (2, 6, 10, 15, 20, 28, 40, 55) for f in (-45, -30, -18, -8, 0, 8, 18, 30, 45, 60)
            for e in (0, 15, 30, 50, 70, 90, 110, 130)]


def search_arms(x, template: Template, scale: float, dist, centres, radii, vs, sides=("left", "right"),
                grid: str = "fine"):
    """Arms placed without extremities, for arms that touch the torso (the hull fuses them, so the graph has
    no hand tips): each arm hangs from the template's shoulder in the body frame (spine, hip line) in the
    configuration of :func:`_arm_grid` whose bones stay inside and best cover the hull. x: (21, 3) voxel xyz,
    returns a copy with the arms of ``sides`` replaced (the other arm, e.g. one found from its hand tip, counts
    as part of the body the searched arm need not cover). grid: "fine" | "coarse" (:func:`_arm_grid`)."""
    x = x.copy()
    P = lambda n: x[IDX[n]]  # noqa: E731
    R = _body_frame(x)  # template (left, back, up) -> world
    lengths = np.array([template.bone_length(n) for n in ("left_elbow", "left_wrist", "left_hand")]) * scale / vs
    searched = [i for side in sides for i in _ARM[side]]
    bones_rest = [(p, c) for p, c in _BONES if c not in searched]
    d_body = _seg_dist(centres, x[[p for p, _ in bones_rest]], x[[c for _, c in bones_rest]]).min(1)
    margin = 0.03 / vs
    norm = radii.sum() * (0.1 / vs) ** 2
    ts = np.linspace(0.0, 1.0, 5)
    ang = np.deg2rad(np.array(_arm_grid(grid), dtype=np.float64))  # (C, 3)
    a_, f_, e_ = ang.T
    back = np.array([0.0, -1.0, 0.0])
    d_arm = {}
    # two rounds, each arm given the other: the first arm searched must not claim the other's volume
    rounds = [(sd, 1.0 if sd == "left" else -1.0) for sd in ("left", "right") if sd in sides]
    for side, sg in rounds * (2 if len(rounds) > 1 else 1):
        other = "right" if side == "left" else "left"
        d_rest = np.minimum(d_body, d_arm[other]) if other in d_arm else d_body
        sh = P("thorax") + R @ (template.point(f"{side}_shoulder") - template.point("thorax")) * scale / vs
        d1 = np.stack([sg * np.sin(a_), -np.cos(a_) * np.sin(f_), -np.cos(a_) * np.cos(f_)], axis=1)  # (C, 3)
        fw = back[None] - (d1 @ back)[:, None] * d1
        fw /= np.linalg.norm(fw, axis=1, keepdims=True) + 1e-9
        d2 = np.cos(e_)[:, None] * d1 + np.sin(e_)[:, None] * fw
        el = sh + (d1 @ R.T) * lengths[0]
        wr = el + (d2 @ R.T) * lengths[1]
        ha = wr + (d2 @ R.T) * lengths[2]
        pts = np.stack([np.broadcast_to(sh, el.shape), el, wr, ha], axis=1)  # (C, 4, 3)
        C = len(pts)
        samples = (pts[:, :-1, None, :] + ts[None, None, :, None] * (pts[:, 1:, None, :] - pts[:, :-1, None, :]))
        out = np.maximum(0.0, 1.0 - sample_field(dist, samples.reshape(-1, 3))).reshape(C, -1)
        # forearm and hand share the direction d2, so the wrist lies on the elbow -> hand segment: one bone
        cov = _arm_coverage(pts[:, [0, 1, 3]], centres, radii, d_rest, margin) / norm * 10.0
        best = int(np.argmin(cov + 0.5 * (out ** 2).sum(1)))
        x[_ARM[side]] = pts[best]
        d_arm[side] = _seg_dist(centres, pts[best, :-1], pts[best, 1:]).min(1)
    return x


def coverage(x, centres, radii, vs, margin_m: float = 0.03) -> float:
    """How much of the hull the skeleton leaves unexplained: sum over medial spheres of
    r * max(0, d - r - margin)^2, d the distance from the sphere's centre to the nearest bone, normalised by
    sum r * (0.1 m)^2 (so an unexplained limb costs a few units). x: (21, 3) voxel xyz."""
    a = x[[p for p, _ in _BONES]]
    b = x[[c for _, c in _BONES]]
    ab = b - a
    t = np.clip(np.einsum("mbk,bk->mb", centres[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-9), 0, 1)
    d = np.linalg.norm(centres[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)
    excess = np.maximum(0.0, d - radii - margin_m / vs)
    return float((radii * excess ** 2).sum() / (radii.sum() * (0.1 / vs) ** 2)) * 10.0


# ------------------------------------------------------------------------------------------------------
# left / right
# ------------------------------------------------------------------------------------------------------
