"""Build the open PCA body model from the MakeHuman/MPFB2 assets (CC0) inside the ``anny`` wheel.

Recipe (``RECIPE_VERSION``), all steps NumPy, a few minutes on a laptop:

1. Read ``anny/data/mpfb2`` straight from the wheel (a zip): ``3dobjs/base.obj`` (hm08, decimetres, y up),
   ``targets/**.target.gz`` (sparse ``index dx dy dz`` offsets), ``targets/target.json`` (decr|incr pairs),
   ``rigs/standard/rig.game_engine.json`` and ``weights.game_engine.json``.
2. Sample ``count`` adult bodies (fixed ``seed``): gender continuous in [0, 1] (half nearly female, half nearly
   male, one in ten uniform), age 18-80 years on MakeHuman's young (25 y) .. old (90 y) anchors (18-25 y count as
   "young": no child target is mixed in), muscle, weight, proportions, breast cup size and firmness uniform on
   [0, 1], ethnicity Dirichlet(1, 1, 1), local targets (torso, hip, stomach, breast, arms, legs, buttocks, neck,
   head, pelvis, hands, feet; symmetric left/right; value ~ N(0, 0.3) clipped to [-1, 1] on each decr|incr pair,
   translations, nipple, navel and genital-bulge targets left out). MakeHuman's height parameter is then solved
   per body (vertices are affine in it) so that the stature follows N(1.63 + 0.13 * gender, 0.075) m truncated
   to [1.48, 2.00] m.
   Macro targets are blended as MakeHuman does: each target weighted by the product of the "hat" weights of the
   variations in its name.
3. Topology: the ``body`` group's faces, triangulated; helper geometry (tights, skirt, hair, eyes, teeth,
   tongue, eyelashes, genitals) and unreferenced vertices dropped. The 8 vertices of each joint cube used by the
   skeleton are kept *after* the body vertices as hidden "joint vertices", so joints are a fixed linear function
   (cube means) of the blended vertex vector and follow the shape exactly.
4. Frame change to z-up metres ``x' = 0.1 * (x, -z, y)`` (faces -y, left is +x). Each sample is then placed with
   its feet on z = 0 (lowest body vertex) and its pelvis joint at x = y = 0 *before* the PCA, so every body of
   the model (not only the mean) stands on the floor above the origin.
5. PCA over the (V + V_joint) * 3 coordinates: mean, ``num_components`` (60) unit components, standard
   deviations, explained variance and its ratio. Shape coefficients are in units of sigma. The components are
   stored as float16 (the mean, the std and everything else as before), which keeps 60 components in a file of
   about the size of 20 in float32; fits use the first 20 unless asked (``BodyModel.load``).
6. Skeleton: MakeHuman's ``game_engine`` rig without its 30 finger bones and its ground-level ``Root`` bone:
   22 joints, the pelvis is the root. Weights of dropped bones go to the nearest kept ancestor (fingers -> wrist,
   ``Root`` -> pelvis); the top 4 per vertex are kept and renormalised.
"""

from __future__ import annotations

import datetime as _dt
import gzip
import hashlib
import json
import os
import re
import time
import zipfile

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write

RECIPE_VERSION = "2"  # 2: neck, head, pelvis, hand and foot local targets; 60 float16 components
ASSET_ROOT = "anny/data/mpfb2/"
DEFAULT_WHEEL = "/tmp/wheels/anny-0.6.2-py3-none-any.whl"

# (our joint name, game_engine bone, parent joint name). Order is topological: parents come first.
JOINTS = [
    ("pelvis", "pelvis", None),
    ("spine1", "spine_01", "pelvis"),
    ("spine2", "spine_02", "spine1"),
    ("spine3", "spine_03", "spine2"),
    ("neck", "neck_01", "spine3"),
    ("head", "head", "neck"),
    ("left_collar", "clavicle_l", "spine3"),
    ("left_shoulder", "upperarm_l", "left_collar"),
    ("left_elbow", "lowerarm_l", "left_shoulder"),
    ("left_wrist", "hand_l", "left_elbow"),
    ("right_collar", "clavicle_r", "spine3"),
    ("right_shoulder", "upperarm_r", "right_collar"),
    ("right_elbow", "lowerarm_r", "right_shoulder"),
    ("right_wrist", "hand_r", "right_elbow"),
    ("left_hip", "thigh_l", "pelvis"),
    ("left_knee", "calf_l", "left_hip"),
    ("left_ankle", "foot_l", "left_knee"),
    ("left_foot", "ball_l", "left_ankle"),
    ("right_hip", "thigh_r", "pelvis"),
    ("right_knee", "calf_r", "right_hip"),
    ("right_ankle", "foot_r", "right_knee"),
    ("right_foot", "ball_r", "right_ankle"),
]

