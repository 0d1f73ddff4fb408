"""Body model kernels (warpfit.kernels.skin via warpfit.ops.skin) against the NumPy smplx-order reference."""


import numpy as np
import pytest

import ref_skin as ref
from warpfit.errors import ShapeError
from warpfit.runtime import warp
from skin_cases import central_differences, _grad_ok, _real_model_directional, _pipeline, _ref, _rel_err, ops  # noqa: F401


@pytest.mark.parametrize("batch", [1, 3])
def test_pipeline_matches_reference(device, rng, batch):
    m = ref.random_model(rng)
    S, J = m["components"].shape[0], len(m["parents"])
    betas = rng.normal(size=(batch, S))
    pose = rng.normal(scale=0.8, size=(batch, J, 3))
    trans = rng.normal(size=(batch, 3))
    verts, joints, _, rest = _pipeline(m, betas, pose, trans, device)
    rv, rj = _ref(m, betas, pose, trans)
    assert verts.shape == (batch, m["skin_indices"].shape[0])
    assert _rel_err(verts.numpy(), rv) <= 1e-5
    assert _rel_err(joints.numpy(), rj) <= 1e-5
    assert _rel_err(rest.numpy(), ref.blend_shapes(betas, m["mean"], m["components"])) <= 1e-5


def test_zero_pose_gives_rest_mesh(device, rng):
    m = ref.random_model(rng)
    S, J = m["components"].shape[0], len(m["parents"])
    betas = rng.normal(size=(2, S))
    verts, joints, _, rest = _pipeline(m, betas, np.zeros((2, J, 3)), np.zeros((2, 3)), device)
    V = m["skin_indices"].shape[0]
    np.testing.assert_allclose(verts.numpy(), rest.numpy()[:, :V], atol=1e-6)
    J0 = ref.vertices2joints(m["joint_indices"], m["joint_weights"], rest.numpy().astype(np.float64))
    np.testing.assert_allclose(joints.numpy(), J0, atol=1e-6)


def test_translation_is_a_rigid_shift(device, rng):
    m = ref.random_model(rng)
    S, J = m["components"].shape[0], len(m["parents"])
    betas, pose = rng.normal(size=(1, S)), rng.normal(size=(1, J, 3))
    t = np.array([[0.5, -1.0, 2.0]])
    v0, j0, _, _ = _pipeline(m, betas, pose, np.zeros((1, 3)), device)
    v1, j1, _, _ = _pipeline(m, betas, pose, t, device)
    np.testing.assert_allclose(v1.numpy() - v0.numpy(), np.broadcast_to(t[:, None], v0.shape + (3,)), atol=1e-5)
    np.testing.assert_allclose(j1.numpy() - j0.numpy(), np.broadcast_to(t[:, None], j0.shape + (3,)), atol=1e-5)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-4, 1e-2, 1.0, np.pi - 1e-4, np.pi, 2.5 * np.pi])
def test_rotation_edge_angles(device, rng, angle):
    """Rodrigues near zero (Taylor branch and its boundary), at pi and beyond 2 pi: root joint only."""
    wp = warp()
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    pose = (axis * angle)[None, None].astype(np.float32)
    joints = np.zeros((1, 1, 3), np.float32)
    rot, pos = ops.forward_kinematics(wp.array(pose, dtype=wp.vec3, device=device),
                                      wp.array(joints, dtype=wp.vec3, device=device), np.array([-1], np.int32),
                                      wp.zeros(1, dtype=wp.vec3, device=device), device=device)
    np.testing.assert_allclose(rot.numpy()[0, 0], ref.batch_rodrigues(pose.astype(np.float64))[0, 0], atol=2e-6)


def _loss_and_grads(m, betas, pose, trans, cv, cj, device):
    """Tape gradients of L = sum(cv * verts) + sum(cj * joints)."""
    wp = warp()
    tape = wp.Tape()
    with tape:
        verts, joints, inputs, _ = _pipeline(m, betas, pose, trans, device, grad=True)
    # the hand-written adjoints are recorded as functions, Warp's automatic ones as kernel launches
    assert any(callable(entry) for entry in tape.launches)
    verts.grad = wp.array(cv.astype(np.float32), dtype=wp.vec3, device=device)
    joints.grad = wp.array(cj.astype(np.float32), dtype=wp.vec3, device=device)
    tape.backward()
    return [a.grad.numpy().astype(np.float64).reshape(b.shape) for a, b in zip(inputs, (betas, pose, trans))]


def _fd(m, betas, pose, trans, cv, cj, eps=1e-6):
    """Float64 central differences of the reference for every input entry."""
    def L(b, p, t):
        v, j = _ref(m, b, p, t)
        return float((cv * v).sum() + (cj * j).sum())

    return central_differences(L, betas, pose, trans, eps)


