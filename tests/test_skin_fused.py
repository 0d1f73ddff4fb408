"""The fused body-model path (ops.posed_body: blend shapes, joints, pose blend, skinning and canonical joints in one
launch) against the NumPy reference and float64 central differences."""

import numpy as np
import pytest

import ref_skin as ref
from warpfit.errors import ShapeError
from warpfit.runtime import warp
from skin_cases import central_differences, _grad_ok, _real_model_directional, _pipeline, _ref, _rel_err, ops  # noqa: F401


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

    return central_differences(L, betas, pose, trans, eps)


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
