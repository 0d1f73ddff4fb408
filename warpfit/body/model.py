"""The open PCA body model: MakeHuman/MPFB2 bodies (CC0) reduced to 60 shape components, with a 22-joint skeleton.

Built by :mod:`warpfit.body.build` (``warpfit model build``); the committed ``warpfit/body/data/body_model.npz``
holds it. World frame: metres, z up, the body faces -y, its left is +x. The rest mean body stands with its feet
on z = 0 and its pelvis joint above x = y = 0 (every PCA sample was placed that way before the PCA, so bodies
of any shape stand on the floor too, up to the PCA's linearity).

Shape: ``num_shape`` coefficients in units of sigma (0 = mean body, +-2 = plausible extremes); 20 of 60 by default.

Skeleton: MakeHuman's ``game_engine`` rig (53 bones, Unreal-like naming) without its 30 finger bones and its
``Root`` bone (a ground-level bone between the feet). Chosen because it is MakeHuman's own standard rig with
one bone per major body segment (a 3-bone spine, neck, head, clavicles, toes), its joint heads are MakeHuman's
joint cubes (so the FORMATS.md canonical joints coincide with skeleton joints), and silhouettes cannot see
finger joints. Finger weights go to the wrist, ``Root`` weights to the pelvis. 22 joints (SMPL-style names;
a joint is named after the rest position it rotates about):

    j  name            game_engine bone  parent          MakeHuman cube (rest position)
    0  pelvis          pelvis            --              joint-pelvis
    1  spine1          spine_01          pelvis          joint-spine-4
    2  spine2          spine_02          spine1          joint-spine-3
    3  spine3          spine_03          spine2          joint-spine-2
    4  neck            neck_01           spine3          joint-neck
    5  head            head              neck            joint-head
    6  left_collar     clavicle_l        spine3          joint-l-clavicle
    7  left_shoulder   upperarm_l        left_collar     joint-l-shoulder
    8  left_elbow      lowerarm_l        left_shoulder   joint-l-elbow
    9  left_wrist      hand_l            left_elbow      joint-l-hand
   10  right_collar    clavicle_r        spine3          joint-r-clavicle
   11  right_shoulder  upperarm_r        right_collar    joint-r-shoulder
   12  right_elbow     lowerarm_r        right_shoulder  joint-r-elbow
   13  right_wrist     hand_r            right_elbow     joint-r-hand
   14  left_hip        thigh_l           pelvis          joint-l-upper-leg
   15  left_knee       calf_l            left_hip        joint-l-knee
   16  left_ankle      foot_l            left_knee       joint-l-ankle
   17  left_foot       ball_l            left_ankle      joint-l-foot-1 (ball of the foot)
   18  right_hip       thigh_r           pelvis          joint-r-upper-leg
   19  right_knee      calf_r            right_hip       joint-r-knee
   20  right_ankle     foot_r            right_knee      joint-r-ankle
   21  right_foot      ball_r            right_ankle     joint-r-foot-1

Rest joint positions are the means of their cube's 8 vertices on the shaped mesh (a fixed linear function of
the blended vertex vector, whose hidden tail holds those cube vertices).

Pose: (J, 3) axis-angle (radians) *local* rotations, SMPL convention: every joint's rest frame is aligned with
the world axes (x = the body's left, y = backwards, z = up), so a rotation vector is read in world axes at rest.
``pose[0]`` rotates the whole body about the pelvis joint; ``translation`` (3,) is added after. Useful signs
(right-hand rule; right side mirrored: negate the y and z components):

- knee flexion (shin goes back): ``left_knee = [+a, 0, 0]``; hip flexion (thigh forward): ``left_hip = [-a, 0, 0]``
- elbow flexion (forearm forward/up): ``left_elbow ~ [-a, 0, 0]`` (the rest arm hangs 42 deg out, so the hinge
  axis is tilted; the IK should solve for it rather than assume x)
- shoulder abduction (left arm up, sideways): ``left_shoulder = [0, -a, 0]``; right: ``[0, +a, 0]``
- turn the whole body to its left about z: ``pelvis = [0, 0, +a]``

Named poses (:data:`POSES`, :meth:`BodyModel.pose_preset`): ``rest`` (zeros: MakeHuman's rest pose, upper arms
about 42 deg from vertical, elbows bent about 40 deg with the forearms forward), ``apose`` (upper arms and forearms
straight, 35 deg below the horizontal), ``tpose`` (arms straight and horizontal). Presets are computed from the
mean body's rest joints.

Skinning: linear blend skinning, top 4 normalised weights per vertex, no pose correctives (smplx ``lbs.py``
step order: blend shapes, joints from vertices, rigid transforms, skinning).
"""

