"""The template human skeleton that :mod:`warpfit.hull.skeleton` embeds into a visual hull.

21 points in a tree rooted at the pelvis: the 16 canonical joints of ``FORMATS.md`` plus five *tips*
(``head_top``, ``left/right_hand``, ``left/right_toe``), the ends of the body's extremities as a medial
axis sees them (the centre of the last sphere that fits inside, not the surface tip). Tips are what the
hull's medial graph can find without knowing the pose; the joints between them are placed along the
graph's paths in the template's proportions.

World frame of the template (the body model's): metres, z up, the body faces -y, its left is +x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CANONICAL = (
    "head", "neck", "thorax", "pelvis",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # FORMATS.md order (the body model's canonical_names should be the same set)

TIPS = ("head_top", "left_hand", "right_hand", "left_toe", "right_toe")

# point -> parent (tree rooted at the pelvis)
PARENT = {
    "pelvis": None,
    "left_hip": "pelvis", "left_knee": "left_hip", "left_ankle": "left_knee", "left_toe": "left_ankle",
    "right_hip": "pelvis", "right_knee": "right_hip", "right_ankle": "right_knee", "right_toe": "right_ankle",
    "thorax": "pelvis", "neck": "thorax", "head": "neck", "head_top": "head",
    "left_shoulder": "thorax", "left_elbow": "left_shoulder", "left_wrist": "left_elbow", "left_hand": "left_wrist",
    "right_shoulder": "thorax", "right_elbow": "right_shoulder", "right_wrist": "right_elbow",
    "right_hand": "right_wrist",
}
NAMES = tuple(PARENT)

# chains placed along one path of the hull's medial graph each: (start junction, ..., tip)
CHAINS = {
    "trunk": ("pelvis", "thorax", "neck", "head", "head_top"),
    "left_arm": ("thorax", "left_shoulder", "left_elbow", "left_wrist", "left_hand"),
    "right_arm": ("thorax", "right_shoulder", "right_elbow", "right_wrist", "right_hand"),
    "left_leg": ("pelvis", "left_hip", "left_knee", "left_ankle", "left_toe"),
    "right_leg": ("pelvis", "right_hip", "right_knee", "right_ankle", "right_toe"),
}

# Typical radius of the limb at each tip (metres): a medial axis ends about this far inside the surface tip.
TIP_INSET = {"head_top": 0.075, "left_hand": 0.03, "right_hand": 0.03, "left_toe": 0.035, "right_toe": 0.035}

# MakeHuman-like default adult (1.75 m), arms ~40 degrees from vertical: used when no body model is at hand.
_DEFAULT = {
    "pelvis": (0.0, 0.0, 0.95),
    "left_hip": (0.09, 0.0, 0.92), "left_knee": (0.10, -0.01, 0.50), "left_ankle": (0.11, 0.02, 0.08),
    "left_toe": (0.13, -0.12, 0.035),
    "thorax": (0.0, 0.01, 1.43), "neck": (0.0, 0.02, 1.52), "head": (0.0, 0.02, 1.60),
    "head_top": (0.0, 0.0, 1.675),
    "left_shoulder": (0.18, 0.02, 1.40), "left_elbow": (0.37, 0.03, 1.18), "left_wrist": (0.53, 0.0, 0.99),
    "left_hand": (0.60, -0.01, 0.89),
}


# Mean offset (m) of the embedded joints from the true ones, in the body frame (lateral towards the joint's
# own side, forward, up), subtracted by warpfit.hull.skeleton: a visual hull's medial axis sits off the joints in
# consistent ways (the trunk's behind the spine, the wrists towards the hand tips). Measured on synthetic
# 128^3 hulls of 8 cameras, clean and with realistic noise (docs/DECISIONS.md, "Skeleton").
HULL_BIAS = {
    "head": (0.0, 0.013, 0.0), "neck": (0.0, 0.013, -0.006), "thorax": (0.0, -0.015, -0.010),
    "pelvis": (0.0, 0.007, -0.016),
    "left_shoulder": (0.008, -0.010, -0.005), "left_elbow": (0.0, 0.008, -0.013),
    "left_wrist": (0.007, 0.025, -0.022),
    "left_hip": (-0.009, 0.020, -0.013), "left_knee": (-0.003, -0.006, -0.002), "left_ankle": (-0.001, 0.010, -0.008),
}


def _mirror_name(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


@dataclass(frozen=True)
class Template:
    """A template skeleton: ``positions`` (21, 3) metres in the order of :data:`NAMES` (rest pose).

    hull_bias: optional systematic offsets of the embedding for bodies of this template (the model's template
    carries :data:`HULL_BIAS`; the default, used on stick figures, none)."""

    positions: np.ndarray
    source: str = "default"
    hull_bias: dict | None = None  # name -> (lat, fwd, up) m subtracted after embedding (see HULL_BIAS)

    def point(self, name: str) -> np.ndarray:
        return self.positions[NAMES.index(name)]

    def bone_length(self, child: str) -> float:
        """Length (m) of the bone from ``PARENT[child]`` to ``child``."""
        return float(np.linalg.norm(self.point(child) - self.point(PARENT[child])))

    @property
    def height(self) -> float:
        """Stature proxy (m): top of the head tip above the floor plus the tip inset."""
        return float(self.point("head_top")[2] + TIP_INSET["head_top"])

    def chain_lengths(self, chain: str) -> np.ndarray:
        """Bone lengths (m) along ``CHAINS[chain]``: (len(chain) - 1,)."""
        pts = np.array([self.point(n) for n in CHAINS[chain]])
        return np.linalg.norm(np.diff(pts, axis=0), axis=1)

    def tree_distance(self, a: str, b: str) -> float:
        """Length (m) of the tree path between points ``a`` and ``b`` (through their common ancestor)."""
        def ancestors(n):
            out = [n]
            while PARENT[out[-1]] is not None:
                out.append(PARENT[out[-1]])
            return out

        pa, pb = ancestors(a), ancestors(b)
        common = next(n for n in pa if n in pb)
        total = 0.0
        for path in (pa, pb):
            for n in path:
                if n == common:
                    break
                total += self.bone_length(n)
        return total


def default_template() -> Template:
    """The hard-coded MakeHuman-like template (left side mirrored to the right)."""
    pos = {}
    for name, p in _DEFAULT.items():
        pos[name] = np.asarray(p, dtype=np.float64)
        m = _mirror_name(name)
        if m != name:
            pos[m] = pos[name] * np.array([-1.0, 1.0, 1.0])
    return Template(np.array([pos[n] for n in NAMES]), source="default")


def template_from_joints(canonical: dict, vertices: np.ndarray | None = None, source: str = "model") -> Template:
    """A template from a body's canonical joints (dict name -> (3,) m), e.g. the mean body model at rest.

    Tips come from the mesh when ``vertices`` (V, 3) are given (the vertex farthest beyond the wrist /
    ankle / head, pulled in by :data:`TIP_INSET`), else from the default template's tip offsets scaled
    to the body's size.
    """
    pos = {n: np.asarray(canonical[n], dtype=np.float64) for n in CANONICAL}
    default = default_template()
    scale = (pos["head"][2] - pos["left_ankle"][2]) / (default.point("head")[2] - default.point("left_ankle")[2])
    for tip in TIPS:
        parent = PARENT[tip]
        offset = (default.point(tip) - default.point(parent)) * scale
        if vertices is not None:
            v = np.asarray(vertices, dtype=np.float64)
            d = offset / np.linalg.norm(offset)
            # the surface tip: the farthest vertex along the default direction among those near that axis
            rel = v - pos[parent]
            along = rel @ d
            perp = np.linalg.norm(rel - along[:, None] * d, axis=1)
            near = (perp < 0.6 * np.linalg.norm(offset)) & (along > 0)
            if tip == "head_top":
                near = rel[:, 2] > 0
                d = np.array([0.0, 0.0, 1.0])
                along = rel @ d
            if np.any(near):
                far = float(along[near].max())
                offset = d * max(far - TIP_INSET[tip], 0.3 * far)
        pos[tip] = pos[parent] + offset
    return Template(np.array([pos[n] for n in NAMES]), source=source)


def template_from_model(model) -> Template:
    """Template from the mean body model at rest: ``model.forward()`` canonical joints and vertices."""
    out = model.forward()
    t = template_from_joints(out.canonical_joints, out.vertices, source="model")
    return Template(t.positions, source="model", hull_bias=dict(HULL_BIAS))