@pytest.mark.parametrize("batch", [1, 2])
def test_adjoints_match_central_differences(device, rng, batch):
    m = ref.random_model(rng, n_vertices=24, n_hidden=6, n_joints=5, n_shape=3)
    S, J, V = m["components"].shape[0], len(m["parents"]), m["skin_indices"].shape[0]
    betas = rng.normal(size=(batch, S))
    pose = rng.normal(scale=0.7, size=(batch, J, 3))
    trans = rng.normal(size=(batch, 3))
    cv, cj = rng.normal(size=(batch, V, 3)), rng.normal(size=(batch, J, 3))
    got = _loss_and_grads(m, betas, pose, trans, cv, cj, device)
    want = _fd(m, betas, pose, trans, cv, cj)
    for name, g, w in zip(("shape", "pose", "translation"), got, want):
        assert _grad_ok(g, w), f"{name}: max err {np.abs(g - w).max():.3g} (scale {np.abs(w).max():.3g})"
    # negative controls: the same check must reject plausible gradient bugs
    g_shape, g_pose, g_trans = got
    assert not _grad_ok(2.0 * g_shape, want[0])  # factor of two
    swapped = g_pose.copy()
    swapped[:, [1, 2]] = swapped[:, [2, 1]]  # gradient credited to the wrong joint
    assert not _grad_ok(swapped, want[1])
    assert not _grad_ok(g_pose[..., ::-1], want[1])  # axis components reversed
    assert not _grad_ok(g_trans + 0.05 * np.abs(want[2]).max(), want[2])  # small bias


def test_adjoint_at_zero_pose(device, rng):
    """The rest pose is where fitting starts: the Taylor branch of Rodrigues must give the right gradient."""
    m = ref.random_model(rng, n_vertices=16, n_hidden=4, n_joints=4, n_shape=2)
    S, J, V = m["components"].shape[0], len(m["parents"]), m["skin_indices"].shape[0]
    betas, pose, trans = rng.normal(size=(1, S)), np.zeros((1, J, 3)), np.zeros((1, 3))
    cv, cj = rng.normal(size=(1, V, 3)), rng.normal(size=(1, J, 3))
    got = _loss_and_grads(m, betas, pose, trans, cv, cj, device)
    want = _fd(m, betas, pose, trans, cv, cj)
    assert _grad_ok(got[1], want[1])
    assert not _grad_ok(0.5 * got[1], want[1])


def test_launcher_validation(device, rng):
    wp = warp()
    m = ref.random_model(rng)
    S, N = m["components"].shape[:2]
    with pytest.raises(ShapeError, match="'shape'"):
        ops.blend_shapes(m["mean"], m["components"], np.zeros((1, S + 1)), device=device)
    with pytest.raises(ShapeError, match="'shape'"):
        ops.blend_shapes(m["mean"], m["components"], np.full((1, S), np.nan), device=device)
    with pytest.raises(ShapeError, match="dtype"):
        ops.blend_shapes(m["mean"], m["components"], wp.zeros((1, S), dtype=wp.float64, device=device),
                         device=device)
    rest = ops.blend_shapes(m["mean"], m["components"], np.zeros((1, S)), device=device)
    with pytest.raises(ShapeError, match="'indices'"):
        ops.regress_points(rest, np.array([[N]], np.int32), np.ones((1, 1)), device=device)
    J = len(m["parents"])
    J0 = ops.regress_points(rest, m["joint_indices"], m["joint_weights"], device=device)
    with pytest.raises(ShapeError, match="'parents'"):
        ops.forward_kinematics(np.zeros((1, J, 3)), J0, np.arange(J), np.zeros((1, 3)), device=device)
    with pytest.raises(ShapeError, match="'rest_joints'"):
        ops.forward_kinematics(np.zeros((2, J, 3)), J0, m["parents"], np.zeros((2, 3)), device=device)
    rot, pos = ops.forward_kinematics(np.zeros((1, J, 3)), J0, m["parents"], np.zeros((1, 3)), device=device)
    with pytest.raises(ShapeError, match="'skin_indices'"):
        ops.skin(rest, J0, rot, pos, np.full((3, 4), J, np.int32), np.ones((3, 4)) / 4, device=device)
    with pytest.raises(ShapeError, match="'skin_weights'"):
        ops.skin(rest, J0, rot, pos, m["skin_indices"], np.ones((2, 4)), device=device)


def _wide_model(extra=2):
    """The packaged model with ``extra`` more shape components (copies of its first ones) than the fused kernels
    hold: ``BodyModel.forward_warp`` takes the staged launchers for it."""
    from warpfit.body.model import DEFAULT_PATH, BodyModel

    with np.load(DEFAULT_PATH, allow_pickle=False) as z:
        arrays = {key: z[key] for key in z.files}
    for key in ("components", "std", "explained_variance", "explained_variance_ratio"):
        arrays[key] = np.concatenate([arrays[key], arrays[key][:extra]])
    model = BodyModel(arrays, "<wide>")
    assert model.num_shape > ops.FUSED_MAX_SHAPE
    return model


