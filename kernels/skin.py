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


@wp.func
def skin_point(
    v: wp.vec3,
    b: int,
    i: int,
    rest_joints: wp.array2d(dtype=wp.vec3),
    rotations: wp.array2d(dtype=wp.mat33),
    positions: wp.array2d(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=wp.int32),
    skin_weights: wp.array2d(dtype=float),
):
    """Linear blend skinning of rest vertex ``v`` (row ``i`` of the skinning table) in body ``b``:
    ``sum_k w_k (R_k (v - J_k) + P_k)``."""
    acc = wp.vec3(0.0, 0.0, 0.0)
    for k in range(4):
        w = skin_weights[i, k]
        if w != 0.0:
            j = skin_indices[i, k]
            acc = acc + w * (rotations[b, j] * (v - rest_joints[b, j]) + positions[b, j])
    return acc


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
    out[b, i] = skin_point(rest[b, i], b, i, rest_joints, rotations, positions, skin_indices, skin_weights)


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


# --- fused path (warpfit.ops.skin.posed_body): 2 forward launches, 4 backward launches -----------------------
# The joints are linear in the shape coefficients, so they come from a pre-regressed mean and components
# (J_j = joint_mean[j] + sum_s shape_s joint_components[s, j]) and need no pass over the vertices. Forward
# kinematics runs one thread per (body, joint), each walking its own ancestor chain (depth <= 8 for the body
# model) instead of one thread per body through the whole chain. The backward reduces per-(entry = vertex,
# joint) adjoints in thread blocks (Warp tiles) to one partial sum per block, sums each joint's blocks and then
# each joint's subtree in a fixed order, and has the chain adjoint in closed form per joint (subtree sums). No
# floating-point atomics: the gradient is the same on every run (a CUDA atomic add sums in arrival order).

# per-joint backward row: [0:9] sum w g x^T (x the vertex moved by the joint, row-major), [9:12] sum w g,
# [12:32] shape-coefficient adjoint through the vertices (only the root's subtree sum is used: every entry is
# in the root's subtree)
vec32 = wp.types.vector(length=32, dtype=wp.float32)
SHAPE_SLOTS = wp.constant(20)  # most shape coefficients the fused path handles (slots 12..31 of vec32)


@wp.func
def axis_angle_vjp(r: wp.vec3, adj: wp.mat33):
    """Adjoint of :func:`axis_angle_to_matrix`: ``d<adj, R(r)>/dr`` (same branch as the forward).

    ``R = I + a K + c K^2`` with ``K = skew(r)``, ``<K, M> = vee(M - M^T) . r`` and ``K^2 = r r^T - t^2 I``, so
    ``d/dr = a vee(M - M^T) + c ((M + M^T) r - 2 tr(M) r) + 2 r (a' <K, M> + c' <K^2, M>)`` with ``a' = da/dt^2``,
    ``c' = dc/dt^2`` (series below t = 0.1 to avoid the cancellation of the closed forms)."""
    t2 = wp.dot(r, r)
    a = float(0.0)
    c = float(0.0)
    da = float(0.0)
    dc = float(0.0)
    if t2 < 1.0e-6:
        a = 1.0 - t2 / 6.0
        c = 0.5 - t2 / 24.0
        da = -1.0 / 6.0
        dc = -1.0 / 24.0
    else:
        t = wp.sqrt(t2)
        s = wp.sin(0.5 * t)
        a = wp.sin(t) / t
        c = 2.0 * s * s / t2
        if t2 < 1.0e-2:
            da = -1.0 / 6.0 + t2 / 60.0 - t2 * t2 / 1680.0
            dc = -1.0 / 24.0 + t2 / 360.0 - t2 * t2 / 13440.0
        else:
            da = (wp.cos(t) - a) / (2.0 * t2)
            dc = (a - 2.0 * c) / (2.0 * t2)
    m = adj
    k = wp.skew(r)
    kk = k * k
    vee = wp.vec3(m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1])
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    sym = (m + wp.transpose(m)) * r
    return a * vee + c * (sym - 2.0 * tr * r) + 2.0 * (da * wp.ddot(k, m) + dc * wp.ddot(kk, m)) * r


