"""fit_frame: recovering a known shape and pose from rendered silhouettes; the pyramid's mask downsampling."""

import re

import numpy as np
import pytest

from ref_objective import central_difference
from warpfit.capture.cameras import look_at
from warpfit.errors import InputError, ShapeError
from warpfit.capture.masks import downsample_masks
from warpfit.capture.views import Views
from warpfit.fitting.optimize import REST_PRIOR_JOINTS, fit_frame, pose_priors, rest_weights, shape_excess
from warpfit.fitting.sequence import fit_sequence


@pytest.fixture(scope="module")
def model():
    from warpfit.body.model import BodyModel

    return BodyModel.load()


def _cameras(n, size):
    return [look_at(f"c{i}", [3.5 * np.cos(a), 3.5 * np.sin(a), 1.3], [0, 0, 0.9], width=size, height=size,
                    focal=1.1 * size)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.3)]


def _truth(model):
    shape = np.zeros(model.num_shape)
    shape[0], shape[1], shape[3] = 1.5, -1.5, 1.0
    pose = model.pose_preset("apose")
    pose[0] = [0.0, 0.0, 0.2]
    return shape, pose, np.array([0.05, -0.03, 0.0])


def _perturbed_pose(model, pose, trans):
    p = pose.copy()
    p[0] += [0.03, -0.02, 0.08]
    p[model.joint_index("left_shoulder")] += [0.0, 0.1, 0.05]
    return p, trans + [0.03, 0.02, 0.02]


def _err_mm(a, b):
    return 1e3 * float(np.linalg.norm(a - b, axis=1).mean())


def test_downsample_masks_counts_past_255():
    # a 16 x 16 block holds 256 pixels: its count must not wrap (a full block is person, 128 of 256 is not)
    m = np.zeros((1, 16, 32), np.uint8)
    m[0, :, :16] = 1
    m[0, :8, 16:] = 1
    np.testing.assert_array_equal(downsample_masks(m, 16), [[[1, 0]]])
    m[0, 8, 16] = 1
    np.testing.assert_array_equal(downsample_masks(m, 16), [[[1, 1]]])


