"""The smooth silhouette objective's adjoints against float64 central differences (with negative controls), and the
fit path's static check for floating-point atomics."""

import numpy as np
import pytest
from warpfit.capture.cameras import look_at
from warpfit.fitting.objective import (
    signed_distance,
)

import ref_objective as ref
from objective_scenes import _grad_error, _ring, _scene, _wp  # noqa: F401

# --- adjoints ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("robust,dist,one_sided", [("l2", None, True), ("l2", None, False),
                                                   ("huber", [0.08, -0.02, 0.001, 0.002, 0.0], True),
                                                   ("gm", None, False)])
def test_vertex_gradient_matches_float64_central_differences(device, robust, dist, one_sided):
    V, F, cams, obs, obj = _scene(device, n_cams=2, robust=robust, robust_scale=1.0, dist=dist, one_sided=one_sided)
    e, g = obj.value_and_grad(V)
    sel = obj.selection()
    args = (cams, obj.dist.numpy().astype(float), obj.weights_np.astype(float), sel, obj.edges_np)
    kw = dict(robust=robust, scale=1.0, one_sided=one_sided)

    def f(x):
        return ref.objective(x, *args, **kw)[0]

    used = np.unique(np.concatenate([obj.edges_np[o].ravel() for o in sel["outline"]]))
    idx = (used[:, None] * 3 + np.arange(3)).ravel()
    fd = ref.central_difference(f, V, h=1e-6, indices=idx)
    assert np.abs(g).sum() > 0
    err = _grad_error(g, fd)
    assert err < 2e-3, err
    # negative controls: the same check rejects a gradient off by a factor 2, and one with the image-to-model
    # term's sign flipped (its share computed from the reference's own split)
    assert _grad_error(2 * g, fd) > 0.5

    def f_i2m(x):
        return ref.objective(x, *args, **kw)[2].sum()

    fd_i2m = ref.central_difference(f_i2m, V, h=1e-6, indices=idx)
    assert _grad_error(g - 2 * fd_i2m, fd) > 0.1
    # frozen evaluation reproduces the value (the selection is what central differences hold fixed)
    assert obj.value(V, frozen=True) == pytest.approx(e, rel=1e-6)


def test_value_and_gradient_repeat_to_the_bit(device):
    """No floating-point atomics anywhere in the terms: two evaluations at the same vertices give the same bits
    (on a GPU a float atomic add sums in arrival order, and the fit's optimiser then drifts apart)."""
    V, F, cams, obs, obj = _scene(device, n_cams=3, robust="huber", robust_scale=1.0)
    e1, g1 = obj.value_and_grad(V)
    terms1 = obj.terms()
    e2, g2 = obj.value_and_grad(V)
    assert e1 == e2 and np.abs(g1).sum() > 0
    np.testing.assert_array_equal(g2, g1)
    for name, t in obj.terms().items():
        np.testing.assert_array_equal(t, terms1[name])


def test_gradient_through_the_body_model(device):
    """End to end: d E_smooth / d (shape, pose, translation) through blend shapes, skinning and projection."""
    from warpfit.body.model import BodyModel
    from warpfit.fitting.model_objective import ModelObjective
    from warpfit.ops import rasterize_masks

    model = BodyModel.load()
    cams = [look_at(f"c{i}", [3.2 * np.cos(a), 3.2 * np.sin(a), 1.2], [0, 0, 0.9], width=56, height=72, focal=60)
            for i, a in enumerate([0.3, 1.9])]
    gt = np.zeros(model.num_shape)
    gt[0] = 1.0
    pose0 = model.pose_preset("apose")
    obs = rasterize_masks(model.forward(gt, pose0).vertices, model.faces, cams)
    mo = ModelObjective(model, cams, obs, device=device)
    a = np.zeros(model.num_shape)
    a[1] = 0.4
    p = pose0 + 0.03
    t = np.array([0.01, -0.01, 0.02])
    e, (ga, gp, gt_) = mo.value_and_grad(a, p, t)
    o = mo.objective
    sel = o.selection()
    args = (cams, o.dist.numpy().astype(float), o.weights_np.astype(float), sel, o.edges_np)

    def f(x):
        s, q, tr = x[:20], x[20:86].reshape(22, 3), x[86:]
        return ref.objective(model.forward(s, q, tr).vertices, *args)[0]

    x = np.concatenate([a, p.ravel(), t])
    idx = list(range(0, 20, 4)) + [20, 22, 20 + 3 * 7 + 1, 20 + 3 * 15, 86, 87, 88]
    fd = ref.central_difference(f, x, h=1e-5, indices=idx)
    g = np.concatenate([ga, gp.ravel(), gt_])
    err = _grad_error(g[idx], fd[idx])
    assert err < 5e-3, err
    assert _grad_error(-g[idx], fd[idx]) > 1.0  # negative control: a sign flip fails
    bad = g[idx].copy()
    bad[-3:] *= 2  # translation gradient doubled
    assert _grad_error(bad, fd[idx]) > 0.05