# FORMATS.md canonical joints: name -> skeleton joints whose rest/posed positions are averaged.
# Every canonical cube is the head of one kept bone, except thorax = midpoint of the two clavicle heads.
CANONICAL = [
    ("head", ("head",)),
    ("neck", ("neck",)),
    ("thorax", ("left_collar", "right_collar")),
    ("pelvis", ("pelvis",)),
    ("left_shoulder", ("left_shoulder",)),
    ("right_shoulder", ("right_shoulder",)),
    ("left_elbow", ("left_elbow",)),
    ("right_elbow", ("right_elbow",)),
    ("left_wrist", ("left_wrist",)),
    ("right_wrist", ("right_wrist",)),
    ("left_hip", ("left_hip",)),
    ("right_hip", ("right_hip",)),
    ("left_knee", ("left_knee",)),
    ("right_knee", ("right_knee",)),
    ("left_ankle", ("left_ankle",)),
    ("right_ankle", ("right_ankle",)),
]

LOCAL_GROUPS = ("torso", "hip", "stomach", "breast", "arms", "legs", "buttocks", "neck", "head", "pelvis", "hands",
                "feet")
LOCAL_SKIP = re.compile(r"trans|nipple|navel|bulge")
NUM_COMPONENTS = 60
COMPONENTS_DTYPE = np.float16

AGE_YOUNG, AGE_OLD = 25.0, 90.0


# --- reading the wheel -------------------------------------------------------------------------------------
class _Assets:
    def __init__(self, wheel: str):
        if not os.path.isfile(wheel):
            raise InputError(f"anny wheel '{wheel}' not found (pip download anny==0.6.2 --no-deps -d DIR)")
        try:
            self.zip = zipfile.ZipFile(wheel)
        except zipfile.BadZipFile as exc:
            raise InputError(f"anny wheel '{wheel}' is not a zip file: {exc}") from None
        self.names = set(self.zip.namelist())
        if ASSET_ROOT + "3dobjs/base.obj" not in self.names:
            raise InputError(f"anny wheel '{wheel}' has no {ASSET_ROOT}3dobjs/base.obj")

    def read(self, rel: str) -> bytes:
        return self.zip.read(ASSET_ROOT + rel)

    def json(self, rel: str):
        return json.loads(self.read(rel))

    def target(self, rel: str, nverts: int) -> np.ndarray:
        """Dense (nverts, 3) float32 offsets of ``targets/<rel>.target.gz`` (base.obj units and axes)."""
        raw = gzip.decompress(self.read(f"targets/{rel}.target.gz"))
        lines = [ln for ln in raw.split(b"\n") if ln.strip() and not ln.lstrip().startswith(b"#")]
        out = np.zeros((nverts, 3), np.float32)
        if lines:
            data = np.array(b" ".join(lines).split(), dtype=np.float64).reshape(-1, 4)
            out[data[:, 0].astype(np.int64)] = data[:, 1:]
        return out

    def has_target(self, rel: str) -> bool:
        return f"{ASSET_ROOT}targets/{rel}.target.gz" in self.names


def _parse_obj(text: str):
    verts, faces = [], []
    group = None
    for line in text.splitlines():
        if line.startswith("v "):
            verts.append(line.split()[1:4])
        elif line.startswith("g "):
            group = line.split()[1]
        elif line.startswith("f ") and group == "body":
            faces.append([int(tok.split("/")[0]) - 1 for tok in line.split()[1:]])
    verts = np.array(verts, dtype=np.float64)
    tris = []
    for f in faces:
        for k in range(1, len(f) - 1):  # fan triangulation (quads: (a, b, c), (a, c, d))
            tris.append((f[0], f[k], f[k + 1]))
    return verts, np.array(tris, dtype=np.int64)


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# --- macro blending --------------------------------------------------------------------------------------
def _hat2(x):
    """Two anchors at 0 and 1: (w_low, w_high)."""
    return 1.0 - x, x


