"""motion.glb: the body as one skinned glTF 2.0 binary (docs/FORMATS.md, "motion.glb").

The mesh is the body in its reference shape (:attr:`Motion.shape`) and rest pose; the 22 skeleton joints are
nodes named after them, whose rest frames are aligned with the axes (the body model's convention), so every inverse
bind matrix is a translation. One animation holds a rotation channel per joint and the root's translation, keyed
at the frame times. A sequence whose frames have different shapes (an independent fit, a re-initialised frame)
also carries the shape components that vary as morph targets with animated weights, and a translation channel
per joint placed so that skinning with the reference shape's bind matrices gives each frame's body exactly. A
single frame is written without an animation: the nodes hold its pose.

Coordinates: metres, y up (glTF's): capture -> glTF by :func:`~warpfit.output.motion.sequence.up_rotation`.
"""

from __future__ import annotations

import json
import struct

import numpy as np
from scipy.spatial.transform import Rotation

from ... import __version__
from ...fileio import atomic_write
from .sequence import Motion, up_rotation

FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5121, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENT = {np.dtype(np.float32): FLOAT, np.dtype(np.uint8): UNSIGNED_BYTE, np.dtype(np.uint16): UNSIGNED_SHORT,
              np.dtype(np.uint32): UNSIGNED_INT}


class _Binary:
    """The GLB's binary chunk: one buffer view per accessor, each 4-byte aligned."""

    def __init__(self):
        self.parts, self.size, self.views, self.accessors = [], 0, [], []

    def add(self, array, kind: str, *, target=None, bounds: bool = False) -> int:
        a = np.ascontiguousarray(array)
        pad = -self.size % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": int(a.nbytes)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        self.parts.append(a.tobytes())
        self.size += a.nbytes
        acc = {"bufferView": len(self.views) - 1, "componentType": _COMPONENT[a.dtype], "count": int(a.shape[0]),
               "type": kind}
        if bounds:
            flat = a.reshape(a.shape[0], -1)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        data = b"".join(self.parts)
        return data + b"\0" * (-len(data) % 4)


def vertex_normals(vertices, faces) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals (+y where a vertex has none)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 1e-20, n / np.maximum(length, 1e-30), [0.0, 1.0, 0.0])


def skin_attributes(indices, weights) -> tuple[np.ndarray, np.ndarray]:
    """JOINTS_0 (V, 4) uint8/uint16 and WEIGHTS_0 (V, 4) float32: heaviest first, unused slots joint 0 weight 0,
    weights summing to one in float32 (the first slot takes the rounding)."""
    idx = np.asarray(indices, np.int64)
    w = np.asarray(weights, np.float64)
    order = np.argsort(-w, axis=1, kind="stable")
    idx, w = np.take_along_axis(idx, order, 1), np.take_along_axis(w, order, 1)
    w = w / w.sum(1, keepdims=True)
    idx[w <= 0] = 0
    w32 = w.astype(np.float32)
    w32[w <= 0] = 0.0
    w32[:, 0] = (1.0 - w32[:, 1:].astype(np.float64).sum(1)).astype(np.float32)
    dtype = np.uint8 if idx.max() < 256 else np.uint16
    return idx.astype(dtype), w32


def _quaternions(rotvecs) -> np.ndarray:
    """(N, J, 3) axis-angle -> (N, J, 4) unit quaternions (x, y, z, w), each joint's track kept in one hemisphere
    (no long way round between keys)."""
    N, J = rotvecs.shape[:2]
    q = Rotation.from_rotvec(rotvecs.reshape(-1, 3)).as_quat().reshape(N, J, 4)
    for n in range(1, N):
        flip = np.einsum("jc,jc->j", q[n], q[n - 1]) < 0
        q[n, flip] *= -1.0
    return q


def _local_translations(motion: Motion, ref_joints) -> np.ndarray:
    """(N, J, 3) node translations (capture frame) that make skinning with ``ref_joints``' bind matrices exact:
    node j sits at P_j + Rg_j (J0ref_j - J0_j); equal to the rest offsets when every frame has the reference shape."""
    m = motion.model
    J0, _, _ = motion.kinematics()
    R = Rotation.from_rotvec(motion.poses.reshape(-1, 3)).as_matrix().reshape(motion.poses.shape + (3,))
    shift = np.einsum("njab,njb->nja", R, ref_joints[None] - J0)
    out = np.empty_like(J0)
    for j, par in enumerate(m.parents):
        base = motion.translations if par < 0 else -ref_joints[par][None]
        out[:, j] = J0[:, j] + base + shift[:, j]
    return out


