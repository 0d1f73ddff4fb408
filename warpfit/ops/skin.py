"""Host launchers of the body model kernels (``warpfit.kernels.skin``), one per kernel.

Each takes Warp arrays (or NumPy arrays, copied to ``device``), checks shapes and dtypes, allocates its output
(with ``requires_grad`` when any differentiable input has it, so the call records on a ``wp.Tape``), launches
and returns the output. Batched over B bodies. Pipeline order (:func:`staged_body`, 5 forward launches):

    rest = blend_shapes(mean, components, shape)                      # (B, N) vec3
    joints = regress_points(rest, joint_indices, joint_weights)       # (B, J) vec3
    rot, pos = forward_kinematics(pose, joints, parents, translation) # (B, J) mat33, (B, J) vec3
    verts = skin(rest, joints, rot, pos, skin_indices, skin_weights)  # (B, V) vec3
    canonical = regress_points(pos, canonical_indices, canonical_weights)

or all of it at once, 2 launches forward and 4 backward, for models of at most ``FUSED_MAX_SHAPE`` shape
coefficients:

    verts, pos, canonical = posed_body(shape, pose, translation, mean, components, *joint_regression(...), ...)

``BodyModel.forward_warp`` takes :func:`posed_body` when the model's shape count fits and :func:`staged_body`
otherwise; both give the same values and gradients.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, ShapeError
from ..runtime import active_tape, kernels, resolve_device, warp

k = kernels("skin")

LANES = 128  # threads sharing one (body, coefficient|joint) reduction of the hand-written adjoints
# posed_body holds at most this many shape coefficients (slots of its per-joint backward row); wider models take
# staged_body. = kernels.skin.SHAPE_SLOTS (not imported here: this module must not import Warp)
FUSED_MAX_SHAPE = 20
ENTRY_PAD = 256  # skinning entries of each joint padded to a multiple of this (a block never spans 2 joints)
ENTRY_BLOCK = 256  # threads per block of the fused backward's entry pass; must divide ENTRY_PAD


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

    dev = _device_of(device, shape, mean, components)
    mean = _array("mean", mean, wp.vec3, 1, dev)
    components = _array("components", components, wp.vec3, 2, dev, (None, mean.shape[0]))
    shape = _array("shape", shape, wp.float32, 2, dev, (None, components.shape[0]))
    out = wp.empty((shape.shape[0], mean.shape[0]), dtype=wp.vec3, device=dev,
                   requires_grad=_grad(mean, components, shape))
    tape = active_tape()
    # the hand-written adjoint (shape only); gradients w.r.t. the model's own arrays take Warp's generated one
    custom = tape is not None and shape.requires_grad and not _grad(mean, components)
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

    dev = _device_of(device, pose, rest_joints, translation)
    pose = _array("pose", pose, wp.vec3, 2, dev)
    B, J = pose.shape
    rest_joints = _array("rest_joints", rest_joints, wp.vec3, 2, dev, (B, J))
    parents = _parents(parents, J, dev)
    translation = _array("translation", translation, wp.vec3, 1, dev, (B,))
    rg = _grad(pose, rest_joints, translation)
    rotations = wp.empty((B, J), dtype=wp.mat33, device=dev, requires_grad=rg)
    positions = wp.empty((B, J), dtype=wp.vec3, device=dev, requires_grad=rg)
    wp.launch(k.forward_kinematics_kernel, dim=B, inputs=[pose, rest_joints, parents, translation],
              outputs=[rotations, positions], device=dev)
    return rotations, positions


def _parents(parents, num_joints, dev):
    """Checked kinematic tree: (J,) int32 Warp array with parents[0] = -1 and parents[j] < j (checked on host
    input, so a chain can be walked root first)."""
    wp = warp()
    J = num_joints
    if not isinstance(parents, wp.array):
        par = np.asarray(parents, dtype=np.int64).reshape(-1)
        if par.size != J or par[0] != -1 or np.any(par[1:] < 0) or np.any(par[1:] >= np.arange(1, J)):
            raise ShapeError(f"argument 'parents' expects ({J},) with parents[0] = -1 and parents[j] < j "
                             f"but got {par.tolist()}")
    return _array("parents", parents, wp.int32, 1, dev, (J,))


def _skin_table(skin_indices, skin_weights, num_joints, vertices_name, num_vertices, dev):
    """Checked skinning table: (skin_indices (V, 4) int32, skin_weights (V, 4) float32 Warp arrays, V), with
    joint indices in [0, num_joints) (checked on host input) and V at most the ``vertices_name`` array's length."""
    wp = warp()
    J = num_joints
    if not isinstance(skin_indices, wp.array):
        idx_np = np.asarray(skin_indices)
        if idx_np.size and (idx_np.min() < 0 or idx_np.max() >= J):
            raise ShapeError(f"argument 'skin_indices' expects joint indices in [0, {J}) "
                             f"but got {idx_np.min()}..{idx_np.max()}")
    skin_indices = _array("skin_indices", skin_indices, wp.int32, 2, dev, (None, 4))
    V = skin_indices.shape[0]
    if V > num_vertices:
        raise ShapeError(f"argument 'skin_indices' has {V} rows but '{vertices_name}' only {num_vertices} vertices")
    return skin_indices, _array("skin_weights", skin_weights, wp.float32, 2, dev, (V, 4)), V


