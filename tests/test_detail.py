"""The detail layer: the rest-offset kernel and its adjoint, forward_warp's offset path, the control basis and its
prior, and a small fit (warpfit.fitting.detail)."""

import importlib

import numpy as np
import pytest
from pipeline_standins import FAST, cap_dir, standin, synth_cap  # noqa: F401  (fixtures)

from warpfit.body.model import BodyModel
from warpfit.errors import InputError, ShapeError
from warpfit.fitting import detail as D
from warpfit.ops.rest_offsets import add_rest_offsets
from warpfit.runtime import warp

skin_ops = importlib.import_module("warpfit.ops.skin")


@pytest.fixture(scope="module")
def model():
    return BodyModel.load()


def _ref_add(rest, offsets):
    out = rest.astype(np.float64).copy()
    out[:, : len(offsets)] += offsets
    return out


@pytest.mark.parametrize("batch", [1, 3])
def test_add_rest_offsets_matches_numpy(device, rng, batch):
    wp = warp()
    rest = rng.normal(size=(batch, 9, 3))
    offs = rng.normal(size=(7, 3))
    out = add_rest_offsets(wp.array(rest.astype(np.float32), dtype=wp.vec3, device=device),
                           wp.array(offs.astype(np.float32), dtype=wp.vec3, device=device))
    np.testing.assert_allclose(out.numpy(), _ref_add(rest, offs), rtol=1e-6, atol=1e-6)
    with pytest.raises(ShapeError, match="offsets"):
        add_rest_offsets(rest[:, :5], offs, device=device)


def test_add_rest_offsets_adjoint_central_differences(device, rng):
    """The hand-written adjoint against float64 central differences of the NumPy reference, with a negative
    control; the batch sum is in a fixed order, so two backward passes agree bit for bit."""
    wp = warp()
    B, N, V = 3, 9, 7
    rest = rng.normal(size=(B, N, 3))
    offs = rng.normal(size=(V, 3))
    cv = rng.normal(size=(B, N, 3))

    def L(r, o):
        return float((cv * _ref_add(r, o)).sum())

    grads = []
    for _ in range(2):
        r_wp = wp.array(rest.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=True)
        o_wp = wp.array(offs.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=True)
        tape = wp.Tape()
        with tape:
            out = add_rest_offsets(r_wp, o_wp)
        out.grad.assign(cv.astype(np.float32))
        tape.backward()
        grads.append((r_wp.grad.numpy().astype(np.float64), o_wp.grad.numpy().astype(np.float64)))
    assert all(np.array_equal(a, b) for a, b in zip(*grads))
    eps = 1e-6
    for k, (x, g) in enumerate(zip((rest, offs), grads[0])):
        for _ in range(3):
            d = rng.normal(size=x.shape)
            args_p, args_m = [rest, offs], [rest, offs]
            args_p[k], args_m[k] = x + eps * d, x - eps * d
            fd = (L(*args_p) - L(*args_m)) / (2 * eps)
            an = float((g * d).sum())
            assert abs(an - fd) <= 1e-4 * abs(fd) + 1e-5, f"input {k}: tape {an} vs fd {fd}"
            assert abs(1.1 * an - fd) > 1e-4 * abs(fd) + 1e-5  # negative control: 10% off must fail


def _state(model, rng):
    a = rng.normal(size=model.num_shape)
    p = model.pose_preset("apose") + rng.normal(scale=0.2, size=(model.num_joints, 3))
    t = rng.normal(size=3)
    d = rng.normal(scale=0.01, size=(model.num_vertices, 3))
    return a, p, t, d


