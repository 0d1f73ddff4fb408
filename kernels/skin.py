"""Body model kernels: PCA blend shapes, joints from vertices, forward kinematics, linear blend skinning.

Step order of ``smplx/lbs.py``: (1) blend shapes ``v = m0 + sum_s alpha_s * (sigma_s m_s)``, (2) joints as fixed
linear combinations of the blended vertices, (3) rigid transforms of the kinematic chain, (4) skinning
``v' = sum_k w_k (R_k (v - J_k) + P_k)`` with ``R_k``, ``P_k`` the posed rotation / position of joint ``k`` and
``J_k`` its rest position (weights sum to one, so the translation, folded into ``P``, is added once).
No pose-dependent correctives. Every kernel is batched over B bodies and differentiable under ``wp.Tape``.
"""

import warp as wp


@wp.func
def axis_angle_to_matrix(r: wp.vec3):
    """Rodrigues' formula, smooth at zero: ``I + a K + c K^2`` with ``a = sin t / t``,
    ``c = (1 - cos t) / t^2 = 2 sin^2(t/2) / t^2`` (no cancellation), Taylor series for small ``t``."""
    t2 = wp.dot(r, r)
    a = float(0.0)
    c = float(0.0)
    if t2 < 1.0e-6:
        a = 1.0 - t2 / 6.0
        c = 0.5 - t2 / 24.0
    else:
        t = wp.sqrt(t2)
        s = wp.sin(0.5 * t)
        a = wp.sin(t) / t
        c = 2.0 * s * s / t2
    k = wp.skew(r)
    return wp.identity(n=3, dtype=float) + a * k + c * (k * k)


@wp.kernel
def blend_shapes_kernel(
    mean: wp.array(dtype=wp.vec3),  # (N,) rest vertices of the mean body, metres
    components: wp.array2d(dtype=wp.vec3),  # (S, N) components pre-scaled by their std, metres per sigma
    shape: wp.array2d(dtype=float),  # (B, S) coefficients, sigma
    out: wp.array2d(dtype=wp.vec3),  # (B, N)
):
    b, i = wp.tid()
    v = mean[i]
    for s in range(components.shape[0]):
        v = v + shape[b, s] * components[s, i]
    out[b, i] = v


@wp.kernel
def regress_points_kernel(
    src: wp.array2d(dtype=wp.vec3),  # (B, N) points
    indices: wp.array2d(dtype=wp.int32),  # (M, K) rows into src
    weights: wp.array2d(dtype=float),  # (M, K) weights (0 pads a short row)
    out: wp.array2d(dtype=wp.vec3),  # (B, M)
):
    b, m = wp.tid()
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(indices.shape[1]):
        acc = acc + weights[m, k] * src[b, indices[m, k]]
    out[b, m] = acc


@wp.kernel
def forward_kinematics_kernel(
    pose: wp.array2d(dtype=wp.vec3),  # (B, J) local axis-angle rotations, radians
    rest_joints: wp.array2d(dtype=wp.vec3),  # (B, J) rest joint positions, metres
    parents: wp.array(dtype=wp.int32),  # (J,) parents[j] < j, -1 for the root
    translation: wp.array(dtype=wp.vec3),  # (B,) metres
    rotations: wp.array2d(dtype=wp.mat33),  # (B, J) out: posed global rotation of each joint
    positions: wp.array2d(dtype=wp.vec3),  # (B, J) out: posed joint positions (translation included)
):
    # one thread per body walks the chain in topological order; each element is written once and only read
    # afterwards, which keeps the recorded adjoint exact
    b = wp.tid()
    for j in range(parents.shape[0]):
        r = axis_angle_to_matrix(pose[b, j])
        p = parents[j]
        if p < 0:
            rotations[b, j] = r
            positions[b, j] = rest_joints[b, j] + translation[b]
        else:
            rp = rotations[b, p]
            rotations[b, j] = rp * r
            positions[b, j] = positions[b, p] + rp * (rest_joints[b, j] - rest_joints[b, p])


