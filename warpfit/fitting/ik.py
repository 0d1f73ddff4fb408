"""Pose initialisation: retarget the body model's skeleton to joints extracted from the visual hull.

:func:`init_pose` solves root rotation, translation, the local rotations of the joints that move canonical
joints and the shape component that best explains stature, minimising the Euclidean distance of the 16
canonical joints (``scipy.optimize.least_squares``, analytic Jacobians), as Pishchulin et al. retarget their
model (the paper's section 4). Priors keep the solution anatomical:

- elbows and knees are hinges: one flexion angle about an axis fixed in the rest frame (elbow: the forearm
  folds forward, knee: the shin folds backward), penalised past straight (the wrong way) and past 150 deg;
- the spine, neck and collar rotations and the twist of shoulders and hips carry a small prior towards rest,
  and twist past ~45 degrees a steep one (a thigh turned round would let the knee fold forwards);
- the shape coefficient has a prior of one unit per sigma (a few cm of joint error).

:func:`choose_assignment` decides among candidate joint sets (mirror left/right, other labellings) by the
exact Eq. 5 silhouette cost of each candidate's IK result, rasterized into the cameras.

Frames: world metres; the model's local rotation vectors are axis-angle in world-aligned axes at rest.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from ..body.rotations import matrix_to_rotvec, rodrigues
from ..capture.masks import downsample_masks
from ..errors import InputError, ShapeError
from ..ops import rasterize_masks
from ..runtime import resolve_device, warp

# joints whose rotation moves at least one canonical joint (wrists, ankles, feet, head move only end points)
_SOLVED_3DOF = ("pelvis", "spine1", "spine2", "spine3", "neck", "left_collar", "left_shoulder",
                "right_collar", "right_shoulder", "left_hip", "right_hip")
_HINGES = ("left_elbow", "right_elbow", "left_knee", "right_knee")
# prior weight (metres per radian) on each 3-DOF joint's rotation; the root is free
_PRIOR = {"pelvis": 0.0, "spine1": 0.04, "spine2": 0.04, "spine3": 0.04, "neck": 0.04,
          "left_collar": 0.08, "right_collar": 0.08, "left_shoulder": 0.004, "right_shoulder": 0.004,
          "left_hip": 0.004, "right_hip": 0.004}
_TWIST_PRIOR = 0.02  # metres per radian of rotation about the limb's own axis (shoulders, hips)
_TWIST_LIMIT = (0.8, 0.5)  # past 0.8 rad of twist: 0.5 m per radian (a thigh turned round bends its knee back)
_HINGE_LIMIT = 0.5  # metres per radian of hinge angle past straight (the wrong way) or past full flexion
_HINGE_MAX = 2.6  # radians (150 degrees): full flexion of an elbow or a knee
_SHAPE_PRIOR = 0.01  # metres per sigma
SERIES_BELOW = 1e-4  # rad: rotations below this by their Taylor series, so finite differences stay smooth


@dataclass
class IKResult:
    """What :func:`init_pose` found.

    shape: (S,) sigma; pose: (J, 3) axis-angle radians (local, pose[0] the root); translation: (3,) metres;
    joints: the model's canonical joints after IK, name -> (3,) metres; joint_error_m: mean Euclidean distance
    to the target joints (m); per_joint_error_m: name -> m; hinge_angles: elbow/knee flexion (radians,
    positive = the anatomical way); cost: final least-squares cost; nfev; seconds.
    """
    shape: np.ndarray
    pose: np.ndarray
    translation: np.ndarray
    joints: dict
    joint_error_m: float
    per_joint_error_m: dict
    hinge_angles: dict
    cost: float
    nfev: int
    seconds: float
    extra: dict = field(default_factory=dict)


def _kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rotation R (3, 3) minimising |R (src - mean) - (dst - mean)|; src, dst (N, 3)."""
    a = src - src.mean(0)
    b = dst - dst.mean(0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


class _Skeleton:
    """Forward kinematics of the model's joints (no skinning), with the IK parameterisation."""
    def __init__(self, model, shape, fit_shape: bool):
        self.model = model
        self.names = list(model.joint_names)
        self.idx = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in _SOLVED_3DOF + _HINGES if n not in self.idx]
        if missing:
            raise InputError(f"body model lacks joint(s) {', '.join(missing)} needed by warpfit.fitting.ik")
        self.parents = np.asarray(model.parents, dtype=int)
        # joints grouped by depth in the tree (parents before children): fk composes a whole level at once
        depth = np.zeros(len(self.parents), dtype=int)
        for j, par in enumerate(self.parents):
            depth[j] = 0 if par < 0 else depth[par] + 1
        self.levels = [(js, self.parents[js]) for js in (np.flatnonzero(depth == d) for d in range(depth.max() + 1))]
        S = int(model.num_shape)
        self.base_shape = np.zeros(S) if shape is None else np.asarray(shape, dtype=np.float64).reshape(S)
        self.J0_base = np.asarray(model.rest_joints(self.base_shape), dtype=np.float64)
        # the shape component that changes stature most (head above ankles per sigma)
        h, a = self.idx["head"], self.idx["left_ankle"]
        dh = []
        for k in range(S):
            e = np.zeros(S)
            e[k] = 1.0
            Jk = model.rest_joints(self.base_shape + e)
            dh.append((Jk[h, 2] - Jk[a, 2]) - (self.J0_base[h, 2] - self.J0_base[a, 2]))
        self.height_component = int(np.argmax(np.abs(dh)))
        e = np.zeros(S)
        e[self.height_component] = 1.0
        self.dJ = np.asarray(model.rest_joints(self.base_shape + e), dtype=np.float64) - self.J0_base
        self.fit_shape = fit_shape
        self.can_idx, self.can_w = (np.asarray(a) for a in model.canonical_regressor)
        self.canonical_names = list(model.canonical_names)
        # hinge axes in the rest frame: elbows fold the forearm forward (-y), knees the shin backward (+y)
        self.hinge_axis = {}
        for n in _HINGES:
            j = self.idx[n]
            bone = self.J0_base[j] - self.J0_base[self.parents[j]]
            towards = np.array([0.0, -1.0, 0.0]) if "elbow" in n else np.array([0.0, 1.0, 0.0])
            ax = np.cross(bone, towards)
            self.hinge_axis[n] = ax / np.linalg.norm(ax)
        self.limb_axis = {}
        for n, child in (("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow"),
                         ("left_hip", "left_knee"), ("right_hip", "right_knee")):
            b = self.J0_base[self.idx[child]] - self.J0_base[self.idx[n]]
            self.limb_axis[n] = b / np.linalg.norm(b)
        self.order = list(_SOLVED_3DOF) + list(_HINGES)
        self._idx3 = np.array([self.idx[n] for n in _SOLVED_3DOF])
        self._idx_hinge = np.array([self.idx[n] for n in _HINGES])
        self._hinge_axes = np.array([self.hinge_axis[n] for n in _HINGES])
        # every joint's rest offset from its parent (a root's: its rest position) and that offset's change per
        # unit of the stature component
        roots = self.parents < 0
        par = np.maximum(self.parents, 0)
        self._offsets = np.where(roots[:, None], self.J0_base, self.J0_base - self.J0_base[par])
        self._doffsets = np.where(roots[:, None], self.dJ, self.dJ - self.dJ[par])
        # the analytic Jacobian's columns: joint turned, and the rest-frame axis (unit vectors for 3-DOF joints)
        cols = [(self.idx[n], np.eye(3)[i]) for n in _SOLVED_3DOF for i in range(3)]
        cols += [(self.idx[n], self.hinge_axis[n]) for n in _HINGES]
        self._jac_joint = np.array([c[0] for c in cols])
        self._jac_axis = np.array([c[1] for c in cols])
        self._jac_parent = self.parents[self._jac_joint]
        # the joints the canonical ones are made of, and where each canonical term finds its joint among them
        self._can_joints, self._can_pos = np.unique(self.can_idx, return_inverse=True)
        self._can_pos = self._can_pos.reshape(self.can_idx.shape)
        # jac_mask[c, m]: canonical-source joint m lies strictly below the joint column c turns
        J = len(self.parents)
        below = np.zeros((J, J))
        for m in range(J):
            p = self.parents[m]
            while p >= 0:
                below[p, m] = 1.0
                p = self.parents[p]
        self._jac_mask = below[self._jac_joint][:, self._can_joints]
        self.n_params = 3 * len(_SOLVED_3DOF) + len(_HINGES) + 3 + (1 if fit_shape else 0)

    def unpack(self, v):
        """Parameters (P,) or (B, P) -> pose (.., J, 3), translation (.., 3), shape delta (..), hinges."""
        v = np.asarray(v, dtype=np.float64)
        batch = v.ndim == 2
        V = v if batch else v[None]
        B, J = len(V), len(self.names)
        n3, nh = 3 * len(_SOLVED_3DOF), len(_HINGES)
        pose = np.zeros((B, J, 3))
        pose[:, self._idx3] = V[:, :n3].reshape(B, -1, 3)
        h = V[:, n3:n3 + nh]
        pose[:, self._idx_hinge] = h[..., None] * self._hinge_axes
        trans = V[:, n3 + nh:n3 + nh + 3]
        a = V[:, n3 + nh + 3] if self.fit_shape else np.zeros(B)
        hinge = {n: h[:, i] for i, n in enumerate(_HINGES)}
        if batch:
            return pose, trans, a, hinge
        return pose[0], trans[0], float(a[0]), {n: float(x[0]) for n, x in hinge.items()}

    def shape_of(self, a: float) -> np.ndarray:
        s = self.base_shape.copy()
        s[self.height_component] += a
        return s

    def _posed(self, pose, trans, a):
        """Batched forward kinematics: pose (B, J, 3), trans (B, 3), a (B,) -> (B, J, 3, 5): per joint its global
        rotation (:3), position (3) and the position's derivative by the stature component (4).

        Each tree level is one product: [Rg_j | P_j - P_p | dP_j - dP_p] = Rg_p [R_j | off_j | doff_j]."""
        B, J = pose.shape[:2]
        R = rodrigues(pose.reshape(-1, 3), series_below=SERIES_BELOW).reshape(B, J, 3, 3)
        off = self._offsets[None] + a[:, None, None] * self._doffsets[None]  # (B, J, 3): bones' offsets
        K = np.concatenate([R, off[..., None], np.broadcast_to(self._doffsets[None, ..., None], (B, J, 3, 1))],
                           axis=3)
        M = np.empty((B, J, 3, 5))
        roots = self.levels[0][0]
        M[:, roots] = K[:, roots]
        M[:, roots, :, 3:4] += trans[:, None, :, None]
        for js, ps in self.levels[1:]:
            M[:, js] = M[:, ps, :, :3] @ K[:, js]
            M[:, js, :, 3:] += M[:, ps, :, 3:]
        return M

    def fk(self, pose, trans, a):
        """Posed joints (J, 3) and canonical joints (16, 3); batched: (B, J, 3), (B, 3), (B,) in."""
        batch = np.ndim(pose) == 3
        pose = np.asarray(pose).reshape(-1, len(self.names), 3)
        B = len(pose)
        P = self._posed(pose, np.asarray(trans).reshape(B, 3), np.asarray(a, dtype=np.float64).reshape(B))[..., 3]
        can = np.einsum("ck,bcka->bca", self.can_w, P[:, self.can_idx])
        return (P, can) if batch else (P[0], can[0])

    def fk_jacobian(self, V):
        """Canonical joints (B, 16, 3) and their analytic Jacobian (B, 16, 3, P) w.r.t. the parameters V (B, P).

        A joint k's axis-angle v_k turns every descendant m about the world axis w = Rg_parent(k) J_l(v_k) e_i
        (J_l the left Jacobian of SO(3)): dP_m / dv_ki = w x (P_m - P_k); a hinge's angle about its rest axis u
        gives w = Rg_parent(k) u (J_l(h u) u = u); translation moves every joint by the identity, the stature
        component by the offsets' derivative carried down the tree."""
        pose, trans, a, _ = self.unpack(V)
        B = len(pose)
        M = self._posed(pose, trans, a)
        P = M[..., 3]
        joint, e = self._jac_joint, self._jac_axis
        n_rot = len(joint)
        G = M[:, :, :, :3][:, self._jac_parent]  # (B, n_rot, 3, 3); the root's parent row is the identity below
        G[:, self._jac_parent < 0] = np.eye(3)
        v = pose[:, joint]  # (B, n_rot, 3)
        t2 = np.einsum("bci,bci->bc", v, v)
        small = t2 < SERIES_BELOW ** 2
        t2s = np.where(small, 1.0, t2)
        ts = np.sqrt(t2s)
        A = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(ts)) / t2s)
        C = np.where(small, 1.0 / 6.0 - t2 / 120.0, (ts - np.sin(ts)) / (t2s * ts))
        # J_l(v) e = e + A v x e + C v x (v x e), e the unit component (3-DOF) or the hinge axis
        vxe = _cross(v, e[None])
        jl = e[None] + A[..., None] * vxe + C[..., None] * _cross(v, vxe)
        w = np.einsum("bcij,bcj->bci", G, jl)  # (B, n_rot, 3)
        Pc = P[:, self._can_joints]  # the joints the canonical ones are made of
        P_rel = (Pc[:, None] - P[:, joint][:, :, None]) * self._jac_mask[None, ..., None]  # (B, n_rot, Jc, 3)
        dP = np.zeros((B, len(self._can_joints), 3, V.shape[1]))
        dP[..., :n_rot] = _cross(w[:, :, None, :], P_rel).transpose(0, 2, 3, 1)
        dP[..., n_rot:n_rot + 3] = np.eye(3)
        if self.fit_shape:
            dP[..., n_rot + 3] = M[:, self._can_joints][..., 4]
        can = np.einsum("ck,bcka->bca", self.can_w, P[:, self.can_idx])
        dcan = np.einsum("ck,bckap->bcap", self.can_w, dP[:, self._can_pos])
        return can, dcan


