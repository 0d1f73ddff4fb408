"""NumPy float64 reference of the body model pipeline, in the numbered steps of ``smplx/lbs.py``.

Written independently of ``warpfit.body.model`` (4x4 homogeneous transforms as smplx does, not the kernels'
rotation + position form) so that the two can be compared.
"""

import numpy as np


def blend_shapes(betas, mean, components):
    """Step 1. betas: (B, S); mean: (N, 3); components: (S, N, 3) pre-scaled -> (B, N, 3)."""
    return mean[None] + np.einsum("bs,snc->bnc", betas, components)


def vertices2joints(indices, weights, vertices):
    """Step 2. indices, weights: (M, K); vertices: (B, N, 3) -> (B, M, 3)."""
    return np.einsum("mk,bmkc->bmc", weights, vertices[:, indices])


def batch_rodrigues(rot_vecs):
    """(..., 3) axis-angle -> (..., 3, 3); exact at zero (the identity)."""
    r = np.asarray(rot_vecs, dtype=np.float64)
    shp = r.shape[:-1]
    r = r.reshape(-1, 3)
    angle = np.linalg.norm(r, axis=1)
    out = np.tile(np.eye(3), (len(r), 1, 1))
    nz = angle > 0
    axis = r[nz] / angle[nz, None]
    K = np.zeros((nz.sum(), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    s, c = np.sin(angle[nz])[:, None, None], np.cos(angle[nz])[:, None, None]
    out[nz] = np.eye(3)[None] + s * K + (1 - c) * (K @ K)
    return out.reshape(*shp, 3, 3)


def batch_rigid_transform(rot_mats, joints, parents):
    """Step 3. rot_mats: (B, J, 3, 3); joints: (B, J, 3); parents: (J,) ->
    (posed_joints (B, J, 3), rel_transforms (B, J, 4, 4) mapping rest points to posed points)."""
    B, J = joints.shape[:2]
    rel = joints.copy()
    rel[:, 1:] = joints[:, 1:] - joints[:, parents[1:]]
    T = np.zeros((B, J, 4, 4))
    T[:, :, :3, :3] = rot_mats
    T[:, :, :3, 3] = rel
    T[:, :, 3, 3] = 1.0
    chain = [T[:, 0]]
    for j in range(1, J):
        chain.append(chain[parents[j]] @ T[:, j])
    G = np.stack(chain, axis=1)
    posed_joints = G[:, :, :3, 3].copy()
    A = G.copy()
    A[:, :, :3, 3] = G[:, :, :3, 3] - np.einsum("bjxy,bjy->bjx", G[:, :, :3, :3], joints)
    return posed_joints, A


def lbs(betas, pose, translation, mean, components, joint_indices, joint_weights, parents,
        skin_indices, skin_weights):
    """The whole pipeline. betas: (B, S); pose: (B, J, 3); translation: (B, 3); the rest as the model stores
    them; skin_indices/weights: (V, 4) over the first V vertices. Returns (vertices (B, V, 3), joints (B, J, 3))."""
    v_shaped = blend_shapes(betas, mean, components)  # 1
    J = vertices2joints(joint_indices, joint_weights, v_shaped)  # 2
    rot = batch_rodrigues(pose)  # (pose blend shapes: none)
    posed_joints, A = batch_rigid_transform(rot, J, parents)  # 3
    V = skin_indices.shape[0]
    W = np.zeros((V, A.shape[1]))
    np.add.at(W, (np.repeat(np.arange(V), skin_indices.shape[1]), skin_indices.reshape(-1)), skin_weights.reshape(-1))
    T = np.einsum("vj,bjxy->bvxy", W, A)  # 4. skinning
    vh = np.concatenate([v_shaped[:, :V], np.ones((betas.shape[0], V, 1))], axis=2)
    verts = np.einsum("bvxy,bvy->bvx", T, vh)[..., :3]
    return verts + translation[:, None], posed_joints + translation[:, None]


def random_model(rng, n_vertices=40, n_hidden=8, n_joints=6, n_shape=4):
    """A small random model with the real model's layout (for kernel tests): a random tree, 4 weights per
    vertex (some zero), hidden joint vertices after the V skinned ones."""
    N = n_vertices + n_hidden
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)], np.int32)
    mean = rng.normal(size=(N, 3)) * 0.3
    comps = rng.normal(size=(n_shape, N, 3)) * 0.05
    K = 3
    jidx = rng.integers(0, N, size=(n_joints, K)).astype(np.int32)
    jw = rng.random((n_joints, K))
    jw /= jw.sum(1, keepdims=True)
    sidx = np.stack([rng.choice(n_joints, 4, replace=False) for _ in range(n_vertices)]).astype(np.int32)
    sw = rng.random((n_vertices, 4))
    sw[rng.random((n_vertices, 4)) < 0.3] = 0.0
    sw[:, 0] += 0.1
    sw /= sw.sum(1, keepdims=True)
    return dict(mean=mean, components=comps, joint_indices=jidx, joint_weights=jw, parents=parents,
                skin_indices=sidx, skin_weights=sw)
