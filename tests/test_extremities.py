"""Per-vertex saturation of the model-to-image term (hands and feet the masks lose): the kernel against the NumPy
reference, its adjoint against float64 central differences (with negative controls), and fit_frame's
``extremity_scale``."""

import numpy as np
import pytest
from warpfit.errors import InputError, ShapeError
from warpfit.fitting.model_objective import extremity_scales, extremity_skin

import ref_objective as ref
from objective_scenes import _grad_error, _scene


def _saturated_reference(x, obj, sel, edge_s, **kw):
    """E_smooth in float64 with per-edge saturation scales on the model-to-image term: the reference's m2i summed
    over groups of outline edges of one scale (scale > 0: Geman-McClure of that scale, else ``kw``'s robust).
    Returns (total, m2i (K,), i2m (K,))."""
    args = (obj.cameras, obj.dist.numpy().astype(float), obj.weights_np.astype(float))
    _, _, i2m = ref.objective(x, *args, sel, obj.edges_np, **kw)
    K = len(obj.cameras)
    m2i = np.zeros(K)
    for sc in np.unique(np.concatenate([edge_s[o] for o in sel["outline"]])):
        part = {"outline": [o[edge_s[o] == sc] for o in sel["outline"]], "side": sel["side"],
                "points": [np.zeros((0, 2), np.float32)] * K, "match": [np.zeros(0, np.int64)] * K}
        m2i += ref.objective(x, *args, part, obj.edges_np, **(dict(kw, robust="gm", scale=sc) if sc > 0 else kw))[1]
    return m2i.sum() + i2m.sum(), m2i, i2m


def _scales(n, rng, scale):
    return np.where(rng.random(n) < 0.6, scale, 0.0)  # edges with both vertices scaled, and not


@pytest.mark.parametrize("robust,one_sided", [("l2", True), ("huber", False)])
def test_vertex_scales_saturate_model_to_image_against_reference(device, rng, robust, one_sided):
    V, F, cams, obs, obj = _scene(device, n_cams=3, robust=robust, robust_scale=1.5, one_sided=one_sided)
    obj.value(V)
    plain = obj.terms()
    vs = _scales(len(V), rng, 0.7)
    obj.set_vertex_scales(vs)
    e = obj.value(V)
    sel = obj.selection()
    edge_s = obj.edge_scales.numpy().astype(float)
    both = (vs[obj.edges_np[:, 0]] > 0) & (vs[obj.edges_np[:, 1]] > 0)
    np.testing.assert_allclose(edge_s, np.where(both, 0.7, 0.0), rtol=1e-6)
    total, m2i, i2m = _saturated_reference(V, obj, sel, edge_s, robust=robust, scale=1.5, one_sided=one_sided)
    terms = obj.terms()
    np.testing.assert_allclose(terms["model_to_image"], m2i, rtol=2e-3, atol=1e-7)
    np.testing.assert_allclose(terms["image_to_model"], plain["image_to_model"], rtol=1e-6)  # untouched
    assert e == pytest.approx(total, rel=2e-3)
    # Geman-McClure of 0.7 px is below both d^2 and Huber of 1.5 px: never more, less in all
    assert (terms["model_to_image"] <= plain["model_to_image"] * (1 + 1e-6)).all()
    assert terms["model_to_image"].sum() < 0.95 * plain["model_to_image"].sum()
    obj.set_vertex_scales(None)
    obj.value(V)
    np.testing.assert_allclose(obj.terms()["model_to_image"], plain["model_to_image"], rtol=1e-6)


def test_vertex_scaled_gradient_matches_float64_central_differences(device, rng):
    V, F, cams, obs, obj = _scene(device, n_cams=2, robust="huber", robust_scale=1.0)
    obj.set_vertex_scales(_scales(len(V), rng, 0.5))
    _, g = obj.value_and_grad(V)
    sel = obj.selection()
    edge_s = obj.edge_scales.numpy().astype(float)
    assert (edge_s > 0).any() and (edge_s == 0).any()

    def f(x):
        return _saturated_reference(x, obj, sel, edge_s, robust="huber", scale=1.0)[0]

    used = np.unique(np.concatenate([obj.edges_np[o].ravel() for o in sel["outline"]]))
    idx = (used[:, None] * 3 + np.arange(3)).ravel()
    fd = ref.central_difference(f, V, h=1e-6, indices=idx)
    assert np.abs(g).sum() > 0
    assert _grad_error(g, fd) < 2e-3
    # negative controls: the gradient without the scales and a doubled one both fail the same check
    obj.set_vertex_scales(None)
    _, g_plain = obj.value_and_grad(V)
    assert _grad_error(g_plain, fd) > 0.05
    assert _grad_error(2 * g, fd) > 0.5


def test_vertex_scales_reject_bad_input(device):
    V, F, cams, obs, obj = _scene(device, n_cams=1)
    with pytest.raises(ShapeError, match="vertex_scales"):
        obj.set_vertex_scales(np.ones(len(V) + 1))
    with pytest.raises(ShapeError, match="vertex_scales"):
        obj.set_vertex_scales(np.full(len(V), -1.0))


def test_extremity_scales_follow_the_skin():
    from warpfit.body.model import BodyModel

    model = BodyModel.load()
    assert extremity_scales(model, None) is None
    sc = extremity_scales(model, 2.0)
    skin = extremity_skin(model)
    np.testing.assert_array_equal(sc, np.where(skin >= 0.5, 2.0, 0.0))
    dom = model.skin_indices[np.arange(model.num_vertices), np.argmax(model.skin_weights, axis=1)]
    names = model.joint_names
    for j in ("left_wrist", "right_foot", "left_ankle"):
        assert (sc[dom == names.index(j)] == 2.0).all()
    for j in ("pelvis", "head", "spine2", "left_elbow"):
        assert (sc[dom == names.index(j)] == 0.0).all()
    with pytest.raises(InputError, match="extremity_scale"):
        extremity_scales(model, 0.0)


def test_lost_hands_and_feet_drag_the_fit_less(device):
    """Masks without the hands and feet in every view: from the true body, a pose + shape fit whose extremities'
    model-to-image term saturates stays nearer the truth than the plain one (which shrinks and turns the body to
    hide them)."""
    from warpfit.body.model import BodyModel
    from warpfit.capture.cameras import look_at
    from warpfit.capture.views import Views
    from warpfit.fitting.optimize import fit_frame
    from warpfit.ops import rasterize_masks

    model = BodyModel.load()
    cams = [look_at(f"c{i}", [3.2 * np.cos(a), 3.2 * np.sin(a), 1.0], [0, 0, 0.9], width=48, height=64, focal=54)
            for i, a in enumerate(np.linspace(0.3, 0.3 + 2 * np.pi, 4, endpoint=False))]
    shape = np.zeros(model.num_shape)
    shape[:3] = [0.8, -0.5, 0.4]
    pose = model.pose_preset("apose")
    body = model.forward(shape, pose).vertices
    skin = extremity_skin(model)
    kept = model.faces[(skin[model.faces] < 0.5).all(axis=1)]  # the masks lose what is mostly hand or foot
    views = Views(cams, rasterize_masks(body, kept, cams))
    errs = {}
    for scale in (None, 0.5):
        r = fit_frame(model, views, init=(shape, pose, np.zeros(3)), phases=("pose_shape",), pyramid=(1,),
                      max_iter=15, reselect_every=10, device=device, extremity_scale=scale)
        rest = skin < 0.01
        errs[scale] = float(np.linalg.norm(r.vertices[rest] - body[rest], axis=1).mean())
    assert errs[0.5] < 0.6 * errs[None], errs
