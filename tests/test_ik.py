"""Pose initialisation (warpfit.fitting.ik): IK recovers known poses of the body model from its own canonical joints,
elbows and knees bend the anatomical way, the silhouette cost tells an assignment from its mirror."""

import numpy as np
import pytest

from warpfit.errors import InputError, ShapeError
from warpfit.fitting.ik import _HINGES, _SOLVED_3DOF, _Skeleton, choose_assignment, init_pose, make_score_fn


@pytest.fixture(scope="module")
def model():
    from warpfit.body.model import BodyModel

    return BodyModel.load()


def _random_ik_pose(model, rng, bend=True):
    """A pose in IK's own parameterisation (what it can represent exactly): root anywhere, spine a little,
    shoulders/hips freely, hinge elbows/knees (anatomical side only when ``bend``)."""
    sk = _Skeleton(model, None, False)
    v = np.zeros(sk.n_params)
    k = 0
    for n in _SOLVED_3DOF:
        scale = {"pelvis": 1.5, "left_shoulder": 0.7, "right_shoulder": 0.7, "left_hip": 0.4, "right_hip": 0.4}
        v[k:k + 3] = rng.normal(0.0, scale.get(n, 0.08), 3)
        k += 3
    for n in _HINGES:
        v[k] = rng.uniform(0.1, 1.6) if bend else 0.0
        k += 1
    v[k:k + 3] = rng.uniform(-0.5, 0.5, 3)
    pose, trans, _a, hinge = sk.unpack(v)
    return pose, trans, hinge


def _joint_errors(a: dict, b: dict) -> np.ndarray:
    return np.array([np.linalg.norm(a[n] - b[n]) for n in b])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_pose(model, seed):
    rng = np.random.default_rng(seed)
    shape = rng.normal(0.0, 0.7, model.num_shape)
    pose, trans, hinge = _random_ik_pose(model, rng)
    gt = model.forward(shape=shape, pose=pose, translation=trans).canonical_joints
    r = init_pose(model, gt, shape=shape, fit_shape=False)
    e = _joint_errors(r.joints, gt)
    assert e.max() < 0.01, f"max joint error {e.max():.4f} m"
    assert r.joint_error_m < 0.005
    # the returned parameters reproduce the returned joints through the model itself
    again = model.forward(shape=r.shape, pose=r.pose, translation=r.translation).canonical_joints
    assert _joint_errors(again, r.joints).max() < 1e-6
    for n in _HINGES:
        assert abs(r.hinge_angles[n] - hinge[n]) < 0.15, n


def test_height_component(model):
    """From the mean body, IK finds the stature component of a taller body (and its joints)."""
    rng = np.random.default_rng(5)
    pose, trans, _ = _random_ik_pose(model, rng)
    sk = _Skeleton(model, None, True)
    shape = np.zeros(model.num_shape)
    shape[sk.height_component] = 1.5
    gt = model.forward(shape=shape, pose=pose, translation=trans).canonical_joints
    r = init_pose(model, gt)
    assert abs(r.extra["shape_delta_sigma"] - 1.5) < 0.25
    assert r.joint_error_m < 0.01
    r0 = init_pose(model, gt, fit_shape=False)  # negative control: no shape, clearly worse
    assert r0.joint_error_m > 2 * r.joint_error_m


def test_elbows_and_knees_bend_the_right_way(model):
    """Bent elbows and knees from the synth pose builder (not IK's parameterisation), with 2 cm noise."""
    from warpfit.body.poses import make_pose, with_yaw

    rng = np.random.default_rng(3)
    for kind in ("elbows_bent", "crouch"):
        pose, angles = make_pose(model, kind, rng)
        gt = model.forward(pose=with_yaw(pose, 2.0), translation=[0.1, -0.2, 0.0]).canonical_joints
        noisy = {n: p + rng.normal(0.0, 0.02, 3) for n, p in gt.items()}
        r = init_pose(model, noisy)
        joints = ("left_elbow", "right_elbow") if kind == "elbows_bent" else ("left_knee", "right_knee")
        for j in joints:
            want = np.radians(angles[j])
            assert r.hinge_angles[j] > 0.5 * want, (kind, j, r.hinge_angles[j], want)
        assert r.joint_error_m < 0.03
        # the forearm / shin really points the anatomical way: in front of (behind) the upper limb
        out = model.forward(shape=r.shape, pose=r.pose, translation=r.translation)
        fwd = (np.array([np.sin(2.0), -np.cos(2.0), 0.0]))  # the body's front after the 2 rad yaw
        if kind == "elbows_bent":
            assert (out.canonical_joints["left_wrist"] - out.canonical_joints["left_elbow"]) @ fwd > 0.1
        else:
            assert (out.canonical_joints["left_ankle"] - out.canonical_joints["left_knee"]) @ fwd < 0.0