def skin(rest, rest_joints, rotations, positions, skin_indices, skin_weights, device=None):
    """Linear blend skinning of the first V rest vertices.

    rest: (B, N >= V) vec3; rest_joints, positions: (B, J) vec3; rotations: (B, J) mat33 (from
    :func:`forward_kinematics`); skin_indices: (V, 4) int32; skin_weights: (V, 4) float32, rows summing to one.
    Returns (B, V) vec3: ``sum_k w_k (R_k (v - J_k) + P_k)``.
    """
    wp = warp()

    dev = _device_of(device, rest, rotations)
    rest = _array("rest", rest, wp.vec3, 2, dev)
    B = rest.shape[0]
    rotations = _array("rotations", rotations, wp.mat33, 2, dev, (B, None))
    J = rotations.shape[1]
    rest_joints = _array("rest_joints", rest_joints, wp.vec3, 2, dev, (B, J))
    positions = _array("positions", positions, wp.vec3, 2, dev, (B, J))
    skin_indices, skin_weights, V = _skin_table(skin_indices, skin_weights, J, "rest", rest.shape[1], dev)
    out = wp.empty((B, V), dtype=wp.vec3, device=dev,
                   requires_grad=_grad(rest, rest_joints, rotations, positions, skin_weights))
    tape = active_tape()
    # the hand-written adjoints; a gradient w.r.t. the skinning weights takes Warp's generated one
    custom = tape is not None and out.requires_grad and not skin_weights.requires_grad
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


def _by_joint(indices, weights, num_joints, cache_name):
    """CSR by joint of a (rows, K) joint-index / weight table: (offsets (J + 1,), rows, weights) int32, int32,
    float32 Warp arrays of the nonzero entries, row order kept within a joint. Cached on the weights array itself
    under ``cache_name`` (so the cache lives exactly as long as the arrays; the model's device arrays are cached
    per device)."""
    wp = warp()
    hit = getattr(weights, cache_name, None)
    if hit is not None and hit[0] is indices and hit[1] == num_joints:
        return hit[2]
    idx = indices.numpy().astype(np.int64)
    w = weights.numpy()
    rows = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
    joints, ws = idx.reshape(-1), w.reshape(-1)
    keep = ws != 0
    rows, joints, ws = rows[keep], joints[keep], ws[keep]
    order = np.argsort(joints, kind="stable")
    offsets = np.zeros(num_joints + 1, np.int32)
    np.cumsum(np.bincount(joints, minlength=num_joints), out=offsets[1:])
    dev = indices.device
    out = (wp.array(offsets, dtype=wp.int32, device=dev),
           wp.array(rows[order].astype(np.int32), dtype=wp.int32, device=dev),
           wp.array(ws[order].astype(np.float32), dtype=wp.float32, device=dev))
    setattr(weights, cache_name, (indices, num_joints, out))
    return out


