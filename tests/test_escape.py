"""warpfit.fitting.escape: the restarts of a first-frame fit (what they change of the pose, what they keep)."""

import numpy as np
import pytest

from warpfit.fitting import escape as E
from warpfit.body.poses import with_yaw


@pytest.fixture(scope="module")
def model():
    from warpfit.body.model import BodyModel

    return BodyModel.load()


@pytest.fixture
def fitted(model):
    rng = np.random.default_rng(5)
    return rng.normal(0.0, 0.5, 20), rng.normal(0.0, 0.25, (model.num_joints, 3)), np.array([0.3, -0.2, 0.05])


def _arm_indices(model):
    return [model.joint_index(f"{s}_{j}") for s in ("left", "right") for j in E.ARM_JOINTS]


def test_arms_at_rest_zeroes_the_arms_only(model, fitted):
    _, pose, _ = fitted
    out = E.arms_at_rest(model, pose)
    arms = _arm_indices(model)
    assert len(arms) == 8 and np.all(out[arms] == 0.0)
    rest = np.setdiff1d(np.arange(model.num_joints), arms)
    np.testing.assert_array_equal(out[rest], pose[rest])
    assert np.any(pose[arms] != 0.0)  # the input is left alone (a copy)


@pytest.mark.parametrize("side, other", [("left", "right"), ("right", "left")])
def test_one_arm_at_rest_keeps_the_other(model, fitted, side, other):
    _, pose, _ = fitted
    out = E.arms_at_rest(model, pose, (side,))
    one = [model.joint_index(f"{side}_{j}") for j in E.ARM_JOINTS]
    assert np.all(out[one] == 0.0)
    rest = np.setdiff1d(np.arange(model.num_joints), one)
    np.testing.assert_array_equal(out[rest], pose[rest])  # the other arm among them
    assert np.any(out[[model.joint_index(f"{other}_{j}") for j in E.ARM_JOINTS]] != 0.0)


@pytest.mark.parametrize("up", [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0)])
def test_turned_trunk_keeps_the_legs_world_orientation(model, fitted, up):
    shape, pose, trans = fitted
    angle = 0.4
    out = E.turned_trunk(model, pose, angle, up)
    a = model.forward(shape=shape, pose=pose, translation=trans).canonical_joints
    b = model.forward(shape=shape, pose=out, translation=trans).canonical_joints
    u = np.asarray(up) / np.linalg.norm(up)
    np.testing.assert_allclose(b["pelvis"], a["pelvis"], atol=1e-9)  # turned about the pelvis joint
    for side in ("left", "right"):  # thighs and shins point where they did
        for j0, j1 in (("hip", "knee"), ("knee", "ankle")):
            np.testing.assert_allclose(b[f"{side}_{j1}"] - b[f"{side}_{j0}"], a[f"{side}_{j1}"] - a[f"{side}_{j0}"],
                                       atol=1e-6)
    # the hips moved with the pelvis: the hip-to-hip line turned by the angle about up
    ha, hb = a["left_hip"] - a["right_hip"], b["left_hip"] - b["right_hip"]
    ha, hb = ha - u * (ha @ u), hb - u * (hb @ u)
    turn = np.arctan2(np.cross(ha, hb) @ u, ha @ hb)
    assert turn == pytest.approx(angle, abs=1e-6)
    spine = [model.joint_index(n) for n in E.SPINE_JOINTS]
    assert np.all(out[spine] == 0.0) and np.all(out[_arm_indices(model)] == 0.0)
    # negative control: the whole body turned (no hip compensation) moves the legs
    c = model.forward(shape=shape, pose=with_yaw(pose, angle), translation=trans).canonical_joints
    assert np.linalg.norm((c["left_knee"] - c["left_hip"]) - (a["left_knee"] - a["left_hip"])) > 1e-2


def test_relabelled_legs_exchanges_knees_and_ankles():
    joints = {n: np.full(3, float(i)) for i, n in enumerate(
        ["pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_wrist"])}
    out = E.relabelled_legs(joints)
    for j in ("knee", "ankle"):
        assert out[f"left_{j}"] is joints[f"right_{j}"] and out[f"right_{j}"] is joints[f"left_{j}"]
    for n in ("pelvis", "left_hip", "right_hip", "left_wrist"):
        assert out[n] is joints[n]
    assert E.relabelled_legs({"left_knee": 1}) == {"left_knee": 1}  # one side missing: unchanged


