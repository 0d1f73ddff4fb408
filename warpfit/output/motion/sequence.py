"""The fitted motion of an output folder as animation files (docs/FORMATS.md, "Motion files").

A :class:`Motion` is read back from the frames' params.json (shape, local axis-angle pose, translation): the
source of truth, so ``warpfit export`` gives the same files as ``warpfit fit``. It is written as

- ``motion.glb`` (:mod:`.gltf`): the skinned body and its skeleton, one animation; y up;
- ``motion.bvh`` (:mod:`.bvh`): the skeleton's motion, centimetres, y up, ZXY Euler angles;
- ``joints.trc`` (:mod:`.trc`): the 16 canonical joints, OpenSim / Pose2Sim TRC, metres, y up;
- ``sequence.npz`` + ``sequence.json`` (here): every frame's parameters and joints, the capture's own frame.
"""

from __future__ import annotations

import io
import json
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import fileio
from ...body.rotations import rodrigues, rotation_between, rotvec_to_matrix
from ...errors import InputError
from ..detail_file import read_rest_offsets

FORMATS = ("glb", "bvh", "trc", "npz")
FILE_NAMES = {"glb": "motion.glb", "bvh": "motion.bvh", "trc": "joints.trc", "npz": "sequence.npz"}
SEQUENCE_FORMAT = "warpfit-sequence/1"
# the rate motion files are timed at when the capture's is unknown (no videos, no --fps); the files say so
NOMINAL_FPS = 25.0
# z up -> y up as Blender's glTF and BVH importers undo it: (x, y, z) -> (x, z, -y); the body's front (-y) -> +z
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
# z up -> y up as Pose2Sim writes TRC files: (x, y, z) -> (y, z, x)
Z_UP_TO_Y_UP_TRC = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
_FRAME_DIR = re.compile(r"^\d{6}$")


@dataclass
class Motion:
    """A fitted sequence. frames (N,) int, increasing; shapes (N, S) sigma; poses (N, J, 3) local axis-angle,
    radians; translations (N, 3) metres; fps: the rate of the frame numbers (NOMINAL_FPS when not
    ``fps_known``); up (3,) unit: the capture's up; model: the :class:`~warpfit.body.model.BodyModel`;
    rest_offsets: None or (V, 3) metres, the detail layer the skinned mesh (glTF) carries."""

    frames: np.ndarray
    shapes: np.ndarray
    poses: np.ndarray
    translations: np.ndarray
    model: object
    fps: float = NOMINAL_FPS
    fps_known: bool = False
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    rest_offsets: np.ndarray | None = None  # (V, 3) metres: the first frame's detail layer (fit option detail)
    _kin: tuple | None = field(default=None, repr=False)

    @property
    def count(self) -> int:
        return len(self.frames)

    @property
    def times(self) -> np.ndarray:
        """(N,) seconds: frame number / fps."""
        return self.frames.astype(np.float64) / self.fps

    @property
    def shape(self) -> np.ndarray:
        """(S,) the reference shape: the one most frames have (a tracked sequence has one), the first on a tie."""
        _, first, counts = np.unique(self.shapes, axis=0, return_index=True, return_counts=True)
        best = np.flatnonzero(counts == counts.max())
        return self.shapes[min(first[best])].copy()

    @property
    def varying_shape(self) -> bool:
        return bool(np.any(self.shapes != self.shapes[:1]))

    def kinematics(self):
        """(rest joints (N, J, 3) of each frame's shape, global rotations (N, J, 3, 3), posed joints (N, J, 3)),
        the capture's frame, metres: the body model's forward kinematics (no vertices)."""
        if self._kin is None:
            self._kin = forward_kinematics(self.model, self.shapes, self.poses, self.translations)
        return self._kin

    def canonical_joints(self) -> np.ndarray:
        """(N, 16, 3) the FORMATS.md canonical joints of every frame, metres."""
        idx, w = self.model.canonical_regressor
        return np.einsum("ck,nckd->ncd", w, self.kinematics()[2][:, idx])