def _cross(a, b):
    """a x b over the last axis (broadcast), without np.cross's axis handling."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def init_pose(model, hull_joints: dict, shape=None, *, fit_shape: bool = True, weights: dict | None = None,
              max_nfev: int = 200) -> IKResult:
    """Retarget the body model to ``hull_joints`` (canonical name -> (3,) world metres; missing names are
    ignored, at least 6 needed).

    shape: (S,) sigma to start from (default the mean body); fit_shape: also solve the shape component most
    correlated with stature (``IKResult.extra["height_component"]``); weights: optional name -> weight of
    each joint's residual (default 1).
    """
    t0 = time.perf_counter()

    if not isinstance(hull_joints, dict):
        raise InputError(f"argument 'hull_joints' expects a dict name -> (3,) but got {type(hull_joints).__name__}")
    sk = _Skeleton(model, shape, fit_shape)
    names = [n for n in sk.canonical_names if n in hull_joints]
    if len(names) < 6:
        raise InputError(f"argument 'hull_joints' needs at least 6 canonical joints but has {len(names)}")
    target = np.array([np.asarray(hull_joints[n], dtype=np.float64).reshape(3) for n in names])
    if not np.all(np.isfinite(target)):
        raise ShapeError("argument 'hull_joints' has NaN/inf coordinates")
    rows = np.array([sk.canonical_names.index(n) for n in names])
    w = np.array([1.0 if weights is None else float(weights.get(n, 1.0)) for n in names])

    # initial root: Kabsch of the trunk joints of the rest skeleton onto the targets
    _, can0 = sk.fk(np.zeros((len(sk.names), 3)), np.zeros(3), 0.0)
    trunk = [i for i, n in enumerate(names) if n in ("pelvis", "thorax", "neck", "left_hip", "right_hip",
                                                        "left_shoulder", "right_shoulder", "head")]
    if len(trunk) < 3:
        trunk = list(range(len(names)))
    src, dst = can0[rows[trunk]], target[trunk]
    R0 = _kabsch(src, dst)
    v0 = np.zeros(sk.n_params)
    v0[0:3] = matrix_to_rotvec(R0)
    pelvis0 = sk.J0_base[0]
    k_trans = 3 * len(_SOLVED_3DOF) + len(_HINGES)
    v0[k_trans:k_trans + 3] = dst.mean(0) - R0 @ (src.mean(0) - pelvis0) - pelvis0
    # small bends so hinges start off their limit
    for i, n in enumerate(_HINGES):
        v0[3 * len(_SOLVED_3DOF) + i] = 0.2

    fun = _residual_function(sk, rows, target, w)
    cache = {}

    def residuals(v):
        # MINPACK asks for the Jacobian at the last point it evaluated: both come from one forward pass
        r, J = fun(v)
        cache.update(v=v.copy(), J=J)
        return r

    def jacobian(v):
        return cache["J"] if "v" in cache and np.array_equal(cache["v"], v) else fun(v)[1]

    res = least_squares(residuals, v0, jac=jacobian, method="lm", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
    pose, trans, a, hinge = sk.unpack(res.x)
    _, can = sk.fk(pose, trans, a)
    err = np.linalg.norm(can[rows] - target, axis=1)
    joints = {n: can[i].copy() for i, n in enumerate(sk.canonical_names)}
    return IKResult(
        shape=sk.shape_of(a),
        pose=pose,
        translation=trans.copy(),
        joints=joints,
        joint_error_m=float(err.mean()),
        per_joint_error_m={n: float(e) for n, e in zip(names, err)},
        hinge_angles={n: float(hinge[n]) for n in _HINGES},
        cost=float(res.cost),
        nfev=int(res.nfev),
        seconds=time.perf_counter() - t0,
        extra={"height_component": sk.height_component, "shape_delta_sigma": float(a)},
    )


def _residual_function(sk: _Skeleton, rows, target, w):
    """fun(v (P,)) -> (residuals (R,) metres, analytic Jacobian (R, P)) of the IK: the weighted joint
    distances to ``target`` (rows of the canonical joints), the rotation and twist priors, the twist and hinge
    limits and the shape prior (the limits' kinks: the derivative of the side v is on)."""
    n3 = 3 * len(_SOLVED_3DOF)
    n_p = sk.n_params
    prior_w = np.concatenate([[_PRIOR[n]] * 3 for n in _SOLVED_3DOF])
    twist_dirs = np.zeros((len(sk.limb_axis), n_p))  # each limb's twist about its own axis, a linear form of v
    for i, n in enumerate(sk.limb_axis):
        k = 3 * _SOLVED_3DOF.index(n)
        twist_dirs[i, k:k + 3] = sk.limb_axis[n]
    hinge_cols = n3 + np.arange(len(_HINGES))
    fixed = np.vstack([np.hstack([np.diag(prior_w), np.zeros((n3, n_p - n3))]), _TWIST_PRIOR * twist_dirs])
    n_hinge = len(_HINGES)

    def fun(v):
        can, dcan = sk.fk_jacobian(v[None])
        tw = twist_dirs @ v
        h = v[hinge_cols]
        r = [((can[0, rows] - target) * w[:, None]).ravel(), prior_w * v[:n3], _TWIST_PRIOR * tw,
             _TWIST_LIMIT[1] * np.maximum(0.0, np.abs(tw) - _TWIST_LIMIT[0]),
             _HINGE_LIMIT * (np.minimum(0.0, h) + np.maximum(0.0, h - _HINGE_MAX))]
        hj = np.zeros((n_hinge, n_p))
        hj[np.arange(n_hinge), hinge_cols] = ((h < 0.0) | (h > _HINGE_MAX)) * _HINGE_LIMIT
        jac = [(dcan[0, rows] * w[:, None, None]).reshape(-1, n_p), fixed,
               ((np.abs(tw) > _TWIST_LIMIT[0]) * np.sign(tw) * _TWIST_LIMIT[1])[:, None] * twist_dirs, hj]
        if sk.fit_shape:
            r.append(_SHAPE_PRIOR * v[-1:])
            sj = np.zeros((1, n_p))
            sj[0, -1] = _SHAPE_PRIOR
            jac.append(sj)
        return np.concatenate(r), np.concatenate(jac)

    return fun


def _auto_scale(masks, scale):
    """Mask downsampling for the silhouette choice: ``scale`` itself, or (None) ~250 px on the short side."""
    if scale is not None:
        return int(scale)
    h, w = np.asarray(masks).shape[-2:]
    return max(1, int(min(h, w)) // 250)


class SilhouetteScorer:
    """Exact Eq. 5 of IK results against fixed observed ``masks`` (K, H, W), both at 1/``scale`` resolution
    (block average; None: about 250 pixels on the short side, 4 for 1004 x 1004 views). The observed side (the
    downsampled masks and their distance field) is made once: a frame scores 10-20 candidates.
    ``scorer(result) -> float`` rasterizes the result's mesh into ``cameras`` and returns the cost."""
    def __init__(self, model, cameras, masks, *, scale: int | None = None, device=None):
        import importlib


        self.model, self.cameras = model, list(cameras)
        self.scale = _auto_scale(masks, scale)
        self.observed = downsample_masks(masks, self.scale)
        self.device = resolve_device(device)
        # the module, not the ops package's silhouette_cost launcher
        self._cost = importlib.import_module("warpfit.ops.distance").SilhouetteCost(self.observed, device=self.device)

    def __call__(self, result: IKResult) -> float:

        out = self.model.forward(shape=result.shape, pose=result.pose, translation=result.translation)
        rendered = rasterize_masks(out.vertices, self.model.faces, self.cameras, scale=self.scale, device=self.device)
        obs = self.observed
        pad = np.zeros(obs.shape, np.uint8)  # the rendered grid may be a pixel larger or smaller
        h, w = min(obs.shape[1], rendered.shape[1]), min(obs.shape[2], rendered.shape[2])
        pad[:, :h, :w] = rendered[:, :h, :w]
        self._cost.run(warp().array(pad, dtype=warp().uint8, device=self.device))
        return float(self._cost.result()[0])


def silhouette_score(model, result: IKResult, cameras, masks, *, scale: int | None = None, device=None) -> float:
    """Exact Eq. 5 (``warpfit.ops.contour_cost``) of the IK result's mesh rasterized into ``cameras``
    against the observed ``masks`` (K, H, W), both at 1/``scale`` resolution (see :class:`SilhouetteScorer`,
    which keeps the observed side for many results)."""
    return SilhouetteScorer(model, cameras, masks, scale=scale, device=device)(result)


def make_score_fn(model, cameras, masks, *, shape=None, scale: int | None = None, device=None):
    """A ``score_fn(joints) -> float`` for :func:`warpfit.hull.skeleton.extract_skeleton`: IK of the candidate,
    then its Eq. 5 silhouette cost (lower is better). The IK results are kept in ``score_fn.results``."""
    results = []
    scorer = SilhouetteScorer(model, cameras, masks, scale=scale, device=device)

    def score_fn(joints):
        r = init_pose(model, joints, shape=shape)
        results.append(r)
        return scorer(r)

    score_fn.results = results
    return score_fn


def choose_assignment(model, candidates, cameras, masks, *, shape=None, scale: int | None = None, device=None,
                      common_shape: int = 4, fit_shape: bool = True):
    """Pick among candidate joint sets (e.g. a skeleton and its left/right mirror) by the silhouette cost.

    candidates: list of dicts canonical name -> (3,) metres (``SkeletonResult.candidates`` works: extra keys
    are ignored); cameras: K :class:`~warpfit.capture.cameras.Camera`; masks: (K, H, W) observed 0/1; scale: as in
    :func:`silhouette_score`.
    common_shape: the best this many (by the first scores) are solved again with one common body shape (the
    median of their stature components, :func:`init_pose` with ``fit_shape=False``) and scored again: each
    IK fits its own stature, and a body a little taller or slimmer can outscore the right pose with the
    wrong one (an arm in front of the torso for one hanging at its side); 0 or 1 skips this.
    Returns ``(index, ik_results (list[IKResult]), scores (list[float]))``; ``index`` is the lowest score.
    ik_results are every candidate's own IK (its stature fitted: closer to the targets than the common
    shape's); the re-solved candidates' scores are their second (common-shape) scores, the others keep their
    first score raised by a constant so that they rank behind those (the ordering of ``scores`` is the
    choice's). fit_shape=False: every candidate keeps ``shape`` as it is (a subject's known shape; no stature
    fit, so no common-shape step either).
    """
    if not candidates:
        raise InputError("argument 'candidates' must not be empty")
    results, scores = [], []
    scorer = SilhouetteScorer(model, cameras, masks, scale=scale, device=device)
    for c in candidates:
        r = init_pose(model, c, shape=shape, fit_shape=fit_shape)
        results.append(r)
        scores.append(scorer(r))
    k = min(int(common_shape), len(candidates)) if fit_shape else 0
    if k >= 2:
        top = [int(i) for i in np.argsort(scores, kind="stable")[:k]]
        a = float(np.median([results[i].extra["shape_delta_sigma"] for i in top]))
        base = results[top[0]]
        common = np.asarray(base.shape, dtype=np.float64).copy()
        common[base.extra["height_component"]] += a - base.extra["shape_delta_sigma"]
        second = {}
        for i in top:
            r = init_pose(model, candidates[i], shape=common, fit_shape=False)
            second[i] = scorer(r)
            results[i].extra.update(common_shape_score=second[i], first_score=scores[i])
        worst = max(second.values())
        rest = [scores[i] for i in range(len(scores)) if i not in second]
        lift = worst - min(rest) + 1e-6 if rest and min(rest) <= worst else 0.0
        for i in range(len(scores)):
            scores[i] = second[i] if i in second else scores[i] + lift
    return int(np.argmin(scores)), results, [float(x) for x in scores]