@wp.func
def regressed_joint(
    shape: wp.array2d(dtype=float), joint_mean: wp.array(dtype=wp.vec3),
    joint_components: wp.array2d(dtype=wp.vec3), b: int, j: int,
):
    """Rest position of joint ``j`` of body ``b``: the regression of the blended vertices, in closed form."""
    v = joint_mean[j]
    for s in range(wp.static(SHAPE_SLOTS)):  # unrolled: the loads issue together (latency, not bandwidth)
        if s < joint_components.shape[0]:
            v = v + shape[b, s] * joint_components[s, j]
    return v


@wp.kernel(enable_backward=False)
def posed_joints_kernel(
    shape: wp.array2d(dtype=float),  # (B, S) sigma
    pose: wp.array2d(dtype=wp.vec3),  # (B, J) local axis-angle, radians
    translation: wp.array(dtype=wp.vec3),  # (B,) metres
    joint_mean: wp.array(dtype=wp.vec3),  # (J,) joints of the mean body, metres
    joint_components: wp.array2d(dtype=wp.vec3),  # (S, J) joint offsets per unit coefficient, metres
    parents: wp.array(dtype=wp.int32),  # (J,) parents[j] < j, -1 for the root
    rest_joints: wp.array2d(dtype=wp.vec3),  # (B, J) out
    rotations: wp.array2d(dtype=wp.mat33),  # (B, J) out: global rotations
    positions: wp.array2d(dtype=wp.vec3),  # (B, J) out: posed joints, translation included
):
    # P_j - J_root - t = L_a0 ((J_a1 - J_a0) + L_a1 ((J_a2 - J_a1) + ...)) along root a0 .. j: evaluated
    # inside-out while walking up from j (Horner), no other thread's result needed
    b, j = wp.tid()
    jc = regressed_joint(shape, joint_mean, joint_components, b, j)
    rest_joints[b, j] = jc
    m = axis_angle_to_matrix(pose[b, j])
    x = wp.vec3(0.0, 0.0, 0.0)
    p = parents[j]
    while p >= 0:
        jp = regressed_joint(shape, joint_mean, joint_components, b, p)
        lp = axis_angle_to_matrix(pose[b, p])
        x = lp * (x + (jc - jp))
        m = lp * m
        jc = jp
        p = parents[p]
    rotations[b, j] = m
    positions[b, j] = jc + translation[b] + x


@wp.kernel(enable_backward=False)
def blend_skin_kernel(
    mean: wp.array(dtype=wp.vec3),  # (N,) mean rest vertices (the first V are skinned)
    components: wp.array2d(dtype=wp.vec3),  # (S, N) pre-scaled components
    shape: wp.array2d(dtype=float),  # (B, S)
    rest_joints: wp.array2d(dtype=wp.vec3),  # (B, J)
    rotations: wp.array2d(dtype=wp.mat33),  # (B, J)
    positions: wp.array2d(dtype=wp.vec3),  # (B, J)
    skin_indices: wp.array2d(dtype=wp.int32),  # (V, 4)
    skin_weights: wp.array2d(dtype=float),  # (V, 4)
    canonical_indices: wp.array2d(dtype=wp.int32),  # (C, K) rows into the joints
    canonical_weights: wp.array2d(dtype=float),  # (C, K)
    out: wp.array2d(dtype=wp.vec3),  # (B, V) posed vertices
    canonical: wp.array2d(dtype=wp.vec3),  # (B, C) canonical joints (threads i < C, besides their vertex)
):
    b, i = wp.tid()
    if i < skin_indices.shape[0]:
        v = mean[i]
        for s in range(wp.static(SHAPE_SLOTS)):  # unrolled (S <= SHAPE_SLOTS on this path)
            if s < components.shape[0]:
                v = v + shape[b, s] * components[s, i]
        out[b, i] = skin_point(v, b, i, rest_joints, rotations, positions, skin_indices, skin_weights)
    if i < canonical_indices.shape[0]:
        c = wp.vec3(0.0, 0.0, 0.0)
        for k in range(canonical_indices.shape[1]):
            c = c + canonical_weights[i, k] * positions[b, canonical_indices[i, k]]
        canonical[b, i] = c