def _joint_csr(skin_indices, skin_weights, num_joints):
    """Per-joint lists of (vertex, weight) for the joint-side adjoint (see :func:`_by_joint`)."""
    return _by_joint(skin_indices, skin_weights, num_joints, "_warpfit_csr")


def staged_body(shape, pose, translation, mean, components, joint_indices, joint_weights, parents, skin_indices,
                skin_weights, canonical_indices, canonical_weights, device=None):
    """The whole body model as the five staged launches, for any number of shape coefficients.

    shape: (B, S) float32 sigma; pose: (B, J) vec3 local axis-angle, radians; translation: (B,) vec3, metres;
    mean: (N,) vec3; components: (S, N) vec3 pre-scaled, metres per sigma; joint_indices / joint_weights: (J, K)
    the joints as combinations of the blended vertices; parents, skin_indices, skin_weights as in
    :func:`posed_body`; canonical_indices / canonical_weights: (C, K) rows of the posed joints.
    Returns (vertices (B, V), positions (B, J), canonical (B, C)) vec3, metres, translation included: the values
    of :func:`posed_body`. Gradients through ``wp.Tape``: the hand-written adjoints of :func:`blend_shapes` and
    :func:`skin`, Warp's generated ones of the other launches.
    """
    rest = blend_shapes(mean, components, shape, device=device)
    joints = regress_points(rest, joint_indices, joint_weights, device=device)
    rotations, positions = forward_kinematics(pose, joints, parents, translation, device=device)
    verts = skin(rest, joints, rotations, positions, skin_indices, skin_weights, device=device)
    canonical = regress_points(positions, canonical_indices, canonical_weights, device=device)
    return verts, positions, canonical


# --- fused path ---------------------------------------------------------------------------------------------
def joint_regression(mean, components, joint_indices, joint_weights):
    """The joints' regression applied to the mean and to each component (the joints are linear in the shape).

    mean: (N, 3); components: (S, N, 3); joint_indices, joint_weights: (J, K). Returns (joint_mean (J, 3),
    joint_components (S, J, 3)) float64, metres and metres per unit coefficient.
    """
    mean = np.asarray(mean, dtype=np.float64)
    comps = np.asarray(components, dtype=np.float64)
    idx = np.asarray(joint_indices, dtype=np.int64)
    w = np.asarray(joint_weights, dtype=np.float64)
    if idx.size and (idx.min() < 0 or idx.max() >= mean.shape[0]):
        raise ShapeError(f"argument 'joint_indices' expects values in [0, {mean.shape[0]}) "
                         f"but got {idx.min()}..{idx.max()}")
    jm = np.einsum("jk,jkc->jc", w, mean[idx])
    jc = np.einsum("jk,sjkc->sjc", w, comps[:, idx])
    return jm, jc


