"""Shared by test_skin.py and test_skin_fused.py."""

import importlib

import numpy as np

import ref_skin as ref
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


def _grad_ok(g, g_ref, rtol=2e-3):
    scale = max(np.abs(g_ref).max(), 1e-9)
    return bool(np.all(np.abs(g - g_ref) <= rtol * scale + rtol * np.abs(g_ref)))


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


def central_differences(L, betas, pose, trans, eps=1e-6):
    """float64 central differences of the scalar L(betas, pose, trans) w.r.t. each of its three arguments."""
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
