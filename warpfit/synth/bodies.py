"""Synthetic bodies: the model's own (``family``) or one its PCA cannot express (``offfamily``).

An off-family body is an in-family body (the shape drawn as for ``family``) with rest-frame vertex offsets,
carried through the model's skinning: a smooth random field along the normals (compact bumps of 6-14 cm
geodesic radius and 1-2.5 cm height, either sign, summed, soft-clipped to +-2.5 cm, weaker on the limbs and the
head, none on hands and feet), a belly bulge (0.5-4 cm), breasts (0-3 cm) and an upper-back bulge (0.5-2.5 cm),
hair (a bun 3-5.5 cm high on the back of the head, or a ponytail: a ridge 2.5-4 cm high from the back of the
head down the neck), and the hands' spread fingers drawn together (towards a closed rest hand). The field is
Laplacian-smoothed, so it is smooth on the surface. The topology is the model's: ground-truth vertices
correspond to the model's vertices. Deterministic from its random generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ..body.rotations import rodrigues
from ..errors import InputError
from ..metrics import vertex_normals

BODY_KINDS = ("family", "offfamily")

PATCHES = 160  # random bumps over the whole body
PATCH_RADIUS_M = (0.06, 0.14)
PATCH_HEIGHT_M = (0.010, 0.025)
PATCH_CLIP_M = 0.025
BELLY_M = (0.005, 0.04)
BREASTS_M = (0.0, 0.03)
UPPER_BACK_M = (0.005, 0.025)
BUN_M = (0.03, 0.055)
PONYTAIL_M = (0.025, 0.04)
FINGER_SQUEEZE = (0.3, 0.45)  # fraction of the fingers' spread across the hand that is removed
SMOOTH_ITERATIONS = 6

# field strength by the joint a vertex is skinned to (the rest: 1): thin parts take less
_PART_SCALE = {"neck": 0.6, "head": 0.5, "left_shoulder": 0.7, "right_shoulder": 0.7, "left_elbow": 0.5,
               "right_elbow": 0.5, "left_knee": 0.6, "right_knee": 0.6, "left_wrist": 0.0, "right_wrist": 0.0,
               "left_ankle": 0.0, "right_ankle": 0.0, "left_foot": 0.0, "right_foot": 0.0}
_TORSO = ("pelvis", "spine1", "spine2", "spine3", "left_collar", "right_collar")


@dataclass
class SynthBody:
    """One synthetic body: ``model`` (BodyModel), ``shape`` (S,) sigma, ``offsets`` (V, 3) rest-frame metres
    added to the shaped rest vertices (None: the in-family body), ``info`` (JSON-ready: kind and draws)."""
    model: object
    shape: np.ndarray
    offsets: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return "family" if self.offsets is None else "offfamily"

    def rest_vertices(self) -> np.ndarray:
        """(V, 3) rest vertices of this body, metres."""
        v = self.model.rest_vertices(self.shape)
        return v if self.offsets is None else v + self.offsets

    def forward(self, pose=None, translation=None):
        """The posed body (a BodyModel ``BodyOutput``, NumPy float64). The skeleton is the in-family body's (the
        offsets move no joint); linear blend skinning is linear in the rest vertices, so the offsets add their
        skinned rotation to the in-family posed vertices."""
        out = self.model.forward(shape=self.shape, pose=pose, translation=translation)
        if self.offsets is None:
            return out
        m = self.model
        R = rodrigues(np.asarray(pose if pose is not None else m.zero_pose(), np.float64).reshape(-1, 3))
        Rg = np.empty_like(R)
        for j, par in enumerate(m.parents):
            Rg[j] = R[j] if par < 0 else Rg[par] @ R[j]
        turned = np.einsum("jab,vb->jva", Rg, self.offsets)  # (J, V, 3): every offset under every joint
        rows = np.arange(m.num_vertices)
        delta = sum(m.skin_weights[:, k, None] * turned[m.skin_indices[:, k], rows]
                    for k in range(m.skin_indices.shape[1]))
        out.vertices = out.vertices + delta
        return out


def make_body(model, shape, kind: str = "family", rng: np.random.Generator | None = None) -> SynthBody:
    """The synthetic body of ``kind`` (:data:`BODY_KINDS`) for the in-family ``shape``; ``offfamily`` draws its
    deformation from ``rng``."""
    if kind not in BODY_KINDS:
        raise InputError(f"argument 'body' expects one of {', '.join(BODY_KINDS)} but got {kind!r}")
    shape = np.asarray(shape, np.float64)
    if kind == "family":
        return SynthBody(model, shape)
    if rng is None:
        raise InputError("argument 'rng' is needed for an off-family body (its deformation is random)")
    offsets, info = offfamily_offsets(model, shape, rng)
    return SynthBody(model, shape, offsets, {"kind": "offfamily", **info})


# --- the deformation --------------------------------------------------------------------------------------
def _edge_graph(vertices, faces):
    """The mesh's edges as a symmetric sparse matrix of edge lengths (V, V) and the unique edges (E, 2)."""
    f = np.asarray(faces)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    e = np.unique(e, axis=0)
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    V = len(vertices)
    g = coo_matrix((np.r_[length, length], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(V, V))
    return g.tocsr(), e


def _smooth(values, edges, iterations: int):
    """``iterations`` uniform Laplacian smoothing steps (half-way to the neighbour mean) of (V,) values."""
    deg = np.maximum(np.bincount(edges.ravel(), minlength=len(values)), 1).astype(np.float64)
    x = np.asarray(values, np.float64).copy()
    for _ in range(iterations):
        s = np.bincount(edges[:, 0], x[edges[:, 1]], len(x)) + np.bincount(edges[:, 1], x[edges[:, 0]], len(x))
        x = 0.5 * x + 0.5 * s / deg
    return x


def _smoothstep(x, lo, hi):
    t = np.clip((np.asarray(x) - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _joint_weight(model, names) -> np.ndarray:
    """(V,) total skinning weight of the joints ``names``."""
    ids = [model.joint_index(n) for n in names]
    return (np.isin(model.skin_indices, ids) * model.skin_weights).sum(axis=1)


def _bump(g, sources, radius):
    """(V,) compact bump (1 - (d/r)^2)^3 of geodesic distance d from ``sources`` (one vertex or several)."""
    d = dijkstra(g, indices=np.atleast_1d(sources), limit=radius, min_only=True)
    return np.where(np.isfinite(d), np.clip(1.0 - (d / radius) ** 2, 0.0, 1.0) ** 3, 0.0)


def _gauss2(v, centre, sx, sz):
    return np.exp(-0.5 * (((v[:, 0] - centre[0]) / sx) ** 2 + ((v[:, 2] - centre[2]) / sz) ** 2))


def offfamily_offsets(model, shape, rng: np.random.Generator):
    """Rest-frame offsets (V, 3) metres deforming the in-family body of ``shape`` (see the module docstring),
    and the draws (a JSON-ready dict)."""
    V = model.num_vertices
    rest = model.rest_vertices(shape)
    faces = np.asarray(model.faces)
    normals = vertex_normals(rest, faces)
    g, edges = _edge_graph(rest, faces)
    J = {n: p for n, p in zip(model.joint_names, model.rest_joints(shape))}
    scale = np.ones(V)
    for name, s in _PART_SCALE.items():
        scale -= (1.0 - s) * _joint_weight(model, [name])
    scale = _smooth(np.clip(scale, 0.0, 1.0), edges, 4)

    # 1. random patches: centres uniform over the surface area
    area = 0.5 * np.linalg.norm(np.cross(rest[faces[:, 1]] - rest[faces[:, 0]], rest[faces[:, 2]] - rest[faces[:, 0]]),
                                axis=1)
    centres = faces[rng.choice(len(faces), PATCHES, p=area / area.sum()), rng.integers(0, 3, PATCHES)]
    radii = rng.uniform(*PATCH_RADIUS_M, PATCHES)
    heights = rng.uniform(*PATCH_HEIGHT_M, PATCHES) * rng.choice([-1.0, 1.0], PATCHES)
    field_ = sum(h * _bump(g, c, r) for c, r, h in zip(centres, radii, heights))
    field_ = PATCH_CLIP_M * np.tanh(field_ / PATCH_CLIP_M) * scale

    # 2. bulges of a heavy body, on the torso only
    torso = _smooth(_joint_weight(model, _TORSO + ("left_hip", "right_hip")), edges, 4)
    front, back = _smoothstep(-normals[:, 1], 0.0, 0.5), _smoothstep(normals[:, 1], 0.0, 0.5)
    belly, breasts, upper = (rng.uniform(*BELLY_M), rng.uniform(*BREASTS_M), rng.uniform(*UPPER_BACK_M))
    chest_z = 0.6 * J["spine3"][2] + 0.4 * J["left_collar"][2]
    half = 0.55 * J["left_shoulder"][0]
    field_ += belly * _gauss2(rest, (0.0, 0, J["spine1"][2] - 0.02), 0.11, 0.09) * front * torso
    field_ += breasts * (_gauss2(rest, (half, 0, chest_z), 0.055, 0.055)
                         + _gauss2(rest, (-half, 0, chest_z), 0.055, 0.055)) * front * torso
    field_ += upper * _gauss2(rest, (0.0, 0, J["left_collar"][2] - 0.06), 0.10, 0.07) * back * torso

    # 3. hair: a bun (a dome on the back of the head) or a ponytail (a ridge from the back of the head down)
    head = _smooth(_joint_weight(model, ["head"]), edges, 4)
    centre = J["head"] + np.array([0.0, 0.01, 0.06])
    style = "bun" if rng.random() < 0.5 else "ponytail"
    hair_h = rng.uniform(*(BUN_M if style == "bun" else PONYTAIL_M))
    if style == "bun":
        direction = np.array([0.0, np.cos(np.radians(a := rng.uniform(20.0, 60.0))), np.sin(np.radians(a))])
        top = int(np.argmax(((rest - centre) @ direction) * (head > 0.9)))
        radius = rng.uniform(0.04, 0.055)
        field_ += hair_h * _bump(g, top, radius) ** (1.0 / 3.0)  # (1 - (d/r)^2): a rounder dome
        hair = {"style": style, "height_m": hair_h, "radius_m": radius, "elevation_deg": a}
    else:
        length = rng.uniform(0.12, 0.2)
        z0 = J["head"][2] + 0.03
        along = np.clip((z0 - rest[:, 2]) / length, 0.0, 1.0)
        taper = np.where(rest[:, 2] > z0, _smoothstep(z0 + 0.06 - rest[:, 2], 0.0, 0.06), 1.0 - 0.5 * along)
        taper *= _smoothstep(rest[:, 2] - (z0 - length), 0.0, 0.03)
        neck = _smooth(_joint_weight(model, ["head", "neck", "spine3"]), edges, 4)
        field_ += hair_h * np.exp(-0.5 * (rest[:, 0] / 0.025) ** 2) * taper * back * neck
        hair = {"style": style, "height_m": hair_h, "length_m": length}

    field_ = _smooth(field_, edges, SMOOTH_ITERATIONS)
    offsets = field_[:, None] * normals

    # 4. hands: the fingers drawn towards the hand's axis (the model's rest hand spreads them)
    squeeze = rng.uniform(*FINGER_SQUEEZE)
    for side in ("left", "right"):
        offsets += _squeeze_fingers(model, rest, J, side, squeeze)
    info = {"patches": PATCHES, "belly_m": belly, "breasts_m": breasts, "upper_back_m": upper, "hair": hair,
            "finger_squeeze": squeeze, "offset_max_m": float(np.abs(field_).max()),
            "offset_rms_m": float(np.sqrt(np.mean(field_ ** 2)))}
    return offsets, info


def _squeeze_fingers(model, rest, J, side, amount) -> np.ndarray:
    """(V, 3) offsets closing the fan of the spread fingers: across the hand's flat direction, each finger
    vertex moves ``amount`` of the way towards the hand's centre line, ramped in from the knuckles (7-11 cm
    from the wrist), so the gaps between the fingers close as in a relaxed hand; the palm stays."""
    wrist, elbow = J[f"{side}_wrist"], J[f"{side}_elbow"]
    axis = (wrist - elbow) / np.linalg.norm(wrist - elbow)
    w = _joint_weight(model, [f"{side}_wrist"])
    rel = rest - wrist
    t = rel @ axis  # distance along the hand from the wrist
    hand = (w > 0.9) & (t > 0.0)
    if hand.sum() < 50:
        return np.zeros_like(rest)
    radial = rel - t[:, None] * axis
    _, _, vt = np.linalg.svd(radial[hand] - radial[hand].mean(0), full_matrices=False)
    flat = vt[0]  # the direction the fingers spread in
    lat = radial @ flat
    centre = np.median(lat[hand & (t > 0.07)])
    gain = amount * _smoothstep(t, 0.07, 0.11) * _smoothstep(w, 0.5, 0.9)
    return -(gain * (lat - centre))[:, None] * flat[None]