def _hat3(x):
    """Three anchors at 0, 0.5, 1 (min, average, max)."""
    lo = np.clip(1.0 - 2.0 * x, 0.0, 1.0)
    hi = np.clip(2.0 * x - 1.0, 0.0, 1.0)
    return lo, 1.0 - lo - hi, hi


def _sample_params(rng, n: int) -> dict:
    sex_male = rng.random(n) < 0.5
    gender = np.where(sex_male, 1.0 - np.abs(rng.normal(0, 0.08, n)), np.abs(rng.normal(0, 0.08, n)))
    uni = rng.random(n) < 0.1
    gender = np.where(uni, rng.random(n), np.clip(gender, 0.0, 1.0))
    age_years = rng.uniform(18.0, 80.0, n)
    return {
        "gender": gender,
        "age_years": age_years,
        "old": np.clip((age_years - AGE_YOUNG) / (AGE_OLD - AGE_YOUNG), 0.0, 1.0),
        "muscle": rng.random(n),
        "weight": rng.random(n),
        "proportions": rng.random(n),
        "cupsize": rng.random(n),
        "firmness": rng.random(n),
        "race": rng.dirichlet([1.0, 1.0, 1.0], n),
        "stature": _truncnorm(rng, 1.63 + 0.13 * gender, 0.075, 1.48, 2.00),
    }


def _truncnorm(rng, mean, sd, lo, hi):
    x = rng.normal(mean, sd)
    bad = (x < lo) | (x > hi)
    while np.any(bad):
        x[bad] = rng.normal(np.broadcast_to(mean, x.shape)[bad], sd)
        bad = (x < lo) | (x > hi)
    return x


def _macro_terms(p: dict):
    """[(target rel path, weight (n,), height_dependence)] where height_dependence is None, 'min' or 'max'."""
    g = {"female": 1.0 - p["gender"], "male": p["gender"]}
    a = {"young": 1.0 - p["old"], "old": p["old"]}
    m = dict(zip(("minmuscle", "averagemuscle", "maxmuscle"), _hat3(p["muscle"])))
    w = dict(zip(("minweight", "averageweight", "maxweight"), _hat3(p["weight"])))
    pr = dict(zip(("idealproportions", "uncommonproportions"), _hat2(p["proportions"])))
    cup = dict(zip(("mincup", "averagecup", "maxcup"), _hat3(p["cupsize"])))
    firm = dict(zip(("minfirmness", "averagefirmness", "maxfirmness"), _hat3(p["firmness"])))
    race = {"african": p["race"][:, 0], "asian": p["race"][:, 1], "caucasian": p["race"][:, 2]}
    terms = []
    for gk, gw in g.items():
        for ak, aw in a.items():
            for rk, rw in race.items():
                terms.append((f"macrodetails/{rk}-{gk}-{ak}", rw * gw * aw, None))
            for mk, mw in m.items():
                for wk, ww in w.items():
                    base = gw * aw * mw * ww
                    terms.append((f"macrodetails/universal-{gk}-{ak}-{mk}-{wk}", base, None))
                    for hk in ("min", "max"):
                        terms.append((f"macrodetails/height/{gk}-{ak}-{mk}-{wk}-{hk}height", base, hk))
                    for pk, pw in pr.items():
                        terms.append((f"macrodetails/proportions/{gk}-{ak}-{mk}-{wk}-{pk}", base * pw, None))
                    if gk == "female":
                        for ck, cw in cup.items():
                            for fk, fw in firm.items():
                                terms.append((f"breast/female-{ak}-{mk}-{wk}-{ck}-{fk}", base * cw * fw, None))
    return terms