def test_forward_warp_offsets_match_numpy_and_central_differences(device, model):
    """Values against the float64 NumPy forward; tape gradients of offsets, shape, pose and translation against
    its central differences (directional), with a negative control."""
    wp = warp()
    rng = np.random.default_rng(3)
    a, p, t, d = _state(model, rng)
    cv = rng.normal(size=(model.num_vertices, 3))
    cc = rng.normal(size=(16, 3))
    args = [wp.array(a.astype(np.float32), dtype=wp.float32, device=device, requires_grad=True),
            wp.array(p.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=True),
            wp.array(t.astype(np.float32)[None], dtype=wp.vec3, device=device, requires_grad=True),
            wp.array(d.astype(np.float32), dtype=wp.vec3, device=device, requires_grad=True)]
    tape = wp.Tape()
    with tape:
        verts, joints, can = model.forward_warp(*args[:3], device, rest_offsets=args[3])
    ref = model.forward(a, p, t, rest_offsets=d)
    np.testing.assert_allclose(verts.numpy(), ref.vertices, atol=2e-5)
    np.testing.assert_allclose(joints.numpy(), ref.joints, atol=2e-5)
    np.testing.assert_allclose(joints.numpy(), model.forward(a, p, t).joints, atol=2e-5)  # joints unmoved
    verts.grad.assign(cv.astype(np.float32))
    can.grad.assign(cc.astype(np.float32))
    tape.backward()
    grads = [args[0].grad.numpy(), args[1].grad.numpy(), args[2].grad.numpy()[0], args[3].grad.numpy()]

    def L(*x):
        o = model.forward(*x[:3], rest_offsets=x[3])
        return float((cv * o.vertices).sum() + (cc * o.canonical).sum())

    eps = 1e-6
    x0 = [a, p, t, d]
    for k, g in enumerate(grads):
        dirn = rng.normal(size=x0[k].shape)
        xp, xm = list(x0), list(x0)
        xp[k], xm[k] = x0[k] + eps * dirn, x0[k] - eps * dirn
        fd = (L(*xp) - L(*xm)) / (2 * eps)
        an = float((g * dirn).sum())
        assert abs(an - fd) <= 2e-3 * abs(fd) + 1e-3, f"input {k}: tape {an} vs fd {fd}"
        assert abs(1.1 * an - fd) > 2e-3 * abs(fd) + 1e-3  # negative control: 10% off must fail


def test_no_offset_path_is_the_fused_one_bit_for_bit(device, model):
    wp = warp()
    a, p, t, _ = _state(model, np.random.default_rng(5))
    sh = wp.array(a.astype(np.float32)[None], dtype=wp.float32, device=device)
    po = wp.array(p.astype(np.float32)[None], dtype=wp.vec3, device=device)
    tr = wp.array(t.astype(np.float32)[None], dtype=wp.vec3, device=device)
    dv = model.device_arrays(device)
    direct = skin_ops.posed_body(sh, po, tr, dv["mean"], dv["components"], dv["joint_mean"], dv["joint_components"],
                                 dv["parents"], dv["skin_indices"], dv["skin_weights"], dv["canonical_indices"],
                                 dv["canonical_weights"], device=device)
    via = model.forward_warp(sh, po, tr, device)
    for x, y in zip(direct, via):
        assert np.array_equal(x.numpy(), y.numpy())
    zero = wp.zeros(model.num_vertices, dtype=wp.vec3, device=device)
    np.testing.assert_allclose(model.forward_warp(sh, po, tr, device, rest_offsets=zero)[0].numpy(),
                               via[0].numpy(), atol=2e-5)
    with pytest.raises(ShapeError, match="rest_offsets"):
        model.forward(a, p, t, rest_offsets=np.zeros((5, 3)))
    with pytest.raises(ShapeError, match="rest_offsets"):
        model.forward_warp(sh, po, tr, device, rest_offsets=wp.zeros(5, dtype=wp.vec3, device=device))


def test_basis_is_a_smooth_partition_of_unity(model):
    b = D.detail_basis(model.mean_vertices, model.faces, key=model.fingerprint)
    V, C = b.basis.shape
    assert V == model.num_vertices and 300 < C < 2000
    np.testing.assert_allclose(np.asarray(b.basis.sum(1)).ravel(), 1.0, atol=1e-9)
    assert b.basis.min() >= 0.0
    # smooth: a smooth 1 cm field sampled at the controls comes back close to itself at every vertex (a partition
    # of unity reproduces constants exactly and smooth fields up to its support); one control alone cannot make a
    # spike (its weight is shared with its neighbours')
    v = model.mean_vertices

    def field(p):
        return 0.01 * np.sin(2 * np.pi * p[:, 2]) * np.cos(2 * np.pi * p[:, 0])

    err = np.abs(b.basis @ field(v[b.controls]) - field(v))
    assert err.mean() < 0.05 * 0.01 and err.max() < 0.4 * 0.01
    c = np.zeros(C)
    c[C // 2] = 0.03
    assert (b.basis @ c).max() < 0.03 - 0.01
    assert D.detail_basis(model.mean_vertices, model.faces, key=model.fingerprint) is b  # cached


def test_prior_and_bound(model, rng):
    b = D.detail_basis(model.mean_vertices, model.faces, key=model.fingerprint)
    C = b.basis.shape[1]
    assert D.prior(b, np.zeros(C), 1.0)[0] == 0.0
    # a constant 1 cm layer costs the weight (no gradient energy)
    f, _ = D.prior(b, np.full(C, D.SIGMA), 2.0)
    assert f == pytest.approx(2.0, rel=1e-6)
    c = rng.normal(scale=0.01, size=C)
    _, g = D.prior(b, c, 1e-3)
    dirn = rng.normal(size=C)
    eps = 1e-7
    fd = (D.prior(b, c + eps * dirn, 1e-3)[0] - D.prior(b, c - eps * dirn, 1e-3)[0]) / (2 * eps)
    assert float(g @ dirn) == pytest.approx(fd, rel=1e-5)
    assert float(1.1 * g @ dirn) != pytest.approx(fd, rel=1e-5)  # negative control
    n = D.vertex_normals(model.mean_vertices, model.faces)
    offs, _ = D.offsets_of(b, n, np.full(C, 10.0))
    assert np.linalg.norm(offs, axis=1).max() <= D.BOUND + 1e-12
    # outward normals: the mean body's volume grows under a positive layer
    def volume(v):
        f = model.faces
        return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)

    v = model.mean_vertices
    assert volume(v + 0.005 * n) > volume(v) > 0.0