def test_straight_limbs_stay_straight(model):
    rng = np.random.default_rng(9)
    pose, trans, _ = _random_ik_pose(model, rng, bend=False)
    gt = model.forward(pose=pose, translation=trans).canonical_joints
    noisy = {n: p + rng.normal(0.0, 0.015, 3) for n, p in gt.items()}
    r = init_pose(model, noisy)
    assert min(r.hinge_angles.values()) > -0.15  # never folded the wrong way past straight


def _mirror(joints):
    out = {}
    for n, p in joints.items():
        m = n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")
        out[m] = p
    return out


def test_choose_assignment_tells_the_mirror(model):
    """The mirrored assignment (left/right swapped) explains the silhouettes worse; the true one is chosen."""
    from warpfit.capture.cameras import look_at
    from warpfit.ops import rasterize_masks
    from warpfit.body.poses import make_pose, with_yaw

    rng = np.random.default_rng(11)
    pose, _ = make_pose(model, "stride", rng)
    body = model.forward(pose=with_yaw(pose, 0.7), translation=[0.0, 0.0, 0.0])
    cams = [look_at(f"c{i}", [3.5 * np.cos(a), 3.5 * np.sin(a), 1.4], [0, 0, 0.9], width=96, height=96, focal=110.0)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 4, endpoint=False) + 0.3)]
    masks = rasterize_masks(body.vertices, model.faces, cams)
    true = body.canonical_joints
    for common in (0, 2):
        index, results, scores = choose_assignment(model, [_mirror(true), true], cams, masks, scale=1,
                                                   common_shape=common)
        assert index == 1, scores
        assert scores[0] > scores[1] + 0.02
        assert results[1].joint_error_m < 0.02
        if common == 0:
            first = scores
    # the score_fn hook gives the same numbers as the first pass (each candidate fits its own stature)
    sf = make_score_fn(model, cams, masks, scale=1)
    assert abs(sf(true) - first[1]) < 1e-6 and len(sf.results) == 1


def test_choose_assignment_common_shape(model):
    """The best ``common_shape`` candidates are solved again with one body shape (the median of their
    stature components) and rank before the others; without it each keeps the stature it fitted."""
    from warpfit.capture.cameras import look_at
    from warpfit.ops import rasterize_masks

    rng = np.random.default_rng(5)
    shape = np.zeros(model.num_shape)
    body = model.forward(shape=shape, translation=[0.0, 0.0, 0.0])
    cams = [look_at(f"c{i}", [3.5 * np.cos(a), 3.5 * np.sin(a), 1.4], [0, 0, 0.9], width=64, height=64, focal=75.0)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 3, endpoint=False))]
    masks = rasterize_masks(body.vertices, model.faces, cams)
    true = body.canonical_joints
    # candidates: the truth, the truth scaled about the feet (a taller / a shorter body), the mirror
    feet = 0.5 * (true["left_ankle"] + true["right_ankle"])
    tall = {n: feet + 1.06 * (p - feet) for n, p in true.items()}
    short = {n: feet + 0.95 * (p - feet) + rng.normal(0, 0.005, 3) for n, p in true.items()}
    cands = [tall, true, short, _mirror(true)]
    i0, r0, s0 = choose_assignment(model, cands, cams, masks, scale=1, common_shape=0)
    i3, r3, s3 = choose_assignment(model, cands, cams, masks, scale=1, common_shape=3)
    assert i0 == int(np.argmin(s0)) and i3 == int(np.argmin(s3))
    top = [int(i) for i in np.argsort(s0, kind="stable")[:3]]
    for i in top:  # re-scored with one shape: the score differs from the first pass's
        assert r3[i].extra["first_score"] == pytest.approx(s0[i])
        assert r3[i].extra["common_shape_score"] == pytest.approx(s3[i])
    assert any(abs(s3[i] - s0[i]) > 1e-6 for i in top)
    # the results are each candidate's own IK (stature fitted), the same as without the second pass
    for a, b in zip(r0, r3):
        np.testing.assert_allclose(a.shape, b.shape)
    assert set(np.argsort(s3, kind="stable")[:3]) == set(top)
    rest = [i for i in range(4) if i not in top]
    assert all(s3[j] > max(s3[i] for i in top) for j in rest)
    # negative control: without the second pass the statures differ (tall vs short fitted their own)
    stature = [r.extra["shape_delta_sigma"] for r in r0]
    assert max(stature) - min(stature) > 0.3, stature
    # fit_shape=False (a known shape): every candidate keeps the given body, no common-shape pass
    known = np.linspace(-0.5, 0.5, model.num_shape)
    ik, rk, sk = choose_assignment(model, cands, cams, masks, scale=1, common_shape=3, shape=known, fit_shape=False)
    for r in rk:
        np.testing.assert_array_equal(r.shape, known)
        assert "common_shape_score" not in r.extra
    assert ik == int(np.argmin(sk)) and ik != 3  # the mirror still loses
    free = choose_assignment(model, cands, cams, masks, scale=1, common_shape=0, shape=known)[1]
    assert any(not np.allclose(r.shape, known) for r in free)  # negative control: the stature moves