def forward_kinematics(model, shapes, poses, translations):
    """The body model's joints for N frames at once: (rest joints (N, J, 3), global rotations (N, J, 3, 3),
    posed joints (N, J, 3)), as :meth:`BodyModel.forward` computes them (float64)."""
    N, J = poses.shape[:2]
    uniq, inverse = np.unique(shapes, axis=0, return_inverse=True)
    J0 = np.stack([model.rest_joints(s) for s in uniq])[np.ravel(inverse)]
    R = rodrigues(poses.reshape(-1, 3)).reshape(N, J, 3, 3)
    Rg = np.empty_like(R)
    P = np.empty_like(J0)
    for j, par in enumerate(model.parents):
        if par < 0:
            Rg[:, j], P[:, j] = R[:, j], J0[:, j] + translations
        else:
            Rg[:, j] = Rg[:, par] @ R[:, j]
            P[:, j] = P[:, par] + np.einsum("nab,nb->na", Rg[:, par], J0[:, j] - J0[:, par])
    return J0, Rg, P


def up_rotation(up, z_to_y=Z_UP_TO_Y_UP) -> np.ndarray:
    """(3, 3) rotation taking the capture's frame to a y-up one: ``up`` onto +z by the smallest rotation, then
    ``z_to_y`` (for up = +z: ``z_to_y`` itself)."""
    u = np.asarray(up, np.float64)
    r = rotation_between(u, [0.0, 0.0, 1.0])
    A = np.eye(3) if not np.any(r) else rotvec_to_matrix(r)
    return z_to_y @ A