@pytest.fixture(scope="module")
def offfamily_fit(model, synth_device):
    """A small off-family scene fitted with the true pose and shape (the detail layer's own job)."""
    from warpfit.capture.views import Views
    from warpfit.fitting.model_objective import ModelObjective
    from warpfit.synth import make_capture

    cap = make_capture(seed=1001, cameras=6, size=160, body="offfamily", device=synth_device)
    g = cap.gt[0]
    views = Views(tuple(cap.cameras), cap.masks[0])
    mo = ModelObjective(model, list(views.cameras), views.masks, device=synth_device, robust="huber",
                        robust_scale=4.0)
    params = (np.asarray(g.params["shape"]), np.asarray(g.params["pose"]), np.asarray(g.params["translation"]))
    return mo, params, g, views


def _surface(model, verts, g):
    """Mean vertex distance to the truth (same topology; cheaper than the exact surface distance)."""
    return float(np.linalg.norm(verts - g.vertices, axis=1).mean())


def test_fit_detail_explains_an_offfamily_body(model, offfamily_fit):
    """From the true in-family pose and shape, the layer lowers E_smooth and the surface error; a prior weight
    that forbids it (negative control) leaves the body as it was."""
    mo, params, g, _ = offfamily_fit
    before = _surface(model, mo.vertices(*params).numpy().astype(np.float64), g)
    fit, do = D.fit_detail(mo, *params, max_iter=10, rounds=1)
    after = _surface(model, do.vertices(fit.coeffs).numpy().astype(np.float64), g)
    assert fit.smooth_end < 0.7 * fit.smooth_start
    assert after < 0.88 * before
    assert np.linalg.norm(fit.offsets, axis=1).max() <= D.BOUND
    stiff, do2 = D.fit_detail(mo, *params, weight=1e3, max_iter=3, rounds=1)
    assert np.abs(stiff.offsets).max() < 1e-3
    assert _surface(model, do2.vertices(stiff.coeffs).numpy().astype(np.float64), g) > 0.95 * before
    with pytest.raises(InputError, match="weight"):
        D.fit_detail(mo, *params, weight=-1.0)


def test_view_agreement_counts_the_views_that_pull_alike():
    """One view alone or two pulling against each other: 0; two alike: 1/2; four alike: 3/4 (identity basis)."""
    import scipy.sparse as sp

    b = D.DetailBasis(basis=sp.identity(4, format="csr"), gram=sp.identity(4, format="csr"),
                      rough=sp.identity(4, format="csr"), area=1.0, controls=np.arange(4))
    g = np.array([[2.0, 1.0, 1.0, -1.0],
                  [0.0, 1.0, -1.0, -1.0],
                  [0.0, 0.0, 0.0, -1.0],
                  [0.0, 0.0, 0.0, -1.0]])  # (K, V)
    np.testing.assert_allclose(D.view_agreement(b, g), [0.0, 0.5, 0.0, 0.75], atol=1e-12)


def test_view_gradients_sum_to_the_fit_gradient(model, offfamily_fit):
    """Each view's share of dE/du (the projections' adjoint times the image motion per unit u): their sum is the
    tape's gradient; leaving one view out (negative control) is not."""
    mo, params, _, _ = offfamily_fit
    b = D.detail_basis(model.mean_vertices, model.faces, key=model.fingerprint)
    do = D.DetailObjective(mo, b, *params)
    c = np.random.default_rng(2).normal(scale=0.003, size=b.basis.shape[1])
    G = do.view_gradients(c)
    _, grad = do.value_and_grad(c)
    assert G.shape == (len(mo.objective.cameras), model.num_vertices)
    err = np.linalg.norm(b.basis.T @ G.sum(0) - grad) / np.linalg.norm(grad)
    assert err < 2e-3
    assert np.linalg.norm(b.basis.T @ G[1:].sum(0) - grad) / np.linalg.norm(grad) > 0.05


