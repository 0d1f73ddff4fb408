"""Synthetic bodies (warpfit.synth.bodies): the in-family body is the model's, an off-family one is smooth,
bounded, deterministic, beyond the PCA, posed by the model's skinning, and written as the capture's truth."""

from __future__ import annotations

import numpy as np
import pytest

from synth_cases import model  # noqa: F401


def _shape(model, seed=5):
    return np.clip(np.random.default_rng(seed).standard_normal(model.num_shape), -2.5, 2.5)


@pytest.fixture(scope="module")
def off(model):
    from warpfit.synth import make_body

    return make_body(model, _shape(model), "offfamily", np.random.default_rng(11))


def test_family_body_is_the_model(model):
    from warpfit.synth import make_body

    b = make_body(model, _shape(model))
    pose = model.pose_preset("apose")
    assert b.offsets is None and b.kind == "family" and b.info == {}
    np.testing.assert_array_equal(b.forward(pose, [0.1, 0.2, 0.0]).vertices,
                                  model.forward(shape=_shape(model), pose=pose, translation=[0.1, 0.2, 0.0]).vertices)


def test_offfamily_is_deterministic_and_changes_with_the_generator(model, off):
    from warpfit.synth import make_body

    again = make_body(model, _shape(model), "offfamily", np.random.default_rng(11))
    other = make_body(model, _shape(model), "offfamily", np.random.default_rng(12))
    np.testing.assert_array_equal(again.offsets, off.offsets)
    assert again.info == off.info
    assert np.abs(other.offsets - off.offsets).max() > 0.005


def test_offsets_are_bounded_smooth_and_spare_the_feet(model, off):
    from warpfit.synth.bodies import _edge_graph, _joint_weight, vertex_normals

    d = np.linalg.norm(off.offsets, axis=1)
    assert off.info["offset_rms_m"] > 0.003 and d.max() < 0.08  # centimetres, not decimetres
    rest = model.rest_vertices(_shape(model))
    feet = rest[:, 2] < 0.03
    assert d[feet].max() < 0.002  # the body still stands on its feet
    # smooth along the surface: the height along the normals changes slowly between neighbouring vertices
    # (hands aside: their fingers are drawn together, not along the normals); white noise of the same size fails
    _, edges = _edge_graph(rest, model.faces)
    h = np.einsum("vc,vc->v", off.offsets, vertex_normals(rest, model.faces))
    body = _joint_weight(model, ["left_wrist", "right_wrist"]) == 0
    e = edges[body[edges].all(axis=1)]
    length = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)

    def slope(x):
        return np.percentile(np.abs(x[e[:, 0]] - x[e[:, 1]]) / length, 99)

    assert slope(h) < 0.6
    assert slope(np.random.default_rng(0).standard_normal(len(h)) * h.std()) > 2.0


def test_offsets_are_beyond_the_pca(model, off):
    """The point of an off-family body: what remains after the best fit of all the model's components."""
    C = (model.components * model.shape_std[:, None, None]).reshape(model.num_shape, -1).T
    coef, *_ = np.linalg.lstsq(C, off.offsets.ravel(), rcond=None)
    resid = np.linalg.norm((off.offsets.ravel() - C @ coef).reshape(-1, 3), axis=1)
    assert resid.mean() > 0.003
    # negative control: an in-family change of shape is fully explained
    delta = (model.rest_vertices(_shape(model) + 0.5) - model.rest_vertices(_shape(model))).ravel()
    coef, *_ = np.linalg.lstsq(C, delta, rcond=None)
    assert np.abs(delta - C @ coef).max() < 1e-6


def test_offsets_are_skinned_with_the_body(model, off):
    """Zero pose: the rest vertices; a pelvis rotation: the whole deformed body turned rigidly about the pelvis."""
    from warpfit.body.rotations import rodrigues

    t = np.array([0.3, -0.2, 0.01])
    np.testing.assert_allclose(off.forward(None, t).vertices, off.rest_vertices() + t, atol=1e-12)
    pose = model.zero_pose()
    pose[0] = [0.2, -0.4, 1.1]
    R = rodrigues(pose[:1])[0]
    pelvis = model.rest_joints(off.shape)[0]
    want = (off.rest_vertices() - pelvis) @ R.T + pelvis + t
    np.testing.assert_allclose(off.forward(pose, t).vertices, want, atol=1e-9)
    bent = model.pose_preset("apose")
    fam = model.forward(shape=off.shape, pose=bent).vertices
    assert np.abs(off.forward(bent).vertices - fam).max() > 0.01  # the offsets go with the limbs


def test_capture_of_an_offfamily_body(tmp_path, model):
    import trimesh

    from ref_synth import read_cameras_json, render_silhouette
    from synth_cases import _iou, _read_mask
    from warpfit.synth import make_capture, synthesize

    fam = make_capture(seed=3, cameras=2, size=96, device="cpu", model=model)
    cap = make_capture(seed=3, cameras=2, size=96, device="cpu", model=model, body="offfamily")
    g = cap.gt[0]
    assert "body" not in fam.gt[0].params and "body" not in fam.info
    assert g.params["body"]["kind"] == "offfamily" == cap.info["body"]["kind"]
    assert g.params["shape"] == fam.gt[0].params["shape"] and g.params["pose"] == fam.gt[0].params["pose"]
    assert np.abs(g.vertices - fam.gt[0].vertices).max() > 0.01
    assert abs(g.vertices[:, 2].min()) < 1e-9  # on the floor
    out = synthesize(tmp_path / "cap", cameras=2, size=128, seed=3, device="cpu", model=model, body="offfamily")
    mesh = trimesh.load(out / "gt" / "000000" / "body.ply", process=False)
    for name, cam in sorted(read_cameras_json(out / "cameras.json").items()):
        ref = render_silhouette(mesh.vertices, mesh.faces, cam)
        assert _iou(_read_mask(out / "masks" / name / "000000.png"), ref) >= 0.99


def test_bad_body_kind_and_cli(tmp_path):
    from warpfit.cli import main
    from warpfit.errors import InputError
    from warpfit.synth import make_capture

    with pytest.raises(InputError, match="offfamily"):
        make_capture(seed=0, cameras=1, size=64, body="alien")
    out = tmp_path / "cli"
    assert main(["synth", str(out), "--cameras", "1", "--size", "64", "--body", "offfamily", "--device", "cpu"]) == 0
    assert (out / "gt" / "000000" / "body.ply").is_file()
    assert main(["synth", str(tmp_path / "bad"), "--size", "64", "--body", "alien", "--device", "cpu"]) == 2