from __future__ import annotations

import importlib
import json
import os
import threading
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError, ShapeError
from ..ops.rest_offsets import check_rest_offsets, staged_body_with_offsets
from ..runtime import resolve_device, warp
from .rotations import rodrigues, rotation_between

# the family module itself (``warpfit.ops.skin`` may be bound to the launcher function)
_SKIN_OPS = importlib.import_module("warpfit.ops.skin")
DEFAULT_PATH = os.path.join(os.path.dirname(__file__), "data", "body_model.npz")
DEFAULT_SHAPE_COMPONENTS = 20  # what load() keeps of the file's components (fits use 20 unless asked)

POSES = {
    "rest": "MakeHuman rest pose (all zeros): arms about 42 deg from vertical, elbows bent about 40 deg",
    "apose": "arms straight, 35 deg below the horizontal",
    "tpose": "arms straight and horizontal",
}

_REQUIRED = ("mean", "components", "std", "explained_variance", "explained_variance_ratio", "faces",
             "num_body_vertices", "skin_indices", "skin_weights", "parents", "joint_names",
             "joint_regressor_indices", "joint_regressor_weights", "canonical_names", "canonical_indices",
             "canonical_weights", "provenance")


@dataclass
class BodyOutput:
    """One posed body. vertices: (V, 3) float64 metres; joints: (J, 3) posed skeleton joints; canonical:
    (16, 3) FORMATS.md joints ordered as ``BodyModel.canonical_names``; canonical_joints: name -> (3,)."""
    vertices: np.ndarray
    joints: np.ndarray
    canonical: np.ndarray
    canonical_joints: dict
    rest_joints: np.ndarray | None = None