@wp.kernel(enable_backward=False)
def blend_skin_adjoint_kernel(
    mean: wp.array(dtype=wp.vec3),  # (N,)
    components: wp.array2d(dtype=wp.vec3),  # (S, N), S <= SHAPE_SLOTS
    shape: wp.array2d(dtype=float),  # (B, S)
    rest_joints: wp.array2d(dtype=wp.vec3),  # (B, J)
    rotations: wp.array2d(dtype=wp.mat33),  # (B, J)
    positions: wp.array2d(dtype=wp.vec3),  # (B, J)
    parents: wp.array(dtype=wp.int32),  # (J,)
    entry_source: wp.array(dtype=wp.int32),  # (E,) >= 0 a vertex; -1 the joint's own adjoint; -2 - c canonical row c
    entry_joint: wp.array(dtype=wp.int32),  # (E,) entries grouped by joint, each joint's run padded to a
    entry_weight: wp.array(dtype=float),  # (E,)    multiple of the block size with weight-0 entries
    adj_out: wp.array2d(dtype=wp.vec3),  # (B, V) adjoint of the posed vertices
    adj_positions: wp.array2d(dtype=wp.vec3),  # (B, J) adjoint of the posed joints (read when has_adj_positions)
    has_adj_positions: int,
    adj_canonical: wp.array2d(dtype=wp.vec3),  # (B, C) (read when has_adj_canonical)
    has_adj_canonical: int,
    partials: wp.array(dtype=vec32),  # (B * E / block_dim,) out: one row per block of entries
):
    # One thread per entry: a skinning weight (w, vertex i, joint k) contributes g = w adj_out[i] at the point
    # x = Rg_k (v_i - J_k) + P_k; an outside adjoint of a posed joint (its own .grad, a canonical row's) has
    # the same form with x = P_k. A block never straddles two joints (the padding), so its sum (a fixed-order
    # tile reduction) is one row of its joint; joint_entry_sums_kernel adds a joint's rows in order. On the CPU
    # a block is one thread, and every entry has its own row.
    b, e = wp.tid()
    k = entry_joint[e]
    w = entry_weight[e]
    src = entry_source[e]
    c = vec32()
    if w != 0.0:
        g = wp.vec3(0.0, 0.0, 0.0)
        x = positions[b, k]
        if src >= 0:
            g = w * adj_out[b, src]
            rk = rotations[b, k]
            adj_r = wp.transpose(rk) * g  # adjoint of the rest vertex through this entry
            v = mean[src]
            for s in range(wp.static(SHAPE_SLOTS)):  # unrolled: registers, loads issued together
                if s < components.shape[0]:
                    cs = components[s, src]
                    v = v + shape[b, s] * cs
                    c[12 + s] = wp.dot(adj_r, cs)
            x = x + rk * (v - rest_joints[b, k])
        elif src == -1:
            if has_adj_positions != 0:
                g = adj_positions[b, k]
        elif has_adj_canonical != 0:
            g = w * adj_canonical[b, -2 - src]
        c[0] = g[0] * x[0]
        c[1] = g[0] * x[1]
        c[2] = g[0] * x[2]
        c[3] = g[1] * x[0]
        c[4] = g[1] * x[1]
        c[5] = g[1] * x[2]
        c[6] = g[2] * x[0]
        c[7] = g[2] * x[1]
        c[8] = g[2] * x[2]
        c[9] = g[0]
        c[10] = g[1]
        c[11] = g[2]
    total = wp.tile_sum(wp.tile(c, preserve_type=True))
    bd = wp.block_dim()
    nblk = entry_joint.shape[0] / bd
    wp.tile_store(partials, total, offset=b * nblk + e / bd)


