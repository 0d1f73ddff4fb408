"""Host launcher of the detail layer's kernel (``warpfit.kernels.skin.add_rest_offsets_kernel``): per-vertex rest
offsets added to the blended rest vertices before the joints and the skinning (one body shared by a batch)."""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError
from ..runtime import active_tape, kernels, warp
from .skin import (
    _array,
    _device_of,
    _grad,
    blend_shapes,
    forward_kinematics,
    regress_points,
    skin,
)

k = kernels("skin")


def check_rest_offsets(offsets, num_vertices: int) -> np.ndarray:
    """Host (NumPy) detail layer: finite (V, 3) metres as float64, else a ShapeError naming the argument."""
    d = np.asarray(offsets, dtype=np.float64)
    if d.shape == (num_vertices, 3) and np.all(np.isfinite(d)):
        return d
    raise ShapeError(f"argument 'rest_offsets' expects finite ({num_vertices}, 3) metres but got shape {d.shape}")


def add_rest_offsets(rest, offsets, device=None):
    """``out[b, i] = rest[b, i] + offsets[i]`` for i < V, ``rest[b, i]`` beyond (the joint-cube tail).

    rest: (B, N) vec3 (e.g. from :func:`warpfit.ops.skin.blend_shapes`); offsets: (V <= N,) vec3 metres, the same
    for every body of the batch. Returns (B, N) vec3. Under ``wp.Tape`` a hand-written adjoint fills
    ``offsets.grad`` (the batch summed in a fixed order: no atomics) and ``rest.grad``.
    """
    wp = warp()
    dev = _device_of(device, rest, offsets)
    rest = _array("rest", rest, wp.vec3, 2, dev)
    offsets = _array("offsets", offsets, wp.vec3, 1, dev)
    if offsets.shape[0] > rest.shape[1]:
        raise ShapeError(f"argument 'offsets' has {offsets.shape[0]} rows but 'rest' only {rest.shape[1]} vertices")
    out = wp.empty(rest.shape, dtype=wp.vec3, device=dev, requires_grad=_grad(rest, offsets))
    wp.launch(k.add_rest_offsets_kernel, dim=rest.shape, inputs=[rest, offsets], outputs=[out], device=dev,
              record_tape=False)
    tape = active_tape()
    if tape is not None and out.requires_grad:
        dummy = wp.empty((1, 1), dtype=wp.vec3, device=dev)
        dummy_o = wp.empty(1, dtype=wp.vec3, device=dev)

        def backward():
            wp.launch(k.add_rest_offsets_adjoint_kernel, dim=rest.shape[1],
                      inputs=[out.grad, int(rest.requires_grad)],
                      outputs=[rest.grad if rest.requires_grad else dummy,
                               offsets.grad if offsets.requires_grad else dummy_o], device=dev, record_tape=False)

        tape.record_func(backward, [a for a in (out, rest, offsets) if a.requires_grad])
    return out


def staged_body_with_offsets(shape, pose, translation, rest_offsets, arrays: dict, device=None):
    """:func:`warpfit.ops.skin.staged_body` with :func:`add_rest_offsets` between the blend and the joints.

    shape (B, S) float32, pose (B, J) vec3, translation (B,) vec3, rest_offsets (V,) vec3 metres on ``device``
    (checked: a ShapeError names it); arrays: the
    model's device arrays (``BodyModel.device_arrays``). Returns (vertices (B, V), positions (B, J), canonical
    (B, C)) vec3. When the joint regressor reads only the hidden joint cubes past V (the packaged model), the
    joints are regressed from the blend itself: the same values, and no adjoint through the joints for the offsets.
    """
    d = arrays
    wp = warp()
    rest_offsets = _array("rest_offsets", rest_offsets, wp.vec3, 1, device, (d["skin_indices"].shape[0],))
    if "joint_rows_min" not in d:  # cached in the model's per-device arrays
        d["joint_rows_min"] = int(d["joint_indices"].numpy().min()) if d["joint_indices"].size else 0
    blend = blend_shapes(d["mean"], d["components"], shape, device=device)
    rest = add_rest_offsets(blend, rest_offsets, device=device)
    src = blend if d["joint_rows_min"] >= rest_offsets.shape[0] else rest
    joints = regress_points(src, d["joint_indices"], d["joint_weights"], device=device)
    rot, pos = forward_kinematics(pose, joints, d["parents"], translation, device=device)
    verts = skin(rest, joints, rot, pos, d["skin_indices"], d["skin_weights"], device=device)
    can = regress_points(pos, d["canonical_indices"], d["canonical_weights"], device=device)
    return verts, pos, can