def build_glb(motion: Motion) -> bytes:
    """The GLB file's bytes."""
    m = motion.model
    Q = up_rotation(motion.up)
    J, N = int(m.num_joints), motion.count
    parents = [int(p) for p in m.parents]
    ref = motion.shape
    ref_joints = m.rest_joints(ref)
    rest = m.rest_vertices(ref, rest_offsets=motion.rest_offsets) @ Q.T  # with the detail layer, if fitted
    joints_y = ref_joints @ Q.T
    varying = motion.varying_shape and N > 1
    b = _Binary()

    # mesh: rest body, normals, skin, triangles
    attributes = {"POSITION": b.add(rest.astype(np.float32), "VEC3", target=ARRAY_BUFFER, bounds=True),
                  "NORMAL": b.add(vertex_normals(rest, m.faces).astype(np.float32), "VEC3", target=ARRAY_BUFFER)}
    ji, jw = skin_attributes(m.skin_indices, m.skin_weights)
    attributes["JOINTS_0"] = b.add(ji, "VEC4", target=ARRAY_BUFFER)
    attributes["WEIGHTS_0"] = b.add(jw, "VEC4", target=ARRAY_BUFFER)
    faces = np.asarray(m.faces).reshape(-1)
    indices = b.add(faces.astype(np.uint16 if len(rest) < 65535 else np.uint32), "SCALAR",
                    target=ELEMENT_ARRAY_BUFFER)
    primitive = {"attributes": attributes, "indices": indices, "material": 0, "mode": 4}
    mesh = {"name": "body", "primitives": [primitive]}
    morphed = np.flatnonzero(np.any(motion.shapes != ref, axis=0)) if varying else np.zeros(0, np.int64)
    if len(morphed):
        comps = m.components * m.shape_std[:, None, None]  # (S, V, 3) metres per sigma
        primitive["targets"] = [{"POSITION": b.add((comps[k] @ Q.T).astype(np.float32), "VEC3",
                                                   target=ARRAY_BUFFER, bounds=True)} for k in morphed]
        mesh["weights"] = [0.0] * len(morphed)
        mesh["extras"] = {"targetNames": [f"shape_{k:02d}" for k in morphed]}

    # skeleton: nodes 0..J-1 are the joints, node J the skinned mesh
    ibm = np.tile(np.eye(4), (J, 1, 1))
    ibm[:, :3, 3] = -joints_y
    skin = {"name": "skeleton", "joints": list(range(J)), "skeleton": 0,
            "inverseBindMatrices": b.add(np.ascontiguousarray(ibm.transpose(0, 2, 1)).astype(np.float32), "MAT4")}
    quats = _quaternions(motion.poses @ Q.T)  # rotation vectors turn with the frame
    if varying:
        local = _local_translations(motion, ref_joints) @ Q.T
    else:
        local = np.broadcast_to(np.array([ref_joints[j] - ref_joints[p] if p >= 0 else ref_joints[j]
                                          for j, p in enumerate(parents)]), (N, J, 3)).copy()
        J0, _, _ = motion.kinematics()
        local[:, 0] = J0[:, 0] + motion.translations
        local = local @ Q.T
    nodes = []
    for j, name in enumerate(m.joint_names):
        node = {"name": name}
        children = [c for c, p in enumerate(parents) if p == j]
        if children:
            node["children"] = children
        if N == 1:  # a posed skinned mesh
            node["translation"] = [float(x) for x in local[0, j]]
            node["rotation"] = [float(x) for x in quats[0, j]]
        else:  # the bind pose; the animation moves it
            node["translation"] = [float(x) for x in (joints_y[j] - (joints_y[parents[j]] if j else 0.0))]
        nodes.append(node)
    nodes.append({"name": "body", "mesh": 0, "skin": 0})

    doc = {
        "asset": {"version": "2.0", "generator": f"warpfit {__version__}"},
        "scene": 0,
        "scenes": [{"name": "warpfit", "nodes": [0, J], "extras": _extras(motion, Q)}],
        "nodes": nodes,
        "meshes": [mesh],
        "skins": [skin],
        "materials": [{"name": "body", "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1.0],
                                                                 "metallicFactor": 0.0, "roughnessFactor": 0.8}}],
    }
    if N > 1:
        doc["animations"] = [_animation(b, motion, quats, local, varying, morphed, ref)]
    doc["accessors"], doc["bufferViews"] = b.accessors, b.views
    blob = b.blob()
    doc["buffers"] = [{"byteLength": len(blob)}]
    return _glb(doc, blob)


def _animation(b: _Binary, motion: Motion, quats, local, varying: bool, morphed, ref) -> dict:
    J = quats.shape[1]
    times = b.add(motion.times.astype(np.float32), "SCALAR", bounds=True)
    samplers, channels = [], []

    def channel(values, kind, node, path):
        samplers.append({"input": times, "output": b.add(values, kind), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

    for j in range(J):
        q = quats[:, j].astype(np.float32)
        channel(q / np.linalg.norm(q, axis=1, keepdims=True), "VEC4", j, "rotation")
    for j in range(J if varying else 1):
        channel(local[:, j].astype(np.float32), "VEC3", j, "translation")
    if len(morphed):
        weights = (motion.shapes[:, morphed] - ref[morphed]).astype(np.float32).reshape(-1)
        channel(weights, "SCALAR", J, "weights")
    return {"name": "motion", "samplers": samplers, "channels": channels}


def _extras(motion: Motion, Q) -> dict:
    return {"warpfit": {
        "model": motion.model.fingerprint,
        "frames": [int(f) for f in motion.frames],
        "fps": motion.fps,
        "fps_known": motion.fps_known,
        "times": "frame number / fps, seconds" + ("" if motion.fps_known else
                                                  " (the capture's frame rate is unknown: a nominal rate)"),
        "capture_up": [float(x) for x in motion.up],
        "capture_to_gltf": Q.tolist(),
    }}


def _glb(doc: dict, blob: bytes) -> bytes:
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    return b"".join([struct.pack("<III", 0x46546C67, 2, total), struct.pack("<II", len(text), 0x4E4F534A), text,
                     struct.pack("<II", len(blob), 0x004E4942), blob])


def write_glb(path, motion: Motion) -> None:
    data = build_glb(motion)
    with atomic_write(path, "wb") as f:
        f.write(data)