@pytest.mark.parametrize("factor", [1, 2, 3, 4])
def test_downsample_masks_block_average(factor, rng):
    m = (rng.random((2, 13, 10)) < 0.5).astype(np.uint8)
    got = downsample_masks(m, factor)
    h, w = -(-13 // factor), -(-10 // factor)
    assert got.shape == (2, h, w)
    for k in range(2):
        for y in range(h):
            for x in range(w):
                block = np.zeros((factor, factor))
                sub = m[k, y * factor:(y + 1) * factor, x * factor:(x + 1) * factor]
                block[: sub.shape[0], : sub.shape[1]] = sub
                assert got[k, y, x] == (block.mean() > 0.5)
    # matches Camera.scaled's grid
    cam = _cameras(1, 10)[0]
    assert cam.scaled(factor).width == w


def test_fit_recovers_shape_and_pose(model):
    """Mean shape + perturbed pose -> the rendered truth: vertex and shape errors shrink, IoU >= 0.97."""
    from warpfit.ops import rasterize_masks

    cams = _cameras(6, 192)
    shape, pose, trans = _truth(model)
    truth = model.forward(shape, pose, trans).vertices
    masks = rasterize_masks(truth, model.faces, cams)
    p0, t0 = _perturbed_pose(model, pose, trans)
    start = model.forward(None, p0, t0).vertices
    records = []
    res = fit_frame(model, Views(cams, masks), (np.zeros(model.num_shape), p0, t0), pyramid=(2, 1),
                    max_iter={2: 30, 1: 40}, device="cpu", callback=records.append)
    assert [(r.phase, r.level) for r in records] == [("shape", 2), ("pose_shape", 2), ("pose_shape", 1)]
    assert len(res.history) == 3
    err0, err1 = _err_mm(start, truth), _err_mm(res.vertices, truth)
    assert err1 < 0.1 * err0, (err0, err1)
    # shape error as what it does to the body (rest vertices): weakly observed components barely count
    rest = model.rest_vertices(shape)
    s0, s1 = _err_mm(model.rest_vertices(None), rest), _err_mm(model.rest_vertices(res.shape), rest)
    assert s1 < 0.4 * s0, (s0, s1)
    assert res.iou.mean() >= 0.97 and res.iou.min() >= 0.95, res.iou
    # the exact Eq. 5 falls along with the smooth objective at every phase
    for r in records:
        assert r.smooth_end < r.smooth_start and r.eq5_end < r.eq5_start
    np.testing.assert_allclose(res.vertices, model.forward(res.shape, res.pose, res.translation).vertices, atol=1e-4)


@pytest.mark.parametrize("reselect_every", [0, 10])
def test_pose_only_tracking_keeps_shape(model, reselect_every):
    """Sequence tracking: shape given and held, pose + translation fitted (selection at every evaluation, or
    ICP-style rounds on a frozen selection)."""
    from warpfit.ops import rasterize_masks

    cams = _cameras(4, 128)
    shape, pose, trans = _truth(model)
    truth = model.forward(shape, pose, trans).vertices
    masks = rasterize_masks(truth, model.faces, cams)
    p0 = pose.copy()
    p0[0] += [0.0, 0.0, 0.06]
    t0 = trans + [0.03, -0.02, 0.0]
    start = model.forward(shape, p0, t0).vertices
    res = fit_frame(model, Views(cams, masks), shape=shape, pose=p0, translation=t0, optimize="pose", pyramid=(1,),
                    max_iter=30, device="cpu", reselect_every=reselect_every)
    np.testing.assert_array_equal(res.shape, shape)
    assert [r.phase for r in res.history] == ["pose"]
    assert _err_mm(res.vertices, truth) < 0.25 * _err_mm(start, truth)
    assert res.iou.mean() > 0.95


def test_fit_frame_fits_the_best_of_several_starts(model):
    """alternatives: the start with the lower exact Eq. 5 at the first level is fitted (index in res.start)."""
    from warpfit.ops import rasterize_masks

    cams = _cameras(3, 64)
    shape, pose, trans = _truth(model)
    masks = rasterize_masks(model.forward(shape, pose, trans).vertices, model.faces, cams)
    near = (shape, pose, trans + [0.01, 0.0, 0.0])
    far = (shape, pose, trans + [0.15, -0.1, 0.0])
    kw = dict(optimize="pose", pyramid=(1,), max_iter=2, device="cpu")
    res = fit_frame(model, Views(cams, masks), far, alternatives=[near], **kw)
    assert res.start == 1
    assert res.history[0].eq5_start < 0.5 * fit_frame(model, Views(cams, masks), far, **kw).history[0].eq5_start
    assert fit_frame(model, Views(cams, masks), near, alternatives=[far], **kw).start == 0
    with pytest.raises(InputError):
        fit_frame(model, Views(cams, masks), near, alternatives=[(shape, pose)], **kw)


def test_fit_frame_rejects_bad_arguments(model):
    cams = _cameras(2, 32)
    masks = np.zeros((2, 32, 32), np.uint8)
    with pytest.raises(ShapeError):
        fit_frame(model, Views(cams, masks[:1]), device="cpu")
    with pytest.raises(InputError, match="expects a Views"):
        fit_frame(model, masks, device="cpu")
    with pytest.raises(InputError):
        fit_frame(model, Views(cams, masks), phases=("wiggle",), device="cpu")
    with pytest.raises(InputError):
        fit_frame(model, Views(cams, masks), optimize="everything", device="cpu")
    with pytest.raises(ShapeError):
        fit_frame(model, Views(cams, masks), shape=np.zeros(3), device="cpu")
    for bad in (-1e-3, float("nan"), "strong", {4: -1.0}, {"coarse": 1e-2}):
        with pytest.raises(InputError, match="rest_prior"):
            fit_frame(model, Views(cams, masks), rest_prior=bad, device="cpu")
    # iteration budgets: a key that names no pyramid level (a JSON string "1") or a bad count is refused
    for bad, word in (({"1": 60}, "pyramid factors"), ({0: 5}, "pyramid factors"), ({("wiggle", 1): 5}, "(phase"),
                      ({1: 0}, "whole number"), ({1: 2.5}, "whole number"), ({("pose", 1): True}, "whole number")):
        with pytest.raises(InputError, match=rf"max_iter.*{re.escape(word)}"):
            fit_frame(model, Views(cams, masks), max_iter=bad, device="cpu")


def test_pose_priors_gradient_matches_central_differences(rng):
    """pose_priors' gradient against float64 central differences; a wrong factor on the rest term fails."""
    J = 22
    pose, pose0 = rng.normal(0, 0.4, (J, 3)), rng.normal(0, 0.4, (J, 3))
    rest_w = np.where(rng.random(J) < 0.5, 1e-2, 0.0)
    f0, g = pose_priors(pose, pose0, 1e-4, rest_w)
    ref = np.sum(1e-4 * (pose - pose0) ** 2) + np.sum(rest_w[:, None] * pose ** 2)
    assert f0 == pytest.approx(ref, rel=1e-12)
    fd = central_difference(lambda x: pose_priors(x, pose0, 1e-4, rest_w)[0], pose, h=1e-6)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-10)
    # negative control: the rest term's gradient without its factor 2 is caught by the same check
    wrong = g - rest_w[:, None] * pose
    assert not np.allclose(wrong, fd, rtol=1e-6, atol=1e-10)
    # no rest weights: the start prior alone
    f1, g1 = pose_priors(pose, pose0, 1e-4, None)
    assert f1 == pytest.approx(np.sum(1e-4 * (pose - pose0) ** 2))
    np.testing.assert_allclose(g1, 2e-4 * (pose - pose0))