def test_bad_inputs(model):
    with pytest.raises(InputError, match="at least 6"):
        init_pose(model, {"head": np.zeros(3), "neck": np.ones(3)})
    gt = model.forward().canonical_joints
    bad = dict(gt)
    bad["head"] = np.array([np.nan, 0.0, 0.0])
    with pytest.raises(ShapeError, match="NaN"):
        init_pose(model, bad)
    with pytest.raises(InputError, match="dict"):
        init_pose(model, [1, 2, 3])
    with pytest.raises(InputError, match="empty"):
        choose_assignment(model, [], [], np.zeros((1, 4, 4), np.uint8))


def test_silhouette_scorer_equals_eq5_of_the_rendered_masks(model):
    """The reusable scorer (observed side made once) gives the exact Eq. 5 of the result's rasterized mesh
    against the downsampled masks, for several results in turn, as a fresh computation does."""
    from warpfit.capture.cameras import look_at
    from warpfit.fitting.ik import SilhouetteScorer
    from warpfit.ops import rasterize_masks, silhouette_cost
    from warpfit.capture.masks import downsample_masks

    cams = [look_at(f"c{i}", [3.0 * np.cos(a), 3.0 * np.sin(a), 1.2], [0, 0, 0.9], width=90, height=70, focal=80.0)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 3, endpoint=False))]
    truth = model.forward(pose=model.pose_preset("apose"))
    masks = rasterize_masks(truth.vertices, model.faces, cams)
    scorer = SilhouetteScorer(model, cams, masks, scale=2, device="cpu")
    obs = downsample_masks(masks, 2)
    values = []
    for pose in (model.pose_preset("apose"), model.pose_preset("tpose"), model.pose_preset("rest")):
        r = init_pose(model, {k: v for k, v in model.forward(pose=pose).canonical_joints.items()})
        out = model.forward(shape=r.shape, pose=r.pose, translation=r.translation)
        ren = rasterize_masks(out.vertices, model.faces, cams, scale=2)[:, : obs.shape[1], : obs.shape[2]]
        pad = np.zeros(obs.shape, np.uint8)
        pad[:, : ren.shape[1], : ren.shape[2]] = ren
        want = silhouette_cost(pad, obs)[0]
        got = scorer(r)
        assert got == pytest.approx(want, rel=1e-9)
        values.append(got)
    assert values[0] < min(values[1:])  # the observed pose scores best