def test_real_model_directional_derivatives_staged(device):
    """A model wider than the fused kernels (staged path): tape directional derivatives vs float64 central
    differences of BodyModel.forward."""
    _real_model_directional(device, _wide_model(), fused=False)


def test_adjoint_pose_only(device, rng):
    """Shape held fixed (no gradient buffers upstream of the skeleton): pose and translation grads still right."""
    wp = warp()
    m = ref.random_model(rng, n_vertices=16, n_hidden=4, n_joints=4, n_shape=2)
    S, J, V = m["components"].shape[0], len(m["parents"]), m["skin_indices"].shape[0]
    betas, pose, trans = rng.normal(size=(1, S)), rng.normal(size=(1, J, 3)), rng.normal(size=(1, 3))
    cv = rng.normal(size=(1, V, 3))
    tape = wp.Tape()
    with tape:
        verts, _, (sh, po, tr), rest = _pipeline(m, betas, pose, trans, device, grad=(False, True, True))
    assert sh.grad is None and rest.grad is None
    tape.backward(grads={verts: wp.array(cv.astype(np.float32), dtype=wp.vec3, device=device)})
    want = _fd(m, betas, pose, trans, cv, np.zeros((1, J, 3)))
    assert _grad_ok(po.grad.numpy().reshape(pose.shape), want[1])
    assert _grad_ok(tr.grad.numpy().reshape(trans.shape), want[2])
    assert not _grad_ok(po.grad.numpy().reshape(pose.shape)[:, ::-1], want[1])


def test_model_array_gradients(device, rng):
    """Gradients w.r.t. the model's own arrays (mean, components, skinning weights), which the hand-written
    adjoints do not cover, take Warp's generated adjoints: float64 central differences of the reference."""
    wp = warp()
    m = ref.random_model(rng, n_vertices=10, n_hidden=3, n_joints=4, n_shape=2)
    S, J, V = m["components"].shape[0], len(m["parents"]), m["skin_indices"].shape[0]
    # no translation: the kernels add it with every weight, the reference once (the same for rows summing to one,
    # not for their derivatives w.r.t. a single weight)
    betas, pose, trans = rng.normal(size=(1, S)), rng.normal(size=(1, J, 3)), np.zeros((1, 3))
    cv = rng.normal(size=(1, V, 3))
    arrays = [wp.array(m[key].astype(np.float32), dtype=dt, device=device, requires_grad=True)
              for key, dt in (("mean", wp.vec3), ("components", wp.vec3), ("skin_weights", wp.float32))]
    tape = wp.Tape()
    with tape:
        sh = wp.array(betas.astype(np.float32), dtype=wp.float32, device=device)
        po = wp.array(pose.astype(np.float32), dtype=wp.vec3, device=device)
        tr = wp.array(trans.astype(np.float32), dtype=wp.vec3, device=device)
        rest = ops.blend_shapes(arrays[0], arrays[1], sh, device=device)
        J0 = ops.regress_points(rest, m["joint_indices"], m["joint_weights"], device=device)
        rot, pos = ops.forward_kinematics(po, J0, m["parents"], tr, device=device)
        verts = ops.skin(rest, J0, rot, pos, m["skin_indices"], arrays[2], device=device)
    assert not any(callable(entry) for entry in tape.launches)  # no hand-written adjoint recorded
    tape.backward(grads={verts: wp.array(cv.astype(np.float32), dtype=wp.vec3, device=device)})

    def L(mean, comps, sw):
        v, _ = ref.lbs(betas, pose, trans, mean, comps, m["joint_indices"], m["joint_weights"], m["parents"],
                       m["skin_indices"], sw)
        return float((cv * v).sum())

    x0 = [m["mean"], m["components"], m["skin_weights"]]
    eps = 1e-6
    for k, arr in enumerate(arrays):
        want = np.zeros_like(x0[k])
        for idx in np.ndindex(want.shape):
            xp = [x.copy() for x in x0]
            xm = [x.copy() for x in x0]
            xp[k][idx] += eps
            xm[k][idx] -= eps
            want[idx] = (L(*xp) - L(*xm)) / (2 * eps)
        got = arr.grad.numpy().astype(np.float64).reshape(want.shape)
        if k == 2:  # a zero weight is no influence in the kernel (skipped): its gradient is left at 0
            keep = x0[2] != 0
            got, want = got[keep], want[keep]
        assert _grad_ok(got, want), f"array {k}: max err {np.abs(got - want).max():.3g}"
        assert not _grad_ok(1.1 * got, want)  # negative control