def test_shape_excess_gradient_matches_central_differences(rng):
    """The soft shape bound: 0 within the bound, quadratic beyond; gradient against float64 central differences
    (points away from the kinks), and a gradient missing its factor 2 fails the same check."""
    a = np.concatenate([rng.uniform(-1.9, 1.9, 10), rng.uniform(2.1, 3.0, 5), -rng.uniform(2.1, 3.0, 5)])
    f, g = shape_excess(a, 0.3, 2.0)
    assert f == pytest.approx(0.3 * np.sum((np.abs(a) - 2.0).clip(0) ** 2), rel=1e-12)
    assert np.all(g[:10] == 0) and np.all(g[10:15] > 0) and np.all(g[15:] < 0)
    fd = central_difference(lambda x: shape_excess(x, 0.3, 2.0)[0], a, h=1e-6)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-10)
    assert not np.allclose(0.5 * g, fd, rtol=1e-6, atol=1e-10)
    assert shape_excess(np.full(4, 1.99), 1.0, 2.0) == (0.0, pytest.approx(np.zeros(4)))


def test_robust_options_act_where_documented(model):
    """robust by level, the contour gate only below the coarsest level, the soft shape bound pulling a shape
    started beyond it back; bad values refused naming the argument."""
    from warpfit.ops import rasterize_masks

    cams = _cameras(3, 64)
    shape, pose, trans = _truth(model)
    masks = rasterize_masks(model.forward(shape, pose, trans).vertices, model.faces, cams)
    start = np.zeros(model.num_shape)
    start[2] = 2.9
    kw = dict(optimize="shape", pyramid=(2, 1), max_iter=6, device="cpu")
    res = fit_frame(model, Views(cams, masks), (start, pose, trans), robust={1: "gm"}, outlier_distance=0.05,
                    shape_excess_prior=1.0, **kw)
    assert res.objectives[2].objective.robust == "huber" and res.objectives[1].objective.robust == "gm"
    assert not res.objectives[2].objective.gated and res.objectives[1].objective.gated
    free = fit_frame(model, Views(cams, masks), (start, pose, trans), **kw)
    assert abs(res.shape[2]) < abs(free.shape[2]) - 0.3, (res.shape[2], free.shape[2])
    for name, bad in (("outlier_distance", 0.0), ("outlier_distance", "far"), ("shape_excess_prior", -1.0),
                      ("shape_soft_bound", float("nan")), ("robust", {"fine": "gm"})):
        with pytest.raises(InputError, match=name):
            fit_frame(model, Views(cams, masks), **{name: bad}, **kw)


def test_rest_weights_by_level(model):
    """A plain weight acts at the coarsest level only, {factor: weight} where named; only REST_PRIOR_JOINTS."""
    names = list(model.joint_names)
    mask = np.array([n in REST_PRIOR_JOINTS for n in names])
    assert mask.sum() == len(REST_PRIOR_JOINTS) and not mask[model.joint_index("pelvis")]
    np.testing.assert_array_equal(rest_weights(names, 0.5, 4, 4), 0.5 * mask)
    assert rest_weights(names, 0.5, 2, 4) is None and rest_weights(names, 0.5, 1, 4) is None
    assert rest_weights(names, 0.0, 4, 4) is None
    by_level = {4: 0.5, 2: 0.1}
    np.testing.assert_array_equal(rest_weights(names, by_level, 2, 4), 0.1 * mask)
    assert rest_weights(names, by_level, 1, 4) is None


