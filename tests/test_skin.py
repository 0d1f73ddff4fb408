"""Body model kernels (warpfit.kernels.skin via warpfit.ops.skin) against the NumPy smplx-order reference."""

import importlib

import numpy as np
import pytest

import ref_skin as ref
from warpfit.errors import ShapeError
from warpfit.runtime import warp

ops = importlib.import_module("warpfit.ops.skin")  # the module (warpfit.ops.skin may name the launcher)


def _pipeline(m, betas, pose, trans, device, grad=False):
    """Kernels: (B, S), (B, J, 3), (B, 3) NumPy -> (verts, joints, canonical-ish) Warp arrays + inputs."""
    wp = warp()
    g = (grad,) * 3 if isinstance(grad, bool) else grad
    sh = wp.array(betas.astype(np.float32), dtype=wp.float32, device=device, requires_grad=g[0])
    po = wp.array(pose.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=g[1])
    tr = wp.array(trans.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=g[2])
    rest = ops.blend_shapes(m["mean"], m["components"], sh, device=device)
    J0 = ops.regress_points(rest, m["joint_indices"], m["joint_weights"], device=device)
    rot, pos = ops.forward_kinematics(po, J0, m["parents"], tr, device=device)
    verts = ops.skin(rest, J0, rot, pos, m["skin_indices"], m["skin_weights"], device=device)
    return verts, pos, (sh, po, tr), rest


def _ref(m, betas, pose, trans):
    return ref.lbs(betas, pose, trans, m["mean"], m["components"], m["joint_indices"], m["joint_weights"],
                   m["parents"], m["skin_indices"], m["skin_weights"])