def test_rodrigues_and_fk_match_references(model):
    # rodrigues with the IK's series threshold (closed form, series near zero) against SciPy, and the level-wise
    # fk against a plain walk down the tree with SciPy rotations
    from scipy.spatial.transform import Rotation

    from warpfit.body.rotations import rodrigues
    from warpfit.fitting.ik import SERIES_BELOW

    rng = np.random.default_rng(7)
    r = np.concatenate([rng.normal(0.0, 1.5, (50, 3)), rng.normal(0.0, 1e-6, (5, 3)), np.zeros((1, 3)),
                        [[np.pi - 1e-3, 0.0, 0.0]]])
    R = rodrigues(r, series_below=SERIES_BELOW)
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    sk = _Skeleton(model, None, True)
    B, J = 3, len(sk.names)
    pose = rng.normal(0.0, 0.4, (B, J, 3))
    trans = rng.normal(0.0, 0.2, (B, 3))
    a = rng.normal(0.0, 0.5, B)
    P, can = sk.fk(pose, trans, a)
    for b in range(B):
        J0 = sk.J0_base + a[b] * sk.dJ
        Rg, Pr = [None] * J, np.zeros((J, 3))
        for j, par in enumerate(sk.parents):
            Rl = Rotation.from_rotvec(pose[b, j]).as_matrix()
            Rg[j] = Rl if par < 0 else Rg[par] @ Rl
            Pr[j] = J0[j] + trans[b] if par < 0 else Pr[par] + Rg[par] @ (J0[j] - J0[par])
        np.testing.assert_allclose(P[b], Pr, atol=1e-12)
        np.testing.assert_allclose(can[b], np.einsum("ck,cka->ca", sk.can_w, Pr[sk.can_idx]), atol=1e-12)
    # negative control: a sign error in one skew entry must fail the comparison
    Rbad = R.copy()
    Rbad[:, 0, 1] *= -1.0
    assert not np.allclose(Rbad[:50], Rotation.from_rotvec(r[:50]).as_matrix(), atol=1e-6)


def _central_differences(f, v, h=1e-6):
    """d f / d v (R, P) of f: (P,) -> (R,) by float64 central differences."""
    cols = []
    for p in range(len(v)):
        e = np.zeros_like(v)
        e[p] = h
        cols.append((f(v + e) - f(v - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("fit_shape", [True, False])
def test_fk_jacobian_matches_central_differences(model, fit_shape):
    """_Skeleton.fk_jacobian (world axes of the left Jacobian crossed with the lever arms) against central
    differences of fk, at general poses and at one below the series threshold; negative control: the axes
    without the parents' rotations fail."""
    from warpfit.fitting.ik import SERIES_BELOW

    sk = _Skeleton(model, None, fit_shape)
    rng = np.random.default_rng(3)
    V = rng.normal(0.0, 0.6, (3, sk.n_params))
    V[2] *= 0.3 * SERIES_BELOW  # every rotation below the series threshold
    can, dcan = sk.fk_jacobian(V)
    for b in range(len(V)):
        num = _central_differences(lambda v: sk.fk(*sk.unpack(v)[:3])[1].ravel(), V[b])
        np.testing.assert_allclose(can[b], sk.fk(*sk.unpack(V[b])[:3])[1], atol=1e-12)
        assert np.abs(dcan[b].reshape(num.shape) - num).max() < 1e-7
    # negative control: the axes left in the joint's rest frame (the parent's global rotation dropped)
    parents = sk._jac_parent
    try:
        sk._jac_parent = np.full_like(parents, -1)
        _, bad = sk.fk_jacobian(V[:1])
    finally:
        sk._jac_parent = parents
    num = _central_differences(lambda v: sk.fk(*sk.unpack(v)[:3])[1].ravel(), V[0])
    assert np.abs(bad[0].reshape(num.shape) - num).max() > 1e-2


def test_ik_residual_jacobian_matches_central_differences(model):
    """The IK's residual Jacobian (joints, priors, twist and hinge limits, shape prior) against central
    differences away from the limits' kinks, with limits active; negative control: a sign flipped on the
    hinge limit's derivative fails."""
    from warpfit.fitting import ik

    sk = _Skeleton(model, None, True)
    rng = np.random.default_rng(4)
    rows = np.arange(16)
    target = rng.normal(0.0, 0.5, (16, 3))
    w = rng.uniform(0.5, 1.5, 16)
    fun = ik._residual_function(sk, rows, target, w)
    v = rng.normal(0.0, 0.4, sk.n_params)
    n3 = 3 * len(_SOLVED_3DOF)
    v[n3:n3 + 2] = (-0.3, 2.9)  # one hinge past straight, one past full flexion
    k = 3 * _SOLVED_3DOF.index("left_shoulder")
    v[k:k + 3] = 1.5 * sk.limb_axis["left_shoulder"]  # a twist past its limit
    r, J = fun(v)
    num = _central_differences(lambda x: fun(x)[0], v)
    assert J.shape == num.shape == (len(r), sk.n_params)
    assert np.abs(J - num).max() < 1e-7
    bad = J.copy()
    hinge_row = 3 * 16 + n3 + 8  # joint rows, rotation priors, 4 twist priors, 4 twist limits: the first hinge
    bad[hinge_row] *= -1.0
    assert np.abs(bad - num).max() > 0.1