def test_rest_prior_pulls_only_its_joints_towards_rest(model):
    """A pose fit started at a truth with bent spine and collars: with rest_prior 0 they keep their bend, with a
    strong one they come back towards rest while the shoulders (not in REST_PRIOR_JOINTS) still follow the
    silhouettes."""
    from warpfit.ops import rasterize_masks

    cams = _cameras(4, 96)
    shape, pose, trans = _truth(model)
    bent = [model.joint_index(n) for n in ("spine1", "spine2", "left_collar", "right_collar")]
    pose[bent] += [0.15, 0.0, 0.1]
    masks = rasterize_masks(model.forward(shape, pose, trans).vertices, model.faces, cams)
    kw = dict(shape=shape, pose=pose, translation=trans, optimize="pose", pyramid=(1,), max_iter=15, device="cpu")
    free = fit_frame(model, Views(cams, masks), rest_prior=0.0, **kw)
    held = fit_frame(model, Views(cams, masks), rest_prior=10.0, **kw)
    norm = lambda p, js: float(np.linalg.norm(p[js]))  # noqa: E731
    assert norm(free.pose, bent) > 0.8 * norm(pose, bent)
    assert norm(held.pose, bent) < 0.6 * norm(pose, bent)
    shoulders = [model.joint_index(n) for n in ("left_shoulder", "right_shoulder")]
    assert all(n not in REST_PRIOR_JOINTS for n in ("left_shoulder", "right_shoulder", "pelvis"))
    assert norm(held.pose, shoulders) > 0.7 * norm(pose, shoulders)


def test_graph_replay_matches_plain_launches(model, device):
    """The captured evaluation (model + selection + terms + adjoints) replays to the plain launches' values."""
    from warpfit.ops import rasterize_masks
    from warpfit.fitting.model_objective import ModelObjective

    cams = _cameras(2, 64)
    shape, pose, trans = _truth(model)
    masks = rasterize_masks(model.forward(shape, pose, trans).vertices, model.faces, cams)
    plain = ModelObjective(model, cams, masks, device=device, use_graph=False)
    graph = ModelObjective(model, cams, masks, device=device, use_graph=True)
    for k, a in enumerate([np.zeros(model.num_shape), 0.3 * shape, shape]):
        e0, g0 = plain.value_and_grad(a, pose, trans)
        e1, g1 = graph.value_and_grad(a, pose, trans)
        if k == 0:
            assert graph._graph is not None  # captured after the first (plain) evaluation
        assert e1 == pytest.approx(e0, rel=1e-5)
        for x, y in zip(g0, g1):
            np.testing.assert_allclose(y, x, rtol=1e-4, atol=1e-7 * np.abs(x).max())
    assert e0 < plain.value_and_grad(np.zeros(model.num_shape), pose, trans)[0]
    # evaluations on the frozen selection (ICP-style rounds) replay their own graph, on the same selection
    plain.value_and_grad(0.5 * shape, pose, trans)
    graph.value_and_grad(0.5 * shape, pose, trans)
    for k, a in enumerate([0.6 * shape, 0.7 * shape]):
        e0, g0 = plain.value_and_grad(a, pose, trans, frozen=True)
        e1, g1 = graph.value_and_grad(a, pose, trans, frozen=True)
        if k == 0:
            assert graph._graph_frozen is not None
        assert e1 == pytest.approx(e0, rel=1e-5)
        for x, y in zip(g0, g1):
            np.testing.assert_allclose(y, x, rtol=1e-4, atol=1e-7 * np.abs(x).max())


def _two_frames(model, cams):
    """Two frames of the truth's body in different poses: [(masks, (shape, pose, translation))]."""
    from warpfit.ops import rasterize_masks

    shape, pose, trans = _truth(model)
    pose2 = model.pose_preset("tpose")
    pose2[0] = [0.0, 0.0, -0.4]
    out = []
    for p, t in ((pose, trans), (pose2, trans + [0.1, 0.05, 0.0])):
        out.append((rasterize_masks(model.forward(shape, p, t).vertices, model.faces, cams), (shape, p, t)))
    return out