@wp.kernel
def skin_kernel(
    rest: wp.array2d(dtype=wp.vec3),  # (B, N) rest vertices (the first V are skinned)
    rest_joints: wp.array2d(dtype=wp.vec3),  # (B, J)
    rotations: wp.array2d(dtype=wp.mat33),  # (B, J) posed global rotations
    positions: wp.array2d(dtype=wp.vec3),  # (B, J) posed joint positions
    skin_indices: wp.array2d(dtype=wp.int32),  # (V, 4)
    skin_weights: wp.array2d(dtype=float),  # (V, 4), rows sum to one
    out: wp.array2d(dtype=wp.vec3),  # (B, V)
):
    b, i = wp.tid()
    v = rest[b, i]
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(4):
        w = skin_weights[i, k]
        if w != 0.0:
            j = skin_indices[i, k]
            acc = acc + w * (rotations[b, j] * (v - rest_joints[b, j]) + positions[b, j])
    out[b, i] = acc


# --- hand-written adjoints (recorded with Tape.record_func by warpfit.ops.skin) ------------------------------
# Warp's automatic adjoints of blend_shapes_kernel and skin_kernel accumulate with one atomic add per vertex
# into a handful of addresses (S coefficients, J joints), which serialises on a GPU. These kernels give each
# (body, coefficient|joint, lane) thread a strided share of the vertices, reduce it in registers and issue one
# atomic add per lane.


@wp.kernel(enable_backward=False)
def blend_shapes_adjoint_kernel(
    components: wp.array2d(dtype=wp.vec3),  # (S, N)
    adj_out: wp.array2d(dtype=wp.vec3),  # (B, N)
    lanes: int,
    adj_shape: wp.array2d(dtype=float),  # (B, S) accumulated into
):
    b, s, lane = wp.tid()
    acc = float(0.0)
    for i in range(lane, components.shape[1], lanes):
        acc += wp.dot(adj_out[b, i], components[s, i])
    wp.atomic_add(adj_shape, b, s, acc)


@wp.kernel(enable_backward=False)
def skin_adjoint_vertices_kernel(
    rotations: wp.array2d(dtype=wp.mat33),  # (B, J)
    skin_indices: wp.array2d(dtype=wp.int32),  # (V, 4)
    skin_weights: wp.array2d(dtype=float),  # (V, 4)
    adj_out: wp.array2d(dtype=wp.vec3),  # (B, V)
    adj_rest: wp.array2d(dtype=wp.vec3),  # (B, N) accumulated into (one thread per element: no atomics)
):
    b, i = wp.tid()
    g = adj_out[b, i]
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(4):
        w = skin_weights[i, k]
        if w != 0.0:
            acc = acc + w * (wp.transpose(rotations[b, skin_indices[i, k]]) * g)
    adj_rest[b, i] = adj_rest[b, i] + acc


@wp.kernel(enable_backward=False)
def skin_adjoint_joints_kernel(
    rest: wp.array2d(dtype=wp.vec3),  # (B, N)
    rest_joints: wp.array2d(dtype=wp.vec3),  # (B, J)
    rotations: wp.array2d(dtype=wp.mat33),  # (B, J)
    joint_offsets: wp.array(dtype=wp.int32),  # (J + 1,) CSR rows: the (vertex, weight) entries of each joint
    entry_vertex: wp.array(dtype=wp.int32),  # (nnz,)
    entry_weight: wp.array(dtype=float),  # (nnz,)
    adj_out: wp.array2d(dtype=wp.vec3),  # (B, V)
    lanes: int,
    adj_rotations: wp.array2d(dtype=wp.mat33),  # (B, J) accumulated into
    adj_positions: wp.array2d(dtype=wp.vec3),  # (B, J) accumulated into
    adj_rest_joints: wp.array2d(dtype=wp.vec3),  # (B, J) accumulated into
):
    b, j, lane = wp.tid()
    jj = rest_joints[b, j]
    a_rot = wp.mat33(0.0)
    a_pos = wp.vec3(0.0, 0.0, 0.0)
    for e in range(joint_offsets[j] + lane, joint_offsets[j + 1], lanes):
        i = entry_vertex[e]
        g = entry_weight[e] * adj_out[b, i]
        a_rot = a_rot + wp.outer(g, rest[b, i] - jj)
        a_pos = a_pos + g
    wp.atomic_add(adj_rotations, b, j, a_rot)
    wp.atomic_add(adj_positions, b, j, a_pos)
    # d/dJ of R (v - J) summed over the joint's vertices: -R^T sum(w g)
    wp.atomic_add(adj_rest_joints, b, j, -(wp.transpose(rotations[b, j]) * a_pos))