def test_escape_starts_go_back_to_the_mean_shape(model, fitted):
    shape, pose, trans = fitted
    seen = []

    def ik(joints):
        seen.append(joints)
        return np.ones(20), pose * 0.5, trans + 1.0

    starts = dict(E.escape_starts(model, fitted, ik=ik))
    assert list(starts) == ["arms", "left-arm", "right-arm", "yaw-", "yaw+", "left-swing-", "left-swing+", "right-swing-", "right-swing+", "legs"]
    for a, p, t in starts.values():
        assert np.all(a == 0.0) and p.shape == pose.shape and t.shape == (3,)
    body = model.forward(shape=shape, pose=pose, translation=trans).canonical_joints
    (j,) = seen
    np.testing.assert_array_equal(j["left_knee"], body["right_knee"])
    np.testing.assert_array_equal(starts["legs"][1], pose * 0.5)
    np.testing.assert_array_equal(starts["legs"][2], trans + 1.0)
    np.testing.assert_array_equal(starts["arms"][2], trans)
    np.testing.assert_allclose(starts["yaw+"][1], E.turned_trunk(model, pose, 0.4))
    np.testing.assert_array_equal(starts["left-arm"][1], E.arms_at_rest(model, pose, ("left",)))
    np.testing.assert_array_equal(starts["right-arm"][1], E.arms_at_rest(model, pose, ("right",)))
    np.testing.assert_allclose(starts["right-swing+"][1], E.swung_arm(model, fitted, "right", np.pi / 2))
    # no IK: no legs start; swing 0: no arm swings
    assert list(dict(E.escape_starts(model, fitted))) == ["arms", "left-arm", "right-arm", "yaw-", "yaw+", "left-swing-", "left-swing+", "right-swing-", "right-swing+"]
    assert list(dict(E.escape_starts(model, fitted, swing=0))) == ["arms", "left-arm", "right-arm", "yaw-", "yaw+"]


@pytest.mark.parametrize("side, angle", [("left", np.pi / 2), ("right", -np.pi / 2), ("left", 0.9)])
def test_swung_arm_keeps_the_wrist_and_moves_the_elbow_round(model, fitted, side, angle):
    """The shoulder turned about the shoulder-wrist line: the wrist (and the rest of the body) stays, the elbow keeps
    its distances to both and turns by the angle about that line."""
    shape, pose, trans = fitted
    out = E.swung_arm(model, fitted, side, angle)
    a = model.forward(shape=shape, pose=pose, translation=trans).joints
    b = model.forward(shape=shape, pose=out, translation=trans).joints
    s, e, w = (model.joint_index(f"{side}_{j}") for j in ("shoulder", "elbow", "wrist"))
    np.testing.assert_allclose(b[w], a[w], atol=1e-9)
    np.testing.assert_allclose(b[s], a[s], atol=1e-12)
    for j in (s, w):
        assert np.linalg.norm(b[e] - b[j]) == pytest.approx(np.linalg.norm(a[e] - a[j]), abs=1e-9)
    u = (a[w] - a[s]) / np.linalg.norm(a[w] - a[s])
    pa, pb = a[e] - a[s], b[e] - b[s]
    pa, pb = pa - u * (pa @ u), pb - u * (pb @ u)
    assert np.arctan2(np.cross(pa, pb) @ u, pa @ pb) == pytest.approx(angle, abs=1e-7)
    changed = np.flatnonzero(np.any(out != pose, axis=1))
    assert list(changed) == [s]  # only that shoulder's local rotation
    other = [j for j in range(model.num_joints) if j not in
             [model.joint_index(f"{side}_{n}") for n in ("shoulder", "elbow", "wrist")] and model.parents[j] != w]
    np.testing.assert_allclose(b[other], a[other], atol=1e-12)
    np.testing.assert_allclose(E.swung_arm(model, fitted, side, 0.0), pose, atol=1e-12)  # control: no turn


def test_quantisation_iou_of_squares():
    m = np.zeros((3, 40, 50), np.uint8)
    m[0, 5:15, 5:15] = 1  # 10 x 10: 36 outline pixels
    m[1, 0:30, 0:30] = 1  # touching the borders: outline counted there too (116 pixels)
    q = E.quantisation_iou(m)  # camera 2 is empty: left out
    assert q == pytest.approx(1.0 - (36 / 400 + 116 / 3600) / 2)
    assert E.quantisation_iou(m[0]) == pytest.approx(1.0 - 36 / 400)  # one (H, W) mask
    # larger silhouettes lose less to quantisation; one pixel loses a quarter; nothing seen: 1
    big = np.zeros((1, 200, 200), np.uint8)
    big[0, 20:180, 20:180] = 1
    assert E.quantisation_iou(big) > E.quantisation_iou(m[:1]) > 0.9
    one = np.zeros((1, 5, 5), np.uint8)
    one[0, 2, 2] = 1
    assert E.quantisation_iou(one) == pytest.approx(0.75)
    assert E.quantisation_iou(np.zeros((2, 8, 8), np.uint8)) == 1.0