def test_sequence_objective_sums_its_frames(model):
    """SequenceObjective = sum of the frames' ModelObjectives; pose / translation gradients stacked per frame
    (rows f * J .. f * J + J - 1), the shape gradient summed; frozen selections per frame too."""
    from warpfit.fitting.model_objective import ModelObjective
    from warpfit.fitting.sequence import SequenceObjective

    cams = _cameras(3, 64)
    frames = _two_frames(model, cams)
    mos = [ModelObjective(model, cams, m, device="cpu") for m, _ in frames]
    seq = SequenceObjective([ModelObjective(model, cams, m, device="cpu") for m, _ in frames])
    a = np.zeros(model.num_shape)
    a[2] = 0.5  # not the truth: every term is non-zero
    poses = [p + 0.05 for _, (_, p, _) in frames]
    trans = [t + 0.02 for _, (_, _, t) in frames]
    J = model.num_joints
    for frozen in (False, True):
        e, (ga, gp, gt) = seq.value_and_grad(a, np.concatenate(poses), np.concatenate(trans), frozen=frozen)
        parts = [mo.value_and_grad(a, p, t, frozen=frozen) for mo, p, t in zip(mos, poses, trans)]
        assert e == pytest.approx(sum(x[0] for x in parts), rel=1e-6)
        np.testing.assert_allclose(ga, parts[0][1][0] + parts[1][1][0], rtol=1e-5, atol=1e-12)
        assert gp.shape == (2 * J, 3) and gt.shape == (6,)
        for f in range(2):
            np.testing.assert_allclose(gp[f * J:(f + 1) * J], parts[f][1][1], rtol=1e-5, atol=1e-12)
            np.testing.assert_allclose(gt[3 * f:3 * f + 3], parts[f][1][2], rtol=1e-5, atol=1e-12)
    # the frames' gradients differ, so a stacking that mixed them up would fail above
    assert not np.allclose(parts[0][1][1], parts[1][1][1], rtol=0.1)
    ps, ts = seq.split(np.concatenate(poses), np.concatenate(trans))
    np.testing.assert_array_equal(ps[1], poses[1])
    np.testing.assert_array_equal(ts[1], trans[1])


def test_fit_sequence_recovers_the_shared_shape(model):
    """Two frames of one body in different poses, from the mean shape and perturbed poses: one shape comes
    out for both, nearer the truth than the start, and every frame's Eq. 5 falls."""
    cams = _cameras(4, 128)
    frames = _two_frames(model, cams)
    shape = frames[0][1][0]
    starts = []
    for m, (_, p, t) in frames:
        p0, t0 = _perturbed_pose(model, p, t)
        starts.append((Views(cams, m), (np.zeros(model.num_shape), p0, t0)))
    records = []
    res = fit_sequence(model, starts, pyramid=(2, 1), max_iter=30, device="cpu", callback=records.append)
    assert [(r.phase, r.level) for r in records] == [("sequence", 2), ("sequence", 1)]
    assert res.poses.shape == (2, model.num_joints, 3) and res.translations.shape == (2, 3)
    assert np.all(res.eq5 < 0.5 * res.eq5_start), (res.eq5, res.eq5_start)
    rest = model.rest_vertices(shape)
    s0, s1 = _err_mm(model.rest_vertices(None), rest), _err_mm(model.rest_vertices(res.shape), rest)
    assert s1 < 0.5 * s0, (s0, s1)
    for f, (_, (_, p, t)) in enumerate(frames):  # each frame's own pose, not the other's
        truth = model.forward(shape, p, t).vertices
        got = model.forward(res.shape, res.poses[f], res.translations[f]).vertices
        start = model.forward(None, *starts[f][1][1:]).vertices
        assert _err_mm(got, truth) < 0.5 * _err_mm(start, truth), (f, _err_mm(got, truth), _err_mm(start, truth))
    assert all(i.mean() > 0.9 for i in res.iou), res.iou


def test_fit_sequence_rejects_bad_arguments(model):
    cams = _cameras(2, 32)
    masks = np.zeros((2, 32, 32), np.uint8)
    start = (np.zeros(model.num_shape), np.zeros((model.num_joints, 3)), np.zeros(3))
    with pytest.raises(InputError):
        fit_sequence(model, [], device="cpu")
    with pytest.raises(InputError, match="frame 0"):
        fit_sequence(model, [(cams, masks, None)], device="cpu")
    with pytest.raises(ShapeError, match="one mask per camera"):
        fit_sequence(model, [(Views(cams, masks[:1]), start)], device="cpu")
    with pytest.raises(InputError, match="pyramid"):
        fit_sequence(model, [(Views(cams, masks), start)], pyramid=(0,), device="cpu")