def posed_body(shape, pose, translation, mean, components, joint_mean, joint_components, parents,
               skin_indices, skin_weights, canonical_indices=None, canonical_weights=None, device=None):
    """The whole body model in 2 forward launches, with a hand-written backward of 4 launches (``wp.Tape``).

    shape: (B, S) float32 sigma (S <= 20); pose: (B, J) vec3 local axis-angle, radians; translation: (B,) vec3,
    metres; mean: (N, 3) / (N,) vec3 rest vertices of the mean body (the first V are skinned); components:
    (S, N) vec3 pre-scaled, metres per sigma; joint_mean: (J,) vec3 and joint_components: (S, J) vec3 from
    :func:`joint_regression`; parents: (J,) int32, parents[0] = -1, parents[j] < j; skin_indices: (V, 4) int32;
    skin_weights: (V, 4) float32 rows summing to one; canonical_indices / canonical_weights: (C, K) rows of
    fixed combinations of the posed joints (None: C = 0).
    Returns (vertices (B, V) vec3, positions (B, J) vec3 posed joints, canonical (B, C) vec3), all metres,
    translation included; the same values as the staged launchers (blend_shapes ... skin, regress_points).
    Gradients reach ``shape``, ``pose``, ``translation`` (those with ``requires_grad``) from the ``.grad`` of
    all three outputs. The backward sums in a fixed order (no floating-point atomics): the same gradient on
    every run.
    """
    wp = warp()

    dev = _device_of(device, shape, pose, translation)
    shape = _array("shape", shape, wp.float32, 2, dev)
    B, S = shape.shape
    if S > k.SHAPE_SLOTS:
        raise ShapeError(f"argument 'shape' expects at most {k.SHAPE_SLOTS} coefficients on the fused path "
                         f"but got {S} (staged_body takes any number)")
    pose = _array("pose", pose, wp.vec3, 2, dev, (B, None))
    J = pose.shape[1]
    translation = _array("translation", translation, wp.vec3, 1, dev, (B,))
    mean = _array("mean", mean, wp.vec3, 1, dev)
    components = _array("components", components, wp.vec3, 2, dev, (S, mean.shape[0]))
    joint_mean = _array("joint_mean", joint_mean, wp.vec3, 1, dev, (J,))
    joint_components = _array("joint_components", joint_components, wp.vec3, 2, dev, (S, J))
    parents = _parents(parents, J, dev)
    skin_indices, skin_weights, V = _skin_table(skin_indices, skin_weights, J, "mean", mean.shape[0], dev)
    if canonical_indices is None:
        canonical_indices = np.zeros((0, 1), np.int32)
        canonical_weights = np.zeros((0, 1), np.float32)
    if not isinstance(canonical_indices, wp.array):
        ci = np.asarray(canonical_indices)
        if ci.size and (ci.min() < 0 or ci.max() >= J):
            raise ShapeError(f"argument 'canonical_indices' expects joint indices in [0, {J}) "
                             f"but got {ci.min()}..{ci.max()}")
    canonical_indices = _array("canonical_indices", canonical_indices, wp.int32, 2, dev)
    canonical_weights = _array("canonical_weights", canonical_weights, wp.float32, 2, dev,
                               tuple(canonical_indices.shape))
    C = canonical_indices.shape[0]

    rg = _grad(shape, pose, translation)
    rest_joints = wp.empty((B, J), dtype=wp.vec3, device=dev)
    rotations = wp.empty((B, J), dtype=wp.mat33, device=dev)
    positions = wp.empty((B, J), dtype=wp.vec3, device=dev)
    verts = wp.empty((B, V), dtype=wp.vec3, device=dev)
    canonical = wp.empty((B, C), dtype=wp.vec3, device=dev)
    if rg:  # the three outputs' gradients are views of one zeroed buffer: one memset, not three
        gbuf = wp.zeros(B * (V + J + C), dtype=wp.vec3, device=dev)
        verts.grad = gbuf[: B * V].reshape((B, V))
        positions.grad = gbuf[B * V: B * (V + J)].reshape((B, J))
        canonical.grad = gbuf[B * (V + J):].reshape((B, C))
    if B == 0:
        return verts, positions, canonical
    wp.launch(k.posed_joints_kernel, dim=(B, J),
              inputs=[shape, pose, translation, joint_mean, joint_components, parents],
              outputs=[rest_joints, rotations, positions], device=dev, record_tape=False)
    wp.launch(k.blend_skin_kernel, dim=(B, max(V, C)),
              inputs=[mean, components, shape, rest_joints, rotations, positions, skin_indices, skin_weights,
                      canonical_indices, canonical_weights],
              outputs=[verts, canonical], device=dev, record_tape=False)
    tape = active_tape()
    if tape is None or not rg:
        return verts, positions, canonical
    if ENTRY_BLOCK < 1 or ENTRY_PAD % ENTRY_BLOCK:
        raise InputError(f"warpfit.ops.skin.ENTRY_BLOCK ({ENTRY_BLOCK}) must divide ENTRY_PAD ({ENTRY_PAD}): "
                         "a block of the entry pass must not span two joints")
    ent_v, ent_j, ent_w = _entries_by_joint(skin_indices, skin_weights, canonical_indices, canonical_weights, J)
    jc_off, jc_rows, jc_w = _canonical_by_joint(canonical_indices, canonical_weights, J)
    block = ENTRY_BLOCK if dev.is_cuda else 1  # a CPU tile block is one thread
    joint_blocks = _joint_blocks(ent_j, J, block)
    sub_off, sub_joints = _subtrees(parents, J)
    nblk = ent_v.shape[0] // block
    partials = wp.empty(B * nblk, dtype=k.vec32, device=dev)
    own = wp.empty(B * J, dtype=k.vec32, device=dev)
    shape_part = wp.empty((B * J, S), dtype=wp.float32, device=dev)
    dummy_v = wp.empty((1, 1), dtype=wp.vec3, device=dev)
    dummy_t = wp.empty(1, dtype=wp.vec3, device=dev)

    def backward():
        # read the output gradients now: callers may have replaced the .grad arrays after the forward
        gv = verts.grad if verts.grad is not None else wp.zeros((B, V), dtype=wp.vec3, device=dev)
        gp, has_gp = (positions.grad, 1) if positions.grad is not None else (dummy_v, 0)
        gc, has_gc = (canonical.grad, 1) if canonical.grad is not None and C else (dummy_v, 0)
        wp.launch(k.blend_skin_adjoint_kernel, dim=(B, ent_v.shape[0]),
                  inputs=[mean, components, shape, rest_joints, rotations, positions, parents, ent_v, ent_j,
                          ent_w, gv, gp, has_gp, gc, has_gc], outputs=[partials], device=dev,
                  block_dim=block, record_tape=False)
        wp.launch_tiled(k.joint_entry_sums_kernel, dim=[B, J], inputs=[partials, joint_blocks], outputs=[own],
                        block_dim=32, device=dev, record_tape=False)
        wp.launch(k.posed_joints_adjoint_kernel, dim=(B, J),
                  inputs=[pose, joint_components, parents, rotations, positions, gp, has_gp, jc_off, jc_rows,
                          jc_w, gc, has_gc, own, sub_off, sub_joints,
                          int(shape.requires_grad), int(pose.requires_grad), int(translation.requires_grad)],
                  outputs=[shape_part, pose.grad if pose.requires_grad else dummy_v,
                           translation.grad if translation.requires_grad else dummy_t],
                  device=dev, record_tape=False)
        if shape.requires_grad:
            wp.launch(k.shape_adjoint_sums_kernel, dim=(B, S), inputs=[shape_part], outputs=[shape.grad],
                      device=dev, record_tape=False)

    # Tape.zero clears the three output gradients through one alias of their shared buffer (one memset)
    owner = gbuf[:]
    owner.grad = gbuf
    tape.record_func(backward, [owner] + [a for a in (shape, pose, translation) if a.requires_grad])
    return verts, positions, canonical