@wp.kernel(enable_backward=False)
def joint_entry_sums_kernel(
    partials: wp.array(dtype=vec32),  # (B * nblk,) from blend_skin_adjoint_kernel
    joint_blocks: wp.array(dtype=wp.int32),  # (J + 1,) joint j's rows are [joint_blocks[j], joint_blocks[j + 1])
    own: wp.array(dtype=vec32),  # (B * J,) out: each joint's own row (its entries only)
):
    # a block per (body, joint) (launch_tiled): each thread a strided partial of the joint's rows, then a tile
    # reduction; fixed order either way
    b, j, lane = wp.tid()
    nj = joint_blocks.shape[0] - 1
    nblk = joint_blocks[nj]
    acc = vec32()
    for q in range(joint_blocks[j] + lane, joint_blocks[j + 1], wp.block_dim()):
        acc = acc + partials[b * nblk + q]
    wp.tile_store(own, wp.tile_sum(wp.tile(acc, preserve_type=True)), offset=b * nj + j)


@wp.func
def subtree_row(own: wp.array(dtype=vec32), base: int, joints: wp.array(dtype=wp.int32), q0: int, q1: int):
    """``sum own[base + joints[q]]`` for q in [q0, q1), in order; four loads issued together per step (the
    chain waits on memory, not on the additions)."""
    acc = vec32()
    q = q0
    while q + 4 <= q1:
        r0 = own[base + joints[q]]
        r1 = own[base + joints[q + 1]]
        r2 = own[base + joints[q + 2]]
        r3 = own[base + joints[q + 3]]
        acc = (((acc + r0) + r1) + r2) + r3
        q += 4
    while q < q1:
        acc = acc + own[base + joints[q]]
        q += 1
    return acc


@wp.func
def external_joint_adjoint(
    adj_positions: wp.array2d(dtype=wp.vec3), has_adj_positions: int,
    joint_canonical_offsets: wp.array(dtype=wp.int32), joint_canonical_rows: wp.array(dtype=wp.int32),
    joint_canonical_weights: wp.array(dtype=float), adj_canonical: wp.array2d(dtype=wp.vec3),
    has_adj_canonical: int, b: int, d: int,
):
    """Adjoint of posed joint ``d`` from outside the skinning: its own ``.grad`` plus the canonical joints'."""
    p = wp.vec3(0.0, 0.0, 0.0)
    if has_adj_positions != 0:
        p = adj_positions[b, d]
    if has_adj_canonical != 0:
        for q in range(joint_canonical_offsets[d], joint_canonical_offsets[d + 1]):
            p = p + joint_canonical_weights[q] * adj_canonical[b, joint_canonical_rows[q]]
    return p


@wp.kernel(enable_backward=False)
def posed_joints_adjoint_kernel(
    pose: wp.array2d(dtype=wp.vec3),  # (B, J)
    joint_components: wp.array2d(dtype=wp.vec3),  # (S, J)
    parents: wp.array(dtype=wp.int32),  # (J,)
    rotations: wp.array2d(dtype=wp.mat33),  # (B, J) from the forward
    positions: wp.array2d(dtype=wp.vec3),  # (B, J) from the forward
    adj_positions: wp.array2d(dtype=wp.vec3),  # (B, J) (read when has_adj_positions)
    has_adj_positions: int,
    joint_canonical_offsets: wp.array(dtype=wp.int32),  # (J + 1,) canonical rows using each joint (CSR)
    joint_canonical_rows: wp.array(dtype=wp.int32),
    joint_canonical_weights: wp.array(dtype=float),
    adj_canonical: wp.array2d(dtype=wp.vec3),  # (B, C) (read when has_adj_canonical)
    has_adj_canonical: int,
    own: wp.array(dtype=vec32),  # (B * J,) each joint's own row, from joint_entry_sums_kernel
    subtree_offsets: wp.array(dtype=wp.int32),  # (J + 1,) CSR: the joints of j's subtree (j included),
    subtree_joints: wp.array(dtype=wp.int32),  # ascending
    want_shape: int,
    want_pose: int,
    want_translation: int,
    shape_part: wp.array2d(dtype=float),  # (B * J, S) out: joint j's share of adj_shape (shape_adjoint_sums_kernel)
    adj_pose: wp.array2d(dtype=wp.vec3),  # (B, J) accumulated into
    adj_translation: wp.array(dtype=wp.vec3),  # (B,) accumulated into
):
    # With G the adjoint of the global rotation Rg_j and p the adjoint of the posed joint P_j (both summed over
    # the subtree of j, as the chain rule through every descendant gives):
    #   G_j = (sum_sub g x^T - psum P_j^T) Rg_j (the row's first 9 slots),  adj local rotation = Rg_parent^T G_j,
    #   adj J_j = (Rg_parent - Rg_j)^T psum_j + Rg_j^T pe_j,  adj translation = psum_root.
    b, j = wp.tid()
    nj = parents.shape[0]
    row = subtree_row(own, b * nj, subtree_joints, subtree_offsets[j], subtree_offsets[j + 1])  # fixed order
    xs = wp.mat33(row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7], row[8])
    ps = wp.vec3(row[9], row[10], row[11])
    pe_j = external_joint_adjoint(adj_positions, has_adj_positions, joint_canonical_offsets, joint_canonical_rows,
                                  joint_canonical_weights, adj_canonical, has_adj_canonical, b, j)
    rj = rotations[b, j]
    par = parents[j]
    rp = wp.identity(n=3, dtype=float)
    if par >= 0:
        rp = rotations[b, par]
    if want_pose != 0:
        gj = (xs - wp.outer(ps, positions[b, j])) * rj
        adj_pose[b, j] = adj_pose[b, j] + axis_angle_vjp(pose[b, j], wp.transpose(rp) * gj)
    if want_shape != 0:
        aj = wp.transpose(rp - rj) * ps + wp.transpose(rj) * pe_j
        for s in range(wp.static(SHAPE_SLOTS)):
            if s < joint_components.shape[0]:
                v = wp.dot(aj, joint_components[s, j])
                if j == 0:
                    v += row[12 + s]
                shape_part[b * nj + j, s] = v
    if want_translation != 0 and par < 0:
        adj_translation[b] = adj_translation[b] + ps


