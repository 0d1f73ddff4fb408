"""The packaged PCA body model: sanity of the shapes, skeleton, presets, errors, CLI, and the build recipe."""

import json
import os
import time

import numpy as np
import pytest

from warpfit.errors import ModelError, ShapeError
from warpfit.body.model import DEFAULT_PATH, POSES, BodyModel

CANONICAL = ["head", "neck", "thorax", "pelvis", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
             "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
             "right_ankle"]
WHEEL = os.environ.get("WARPFIT_ANNY_WHEEL", "/tmp/wheels/anny-0.6.2-py3-none-any.whl")


@pytest.fixture(scope="module")
def model():
    return BodyModel.load()


def _height(v):
    return float(v[:, 2].max() - v[:, 2].min())


def _edges(faces):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, 1), axis=0)


def _inside_votes(points, vertices, faces, rng, n_rays=9):
    """Ray parity (Moller-Trumbore) along random directions: the fraction of rays with an odd hit count.
    A majority vote tolerates the mesh's small openings (eyes, mouth)."""
    tri = vertices[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    votes = np.zeros(len(points))
    for _ in range(n_rays):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        pv = np.cross(d, e2)
        det = np.einsum("fc,fc->f", e1, pv)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        for i, p in enumerate(points):
            s = p - tri[:, 0]
            u = np.einsum("fc,fc->f", s, pv) * inv
            q = np.cross(s, e1)
            v = (q @ d) * inv
            t = np.einsum("fc,fc->f", e2, q) * inv
            hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
            votes[i] += hit.sum() % 2
    return votes / n_rays


# --- file, sizes, provenance --------------------------------------------------------------------------------
def test_file_size_and_load_time():
    assert os.path.getsize(DEFAULT_PATH) <= 8 * 1024 * 1024
    t0 = time.perf_counter()
    m = BodyModel.load()
    assert time.perf_counter() - t0 < 0.5
    assert m.num_shape == 20


def test_sizes_and_topology(model):
    assert model.num_vertices >= 5000
    assert model.faces.dtype == np.int32 and model.faces.shape[1] == 3
    assert model.faces.min() == 0 and model.faces.max() == model.num_vertices - 1
    assert len(np.unique(model.faces)) == model.num_vertices  # no unreferenced vertices
    assert 20 <= model.num_joints <= 60
    assert len(model.joint_names) == model.num_joints == len(set(model.joint_names))
    assert model.parents[0] == -1 and np.all(model.parents[1:] < np.arange(1, model.num_joints))
    assert model.canonical_names == CANONICAL
    ratio = model.explained_variance_ratio
    assert ratio.shape == (20,) and np.all(np.diff(ratio) <= 0) and 0.9 < ratio.sum() <= 1.0
    assert np.all(np.diff(model.shape_std) <= 0) and np.all(model.shape_std > 0)


def test_skin_weights(model):
    w, idx = model.skin_weights, model.skin_indices
    assert w.shape == idx.shape == (model.num_vertices, 4)
    assert np.all(w >= 0) and np.allclose(w.sum(1), 1.0, atol=1e-5)
    assert idx.min() >= 0 and idx.max() < model.num_joints
    # every joint but the hip-level end effectors drives some vertices
    used = np.unique(idx[w > 0])
    assert len(used) >= model.num_joints - 2


def test_provenance(model):
    prov = model.provenance
    for key in ("wheel_sha256", "seed", "count", "recipe_version", "date", "num_components"):
        assert key in prov
    assert prov["count"] >= 1000 and len(prov["wheel_sha256"]) == 64
    # recipe 2: 60 components stored (fits use the first 20), the local targets of the neck, head and hands too
    assert prov["recipe_version"] == "2" and prov["num_components"] == 60 == BodyModel.load(None, None).num_shape
    assert {"stomach", "breast", "buttocks", "neck", "head", "hands"} <= set(prov["local_groups"])
    assert prov["num_local_pairs"] > 56 and prov["components_dtype"] == "float16"


def test_load_keeps_the_first_components_and_truncated(model):
    """load() keeps the first 20 of the stored components (what fits use); truncated(n) the first n; both share
    the other arrays and evaluate the same body for the same leading coefficients."""
    full = BodyModel.load(shape_components=None)
    assert model.num_shape == 20 < full.num_shape == full.stored_shape == model.stored_shape
    np.testing.assert_array_equal(full.components[:20], model.components)
    np.testing.assert_array_equal(full.shape_std[:20], model.shape_std)
    assert full.truncated(20).fingerprint == model.fingerprint != full.fingerprint
    a = np.random.default_rng(3).normal(size=20)
    pose = model.pose_preset("apose")
    np.testing.assert_allclose(full.forward(np.r_[a, np.zeros(full.num_shape - 20)], pose).vertices,
                               model.forward(a, pose).vertices, atol=1e-12)
    forty = full.truncated(40)
    assert forty.num_shape == 40 and forty.explained_variance_ratio.shape == (40,)
    assert BodyModel.load(shape_components=40).fingerprint == forty.fingerprint
    assert full.num_shape == full.stored_shape  # the source is untouched
    b = np.r_[a, np.random.default_rng(4).normal(size=20)]
    assert np.abs(forty.forward(b, pose).vertices - model.forward(a, pose).vertices).max() > 1e-3
    for bad in (0, full.num_shape + 1):
        with pytest.raises(ModelError, match="shape components"):
            full.truncated(bad)


def test_shape_components_option_is_checked_before_any_work():
    import warpfit
    from warpfit.errors import InputError
    from warpfit.pipeline import FitOptions
    from warpfit.synth import make_capture

    assert FitOptions().shape_components is None and FitOptions(shape_components=40).shape_components == 40
    with pytest.raises(InputError, match="shape_components"):
        FitOptions(shape_components=0)
    cap = make_capture(seed=1, cameras=2, size=64, device="cpu")
    with pytest.raises(InputError, match="'shape_components' is 61 .* holds 60"):
        warpfit.fit(cap, device="cpu", progress=False, shape_components=61, camera_check=False)


# --- the mean body and its variations -----------------------------------------------------------------------
def test_mean_body_placement(model):
    v = model.mean_vertices
    assert 1.60 <= _height(v) <= 1.80
    assert abs(v[:, 2].min()) < 1e-4  # feet on the floor
    J = model.rest_joints()
    pelvis = J[model.joint_index("pelvis")]
    assert np.abs(pelvis[:2]).max() < 1e-4 and 0.8 < pelvis[2] < 1.05
    # faces -y: the toes are in front of (more negative y than) the heels; left is +x
    foot = model.joint_index("left_foot")
    ankle = model.joint_index("left_ankle")
    assert J[foot, 1] < J[ankle, 1]
    assert J[model.joint_index("left_shoulder"), 0] > 0 > J[model.joint_index("right_shoulder"), 0]


def test_mean_body_symmetric(model):
    from scipy.spatial import cKDTree

    v = model.mean_vertices
    mirrored = v * np.array([-1.0, 1.0, 1.0])
    d, _ = cKDTree(v).query(mirrored)
    assert d.max() < 0.005
    J = model.rest_joints()
    for j, name in enumerate(model.joint_names):
        if name.startswith("left_"):
            k = model.joint_index("right_" + name[5:])
            np.testing.assert_allclose(J[j] * [-1, 1, 1], J[k], atol=0.005)


@pytest.mark.parametrize("component", range(5))
@pytest.mark.parametrize("sigma", [-2.0, 2.0])
def test_two_sigma_bodies_plausible(model, component, sigma):
    a = np.zeros(model.num_shape)
    a[component] = sigma
    v = model.rest_vertices(a)
    assert 1.45 <= _height(v) <= 2.05
    assert abs(v[:, 2].min()) < 0.03  # still (nearly) standing on the floor
    e = _edges(model.faces)
    L0 = np.linalg.norm(model.mean_vertices[e[:, 0]] - model.mean_vertices[e[:, 1]], axis=1)
    L = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    assert np.all(L <= 3.0 * L0)
    assert np.all(L >= L0 / 3.0)


@pytest.mark.parametrize("case", ["mean-rest", "plus2-apose", "minus2-tpose"])
def test_canonical_joints_inside_body(model, case):
    rng = np.random.default_rng(3)
    a = np.zeros(model.num_shape)
    pose = "rest"
    if case == "plus2-apose":
        a[:3], pose = 2.0, "apose"
    elif case == "minus2-tpose":
        a[:3], pose = -2.0, "tpose"
    out = model.forward(shape=a, pose=model.pose_preset(pose))
    votes = _inside_votes(out.canonical, out.vertices, model.faces, rng)
    outside = [n for n, f in zip(model.canonical_names, votes) if f < 0.5]
    assert not outside, f"canonical joints outside the body: {outside}"
    # the check can fail: points pushed 30 cm out in front of the body are outside
    far = out.canonical + np.array([0.0, -0.3, 0.0])
    assert np.all(_inside_votes(far, out.vertices, model.faces, rng, n_rays=5) < 0.5)


def test_canonical_joints_follow_skeleton(model):
    rng = np.random.default_rng(1)
    out = model.forward(shape=rng.normal(size=20), pose=rng.normal(scale=0.3, size=(model.num_joints, 3)),
                        translation=[1.0, 2.0, 0.5])
    J = out.joints
    ix = model.joint_index
    np.testing.assert_allclose(out.canonical_joints["thorax"], 0.5 * (J[ix("left_collar")] + J[ix("right_collar")]))
    for name in ("head", "neck", "pelvis", "left_elbow", "right_knee", "left_wrist", "right_ankle", "left_hip"):
        np.testing.assert_allclose(out.canonical_joints[name], J[ix(name)])
    assert out.canonical.shape == (16, 3)
    np.testing.assert_allclose(out.canonical[3], out.canonical_joints["pelvis"])


# --- poses ----------------------------------------------------------------------------------------------
def test_pose_presets(model):
    assert set(POSES) == {"rest", "apose", "tpose"}
    np.testing.assert_array_equal(model.pose_preset("rest"), 0.0)
    ix = model.joint_index
    for name, below in (("tpose", 0.0), ("apose", 35.0)):
        c = model.forward(pose=model.pose_preset(name)).canonical_joints
        for side in ("left", "right"):
            s, e, w = c[f"{side}_shoulder"], c[f"{side}_elbow"], c[f"{side}_wrist"]
            for a, b in ((s, e), (e, w)):  # both segments straight along the wanted direction
                d = (b - a) / np.linalg.norm(b - a)
                ang = np.degrees(np.arcsin(-d[2]))
                assert abs(ang - below) < 1.0 and abs(d[1]) < 0.02
    rest = model.forward().canonical_joints
    d = rest["left_elbow"] - rest["left_shoulder"]
    assert 30 < np.degrees(np.arctan2(d[0], -d[2])) < 55  # MakeHuman's arms hang ~42 deg out
    with pytest.raises(ShapeError, match="unknown pose preset"):
        model.pose_preset("dance")
    assert ix("left_knee") != ix("right_knee")


def test_pose_from_dict_and_axis_convention(model):
    rest = model.forward().joints
    ix = model.joint_index
    p = model.pose_from_dict({"left_knee": [0.8, 0, 0]})
    assert np.count_nonzero(p) == 1 and p[ix("left_knee"), 0] == 0.8
    j = model.forward(pose=p).joints
    assert j[ix("left_ankle"), 1] - rest[ix("left_ankle"), 1] > 0.1  # shin swings back
    np.testing.assert_allclose(j[ix("right_ankle")], rest[ix("right_ankle")])
    j = model.forward(pose=model.pose_from_dict({"left_shoulder": [0, -0.8, 0]})).joints
    assert j[ix("left_elbow"), 2] - rest[ix("left_elbow"), 2] > 0.1  # arm raised sideways
    j = model.forward(pose=model.pose_from_dict({"left_hip": [-0.8, 0, 0]})).joints
    assert j[ix("left_knee"), 1] - rest[ix("left_knee"), 1] < -0.1  # thigh forward
    base = model.pose_preset("apose")
    p2 = model.pose_from_dict({"head": [0, 0, 0.3]}, base=base)
    np.testing.assert_array_equal(p2[ix("left_shoulder")], base[ix("left_shoulder")])
    assert model.pose_to_dict(p2)["head"] == [0, 0, 0.3]
    with pytest.raises(ShapeError, match="unknown joint name 'elbow'"):
        model.pose_from_dict({"elbow": [0, 0, 0]})
    with pytest.raises(ShapeError, match="left_knee"):
        model.pose_from_dict({"left_knee": [0, 0]})


def test_root_rotation_is_about_pelvis(model):
    out = model.forward(pose=model.pose_from_dict({"pelvis": [0.3, -0.2, 1.0]}))
    np.testing.assert_allclose(out.joints[0], model.rest_joints()[0], atol=1e-12)
    r0 = np.linalg.norm(model.mean_vertices - model.rest_joints()[0], axis=1)
    r1 = np.linalg.norm(out.vertices - out.joints[0], axis=1)
    np.testing.assert_allclose(r0, r1, atol=1e-9)  # a rigid rotation of everything


# --- errors ------------------------------------------------------------------------------------------
def test_argument_errors(model):
    J = model.num_joints
    with pytest.raises(ShapeError, match="'shape'.*\\(20,\\)"):
        model.forward(shape=np.zeros(19))
    with pytest.raises(ShapeError, match="'shape'"):
        model.forward(shape=np.full(20, np.nan))
    with pytest.raises(ShapeError, match="'pose'"):
        model.forward(pose=np.zeros((J, 2)))
    bad = np.zeros((J, 3))
    bad[3, 1] = np.inf
    with pytest.raises(ShapeError, match="'pose'"):
        model.forward(pose=bad)
    with pytest.raises(ShapeError, match="'translation'"):
        model.forward(translation=[0, 0])
    with pytest.raises(ShapeError, match="'shape'"):
        model.forward(shape="tall")
    model.forward(pose=np.zeros(3 * J))  # flat pose accepted


def test_model_file_errors(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        BodyModel.load(tmp_path / "nope.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all")
    with pytest.raises(ModelError, match="junk.npz"):
        BodyModel.load(junk)
    partial = tmp_path / "partial.npz"
    np.savez(partial, mean=np.zeros((3, 3)))
    with pytest.raises(ModelError, match="lacks"):
        BodyModel.load(partial)
    with np.load(DEFAULT_PATH) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["components"] = arrays["components"][:, :10]  # truncated
    broken = tmp_path / "broken.npz"
    np.savez(broken, **arrays)
    with pytest.raises(ModelError, match="inconsistent"):
        BodyModel.load(broken)


def test_fingerprint_names_what_shape_coefficients_mean(model, tmp_path):
    """The same arrays give the same fingerprint (a copy of the file, elsewhere); one component changed, or the
    std that scales it, gives another; the skinning weights (not part of a shape's meaning) do not count."""
    with np.load(DEFAULT_PATH) as z:
        arrays = {k: z[k] for k in z.files}
    n = model.num_shape  # load() keeps the first 20 of the file's components
    assert BodyModel(arrays, "copy").truncated(n).fingerprint == model.fingerprint
    for key, change in (("components", lambda a: a.__setitem__((3, 10, 0), a[3, 10, 0] + 1e-3)),
                        ("std", lambda a: a.__setitem__(0, a[0] * 1.01))):
        changed = {k: v.copy() for k, v in arrays.items()}
        change(changed[key])
        assert BodyModel(changed).truncated(n).fingerprint != model.fingerprint, key
    reweighted = {k: v.copy() for k, v in arrays.items()}
    reweighted["skin_weights"] = reweighted["skin_weights"] * 2.0
    assert BodyModel(reweighted).truncated(n).fingerprint == model.fingerprint


# --- the Warp path -----------------------------------------------------------------------------------
def test_warp_forward_matches_numpy(model, device):
    rng = np.random.default_rng(5)
    a = rng.normal(size=20)
    p = model.pose_preset("apose") + rng.normal(scale=0.3, size=(model.num_joints, 3))
    t = np.array([0.3, -0.2, 0.1])
    ref = model.forward(a, p, t)
    got = model.forward(a, p, t, device=device)
    scale = np.abs(ref.vertices).max()
    assert np.abs(got.vertices - ref.vertices).max() <= 1e-5 * scale
    assert np.abs(got.joints - ref.joints).max() <= 1e-5 * scale
    assert np.abs(got.canonical - ref.canonical).max() <= 1e-5 * scale
    w = model.forward(a, p, t, device=device, as_warp=True)
    assert w.vertices.shape == (model.num_vertices,) and w.canonical.shape == (16,)


def test_forward_warp_batched(model, device):
    from warpfit.runtime import warp

    wp = warp()
    rng = np.random.default_rng(6)
    B = 3
    a = rng.normal(size=(B, 20)).astype(np.float32)
    p = rng.normal(scale=0.3, size=(B, model.num_joints, 3)).astype(np.float32)
    t = rng.normal(size=(B, 3)).astype(np.float32)
    v, j, c = model.forward_warp(wp.array(a, dtype=wp.float32, device=device),
                                 wp.array(p, dtype=wp.float32, device=device),  # float32 (B, J, 3) accepted
                                 wp.array(t, dtype=wp.float32, device=device), device)
    assert v.shape == (B, model.num_vertices) and j.shape == (B, model.num_joints) and c.shape == (B, 16)
    for b in range(B):
        ref = model.forward(a[b], p[b], t[b])
        assert np.abs(v.numpy()[b] - ref.vertices).max() < 2e-5
    with pytest.raises(ShapeError, match="'shape'"):
        model.forward_warp(wp.zeros(19, dtype=wp.float32, device=device),
                           wp.zeros(model.num_joints, dtype=wp.vec3, device=device),
                           wp.zeros(1, dtype=wp.vec3, device=device), device)
    with pytest.raises(ShapeError, match="batch sizes differ"):
        model.forward_warp(wp.zeros((2, 20), dtype=wp.float32, device=device),
                           wp.zeros((3, model.num_joints), dtype=wp.vec3, device=device),
                           wp.zeros(2, dtype=wp.vec3, device=device), device)


# --- CLI ---------------------------------------------------------------------------------------------
def test_cli_info_export(tmp_path, capsys):
    from warpfit.cli import main

    assert main(["model", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for key in ("num_shape", "num_vertices", "num_faces", "num_joints", "canonical_joints", "explained_variance",
                "provenance"):
        assert key in info
    assert info["canonical_joints"] == CANONICAL and len(info["explained_variance"]) == info["num_shape"] == 60
    assert info["fit_shape_components"] == 20 and info["file_bytes"] == os.path.getsize(DEFAULT_PATH)
    assert main(["model", "info"]) == 0
    text = capsys.readouterr().out
    assert "60 shape components stored as float16" in text and "fits use the first 20" in text
    assert "local decr|incr pairs" in text and "neck" in text and "MB" in text
    assert info["fingerprint"] == BodyModel.load().fingerprint  # what params.json / summary.json record
    out = tmp_path / "body.ply"
    assert main(["model", "export", str(out), "--shape", "1.5,-1", "--pose", "tpose"]) == 0
    data = out.read_bytes()
    assert data.startswith(b"ply\nformat binary_little_endian 1.0\nelement vertex 13380")
    header_end = data.index(b"end_header\n") + len(b"end_header\n")
    m = BodyModel.load()
    V, F = m.num_vertices, len(m.faces)
    assert len(data) == header_end + 12 * V + 13 * F
    verts = np.frombuffer(data[header_end:header_end + 12 * V], "<f4").reshape(V, 3)
    a = np.zeros(20)
    a[:2] = [1.5, -1]
    np.testing.assert_allclose(verts, m.forward(a, m.pose_preset("tpose")).vertices, atol=1e-6)
    assert main(["model", "export", str(out), "--shape", "1,x"]) == 2
    assert "'--shape'" in capsys.readouterr().err


# --- the recipe --------------------------------------------------------------------------------------
@pytest.mark.skipif(not os.path.isfile(WHEEL), reason=f"anny wheel not found at {WHEEL} (set WARPFIT_ANNY_WHEEL)")
def test_rebuild_small_model_matches_recipe(model, tmp_path):
    from warpfit.body.build import build_model, save_model

    n = 60
    arrays = build_model(WHEEL, count=n, seed=1, num_components=20)
    path = tmp_path / "small.npz"
    save_model(arrays, str(path))
    small = BodyModel.load(path)
    np.testing.assert_array_equal(small.faces, model.faces)
    assert small.joint_names == model.joint_names and small.num_vertices == model.num_vertices
    np.testing.assert_array_equal(small.skin_indices, model.skin_indices)
    prov = small.provenance
    assert prov["count"] == n and prov["seed"] == 1 and prov["recipe_version"] == model.provenance["recipe_version"]
    assert prov["wheel_sha256"] == model.provenance["wheel_sha256"]
    # the mean of n samples lies within ~4 standard errors of the committed mean, vertex by vertex
    comps = model.components * model.shape_std[:, None, None]
    per_vertex_sd = np.sqrt((comps ** 2).sum(0))  # (V, 3)
    err = np.abs(small.mean_vertices - model.mean_vertices)
    assert np.all(err <= 4.5 * per_vertex_sd / np.sqrt(n) + 0.002)
    assert np.median(err) < 0.01
    # the small model's leading components lie in the committed model's 20-D subspace
    Q = model.components.reshape(20, -1)
    for k in range(3):
        c = small.components[k].reshape(-1)
        assert np.linalg.norm(Q @ c) > 0.9, f"component {k} outside the committed subspace"


def test_macro_weights_are_partitions_of_unity():
    """MakeHuman's hat weights: for any adult parameters, the universal targets' weights sum to one, and so do
    the ethnic ones; 18-25 year olds get no 'old' weight, 90 would be all 'old'."""
    from warpfit.body.build import _macro_terms, _sample_params

    rng = np.random.default_rng(0)
    p = _sample_params(rng, 200)
    assert np.all((p["age_years"] >= 18) & (p["age_years"] <= 80))
    assert np.all(p["old"][p["age_years"] <= 25] == 0) and np.all(p["old"] < 1)
    assert np.all((p["stature"] >= 1.48) & (p["stature"] <= 2.0))
    terms = _macro_terms(p)
    uni = sum(w for rel, w, _ in terms if "/universal-" in rel)
    eth = sum(w for rel, w, _ in terms if rel.split("/")[1].split("-")[0] in ("african", "asian", "caucasian"))
    np.testing.assert_allclose(uni, 1.0, atol=1e-12)
    np.testing.assert_allclose(eth, 1.0, atol=1e-12)
    breast = sum(w for rel, w, _ in terms if rel.startswith("breast/"))
    np.testing.assert_allclose(breast, 1.0 - p["gender"], atol=1e-12)  # breast macros are female-only


def test_rest_joints_are_the_regression_of_the_rest_vertices(model):
    """rest_joints uses the regression applied to the mean and the components (joints are linear in the shape);
    it must equal regressing the blended vertices, for any shape."""
    rng = np.random.default_rng(7)
    for a in (np.zeros(model.num_shape), rng.normal(size=model.num_shape), 3.0 * rng.normal(size=model.num_shape)):
        v = model.rest_vertices(a, hidden=True)
        want = np.einsum("jk,jkc->jc", model._reg_w, v[model._reg_idx])
        np.testing.assert_allclose(model.rest_joints(a), want, rtol=0, atol=1e-12)