@pytest.fixture(scope="module")
def wobble_fit(model, synth_device):
    """An in-family body seen through the wobble preset (outlines moved in and out per view), the true pose."""
    from warpfit.fitting.model_objective import ModelObjective
    from warpfit.synth import make_capture

    cap = make_capture(seed=1001, cameras=6, size=160, noise="wobble", device=synth_device)
    g = cap.gt[0]
    mo = ModelObjective(model, list(cap.cameras), cap.masks[0], device=synth_device, robust="huber",
                        robust_scale=4.0)
    params = (np.asarray(g.params["shape"]), np.asarray(g.params["pose"]), np.asarray(g.params["translation"]))
    return mo, params, g


def _pull_weighted_agreement(model, mo, params):
    b = D.detail_basis(model.mean_vertices, model.faces, key=model.fingerprint)
    G = D.DetailObjective(mo, b, *params).view_gradients(np.zeros(b.basis.shape[1]))
    pull = np.abs(b.basis.T @ G.sum(0))
    return float((D.view_agreement(b, G) * pull).sum() / pull.sum())


def test_the_views_agree_on_a_body_not_on_mask_noise(model, offfamily_fit, wobble_fit):
    """Off-family detail is pulled alike by the views that see it, wobble is not (0.38-0.39 against 0.19-0.21
    at 160 px); the agreement prior keeps the layer off the wobble: the true in-family body stays within a
    fraction of what the plain layer makes of it."""
    mo, params, g = wobble_fit
    assert _pull_weighted_agreement(model, offfamily_fit[0], offfamily_fit[1]) > 1.5 * _pull_weighted_agreement(
        model, mo, params)
    errs = []
    for agree in (0.0, 100.0):
        fit, do = D.fit_detail(mo, *params, max_iter=10, rounds=1, agree=agree)
        errs.append(_surface(model, do.vertices(fit.coeffs).numpy().astype(np.float64), g))
    assert errs[0] > 5e-4  # the plain layer follows the wobble (the negative control)
    assert errs[1] < 0.5 * errs[0]


def test_fit_views_skips_inconsistent_masks_and_scales_agreement(model, offfamily_fit, monkeypatch):
    """A view whose hull IoU is below the gate: no layer, the reason named; above it the noise level sets the
    agreement prior (exact masks: none)."""
    _, params, _, views = offfamily_fit
    names = list(views.names)
    ious = {n: 0.999 for n in names}
    offs, info = D.fit_views(model, views, params, hull_iou={**ious, names[2]: 0.95})
    assert offs is None and not info["kept"] and names[2] in info["skipped"]
    assert f"below {D.GATE_HULL_IOU:g}" in info["skipped"]
    seen = []

    class Stop(Exception):
        pass

    def spy(mo, *a, agree, **k):
        seen.append(agree)
        raise Stop

    monkeypatch.setattr(D, "fit_detail", spy)
    for hull in (ious, {**ious, names[0]: 0.983}, None):
        with pytest.raises(Stop):
            D.fit_views(model, views, params, hull_iou=hull)
    assert seen[0] == 0.0 and seen[2] == 0.0
    assert seen[1] == pytest.approx(D.AGREE * (0.017 - D.NOISE_FLOOR) / 0.01)


def test_a_model_objective_with_a_detail_layer(model, offfamily_fit):
    """ModelObjective(rest_offsets=...): the tracked frames' objective poses the sequence's detailed body."""
    from warpfit.fitting.model_objective import ModelObjective

    mo, params, _, views = offfamily_fit
    offs = np.random.default_rng(4).normal(scale=0.005, size=(model.num_vertices, 3))
    with_layer = ModelObjective(model, list(views.cameras), views.masks, robust="huber", robust_scale=4.0,
                                rest_offsets=offs, device=mo.device)
    body = model.forward(*params, rest_offsets=offs)
    np.testing.assert_allclose(with_layer.vertices(*params).numpy(), body.vertices, atol=2e-5)
    assert np.abs(mo.vertices(*params).numpy() - body.vertices).max() > 1e-3  # without it: the plain body
    with pytest.raises(ShapeError, match="rest_offsets"):
        ModelObjective(model, list(views.cameras), views.masks, rest_offsets=offs[:10], device=mo.device)