def test_signed_distance_batch_equals_each_mask(device, rng):
    """A (K, H, W) batch on a device gives each mask's own signed distance (empty and full ones included)."""
    masks = (rng.random((4, 13, 17)) < 0.3).astype(np.uint8)
    masks[1] = 0
    masks[2] = 1
    d = signed_distance(masks, device=device)
    assert d.shape == masks.shape and d.dtype == np.float32
    for k in range(len(masks)):  # each mask alone on the same device (a GPU build may have no CPU JIT)
        np.testing.assert_allclose(d[k], signed_distance(masks[k], device=device), atol=1e-5)


def _float_atomics(kernels):
    """(atomic adds into float arrays as 'kernel: call(array: type)', number of atomic adds seen) in the source
    of Warp ``kernels``."""
    import ast
    import inspect
    import textwrap

    found, seen = [], 0
    for kernel in kernels:
        fn = ast.parse(textwrap.dedent(inspect.getsource(kernel.func))).body[0]
        types = {a.arg: ast.unparse(a.annotation) for a in fn.args.args}
        for node in ast.walk(fn):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            if "atomic" not in node.func.attr or node.func.attr in ("atomic_max", "atomic_min"):
                continue  # max / min are exact in any order
            seen += 1
            target = node.args[0].id
            if not any(t in types[target] for t in ("int32", "int64", "uint")):
                found.append(f"{kernel.func.__name__}: {node.func.attr}({target}: {types[target]})")
    return found, seen


def test_fit_path_kernels_add_no_floats_atomically():
    """The fit repeats to the bit on a GPU only while no kernel on its path adds floating-point values
    atomically (a CUDA atomic add sums in arrival order). A static check of every kernel the objective and the
    fused body model launch: the target of each atomic add must be an integer array. CI has no GPU; this keeps the
    guarantee there."""
    import importlib

    wp = _wp()
    from warpfit.kernels import contour as ks
    from warpfit.kernels import skin as kk

    osk = importlib.import_module("warpfit.ops.skin")  # (warpfit.ops.skin, the attribute, is the launcher)
    from warpfit.body.model import BodyModel

    # the fused body path (the packaged model's shape count fits it): the staged path's generated adjoints scatter
    # atomically
    assert BodyModel.load().num_shape <= osk.FUSED_MAX_SHAPE
    fit_path = [ks.project_vertices_adjoint_kernel, ks.classify_faces, ks.select_outline_edges,
                ks.compact_outline_edges, ks.count_outline_cells, ks.fill_outline_cells, ks.match_contour_points,
                ks.model_to_image_terms, ks.image_to_model_terms, ks.camera_sums_kernel, ks.add_camera_parts_kernel,
                ks.scatter_edge_gradients_kernel, ks.gather_vertex_gradients_kernel,
                kk.posed_joints_kernel, kk.blend_skin_kernel, kk.blend_skin_adjoint_kernel, kk.joint_entry_sums_kernel,
                kk.posed_joints_adjoint_kernel, kk.shape_adjoint_sums_kernel]
    found, seen = _float_atomics(fit_path)
    assert seen >= 4  # the check does see the integer ones (counts, cell fills, the fixed-point sums)
    assert not found, found

    # negative control: a float accumulation by atomic add is caught
    @wp.kernel
    def float_sum(x: wp.array(dtype=float), counts: wp.array(dtype=wp.int32), total: wp.array(dtype=wp.float64)):
        i = wp.tid()
        wp.atomic_add(counts, 0, 1)
        wp.atomic_add(total, 0, wp.float64(x[i]))

    found, seen = _float_atomics([float_sum])
    assert seen == 2 and found == ["float_sum: atomic_add(total: wp.array(dtype=wp.float64))"]
