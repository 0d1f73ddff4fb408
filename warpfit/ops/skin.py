"""Host launchers of the body model kernels (``warpfit.kernels.skin``), one per kernel.

Each takes Warp arrays (or NumPy arrays, copied to ``device``), checks shapes and dtypes, allocates its output
(with ``requires_grad`` when any differentiable input has it, so the call records on a ``wp.Tape``), launches
and returns the output. Batched over B bodies. Pipeline order:

    rest = blend_shapes(mean, components, shape)                      # (B, N) vec3
    joints = regress_points(rest, joint_indices, joint_weights)       # (B, J) vec3
    rot, pos = forward_kinematics(pose, joints, parents, translation) # (B, J) mat33, (B, J) vec3
    verts = skin(rest, joints, rot, pos, skin_indices, skin_weights)  # (B, V) vec3
    canonical = regress_points(pos, canonical_indices, canonical_weights)
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError
from ..runtime import resolve_device, warp


# Hand-written adjoints for blend_shapes and skin (see kernels/skin.py: one atomic add per lane, not per vertex).
# False falls back to Warp's automatic adjoints (same results, slower on GPUs); the tests check both.
CUSTOM_ADJOINTS = True
LANES = 128  # threads sharing one (body, coefficient|joint) reduction


def _active_tape():
    wp = warp()
    return wp._src.context.runtime.tape


def _fmt(shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def _array(name, value, dtype, ndim, device, shape=None):
    """``value`` as a Warp array of ``dtype`` and ``ndim`` on ``device`` (NumPy input is copied there)."""
    wp = warp()
    if isinstance(value, wp.array):
        if value.dtype != dtype:
            raise ShapeError(f"argument '{name}' expects dtype={wp.types.type_repr(dtype)} "
                             f"but got {wp.types.type_repr(value.dtype)}")
        if value.device != device:
            raise ShapeError(f"argument '{name}' is on {value.device} but the launch is on {device}")
        arr = value
    else:
        np_dtype = {wp.float32: np.float32, wp.int32: np.int32}.get(dtype, np.float32)
        a = np.asarray(value, dtype=np_dtype)
        inner = getattr(dtype, "_shape_", ())
        if inner and a.shape[-len(inner):] != tuple(inner):
            raise ShapeError(f"argument '{name}' expects trailing shape {_fmt(inner)} but got {_fmt(a.shape)}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ShapeError(f"argument '{name}' must be finite but has NaN/inf values")
        arr = wp.array(a, dtype=dtype, device=device)
    if arr.ndim != ndim:
        raise ShapeError(f"argument '{name}' expects a {ndim}-D array but got shape {_fmt(arr.shape)}")
    if shape is not None:
        for axis, want in enumerate(shape):
            if want is not None and arr.shape[axis] != want:
                want_s = _fmt("?" if s is None else s for s in shape)
                raise ShapeError(f"argument '{name}' expects shape {want_s} but got {_fmt(arr.shape)}")
    return arr


def _grad(*arrays) -> bool:
    return any(getattr(a, "requires_grad", False) for a in arrays)


def _device_of(device, *values):
    wp = warp()
    if device is not None:
        return resolve_device(device)
    for v in values:
        if isinstance(v, wp.array):
            return v.device
    return resolve_device(None)


def blend_shapes(mean, components, shape, device=None):
    """PCA blend: ``out[b, i] = mean[i] + sum_s shape[b, s] * components[s, i]``.

    mean: (N,) vec3, metres; components: (S, N) vec3, metres per unit coefficient (pre-scaled by sigma);
    shape: (B, S) float32 coefficients. Returns (B, N) vec3.
    """
    wp = warp()
    from ..kernels import skin as k

    dev = _device_of(device, shape, mean, components)
    mean = _array("mean", mean, wp.vec3, 1, dev)
    components = _array("components", components, wp.vec3, 2, dev, (None, mean.shape[0]))
    shape = _array("shape", shape, wp.float32, 2, dev, (None, components.shape[0]))
    out = wp.empty((shape.shape[0], mean.shape[0]), dtype=wp.vec3, device=dev,
                   requires_grad=_grad(mean, components, shape))
    tape = _active_tape()
    custom = CUSTOM_ADJOINTS and tape is not None and shape.requires_grad and not _grad(mean, components)
    wp.launch(k.blend_shapes_kernel, dim=out.shape, inputs=[mean, components, shape], outputs=[out], device=dev,
              record_tape=not custom)
    if custom:
        def backward():
            wp.launch(k.blend_shapes_adjoint_kernel, dim=(shape.shape[0], shape.shape[1], LANES),
                      inputs=[components, out.grad, LANES], outputs=[shape.grad], device=dev, record_tape=False)

        tape.record_func(backward, [out, shape])
    return out


def regress_points(src, indices, weights, device=None):
    """Fixed linear combinations of points: ``out[b, m] = sum_k weights[m, k] * src[b, indices[m, k]]``.

    src: (B, N) vec3; indices: (M, K) int32 in [0, N); weights: (M, K) float32. Returns (B, M) vec3.
    Used for the joints (joint-cube means of the blended vertices) and the canonical joints (of posed joints).
    """
    wp = warp()
    from ..kernels import skin as k

    dev = _device_of(device, src)
    src = _array("src", src, wp.vec3, 2, dev)
    if not isinstance(indices, wp.array):
        idx_np = np.asarray(indices)
        if idx_np.size and (idx_np.min() < 0 or idx_np.max() >= src.shape[1]):
            raise ShapeError(f"argument 'indices' expects values in [0, {src.shape[1]}) "
                             f"but got {idx_np.min()}..{idx_np.max()}")
    indices = _array("indices", indices, wp.int32, 2, dev)
    weights = _array("weights", weights, wp.float32, 2, dev, tuple(indices.shape))
    out = wp.empty((src.shape[0], indices.shape[0]), dtype=wp.vec3, device=dev, requires_grad=_grad(src, weights))
    wp.launch(k.regress_points_kernel, dim=out.shape, inputs=[src, indices, weights], outputs=[out], device=dev)
    return out


def forward_kinematics(pose, rest_joints, parents, translation, device=None):
    """Rigid transforms of the kinematic chain (one thread per body).

    pose: (B, J) vec3 local axis-angle rotations (radians) about world-aligned axes at each rest joint,
    pose[:, 0] the root's; rest_joints: (B, J) vec3, metres; parents: (J,) int32 with parents[j] < j and
    parents[0] = -1; translation: (B,) vec3, metres.
    Returns (rotations (B, J) mat33 global, positions (B, J) vec3 posed joints, translation included).
    """
    wp = warp()
    from ..kernels import skin as k

    dev = _device_of(device, pose, rest_joints, translation)
    pose = _array("pose", pose, wp.vec3, 2, dev)
    B, J = pose.shape
    rest_joints = _array("rest_joints", rest_joints, wp.vec3, 2, dev, (B, J))
    if not isinstance(parents, wp.array):
        par = np.asarray(parents, dtype=np.int64).reshape(-1)
        if par.size != J or par[0] != -1 or np.any(par[1:] < 0) or np.any(par[1:] >= np.arange(1, J)):
            raise ShapeError(f"argument 'parents' expects ({J},) with parents[0] = -1 and parents[j] < j "
                             f"but got {par.tolist()}")
    parents = _array("parents", parents, wp.int32, 1, dev, (J,))
    translation = _array("translation", translation, wp.vec3, 1, dev, (B,))
    rg = _grad(pose, rest_joints, translation)
    rotations = wp.empty((B, J), dtype=wp.mat33, device=dev, requires_grad=rg)
    positions = wp.empty((B, J), dtype=wp.vec3, device=dev, requires_grad=rg)
    wp.launch(k.forward_kinematics_kernel, dim=B, inputs=[pose, rest_joints, parents, translation],
              outputs=[rotations, positions], device=dev)
    return rotations, positions


def skin(rest, rest_joints, rotations, positions, skin_indices, skin_weights, device=None):
    """Linear blend skinning of the first V rest vertices.

    rest: (B, N >= V) vec3; rest_joints, positions: (B, J) vec3; rotations: (B, J) mat33 (from
    :func:`forward_kinematics`); skin_indices: (V, 4) int32; skin_weights: (V, 4) float32, rows summing to one.
    Returns (B, V) vec3: ``sum_k w_k (R_k (v - J_k) + P_k)``.
    """
    wp = warp()
    from ..kernels import skin as k

    dev = _device_of(device, rest, rotations)
    rest = _array("rest", rest, wp.vec3, 2, dev)
    B = rest.shape[0]
    rotations = _array("rotations", rotations, wp.mat33, 2, dev, (B, None))
    J = rotations.shape[1]
    rest_joints = _array("rest_joints", rest_joints, wp.vec3, 2, dev, (B, J))
    positions = _array("positions", positions, wp.vec3, 2, dev, (B, J))
    if not isinstance(skin_indices, wp.array):
        idx_np = np.asarray(skin_indices)
        if idx_np.size and (idx_np.min() < 0 or idx_np.max() >= J):
            raise ShapeError(f"argument 'skin_indices' expects joint indices in [0, {J}) "
                             f"but got {idx_np.min()}..{idx_np.max()}")
    skin_indices = _array("skin_indices", skin_indices, wp.int32, 2, dev, (None, 4))
    V = skin_indices.shape[0]
    if V > rest.shape[1]:
        raise ShapeError(f"argument 'skin_indices' has {V} rows but 'rest' only {rest.shape[1]} vertices")
    skin_weights = _array("skin_weights", skin_weights, wp.float32, 2, dev, (V, 4))
    out = wp.empty((B, V), dtype=wp.vec3, device=dev,
                   requires_grad=_grad(rest, rest_joints, rotations, positions, skin_weights))
    tape = _active_tape()
    custom = CUSTOM_ADJOINTS and tape is not None and out.requires_grad and not skin_weights.requires_grad
    wp.launch(k.skin_kernel, dim=(B, V), inputs=[rest, rest_joints, rotations, positions, skin_indices, skin_weights],
              outputs=[out], device=dev, record_tape=not custom)
    if custom:
        offsets, ent_v, ent_w = _joint_csr(skin_indices, skin_weights, J)

        def backward():
            if rest.requires_grad:
                wp.launch(k.skin_adjoint_vertices_kernel, dim=(B, V),
                          inputs=[rotations, skin_indices, skin_weights, out.grad], outputs=[rest.grad],
                          device=dev, record_tape=False)
            if rotations.requires_grad or positions.requires_grad or rest_joints.requires_grad:
                def grad_of(a):
                    return a.grad if a.requires_grad else wp.zeros(a.shape, dtype=a.dtype, device=dev)

                wp.launch(k.skin_adjoint_joints_kernel, dim=(B, J, LANES),
                          inputs=[rest, rest_joints, rotations, offsets, ent_v, ent_w, out.grad, LANES],
                          outputs=[grad_of(rotations), grad_of(positions), grad_of(rest_joints)],
                          device=dev, record_tape=False)

        tape.record_func(backward, [a for a in (out, rest, rest_joints, rotations, positions) if a.requires_grad])
    return out


def _joint_csr(skin_indices, skin_weights, num_joints):
    """Per-joint lists of (vertex, weight) for the joint-side adjoint, cached on the weights array itself
    (so the cache lives exactly as long as the arrays; the model's device arrays are cached per device)."""
    wp = warp()
    hit = getattr(skin_weights, "_warpfit_csr", None)
    if hit is not None and hit[0] is skin_indices and hit[1] == num_joints:
        return hit[2]
    idx = skin_indices.numpy().astype(np.int64)
    w = skin_weights.numpy()
    V = idx.shape[0]
    verts = np.repeat(np.arange(V), idx.shape[1])
    joints, ws = idx.reshape(-1), w.reshape(-1)
    keep = ws != 0
    verts, joints, ws = verts[keep], joints[keep], ws[keep]
    order = np.argsort(joints, kind="stable")
    offsets = np.zeros(num_joints + 1, np.int32)
    np.cumsum(np.bincount(joints, minlength=num_joints), out=offsets[1:])
    dev = skin_indices.device
    hit = (wp.array(offsets, dtype=wp.int32, device=dev),
           wp.array(verts[order].astype(np.int32), dtype=wp.int32, device=dev),
           wp.array(ws[order].astype(np.float32), dtype=wp.float32, device=dev))
    skin_weights._warpfit_csr = (skin_indices, num_joints, hit)
    return hit