class BodyModel:
    """The PCA body model. Load with :meth:`load`; evaluate with :meth:`forward` (NumPy float64, or the Warp
    kernels when ``device`` is given) or :meth:`forward_warp` (Warp arrays, differentiable under ``wp.Tape``).

    Attributes: num_shape (S = 20), num_vertices (V), num_joints (J = 22), faces (F, 3) int32, joint_names (J),
    parents (J,) int (parents[0] = -1), canonical_names (16), shape_std (S,) metres-scale sigma of each component,
    explained_variance (S,), explained_variance_ratio (S,), provenance (dict), mean_vertices (V, 3) rest mean,
    skin_indices (V, 4), skin_weights (V, 4).
    """
    def __init__(self, arrays: dict, path: str = "<memory>", num_shape: int | None = None):
        self.path = path
        try:
            self._mean = np.asarray(arrays["mean"], np.float64)  # (N, 3): V body + hidden joint-cube vertices
            comps = np.asarray(arrays["components"][:num_shape], np.float64)  # (S, N, 3) unit norm
            self.shape_std = np.asarray(arrays["std"][:num_shape], np.float64)
            self.explained_variance = np.asarray(arrays["explained_variance"][:num_shape], np.float64)
            self.explained_variance_ratio = np.asarray(arrays["explained_variance_ratio"][:num_shape], np.float64)
            self.faces = np.ascontiguousarray(arrays["faces"], np.int32)
            self.num_vertices = int(arrays["num_body_vertices"])
            self.skin_indices = np.asarray(arrays["skin_indices"], np.int32)
            self.skin_weights = np.asarray(arrays["skin_weights"], np.float64)
            self.parents = np.asarray(arrays["parents"], np.int64)
            self.joint_names = [str(n) for n in arrays["joint_names"]]
            self._reg_idx = np.asarray(arrays["joint_regressor_indices"], np.int32)
            self._reg_w = np.asarray(arrays["joint_regressor_weights"], np.float64)
            self._joint_basis_cache = None  # (joint mean, joint components): see _joint_basis
            self.canonical_names = [str(n) for n in arrays["canonical_names"]]
            self._can_idx = np.asarray(arrays["canonical_indices"], np.int32)
            self._can_w = np.asarray(arrays["canonical_weights"], np.float64)
            self.provenance = json.loads(str(arrays["provenance"]))
        except (KeyError, ValueError, TypeError) as exc:
            raise ModelError(f"body model '{path}' is incomplete or corrupt: {exc}") from None
        S, N = comps.shape[0], self._mean.shape[0]
        self.num_shape = S
        self.num_joints = len(self.joint_names)
        J, V = self.num_joints, self.num_vertices
        ok = (comps.shape == (S, N, 3) and self.shape_std.shape == (S,) and self._mean.shape == (N, 3)
              and V <= N and self.skin_indices.shape == (V, 4) and self.skin_weights.shape == (V, 4)
              and self.parents.shape == (J,) and self._reg_idx.shape[0] == J and self._reg_idx.max() < N
              and self.faces.ndim == 2 and self.faces.shape[1] == 3 and self.faces.max() < V
              and len(self.canonical_names) == 16 and self.skin_indices.max() < J
              and np.all(self.skin_weights >= 0) and np.all(self.skin_weights.sum(1) > 0)
              and self.parents[0] == -1 and np.all(self.parents[1:] < np.arange(1, J)))
        if not ok or not np.all(np.isfinite(comps)) or not np.all(np.isfinite(self._mean)):
            raise ModelError(f"body model '{path}' has inconsistent array shapes or non-finite values")
        # stored as float32: renormalise so that rows sum to one exactly (rigid motions stay rigid)
        self.skin_weights = self.skin_weights / self.skin_weights.sum(1, keepdims=True)
        self._comps_scaled = comps * self.shape_std[:, None, None]  # metres per sigma
        self._components = comps
        self._device_cache: dict = {}
        self._lock = threading.Lock()
        self._presets = None
        self._fingerprint = None
        self._arrays, self.stored_shape = arrays, len(arrays["components"])  # (the file's, for truncated())

    # --- loading -----------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path=None, shape_components: int | None = DEFAULT_SHAPE_COMPONENTS) -> "BodyModel":
        """Load the model file (default: the packaged one) with its first ``shape_components`` (None: all)."""
        path = os.fspath(path) if path is not None else DEFAULT_PATH
        if not os.path.isfile(path):
            raise ModelError(f"body model file '{path}' not found (build it with 'warpfit model build')")
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [k for k in _REQUIRED if k not in z.files]
                if missing:
                    raise ModelError(f"body model '{path}' lacks arrays {missing}")
                arrays = {k: z[k] for k in z.files}
        except ModelError:
            raise
        except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError, EOFError ...
            raise ModelError(f"body model file '{path}' is unreadable or corrupt: {exc}") from None
        return cls(arrays, path, shape_components)

    def truncated(self, num_shape: int) -> "BodyModel":
        """This model with only its first ``num_shape`` (1..num_shape) shape components."""
        if not 1 <= num_shape <= self.num_shape:
            raise ModelError(f"body model '{self.path}' has {self.num_shape} shape components, not {num_shape}")
        return BodyModel(self._arrays, self.path, int(num_shape))

    # --- small helpers ----------------------------------------------------------------------------------
    @property
    def fingerprint(self) -> str:
        """16 hex digits of SHA-256 over what a shape coefficient means (the mean, the scaled components, the
        faces): equal for the same model file, different after a rebuild that changes the basis. Recorded in
        params.json and summary.json, so that a shape is never reused on another model (``--shape-from``)."""
        if self._fingerprint is None:
            import hashlib

            h = hashlib.sha256()
            for a in (self._mean, self._comps_scaled, self.faces):
                h.update(np.ascontiguousarray(a).tobytes())
            self._fingerprint = h.hexdigest()[:16]
        return self._fingerprint

    @property
    def mean_vertices(self) -> np.ndarray:
        """(V, 3) rest vertices of the mean body, metres."""
        return self._mean[: self.num_vertices].copy()

    @property
    def canonical_regressor(self) -> tuple[np.ndarray, np.ndarray]:
        """How canonical joints derive from posed skeleton joints: (indices (16, k) int32, weights (16, k) float64),
        ``canonical[c] = sum_i weights[c, i] * joints[indices[c, i]]`` (thorax is the mean of the two collars)."""
        return self._can_idx, self._can_w

    @property
    def components(self) -> np.ndarray:
        """(S, V, 3) unit-norm PCA components over the body vertices (multiply by shape_std for metres)."""
        return self._components[:, : self.num_vertices]

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ShapeError(f"unknown joint name '{name}' (joints: {', '.join(self.joint_names)})") from None

    def zero_pose(self) -> np.ndarray:
        return np.zeros((self.num_joints, 3))

    def pose_from_dict(self, rotations: dict, base=None) -> np.ndarray:
        """(J, 3) pose from ``{joint name: axis-angle (3,)}``; unnamed joints keep ``base`` (default zeros)."""
        pose = self.zero_pose() if base is None else self._check_pose(base).copy()
        for name, value in rotations.items():
            r = np.asarray(value, dtype=np.float64)
            if r.shape != (3,) or not np.all(np.isfinite(r)):
                raise ShapeError(f"pose_from_dict: joint '{name}' expects a finite (3,) axis-angle but got {r.shape}")
            pose[self.joint_index(name)] = r
        return pose

    def pose_to_dict(self, pose) -> dict:
        pose = self._check_pose(pose)
        return {n: pose[j].tolist() for j, n in enumerate(self.joint_names)}

    def pose_preset(self, name: str) -> np.ndarray:
        """(J, 3) pose of a named preset: 'rest', 'apose' or 'tpose' (see :data:`POSES`)."""
        if name not in POSES:
            raise ShapeError(f"unknown pose preset '{name}' (presets: {', '.join(POSES)})")
        if self._presets is None:
            self._presets = self._make_presets()
        return self._presets[name].copy()

    def _make_presets(self) -> dict:
        J0 = self.rest_joints()
        presets = {"rest": self.zero_pose()}
        for name, below in (("apose", np.radians(35.0)), ("tpose", 0.0)):
            pose = self.zero_pose()
            for side, sx in (("left", 1.0), ("right", -1.0)):
                s, e, w = (self.joint_index(f"{side}_{p}") for p in ("shoulder", "elbow", "wrist"))
                target = np.array([sx * np.cos(below), 0.0, -np.sin(below)])
                rs = rotation_between(J0[e] - J0[s], target)
                Rs = rodrigues(rs[None])[0]
                # elbow: straighten the forearm along the same target direction (local = in the rest frame)
                re = rotation_between(J0[w] - J0[e], Rs.T @ target)
                pose[s], pose[e] = rs, re
            presets[name] = pose
        return presets

    # --- validation ----------------------------------------------------------------------------------------
    def _check_shape(self, shape) -> np.ndarray:
        if shape is None:
            return np.zeros(self.num_shape)
        try:
            a = np.asarray(shape, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"argument 'shape' expects {self.num_shape} numbers but got {exc}") from None
        if a.shape != (self.num_shape,):
            raise ShapeError(f"argument 'shape' expects shape ({self.num_shape},) but got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ShapeError("argument 'shape' must be finite but has NaN/inf values")
        return a

    def _check_pose(self, pose) -> np.ndarray:
        J = self.num_joints
        if pose is None:
            return self.zero_pose()
        try:
            a = np.asarray(pose, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"argument 'pose' expects ({J}, 3) numbers but got {exc}") from None
        if a.shape == (3 * J,):
            a = a.reshape(J, 3)
        if a.shape != (J, 3):
            raise ShapeError(f"argument 'pose' expects shape ({J}, 3) (axis-angle per joint) but got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ShapeError("argument 'pose' must be finite but has NaN/inf values")
        return a

    def _check_translation(self, translation) -> np.ndarray:
        if translation is None:
            return np.zeros(3)
        try:
            a = np.asarray(translation, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"argument 'translation' expects 3 numbers but got {exc}") from None
        if a.shape != (3,):
            raise ShapeError(f"argument 'translation' expects shape (3,) but got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ShapeError("argument 'translation' must be finite but has NaN/inf values")
        return a

    # --- NumPy evaluation ----------------------------------------------------------------------------------
    def rest_vertices(self, shape=None, hidden: bool = False, rest_offsets=None) -> np.ndarray:
        """(V, 3) rest vertices of ``shape`` (S,) sigma (+ ``rest_offsets``); ``hidden``: with the joint cubes."""
        a = self._check_shape(shape)
        v = self._mean + np.tensordot(a, self._comps_scaled, axes=1)
        if rest_offsets is not None:
            v[: self.num_vertices] += check_rest_offsets(rest_offsets, self.num_vertices)
        return v if hidden else v[: self.num_vertices]

    def _joint_basis(self):
        """The joint regression applied to the mean and to each scaled component: ((J, 3), (S, J, 3)) float64.
        Joints are linear in the shape, so rest joints need no (V, 3) blend (IK evaluates them hundreds of times)."""
        if self._joint_basis_cache is None:
            jm = np.einsum("jk,jkc->jc", self._reg_w, self._mean[self._reg_idx])
            jc = np.einsum("jk,sjkc->sjc", self._reg_w, self._comps_scaled[:, self._reg_idx])
            self._joint_basis_cache = (jm, jc)
        return self._joint_basis_cache

    def rest_joints(self, shape=None) -> np.ndarray:
        """(J, 3) rest joint positions of ``shape``, metres."""
        a = self._check_shape(shape)
        jm, jc = self._joint_basis()
        return jm + np.tensordot(a, jc, axes=1)

    def forward(self, shape=None, pose=None, translation=None, device=None, as_warp: bool = False,
                rest_offsets=None) -> BodyOutput:
        """Posed body. shape: (S,) sigma; pose: (J, 3) axis-angle radians (or flat (3J,)); translation: (3,)
        metres; rest_offsets: None or (V, 3) metres added to the rest body vertices (the detail layer; joints come
        from the hidden cubes: unmoved). ``device=None``: NumPy float64 (exact, no Warp); a device ('cpu',
        'cuda'): the Warp kernels (float32), copied back as float64 NumPy unless ``as_warp`` (Warp arrays)."""
        a = self._check_shape(shape)
        p = self._check_pose(pose)
        t = self._check_translation(translation)
        d = None if rest_offsets is None else check_rest_offsets(rest_offsets, self.num_vertices)
        if device is not None or as_warp:
            return self._forward_warp_numpy(a, p, t, device, as_warp, d)
        V = self.num_vertices
        v = self.rest_vertices(a, hidden=True, rest_offsets=d)  # 1. blend shapes (+ the detail layer)
        J0 = np.einsum("jk,jkc->jc", self._reg_w, v[self._reg_idx])  # 2. joints from vertices
        R = rodrigues(p)  # 3. rigid transforms
        Rg = np.empty_like(R)
        P = np.empty_like(J0)
        for j, par in enumerate(self.parents):
            if par < 0:
                Rg[j], P[j] = R[j], J0[j] + t
            else:
                Rg[j] = Rg[par] @ R[j]
                P[j] = P[par] + Rg[par] @ (J0[j] - J0[par])
        idx, w = self.skin_indices, self.skin_weights  # 4. skinning
        # every vertex under every joint's rigid motion (one BLAS matmul), then the 4 weighted picks
        offs = P - np.einsum("jab,jb->ja", Rg, J0)  # (J, 3)
        moved = np.matmul(v[None, :V], Rg.transpose(0, 2, 1)) + offs[:, None]  # (J, V, 3)
        rows = np.arange(V)
        verts = sum(w[:, k, None] * moved[idx[:, k], rows] for k in range(idx.shape[1]))
        return self._output(verts, P, J0)

    def _output(self, verts, P, J0) -> BodyOutput:
        can = np.einsum("ck,cka->ca", self._can_w, P[self._can_idx])
        return BodyOutput(vertices=verts, joints=P, canonical=can,
                          canonical_joints={n: can[i].copy() for i, n in enumerate(self.canonical_names)},
                          rest_joints=J0)

    # --- Warp evaluation -----------------------------------------------------------------------------------
    def device_arrays(self, device=None) -> dict:
        """The model's constant arrays on ``device`` as Warp arrays (cached per device)."""

        wp = warp()
        dev = resolve_device(device)
        key = str(dev)
        with self._lock:
            if key not in self._device_cache:
                f32 = np.float32
                self._device_cache[key] = {
                    "mean": wp.array(self._mean.astype(f32), dtype=wp.vec3, device=dev),
                    "components": wp.array(self._comps_scaled.astype(f32), dtype=wp.vec3, device=dev),
                    "joint_indices": wp.array(self._reg_idx, dtype=wp.int32, device=dev),
                    "joint_weights": wp.array(self._reg_w.astype(f32), dtype=wp.float32, device=dev),
                    "parents": wp.array(self.parents.astype(np.int32), dtype=wp.int32, device=dev),
                    "skin_indices": wp.array(self.skin_indices, dtype=wp.int32, device=dev),
                    "skin_weights": wp.array(self.skin_weights.astype(f32), dtype=wp.float32, device=dev),
                    "canonical_indices": wp.array(self._can_idx, dtype=wp.int32, device=dev),
                    "canonical_weights": wp.array(self._can_w.astype(f32), dtype=wp.float32, device=dev),
                    "faces": wp.array(self.faces.reshape(-1), dtype=wp.int32, device=dev),
                }
                # the fused path's joints: the regression applied to the mean and each component (float64)
                jm, jc = self._joint_basis()
                self._device_cache[key]["joint_mean"] = wp.array(jm.astype(f32), dtype=wp.vec3, device=dev)
                self._device_cache[key]["joint_components"] = wp.array(jc.astype(f32), dtype=wp.vec3, device=dev)
            return self._device_cache[key]

    def forward_warp(self, shape, pose, translation, device=None, rest_offsets=None):
        """Differentiable Warp forward (records on an active ``wp.Tape``).

        shape: wp.array float32 (S,) or (B, S); pose: wp.array vec3 (J,) / (B, J) or float32 (J, 3) / (B, J, 3);
        translation: wp.array vec3 (1,) / (B,) or float32 (3,) / (B, 3); rest_offsets: None or wp.array vec3 (V,),
        metres, one body for the batch. Give them ``requires_grad=True`` and ``tape.backward(...)`` fills their
        ``.grad``. Returns ``(vertices, joints, canonical)`` as Warp vec3 arrays of shape (V,), (J,), (16,) for
        unbatched input, (B, V), (B, J), (B, 16) for batched input.
        """
        ops = _SKIN_OPS
        wp = warp()
        dev = resolve_device(device) if device is not None else getattr(shape, "device", None)
        dev = resolve_device(dev)
        shape2, batched = self._wp_batch("shape", shape, wp.float32, self.num_shape, dev)
        pose2, _ = self._wp_batch("pose", pose, wp.vec3, self.num_joints, dev)
        trans2, _ = self._wp_batch("translation", translation, wp.vec3, None, dev)
        B = shape2.shape[0]
        if pose2.shape[0] != B or trans2.shape[0] != B:
            raise ShapeError(f"forward_warp: batch sizes differ: shape {B}, pose {pose2.shape[0]}, "
                             f"translation {trans2.shape[0]}")
        d = self.device_arrays(dev)
        if rest_offsets is not None:  # the detail layer: staged launches with the offsets added after the blend
            verts, pos, can = staged_body_with_offsets(shape2, pose2, trans2, rest_offsets, d, device=dev)
        # the fused kernels (2 + 4 launches) when the model's shape count fits them, else the 5 staged launches
        elif shape2.shape[1] <= ops.FUSED_MAX_SHAPE:
            verts, pos, can = ops.posed_body(shape2, pose2, trans2, d["mean"], d["components"], d["joint_mean"],
                                             d["joint_components"], d["parents"], d["skin_indices"],
                                             d["skin_weights"], d["canonical_indices"], d["canonical_weights"],
                                             device=dev)
        else:
            verts, pos, can = ops.staged_body(shape2, pose2, trans2, d["mean"], d["components"], d["joint_indices"],
                                              d["joint_weights"], d["parents"], d["skin_indices"],
                                              d["skin_weights"], d["canonical_indices"], d["canonical_weights"],
                                              device=dev)
        if not batched:
            verts, pos, can = verts.reshape((self.num_vertices,)), pos.reshape((self.num_joints,)), can.reshape((16,))
        return verts, pos, can

    @staticmethod
    def _wp_batch(name, arr, dtype, n, dev):
        """Reshape an unbatched/batched Warp array to the kernels' batched layout (views keep ``.grad``)."""

        wp = warp()
        if not isinstance(arr, wp.array):
            raise ShapeError(f"forward_warp: argument '{name}' expects a wp.array but got {type(arr).__name__}")
        if arr.device != dev:
            raise ShapeError(f"forward_warp: argument '{name}' is on {arr.device} but the model runs on {dev}")
        if dtype == wp.vec3 and arr.dtype == wp.float32 and arr.shape[-1] == 3:
            arr = arr.view(wp.vec3) if arr.ndim > 1 else arr.reshape((1, 3)).view(wp.vec3)
        if arr.dtype != dtype:
            raise ShapeError(f"forward_warp: argument '{name}' expects dtype {wp.types.type_repr(dtype)} "
                             f"but got {wp.types.type_repr(arr.dtype)}")
        if n is None:  # translation: (B,) vec3
            if arr.ndim != 1:
                raise ShapeError(f"forward_warp: argument '{name}' expects (B,) vec3 but got shape {arr.shape}")
            return arr, arr.shape[0] > 1
        if arr.ndim == 1:
            if arr.shape[0] != n:
                raise ShapeError(f"forward_warp: argument '{name}' expects shape ({n},) but got {arr.shape}")
            return arr.reshape((1, n)), False
        if arr.ndim == 2 and arr.shape[1] == n:
            return arr, True
        raise ShapeError(f"forward_warp: argument '{name}' expects shape ({n},) or (B, {n}) but got {arr.shape}")

    def _forward_warp_numpy(self, a, p, t, device, as_warp, rest_offsets=None) -> BodyOutput:
        wp = warp()
        dev = resolve_device(device)
        shape = wp.array(a.astype(np.float32), dtype=wp.float32, device=dev)
        pose = wp.array(p.astype(np.float32), dtype=wp.vec3, device=dev)
        trans = wp.array(t.astype(np.float32)[None], dtype=wp.vec3, device=dev)
        offs = None if rest_offsets is None else wp.array(rest_offsets.astype(np.float32), dtype=wp.vec3, device=dev)
        verts, pos, can = self.forward_warp(shape, pose, trans, dev, rest_offsets=offs)
        if as_warp:
            names = self.canonical_names
            return BodyOutput(vertices=verts, joints=pos, canonical=can,
                              canonical_joints={n: i for i, n in enumerate(names)})
        v = verts.numpy().astype(np.float64)
        P = pos.numpy().astype(np.float64)
        c = can.numpy().astype(np.float64)
        return BodyOutput(vertices=v, joints=P, canonical=c,
                          canonical_joints={n: c[i].copy() for i, n in enumerate(self.canonical_names)})

    # --- summaries -------------------------------------------------------------------------------------
    def info(self) -> dict:
        rest = self.mean_vertices
        return {
            "path": self.path,
            "fingerprint": self.fingerprint,
            "num_shape": self.num_shape,
            "num_vertices": self.num_vertices,
            "num_faces": int(self.faces.shape[0]),
            "num_joints": self.num_joints,
            "joint_names": self.joint_names,
            "parents": self.parents.tolist(),
            "canonical_joints": self.canonical_names,
            "poses": list(POSES),
            "shape_std": self.shape_std.tolist(),
            "explained_variance": self.explained_variance.tolist(),
            "explained_variance_ratio": self.explained_variance_ratio.tolist(),
            "explained_variance_ratio_total": float(self.explained_variance_ratio.sum()),
            "mean_height_m": float(rest[:, 2].max() - rest[:, 2].min()),
            "provenance": self.provenance,
        }