def _entries_by_joint(skin_indices, skin_weights, canonical_indices, canonical_weights, num_joints):
    """The fused backward's entries, grouped by joint: each joint's skinning weights (source = vertex index),
    then its own adjoint (source -1, weight 1), then its canonical-row weights (source -2 - row); each joint's
    run padded with weight-0 entries to a multiple of ``ENTRY_PAD``. Returns (source, joint, weight) int32,
    int32, float32 Warp arrays, cached on ``skin_weights`` (as :func:`_joint_csr`)."""
    wp = warp()
    key = (skin_indices, canonical_indices, canonical_weights)
    hit = getattr(skin_weights, "_warpfit_entries", None)
    if hit is not None and all(x is y for x, y in zip(hit[0], key)) and hit[1] == (num_joints, ENTRY_PAD):
        return hit[2]
    idx = skin_indices.numpy().astype(np.int64)
    w = skin_weights.numpy().astype(np.float64)
    ci = canonical_indices.numpy().astype(np.int64)
    cw = canonical_weights.numpy().astype(np.float64)
    src = [np.repeat(np.arange(idx.shape[0]), idx.shape[1]), np.full(num_joints, -1),
           -2 - np.repeat(np.arange(ci.shape[0]), ci.shape[1])]
    jnt = [idx.reshape(-1), np.arange(num_joints), ci.reshape(-1)]
    wts = [w.reshape(-1), np.ones(num_joints), cw.reshape(-1)]
    src, jnt, wts = (np.concatenate(x) for x in (src, jnt, wts))
    keep = wts != 0
    src, jnt, wts = src[keep], jnt[keep], wts[keep]
    es, ej, ew = [], [], []
    for j in range(num_joints):
        sel = jnt == j
        n = int(sel.sum())
        pad = -n % ENTRY_PAD
        es.append(np.concatenate([src[sel], np.zeros(pad, np.int64)]))
        ej.append(np.full(n + pad, j))
        ew.append(np.concatenate([wts[sel], np.zeros(pad)]))
    dev = skin_indices.device
    out = (wp.array(np.concatenate(es).astype(np.int32), dtype=wp.int32, device=dev),
           wp.array(np.concatenate(ej).astype(np.int32), dtype=wp.int32, device=dev),
           wp.array(np.concatenate(ew).astype(np.float32), dtype=wp.float32, device=dev))
    skin_weights._warpfit_entries = (key, (num_joints, ENTRY_PAD), out)
    return out