def _rel_err(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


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

    out = []
    for k, x in enumerate((betas, pose, trans)):
        g = np.zeros_like(x)
        for idx in np.ndindex(x.shape):
            args = [betas.copy(), pose.copy(), trans.copy()]
            args[k][idx] += eps
            lp = L(*args)
            args[k][idx] -= 2 * eps
            g[idx] = (lp - L(*args)) / (2 * eps)
        out.append(g)
    return out


def _grad_ok(g, g_ref, rtol=2e-3):
    scale = max(np.abs(g_ref).max(), 1e-9)
    return bool(np.all(np.abs(g - g_ref) <= rtol * scale + rtol * np.abs(g_ref)))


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


def _real_model_directional(device, model, fused):
    wp = warp()
    rng = np.random.default_rng(7)
    a = rng.normal(size=model.num_shape)
    p = model.pose_preset("apose") + rng.normal(scale=0.2, size=(model.num_joints, 3))
    t = rng.normal(size=3)
    cv = rng.normal(size=(model.num_vertices, 3))
    cc = rng.normal(size=(16, 3))
    sh = wp.array(a.astype(np.float32), dtype=wp.float32, device=device, requires_grad=True)
    po = wp.array(p.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=True)
    tr = wp.array(t.astype(np.float32)[None], dtype=wp.vec3, device=device, requires_grad=True)
    tape = wp.Tape()
    with tape:
        verts, joints, can = model.forward_warp(sh, po, tr, device)
    # the path forward_warp took: the fused one records its backward as one function, the staged one kernels too
    assert (len(tape.launches) == 1 and callable(tape.launches[0])) == fused
    # seed in place: the outputs are views of batched arrays, so assign into .grad rather than replacing it
    verts.grad.assign(wp.array(cv.astype(np.float32), dtype=wp.vec3, device=device))
    can.grad.assign(wp.array(cc.astype(np.float32), dtype=wp.vec3, device=device))
    tape.backward()
    grads = [sh.grad.numpy(), po.grad.numpy(), tr.grad.numpy()[0]]

    def L(a_, p_, t_):
        o = model.forward(a_, p_, t_)
        return float((cv * o.vertices).sum() + (cc * o.canonical).sum())

    eps = 1e-6
    for k, (x, g) in enumerate(zip((a, p, t), grads)):
        for _ in range(2):
            d = rng.normal(size=x.shape)
            args_p, args_m = [a, p, t], [a, p, t]
            args_p[k], args_m[k] = x + eps * d, x - eps * d
            fd = (L(*args_p) - L(*args_m)) / (2 * eps)
            an = float((g * d).sum())
            assert abs(an - fd) <= 2e-3 * abs(fd) + 1e-3, f"input {k}: tape {an} vs fd {fd}"
            assert abs(1.1 * an - fd) > 2e-3 * abs(fd) + 1e-3  # negative control: 10% off must fail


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


# --- fused path (ops.posed_body) -----------------------------------------------------------------------------
def _canonical_rows(rng, J, C=5, K=2):
    idx = np.stack([rng.choice(J, K, replace=False) for _ in range(C)]).astype(np.int32)
    w = rng.random((C, K))
    w[0, 1:] = 0.0  # a one-joint row, as the real model's
    return idx, w / w.sum(1, keepdims=True)


def _fused(m, betas, pose, trans, device, grad=False, canonical=None):
    """ops.posed_body on NumPy inputs -> (verts, joints, canonical) Warp arrays + the input arrays."""
    wp = warp()
    g = (grad,) * 3 if isinstance(grad, bool) else grad
    sh = wp.array(betas.astype(np.float32), dtype=wp.float32, device=device, requires_grad=g[0])
    po = wp.array(pose.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=g[1])
    tr = wp.array(trans.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=g[2])
    jm, jc = ops.joint_regression(m["mean"], m["components"], m["joint_indices"], m["joint_weights"])
    ci, cw = canonical if canonical is not None else (None, None)
    out = ops.posed_body(sh, po, tr, m["mean"], m["components"], jm, jc, m["parents"], m["skin_indices"],
                         m["skin_weights"], ci, cw, device=device)
    return out, (sh, po, tr)


def _ref_full(m, betas, pose, trans, canonical):
    v, j = _ref(m, betas, pose, trans)
    ci, cw = canonical
    return v, j, np.einsum("ck,bckx->bcx", cw, j[:, ci])


@pytest.mark.parametrize("batch", [1, 3])
def test_fused_matches_reference(device, rng, batch):
    m = ref.random_model(rng)
    S, J = m["components"].shape[0], len(m["parents"])
    can = _canonical_rows(rng, J)
    betas, pose = rng.normal(size=(batch, S)), rng.normal(scale=0.8, size=(batch, J, 3))
    trans = rng.normal(size=(batch, 3))
    (verts, joints, canonical), _ = _fused(m, betas, pose, trans, device, canonical=can)
    rv, rj, rc = _ref_full(m, betas, pose, trans, can)
    assert verts.shape == (batch, m["skin_indices"].shape[0]) and canonical.shape == (batch, len(can[0]))
    assert _rel_err(verts.numpy(), rv) <= 1e-5
    assert _rel_err(joints.numpy(), rj) <= 1e-5
    assert _rel_err(canonical.numpy(), rc) <= 1e-5
    # no canonical rows: an empty (B, 0) output
    (_, _, c0), _ = _fused(m, betas, pose, trans, device)
    assert c0.shape == (batch, 0)


def _fused_loss_and_grads(m, betas, pose, trans, cv, cj, cc, can, device, grad=True, repeat=False):
    """Tape gradients of L = sum(cv * verts) + sum(cj * joints) + sum(cc * canonical) on the fused path."""
    wp = warp()
    tape = wp.Tape()
    with tape:
        (verts, joints, canonical), inputs = _fused(m, betas, pose, trans, device, grad=grad, canonical=can)
    assert len(tape.launches) == 1 and callable(tape.launches[0])  # one recorded backward, no kernel adjoints
    verts.grad = wp.array(cv.astype(np.float32), dtype=wp.vec3, device=device)
    joints.grad.assign(wp.array(cj.astype(np.float32), dtype=wp.vec3, device=device))
    canonical.grad.assign(wp.array(cc.astype(np.float32), dtype=wp.vec3, device=device))
    tape.backward()
    got = [None if a.grad is None else a.grad.numpy().astype(np.float64).reshape(b.shape)
           for a, b in zip(inputs, (betas, pose, trans))]
    if repeat:  # the same gradients again after tape.zero (the backward's workspace cleans itself)
        for a in inputs:
            if a.grad is not None:
                a.grad.zero_()
        tape.backward()
        again = [None if a.grad is None else a.grad.numpy().astype(np.float64).reshape(b.shape)
                 for a, b in zip(inputs, (betas, pose, trans))]
        return got, again
    return got


def _fd_full(m, betas, pose, trans, cv, cj, cc, can, eps=1e-6):
    def L(b, p, t):
        v, j, c = _ref_full(m, b, p, t, can)
        return float((cv * v).sum() + (cj * j).sum() + (cc * c).sum())

    out = []
    for k, x in enumerate((betas, pose, trans)):
        g = np.zeros_like(x)
        for idx in np.ndindex(x.shape):
            args = [betas.copy(), pose.copy(), trans.copy()]
            args[k][idx] += eps
            lp = L(*args)
            args[k][idx] -= 2 * eps
            g[idx] = (lp - L(*args)) / (2 * eps)
        out.append(g)
    return out


def _small_case(rng, batch, pose_scale=0.7, n_shape=3):
    m = ref.random_model(rng, n_vertices=24, n_hidden=6, n_joints=5, n_shape=n_shape)
    S, J, V = m["components"].shape[0], len(m["parents"]), m["skin_indices"].shape[0]
    can = _canonical_rows(rng, J, C=3)
    x = (rng.normal(size=(batch, S)), rng.normal(scale=pose_scale, size=(batch, J, 3)), rng.normal(size=(batch, 3)))
    c = (rng.normal(size=(batch, V, 3)), rng.normal(size=(batch, J, 3)), rng.normal(size=(batch, 3, 3)))
    return m, can, x, c


@pytest.mark.parametrize("batch", [1, 2])
def test_fused_adjoints_match_central_differences(device, rng, batch):
    m, can, (betas, pose, trans), (cv, cj, cc) = _small_case(rng, batch)
    got, again = _fused_loss_and_grads(m, betas, pose, trans, cv, cj, cc, can, device, repeat=True)
    want = _fd_full(m, betas, pose, trans, cv, cj, cc, can)
    for name, g, w, g2 in zip(("shape", "pose", "translation"), got, want, again):
        assert _grad_ok(g, w), f"{name}: max err {np.abs(g - w).max():.3g} (scale {np.abs(w).max():.3g})"
        np.testing.assert_array_equal(g2, g)  # fixed-order sums, no float atomics: the same bits every run
    g_shape, g_pose, g_trans = got
    assert not _grad_ok(2.0 * g_shape, want[0])
    swapped = g_pose.copy()
    swapped[:, [1, 2]] = swapped[:, [2, 1]]
    assert not _grad_ok(swapped, want[1])
    assert not _grad_ok(g_pose[..., ::-1], want[1])
    assert not _grad_ok(g_trans + 0.05 * np.abs(want[2]).max(), want[2])
    # a canonical row's adjoint dropped: the check must see it
    got_nc = _fused_loss_and_grads(m, betas, pose, trans, cv, cj, 0.0 * cc, can, device)
    assert not _grad_ok(got_nc[1], want[1])


@pytest.mark.parametrize("scale", [0.0, 1e-4, 0.05, 2.0])
def test_fused_adjoint_rotation_branches(device, rng, scale):
    """Rodrigues' adjoint on each branch: Taylor (t^2 < 1e-6, the rest pose), series (t < 0.1), closed form."""
    m, can, (betas, _, trans), (cv, cj, cc) = _small_case(rng, 1, n_shape=2)
    J = len(m["parents"])
    axes = rng.normal(size=(1, J, 3))
    pose = scale * axes / np.linalg.norm(axes, axis=2, keepdims=True)
    got = _fused_loss_and_grads(m, betas, pose, trans, cv, cj, cc, can, device)
    want = _fd_full(m, betas, pose, trans, cv, cj, cc, can)
    assert _grad_ok(got[1], want[1]), f"max err {np.abs(got[1] - want[1]).max():.3g}"
    assert not _grad_ok(0.5 * got[1], want[1])
    assert not _grad_ok(got[1] + 0.05 * np.abs(want[1]).max(), want[1])


def test_fused_partial_requires_grad(device, rng):
    """Only some inputs with gradients: shape only, then pose + translation only."""
    m, can, (betas, pose, trans), (cv, cj, cc) = _small_case(rng, 2)
    want = _fd_full(m, betas, pose, trans, cv, cj, cc, can)
    g = _fused_loss_and_grads(m, betas, pose, trans, cv, cj, cc, can, device, grad=(True, False, False))
    assert g[1] is None and g[2] is None and _grad_ok(g[0], want[0])
    assert not _grad_ok(1.1 * g[0], want[0])
    g = _fused_loss_and_grads(m, betas, pose, trans, cv, cj, cc, can, device, grad=(False, True, True))
    assert g[0] is None and _grad_ok(g[1], want[1]) and _grad_ok(g[2], want[2])


def test_fused_tile_blocks(rng, monkeypatch):
    """Several threads per block on the CPU (cooperative tile reduction + padding), as on the GPU."""
    wp = warp()
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    monkeypatch.setattr(ops, "ENTRY_PAD", 8)
    monkeypatch.setattr(ops, "ENTRY_BLOCK", 4)
    m, can, (betas, pose, trans), (cv, cj, cc) = _small_case(rng, 2)
    got = _fused_loss_and_grads(m, betas, pose, trans, cv, cj, cc, can, "cpu")
    want = _fd_full(m, betas, pose, trans, cv, cj, cc, can)
    for g, w in zip(got, want):
        assert _grad_ok(g, w)
    assert not _grad_ok(got[0] * 1.05, want[0])


def test_fused_launcher_validation(device, rng):
    m = ref.random_model(rng)
    S, J = m["components"].shape[0], len(m["parents"])
    jm, jc = ops.joint_regression(m["mean"], m["components"], m["joint_indices"], m["joint_weights"])
    args = dict(mean=m["mean"], components=m["components"], joint_mean=jm, joint_components=jc,
                parents=m["parents"], skin_indices=m["skin_indices"], skin_weights=m["skin_weights"], device=device)
    z = (np.zeros((1, S)), np.zeros((1, J, 3)), np.zeros((1, 3)))
    with pytest.raises(ShapeError, match="'parents'"):
        ops.posed_body(*z, **{**args, "parents": np.arange(J)})
    with pytest.raises(ShapeError, match="'shape'"):
        ops.posed_body(np.zeros((1, 21)), z[1], z[2], **{**args, "components": np.zeros((21, len(m["mean"]), 3)),
                                                         "joint_components": np.zeros((21, J, 3))})
    with pytest.raises(ShapeError, match="'translation'"):
        ops.posed_body(z[0], z[1], np.zeros((2, 3)), **args)
    with pytest.raises(ShapeError, match="'canonical_indices'"):
        ops.posed_body(*z, **args, canonical_indices=np.full((1, 2), J, np.int32), canonical_weights=np.ones((1, 2)))
    with pytest.raises(ShapeError, match="'joint_components'"):
        ops.posed_body(*z, **{**args, "joint_components": jc[:, :-1]})


def test_real_model_fused_matches_staged(device):
    """The packaged model: BodyModel.forward_warp (fused, its shape count fits) against ops.staged_body on the
    same device arrays, same values and gradients (1e-4)."""
    wp = warp()
    from warpfit.body.model import BodyModel

    model = BodyModel.load()
    assert model.num_shape <= ops.FUSED_MAX_SHAPE
    rng = np.random.default_rng(11)
    B = 2
    a = rng.normal(size=(B, model.num_shape))
    p = model.pose_preset("apose")[None] + rng.normal(scale=0.3, size=(B, model.num_joints, 3))
    t = rng.normal(size=(B, 3))
    seeds = [rng.normal(size=(B, n, 3)).astype(np.float32) for n in (model.num_vertices, model.num_joints, 16)]
    d = model.device_arrays(device)

    def staged(sh, po, tr, device):
        return ops.staged_body(sh, po, tr, d["mean"], d["components"], d["joint_indices"], d["joint_weights"],
                               d["parents"], d["skin_indices"], d["skin_weights"], d["canonical_indices"],
                               d["canonical_weights"], device=device)

    res = {}
    for path, forward in (("staged", staged), ("fused", model.forward_warp)):
        ins = [wp.array(x.astype(np.float32), dtype=dt, device=device, requires_grad=True)
               for x, dt in ((a, wp.float32), (p, wp.vec3), (t, wp.vec3))]
        tape = wp.Tape()
        with tape:
            outs = forward(*ins, device=device)
        for o, s in zip(outs, seeds):
            o.grad.assign(wp.array(s, dtype=wp.vec3, device=device))
        tape.backward()
        res[path] = [o.numpy() for o in outs] + [x.grad.numpy() for x in ins]
    names = ("vertices", "joints", "canonical", "shape grad", "pose grad", "translation grad")
    for name, x, y in zip(names, res["staged"], res["fused"]):
        assert _rel_err(y, x) <= (1e-5 if "grad" not in name else 1e-4), name
    assert _rel_err(1.01 * res["fused"][4], res["staged"][4]) > 1e-4  # negative control for the tolerance


def test_fused_tape_zero_clears_every_gradient(device, rng):
    wp = warp()
    m, can, (betas, pose, trans), (cv, cj, cc) = _small_case(rng, 2)
    tape = wp.Tape()
    with tape:
        outs, ins = _fused(m, betas, pose, trans, device, grad=True, canonical=can)
    grads = []
    for _ in range(2):
        for o, c in zip(outs, (cv, cj, cc)):
            o.grad.assign(wp.array(c.astype(np.float32), dtype=wp.vec3, device=device))
        tape.backward()
        grads.append([a.grad.numpy().copy() for a in ins])
        assert all(np.abs(g).max() > 0 for g in grads[-1])
        tape.zero()
        for a in list(ins) + list(outs):
            assert not np.any(a.grad.numpy()), "tape.zero left a gradient"
    for g0, g1 in zip(*grads):  # float32 atomics add in another order on a GPU (seen: 1.1e-6 relative)
        np.testing.assert_allclose(g1, g0, rtol=1e-5, atol=1e-7)


def test_real_model_directional_derivatives_fused(device):
    """The same float64 central-difference check on the packaged model, whose shape count fits the fused path."""
    from warpfit.body.model import BodyModel

    _real_model_directional(device, BodyModel.load(), fused=True)


def test_fused_shape_limit_matches_the_kernels():
    """The host-side limit that routes wider models to the staged path is the kernels' slot count."""
    import importlib

    from warpfit.kernels import skin as k

    assert importlib.import_module("warpfit.ops.skin").FUSED_MAX_SHAPE == int(k.SHAPE_SLOTS)