# --- reading an output folder --------------------------------------------------------------------------------
def folder_frames(out_dir) -> list[int]:
    """The frames an output folder's motion covers: those of its summary.json (the last run's), else every
    frame folder with a params.json."""
    out = Path(out_dir)
    summary = out / "summary.json"
    if summary.is_file():
        try:
            doc = json.loads(summary.read_text(encoding="utf-8"))
            return sorted(int(f["frame"]) for f in doc["frames"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{summary}: not a summary.json of warpfit fit ({exc}); delete it to export every "
                             "frame folder, or pass --frames") from None
    if not out.is_dir():
        raise InputError(f"{out}: no such output folder (expected the --out folder of warpfit fit)")
    return sorted(int(d.name) for d in out.iterdir()
                  if d.is_dir() and _FRAME_DIR.match(d.name) and (d / "params.json").is_file())


def read_motion(out_dir, model, frames=None, *, fps=None, up=None) -> Motion:
    """The motion of ``frames`` (default: :func:`folder_frames`) of an output folder from their params.json.
    fps: the capture's frame rate (None: unknown, NOMINAL_FPS is used and the files say so); up: the capture's
    up (None: the ``"up"`` the fit recorded in the first frame's params.json, else +z)."""
    out = Path(out_dir)
    frames = folder_frames(out) if frames is None else sorted(dict.fromkeys(int(f) for f in frames))
    if not frames:
        raise InputError(f"{out}: no complete frame folder (OUT/<frame>/params.json) to export")
    S, J = int(model.num_shape), int(model.num_joints)
    shapes, poses, trans = np.empty((len(frames), S)), np.empty((len(frames), J, 3)), np.empty((len(frames), 3))
    for i, f in enumerate(frames):
        path = out / f"{f:06d}" / "params.json"
        try:
            p = json.loads(path.read_text(encoding="utf-8"))
            a, r, t = (np.asarray(p[k], np.float64) for k in ("shape", "pose", "translation"))
        except OSError as exc:
            raise InputError(f"{path}: cannot read ({exc.strerror or exc}): frame {f:06d} is not complete") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{path}: not a params.json of warpfit fit ({exc})") from None
        if p.get("model") not in (None, model.fingerprint):
            raise InputError(f"{path}: fitted with body model {p['model']} but the loaded model is "
                             f"{model.fingerprint}: export with the model the folder was fitted with")
        if a.shape != (S,) or r.shape != (J, 3) or t.shape != (3,):
            raise InputError(f"{path}: expected shape ({S},), pose ({J}, 3), translation (3,) but got "
                             f"{a.shape}, {r.shape}, {t.shape}")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            raise InputError(f"{path}: shape, pose or translation has NaN/inf values")
        shapes[i], poses[i], trans[i] = a, r, t
        if i == 0:
            up = p.get("up") if up is None else up
            offsets = read_rest_offsets(path.parent, p, model)  # the sequence's one detailed body
    return Motion(np.asarray(frames, np.int64), shapes, poses, trans, model,
                  **frame_rate(fps), up=check_up(up), rest_offsets=offsets)


def frame_rate(fps) -> dict:
    """{"fps": rate, "fps_known": bool} of a capture's rate (None: unknown, NOMINAL_FPS)."""
    if fps is None:
        return {"fps": NOMINAL_FPS, "fps_known": False}
    try:
        rate = float(fps)
    except (TypeError, ValueError):
        rate = float("nan")
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(f"--fps expects a positive frame rate (frames per second) but got {fps!r}")
    return {"fps": rate, "fps_known": True}


def check_up(up) -> np.ndarray:
    """(3,) unit up direction (None: +z)."""
    if up is None:
        return np.array([0.0, 0.0, 1.0])
    try:
        u = np.asarray(up, np.float64).reshape(3)
    except (TypeError, ValueError):
        raise InputError(f"--up expects 3 numbers (the capture's up direction) but got {up!r}") from None
    n = float(np.linalg.norm(u))
    if not np.isfinite(n) or n < 1e-9:
        raise InputError(f"--up expects a non-zero finite direction but got {up!r}")
    return u / n


def capture_fps(capture):
    """A capture's frame rate, or None: ``Capture.fps`` (videos), a synthetic capture's ``fps`` / ``info``."""
    for source in (capture, getattr(capture, "source", None)):
        fps = getattr(source, "fps", None)
        if fps is None:
            info = getattr(source, "info", None)
            fps = info.get("fps") if isinstance(info, dict) else None
        if fps is not None:
            return float(fps)
    return None


def stored_settings(out_dir) -> dict:
    """The frame rate recorded by an earlier export of ``out_dir`` (its sequence.json), for ``warpfit export``."""
    path = Path(out_dir) / "sequence.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(doc, dict) or doc.get("format") != SEQUENCE_FORMAT:
        return {}
    return {"fps": doc.get("fps")} if doc.get("fps_known") else {}


def sequence_arrays(motion: Motion) -> dict:
    """sequence.npz's arrays (sequence.json holds the same, as lists)."""
    m = motion.model
    J0, _, P = motion.kinematics()
    ref = motion.shape
    return {
        "format": np.array(SEQUENCE_FORMAT),
        "model": np.array(m.fingerprint),
        "frames": motion.frames.astype(np.int64),
        "times_s": motion.times,
        "fps": np.array(motion.fps),
        "fps_known": np.array(motion.fps_known),
        "up": motion.up.copy(),
        "joint_names": np.array(m.joint_names),
        "parents": np.asarray(m.parents, np.int64),
        "shape": ref,
        "rest_joints": m.rest_joints(ref),
        "shapes": motion.shapes,
        "poses": motion.poses,
        "translations": motion.translations,
        "joints": P,
        "canonical_names": np.array(m.canonical_names),
        "canonical_joints": motion.canonical_joints(),
    }


def write_sequence(path, motion: Motion) -> None:
    """sequence.npz (as ``np.savez`` lays it out: uncompressed, no pickles; fixed zip timestamps, so the same motion
    gives the same bytes) and its twin sequence.json beside it."""
    arrays = sequence_arrays(motion)
    path = Path(path)
    with fileio.atomic_write(path, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as z:
        for name, a in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(a), allow_pickle=False)
            z.writestr(zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0)), buf.getvalue())
    doc = {k: (v.item() if v.ndim == 0 else v.tolist()) for k, v in arrays.items()}
    with fileio.atomic_write(path.with_suffix(".json"), "w") as f:
        json.dump(doc, f, separators=(",", ":"))
        f.write("\n")