@wp.kernel(enable_backward=False)
def shape_adjoint_sums_kernel(
    shape_part: wp.array2d(dtype=float),  # (B * J, S) from posed_joints_adjoint_kernel
    adj_shape: wp.array2d(dtype=float),  # (B, S) accumulated into
):
    # the joints' shares summed in joint order (an atomic add per joint would sum in arrival order)
    b, s = wp.tid()
    nj = shape_part.shape[0] / adj_shape.shape[0]
    acc = float(0.0)
    j = int(0)
    while j + 4 <= nj:  # four loads issued together per step
        r0 = shape_part[b * nj + j, s]
        r1 = shape_part[b * nj + j + 1, s]
        r2 = shape_part[b * nj + j + 2, s]
        r3 = shape_part[b * nj + j + 3, s]
        acc = (((acc + r0) + r1) + r2) + r3
        j += 4
    while j < nj:
        acc += shape_part[b * nj + j, s]
        j += 1
    adj_shape[b, s] = adj_shape[b, s] + acc


@wp.kernel(enable_backward=False)
def add_rest_offsets_kernel(
    rest: wp.array2d(dtype=wp.vec3),  # (B, N) blended rest vertices
    offsets: wp.array(dtype=wp.vec3),  # (V <= N,) one body's rest offsets, metres (the hidden tail gets none)
    out: wp.array2d(dtype=wp.vec3),  # (B, N)
):
    b, i = wp.tid()
    v = rest[b, i]
    if i < offsets.shape[0]:
        v = v + offsets[i]
    out[b, i] = v


@wp.kernel(enable_backward=False)
def add_rest_offsets_adjoint_kernel(
    adj_out: wp.array2d(dtype=wp.vec3),  # (B, N)
    has_rest: int,
    adj_rest: wp.array2d(dtype=wp.vec3),  # (B, N) accumulated into when has_rest
    adj_offsets: wp.array(dtype=wp.vec3),  # (V,) accumulated into: the sum over the batch, in batch order
):
    i = wp.tid()
    acc = wp.vec3(0.0, 0.0, 0.0)
    for b in range(adj_out.shape[0]):
        g = adj_out[b, i]
        if has_rest != 0:
            adj_rest[b, i] = adj_rest[b, i] + g
        acc = acc + g
    if i < adj_offsets.shape[0]:
        adj_offsets[i] = adj_offsets[i] + acc