def test_fit_frame_ends_with_the_detail_phase(model, offfamily_fit, synth_device, monkeypatch):
    from warpfit.fitting.optimize import fit_frame

    real = D.fit_detail
    monkeypatch.setattr(D, "fit_detail", lambda *a, **k: real(*a, max_iter=5, rounds=1, **k))  # a short phase
    mo, params, _, views = offfamily_fit
    kw = {"init": params, "schedule": [("pose", 1)], "max_iter": 2, "device": synth_device, "objectives": {1: mo}}
    res = fit_frame(model, views, detail=1e-3, **kw)
    assert [r.phase for r in res.history] == ["pose", "detail"]
    assert res.rest_offsets.shape == (model.num_vertices, 3) and np.abs(res.rest_offsets).max() > 1e-3
    body = model.forward(res.shape, res.pose, res.translation, rest_offsets=res.rest_offsets)
    np.testing.assert_allclose(res.vertices, body.vertices, atol=2e-5)
    assert res.eq5 == pytest.approx(res.history[-1].eq5_end)
    with pytest.raises(InputError, match="detail"):
        fit_frame(model, views, detail=-1.0, **kw)


def test_the_pipeline_carries_one_detailed_body(standin, cap_dir, tmp_path, monkeypatch, model):
    """Option detail: fitted once on the first frame (stand-in), carried to the tracked frame, in the meshes, in
    OUT/<frame>/rest_offsets.npy named by params.json, read back on resume and by the motion export."""
    import dataclasses
    import json

    import warpfit
    from warpfit import fileio
    from warpfit.output.motion import read_motion
    from warpfit.output.motion.gltf import build_glb

    offs = np.tile([0.0, 0.0, 0.01], (model.num_vertices, 1))
    calls = []

    def fake(model_, views, params, *, weight, device=None, hull_iou=None):
        calls.append((weight, sorted(hull_iou)))
        return offs.copy(), {"smooth": 1.0, "eq5": 0.05, "level": 1, "eq5_before": 0.1, "kept": True}

    monkeypatch.setattr(D, "fit_views", fake)
    out = tmp_path / "out"
    res = warpfit.fit(cap_dir, "0:2", device="cpu", out=out, progress=False, **{**FAST, "detail": True})
    assert [w for w, _ in calls] == [D.DEFAULT_WEIGHT]  # the first frame only, with the hull's IoU per view
    assert calls[0][1] == sorted(res[0].metrics["hull_iou"])
    # the tracked frame's pose fit runs with the sequence's layer, the first frame's without one
    layers = {k: e.get("rest_offsets") for (k, _, _), e in zip(standin["opt"], standin["extra"])}
    assert layers[0] is None and np.array_equal(layers[1], offs)
    for r in res:
        np.testing.assert_array_equal(r.rest_offsets, offs)
        body = model.forward(r.shape, r.pose, r.translation, rest_offsets=offs)
        np.testing.assert_allclose(r.vertices, body.vertices, atol=1e-12)
        d = out / r.folder
        assert json.loads((d / "params.json").read_text())["rest_offsets"] == "rest_offsets.npy"
        np.testing.assert_allclose(np.load(d / "rest_offsets.npy"), offs, atol=1e-7)
        np.testing.assert_allclose(fileio.read_ply(d / "body.ply")[0], body.vertices, atol=1e-5)
    assert "detail" in res[0].metrics["objective"] and "detail" in res[0].metrics["timings_s"]
    again = warpfit.fit(cap_dir, "0:2", device="cpu", out=out, progress=False, resume=True, **{**FAST, "detail": True})
    np.testing.assert_allclose(again[1].rest_offsets, offs, atol=1e-7)
    np.testing.assert_allclose(again[1].vertices, res[1].vertices, atol=1e-6)
    motion = read_motion(out, model)
    np.testing.assert_allclose(motion.rest_offsets, offs, atol=1e-7)
    assert build_glb(motion) != build_glb(dataclasses.replace(motion, rest_offsets=None))
    plain = warpfit.fit(cap_dir, "0:1", device="cpu", out=tmp_path / "plain", progress=False, **FAST)
    assert plain[0].rest_offsets is None and not (tmp_path / "plain" / "000000" / "rest_offsets.npy").exists()
    assert "rest_offsets" not in json.loads((tmp_path / "plain" / "000000" / "params.json").read_text())
    with pytest.raises(InputError, match="detail"):
        warpfit.fit(cap_dir, "0:1", device="cpu", progress=False, **{**FAST, "detail": "yes"})