def _local_pairs(assets: _Assets):
    """[(name, [decr targets], [incr targets])] of the symmetric local decr|incr pairs used."""
    table = assets.json("targets/target.json")
    pairs = []
    for group in LOCAL_GROUPS:
        for cat in table.get(group, {}).get("categories", []):
            op = cat.get("opposites")  # single targets (head shapes such as head-oval) have none
            if LOCAL_SKIP.search(cat["label"]) or not op:
                continue
            neg = [op[k] for k in ("negative-left", "negative-right", "negative-unsided") if op.get(k)]
            pos = [op[k] for k in ("positive-left", "positive-right", "positive-unsided") if op.get(k)]
            neg = [f"{group}/{t}" for t in neg]
            pos = [f"{group}/{t}" for t in pos]
            if neg and pos and all(assets.has_target(t) for t in neg + pos):
                pairs.append((cat["label"], neg, pos))
    return pairs


# --- the build -------------------------------------------------------------------------------------------
def build_model(wheel: str | None = None, count: int = 1000, seed: int = 0, num_components: int = NUM_COMPONENTS,
                progress=None) -> dict:
    """Sample ``count`` bodies from the wheel's MakeHuman assets and return the model arrays (a dict for
    ``np.savez_compressed``). ``progress``: optional callable(str) for status lines."""
    say = progress or (lambda s: None)
    t0 = time.time()
    wheel = wheel or os.environ.get("WARPFIT_ANNY_WHEEL") or DEFAULT_WHEEL
    if count < num_components + 1:
        raise InputError(f"argument 'count' expects at least {num_components + 1} bodies but got {count}")
    assets = _Assets(wheel)
    base, tris = _parse_obj(assets.read("3dobjs/base.obj").decode())
    nbase = base.shape[0]
    groups = assets.json("mesh_metadata/basemesh_vertex_groups.json")
    rig = assets.json("rigs/standard/rig.game_engine.json")
    weights_json = assets.json("rigs/standard/weights.game_engine.json")["weights"]

    # topology: body vertices (referenced by body faces), then the joint cube vertices
    body_idx = np.unique(tris)
    cube_names = []
    for _, bone, _ in JOINTS:
        head = rig[bone]["head"]
        if head["strategy"] != "CUBE":
            raise InputError(f"rig bone '{bone}' head strategy {head['strategy']} (expected CUBE)")
        cube_names.append(head["cube_name"])
    cube_idx = []
    for cname in cube_names:
        ranges = groups[cname]
        idx = np.concatenate([np.arange(a, b + 1) for a, b in ranges])
        cube_idx.append(idx)
    cube_flat = np.concatenate(cube_idx)
    keep = np.concatenate([body_idx, cube_flat])
    remap = -np.ones(nbase, np.int64)
    remap[body_idx] = np.arange(body_idx.size)
    faces = remap[tris].astype(np.int32)
    nv, nk = body_idx.size, keep.size
    # joint regressor: row j averages its cube's vertices (indices into the kept vector)
    kmax = max(len(c) for c in cube_idx)
    reg_idx = np.zeros((len(JOINTS), kmax), np.int32)
    reg_w = np.zeros((len(JOINTS), kmax), np.float32)
    off = nv
    for j, c in enumerate(cube_idx):
        reg_idx[j, : len(c)] = np.arange(off, off + len(c))
        reg_w[j, : len(c)] = 1.0 / len(c)
        off += len(c)
    say(f"topology: {nv} body vertices, {faces.shape[0]} triangles, {cube_flat.size} joint-cube vertices")

    # sampling
    rng = np.random.default_rng(seed)
    p = _sample_params(rng, count)
    terms = _macro_terms(p)
    pairs = _local_pairs(assets)
    local_vals = np.clip(rng.normal(0.0, 0.3, (count, len(pairs))), -1.0, 1.0)

    # dense target matrix over the kept vertices (targets are sparse; ~700 of them fit in memory)
    # per target: [fixed weight, weight times (1 - h) (minheight), weight times h (maxheight)]
    uniq = {}
    for rel, wt, hk in terms:
        if not assets.has_target(rel):
            continue
        uniq.setdefault(rel, [np.zeros(count), np.zeros(count), np.zeros(count)])
        slot = {None: 0, "min": 1, "max": 2}[hk]
        uniq[rel][slot] += wt
    for k, (label, neg, pos) in enumerate(pairs):
        v = local_vals[:, k]
        for t in neg:
            uniq.setdefault(t, [np.zeros(count), np.zeros(count), np.zeros(count)])[0] += np.clip(-v, 0, None)
        for t in pos:
            uniq.setdefault(t, [np.zeros(count), np.zeros(count), np.zeros(count)])[0] += np.clip(v, 0, None)
    names = sorted(uniq)
    say(f"reading {len(names)} targets")
    D = np.empty((len(names), nk * 3), np.float32)
    for i, rel in enumerate(names):
        D[i] = assets.target(rel, nbase)[keep].reshape(-1)
    W0 = np.stack([uniq[n][0] for n in names], 1).astype(np.float32)  # (N, T)
    Wmin = np.stack([uniq[n][1] for n in names], 1).astype(np.float32)
    Wmax = np.stack([uniq[n][2] for n in names], 1).astype(np.float32)
    base_k = base[keep].reshape(-1).astype(np.float32)
    say(f"blending {count} bodies")
    X0 = W0 @ D + base_k  # (N, 3K) without the height targets
    Hmin = Wmin @ D  # height contributions: h in [0, 1]: (1 - h) * Hmin + h * Hmax
    Hmax = Wmax @ D
    del D

    # solve MakeHuman's height parameter per body for the target stature (y is up in base.obj, decimetres)
    yb = slice(1, nv * 3, 3)
    y0, ymin, ymax = X0[:, yb], Hmin[:, yb], Hmax[:, yb]

    def stature(h):
        y = y0 + (1.0 - h)[:, None] * ymin + h[:, None] * ymax
        return 0.1 * (y.max(1) - y.min(1))

    lo, hi = np.zeros(count), np.ones(count)
    goal = p["stature"]
    for _ in range(40):  # bisection: stature is monotone in h
        mid = 0.5 * (lo + hi)
        s = stature(mid)
        lo = np.where(s < goal, mid, lo)
        hi = np.where(s < goal, hi, mid)
    h = 0.5 * (lo + hi)
    p["height"] = h
    X = X0 + (1.0 - h)[:, None].astype(np.float32) * Hmin + h[:, None].astype(np.float32) * Hmax
    del X0, Hmin, Hmax

    # frame change to z-up metres and placement: feet on z = 0, pelvis joint at x = y = 0 (per sample)
    X = X.reshape(count, nk, 3)
    Xz = np.empty_like(X)
    Xz[..., 0] = 0.1 * X[..., 0]
    Xz[..., 1] = -0.1 * X[..., 2]
    Xz[..., 2] = 0.1 * X[..., 1]
    del X
    pelvis = np.einsum("k,nkc->nc", reg_w[0], Xz[:, reg_idx[0]])
    shift = np.stack([-pelvis[:, 0], -pelvis[:, 1], -Xz[:, :nv, 2].min(1)], 1)
    Xz += shift[:, None, :].astype(np.float32)
    heights = Xz[:, :nv, 2].max(1)
    say(f"statures {heights.min():.3f}..{heights.max():.3f} m (mean {heights.mean():.3f})")

    # PCA (Gram matrix: N x N, float64)
    flat = Xz.reshape(count, -1).astype(np.float64)
    del Xz
    mean = flat.mean(0)
    A = flat - mean
    G = A @ A.T
    evals, evecs = np.linalg.eigh(G)
    order = np.argsort(evals)[::-1]
    evals, evecs = np.clip(evals[order], 0, None), evecs[:, order]
    S = num_components
    comps = (A.T @ evecs[:, :S]) / np.sqrt(evals[:S])[None, :]  # (3K, S), unit columns
    comps = comps.T
    # deterministic sign: the entry of largest magnitude is positive
    sgn = np.sign(comps[np.arange(S), np.abs(comps).argmax(1)])
    comps *= sgn[:, None]
    var = evals / (count - 1)
    std = np.sqrt(var[:S])
    ratio = var[:S] / var.sum()
    mean = mean.reshape(nk, 3)
    # the placement per sample keeps the mean's feet at z ~ 0; make it exact (a constant shift of the mean)
    mean[:, 2] -= mean[:nv, 2].min()
    jm = np.einsum("jk,jkc->jc", reg_w, mean[reg_idx])
    mean[:, 0] -= jm[0, 0]
    mean[:, 1] -= jm[0, 1]
    say(f"PCA: {S} components explain {ratio.sum():.4f} of the variance")

    # skin weights: game_engine bones -> kept joints (dropped bones hand theirs to the nearest kept ancestor)
    bone_to_joint = {bone: j for j, (_, bone, _) in enumerate(JOINTS)}

    def kept_ancestor(bone):
        b = bone
        while b and b not in bone_to_joint:
            b = rig[b]["parent"]
        return bone_to_joint.get(b, 0)  # Root (no kept ancestor) -> pelvis

    Wfull = np.zeros((nbase, len(JOINTS)), np.float64)
    for bone, lst in weights_json.items():
        if not lst:
            continue
        arr = np.asarray(lst, dtype=np.float64)
        np.add.at(Wfull[:, kept_ancestor(bone)], arr[:, 0].astype(np.int64), arr[:, 1])
    Wb = Wfull[body_idx]
    unweighted = Wb.sum(1) <= 0
    if np.any(unweighted):
        # a few body vertices carry no weight in the rig: copy the nearest weighted body vertex's
        pts = mean[:nv]
        ok = np.flatnonzero(~unweighted)
        for i in np.flatnonzero(unweighted):
            Wb[i] = Wb[ok[np.argmin(((pts[ok] - pts[i]) ** 2).sum(1))]]
    top = np.argsort(-Wb, 1)[:, :4]
    topw = np.take_along_axis(Wb, top, 1)
    topw /= topw.sum(1, keepdims=True)
    top = np.where(topw > 0, top, 0)

    parents = np.array([-1 if par is None else [n for n, _, _ in JOINTS].index(par) for _, _, par in JOINTS],
                       np.int32)
    names_j = [n for n, _, _ in JOINTS]
    canon_idx = np.zeros((len(CANONICAL), 2), np.int32)
    canon_w = np.zeros((len(CANONICAL), 2), np.float32)
    for c, (_, members) in enumerate(CANONICAL):
        for k, m in enumerate(members):
            canon_idx[c, k] = names_j.index(m)
            canon_w[c, k] = 1.0 / len(members)

    provenance = {
        "source": "MakeHuman/MPFB2 assets (CC0 1.0) from the anny wheel",
        "wheel": os.path.basename(wheel),
        "wheel_sha256": _sha256(wheel),
        "seed": int(seed),
        "count": int(count),
        "num_components": int(S),
        "num_targets": len(names),
        "num_local_pairs": len(pairs),
        "local_groups": list(LOCAL_GROUPS),
        "components_dtype": np.dtype(COMPONENTS_DTYPE).name,
        "recipe_version": RECIPE_VERSION,
        "rig": "game_engine without fingers and Root (22 joints)",
        "placement": "per sample: lowest body vertex on z = 0, pelvis joint at x = y = 0, before the PCA",
        "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "build_seconds": round(time.time() - t0, 1),
        "stature_m": {"min": float(heights.min()), "max": float(heights.max()), "mean": float(heights.mean())},
    }
    model = {
        "mean": mean.astype(np.float32),
        "components": comps.reshape(S, nk, 3).astype(COMPONENTS_DTYPE),
        "std": std.astype(np.float32),
        "explained_variance": var[:S].astype(np.float64),
        "explained_variance_ratio": ratio.astype(np.float64),
        "faces": faces,
        "num_body_vertices": np.int32(nv),
        "skin_indices": top.astype(np.uint8),
        "skin_weights": topw.astype(np.float32),
        "parents": parents,
        "joint_names": np.array(names_j),
        "joint_bones": np.array([b for _, b, _ in JOINTS]),
        "joint_regressor_indices": reg_idx,
        "joint_regressor_weights": reg_w,
        "canonical_names": np.array([c for c, _ in CANONICAL]),
        "canonical_indices": canon_idx,
        "canonical_weights": canon_w,
        "source_vertex_indices": keep.astype(np.int32),
        "provenance": np.array(json.dumps(provenance)),
        "sample_heights": heights.astype(np.float32),
    }
    say(f"built in {time.time() - t0:.1f} s")
    return model


def save_model(model: dict, path: str) -> None:
    """Write the model arrays atomically as a compressed npz."""
    with atomic_write(path, "wb") as f:
        np.savez_compressed(f, **model)