def _joint_blocks(entry_joint, num_joints, block):
    """(J + 1,) int32 Warp array: joint j's entries fill blocks [out[j], out[j + 1]) of ``block`` entries (each
    joint's run is a multiple of ``ENTRY_PAD``, so of ``block``). Cached on ``entry_joint``."""
    wp = warp()
    hit = getattr(entry_joint, "_warpfit_blocks", None)
    if hit is not None and hit[0] == (num_joints, block):
        return hit[1]
    counts = np.bincount(entry_joint.numpy(), minlength=num_joints)
    off = np.zeros(num_joints + 1, np.int32)
    np.cumsum(counts // block, out=off[1:])
    out = wp.array(off, dtype=wp.int32, device=entry_joint.device)
    entry_joint._warpfit_blocks = ((num_joints, block), out)
    return out


def _subtrees(parents, num_joints):
    """CSR of each joint's subtree, the joint itself included, ascending: (offsets (J + 1,), joints) int32
    Warp arrays. Cached on ``parents``."""
    wp = warp()
    hit = getattr(parents, "_warpfit_subtrees", None)
    if hit is not None and hit[0] == num_joints:
        return hit[1]
    par = parents.numpy().astype(np.int64)
    members = [[] for _ in range(num_joints)]
    for d in range(num_joints):  # d joins the subtree of itself and of every ancestor
        a = d
        while a >= 0:
            members[a].append(d)
            a = par[a]
    off = np.zeros(num_joints + 1, np.int32)
    np.cumsum([len(m) for m in members], out=off[1:])
    flat = np.concatenate([np.asarray(m, np.int32) for m in members]) if num_joints else np.zeros(0, np.int32)
    out = (wp.array(off, dtype=wp.int32, device=parents.device),
           wp.array(flat.astype(np.int32), dtype=wp.int32, device=parents.device))
    parents._warpfit_subtrees = (num_joints, out)
    return out


def _canonical_by_joint(canonical_indices, canonical_weights, num_joints):
    """For each joint, the canonical rows that use it and their weights (see :func:`_by_joint`)."""
    return _by_joint(canonical_indices, canonical_weights, num_joints, "_warpfit_by_joint")
