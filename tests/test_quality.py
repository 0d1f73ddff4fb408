"""Quality flags (warpfit.pipeline.quality): each flag on a doubtful fit and not on a good one, the hull's IoU,
and the flags in params.json, summary.json, report.html and on stderr (the expensive stages replaced by the
stand-ins of pipeline_standins)."""

import json
import warnings

import numpy as np
import pytest
import warpfit
import warpfit.fitting.optimize as OPT
from warpfit.pipeline import quality

from pipeline_standins import FAST, _defaults, cap_dir, standin, synth_cap  # noqa: F401  (fixtures)

GOOD = {"cam00": 0.95, "cam01": 0.93}
HULL = {"cam00": 0.96, "cam01": 0.95}


def _names(flags):
    return [f["flag"] for f in flags]


# --- the flags one by one, each with its negative control -----------------------------------------------------
def test_a_good_frame_has_no_flag():
    assert quality.frame_flags(GOOD, HULL, np.zeros(20)) == []


def test_iou_far_below_the_hull_is_flagged_with_the_camera():
    flags = quality.frame_flags({"cam00": 0.95, "cam01": 0.80}, HULL, np.zeros(20))
    assert _names(flags) == ["iou_below_hull"] and flags[0]["cameras"] == ["cam01"]
    assert "cam01" in flags[0]["reason"] and "0.800" in flags[0]["reason"]
    # just within the margin: not flagged
    near = {"cam00": 0.95, "cam01": HULL["cam01"] - quality.IOU_BELOW_HULL + 0.005}
    assert quality.frame_flags(near, HULL, np.zeros(20)) == []


def test_shape_at_its_bound_is_flagged_unless_given():
    a = np.zeros(20)
    a[3] = -quality.SHAPE_BOUND_SIGMA
    flags = quality.frame_flags(GOOD, HULL, a)
    assert _names(flags) == ["shape_at_bound"] and flags[0]["coefficients"] == [3] and "#3" in flags[0]["reason"]
    assert quality.SHAPE_BOUND_SIGMA == 3.0  # optimize.fit_frame's shape_bound
    assert quality.frame_flags(GOOD, HULL, a, shape_fixed=True) == []  # a given shape is not the fit's doing
    a[3] = -0.9 * quality.SHAPE_BOUND_SIGMA
    assert quality.frame_flags(GOOD, HULL, a) == []


def test_a_camera_the_body_does_not_explain_is_flagged():
    flags = quality.frame_flags({"cam00": 0.95, "cam01": 0.02}, {"cam00": 0.96, "cam01": 0.03}, np.zeros(20))
    assert _names(flags) == ["camera_unexplained"] and flags[0]["cameras"] == ["cam01"]
    assert quality.frame_flags({"cam00": 0.95, "cam01": 0.5}, {"cam00": 0.96, "cam01": 0.55}, np.zeros(20)) == []


def test_pose_jump_is_flagged_by_the_joint_that_turned():
    prev = np.zeros((22, 3))
    cur = prev.copy()
    cur[8] = [np.radians(quality.POSE_JUMP_DEG + 20.0), 0.0, 0.0]
    flag = quality.pose_jump_flag(cur, prev, 4, joint_names=[f"j{i}" for i in range(22)])
    assert flag["flag"] == "pose_jump" and flag["joint"] == "j8" and "000004" in flag["reason"]
    assert flag["degrees"] == pytest.approx(quality.POSE_JUMP_DEG + 20.0)
    small = prev.copy()
    small[8] = [np.radians(quality.POSE_JUMP_DEG - 20.0), 0.0, 0.0]
    assert quality.pose_jump_flag(small, prev, 4) is None
    # the turn between rotations, not the difference of axis-angle vectors: 170 deg -> -170 deg about x is 20 deg
    a, b = prev.copy(), prev.copy()
    a[2, 0], b[2, 0] = np.radians(170.0), np.radians(-170.0)
    assert quality.joint_rotation_deg(a, b)[2] == pytest.approx(20.0)


def test_hull_iou_is_one_on_consistent_masks_and_lower_where_a_camera_disagrees(synth_cap):
    from warpfit.capture.views import Views

    masks = np.asarray(synth_cap.clean_masks[0])
    own = quality.hull_ious(Views(tuple(synth_cap.cameras), masks), device="cpu")
    assert set(own) == {c.name for c in synth_cap.cameras} and min(own.values()) > 0.98
    moved = masks.copy()
    moved[1] = np.roll(masks[1], 8, axis=1)  # cam01 as if turned by a few degrees
    off = quality.hull_ious(Views(tuple(synth_cap.cameras), moved), device="cpu")
    assert off["cam01"] < 0.9 and max(off.values()) < 0.97  # its cone also cuts the others' silhouettes
    empty = np.zeros_like(masks)
    assert quality.hull_ious(Views(tuple(synth_cap.cameras), empty), device="cpu") == {
        c.name: 0.0 for c in synth_cap.cameras}
    # deferred (the host part in a worker thread): the same values, to the bit
    pending = quality.hull_ious(Views(tuple(synth_cap.cameras), moved), device="cpu", defer=True)
    assert isinstance(pending, quality.PendingHullIous) and pending.get() == off
    assert pending.mean() == pytest.approx(np.mean(list(off.values())), abs=0)
    assert quality.hull_ious(Views(tuple(synth_cap.cameras), empty), device="cpu", defer=True).mean() == 0.0


# --- through the pipeline ---------------------------------------------------------------------------------------
@pytest.fixture
def far_fit(standin, monkeypatch):
    """The stand-in optimiser, its result moved 0.3 m aside and one shape coefficient pinned at +3 sigma."""
    good = OPT.fit_frame

    def opt(*args, **kwargs):
        r = good(*args, **kwargs)
        shape = np.asarray(r.shape, np.float64).copy()
        shape[0] = 3.0
        r.shape, r.translation = shape, np.asarray(r.translation) + [0.3, 0.0, 0.0]
        return r

    monkeypatch.setattr(OPT, "fit_frame", opt)
    return standin


def _fit(cap_dir, out, frames="0"):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = warpfit.fit(cap_dir, frames, device="cpu", out=out, progress=False, **FAST)
    return res, [str(w.message) for w in caught if "doubtful fit" in str(w.message)]


def test_a_fit_far_from_the_truth_is_flagged_everywhere(far_fit, cap_dir, tmp_path):
    out = tmp_path / "out"
    res, warned = _fit(cap_dir, out)
    flags = _names(res[0].metrics["quality_flags"])
    assert "iou_below_hull" in flags and "shape_at_bound" in flags
    hull = res[0].metrics["hull_iou"]
    assert set(hull) == set(res[0].metrics["iou"]) and min(hull.values()) > 0.5  # the hull explains the masks
    assert len(warned) == 1 and warned[0].startswith("frame 000000: doubtful fit:") and "sigma bound" in warned[0]
    params = json.loads((out / "000000" / "params.json").read_text())
    assert _names(params["quality_flags"]) == flags and params["hull_iou"] == pytest.approx(hull)
    summary = json.loads((out / "summary.json").read_text())
    assert [f["frame"] for f in summary["flagged_frames"]] == [0]
    assert summary["flagged_frames"][0]["flags"] == flags and summary["flagged_frames"][0]["reasons"]
    html = (out / "report.html").read_text()
    assert "Doubtful fits" in html and "iou_below_hull" in html
    assert "<td>doubtful fits at frames</td><td>0</td>" in html


def test_a_good_fit_is_not_flagged(standin, cap_dir, tmp_path):
    # the stand-in's first frame (IoU ~0.95 at 160 px; its tracked frames are only halfway to the truth)
    out = tmp_path / "out"
    res, warned = _fit(cap_dir, out, "0")
    for r in res:
        assert r.metrics["quality_flags"] == [], r.metrics["quality_flags"]
        assert all(r.metrics["iou"][c] > r.metrics["hull_iou"][c] - quality.IOU_BELOW_HULL for c in r.metrics["iou"])
    assert warned == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flagged_frames"] == []
    assert "<td>doubtful fits at frames</td><td>none</td>" in (out / "report.html").read_text()


def test_flags_survive_resume(far_fit, cap_dir, tmp_path):
    out = tmp_path / "out"
    first, _ = _fit(cap_dir, out)
    res = warpfit.fit(cap_dir, "0", device="cpu", out=out, progress=False, resume=True, **FAST)
    assert res[0].metrics["resumed"] and res[0].metrics["quality_flags"] == first[0].metrics["quality_flags"]
    assert [f["frame"] for f in json.loads((out / "summary.json").read_text())["flagged_frames"]] == [0]


def test_a_pose_jump_between_tracked_frames_is_flagged(standin, cap_dir, tmp_path, monkeypatch):
    good = OPT.fit_frame
    jump = {"on": False}

    def opt(model, views, init=None, **kwargs):
        r = good(model, views, init, **kwargs)
        if jump["on"] and standin["opt"][-1][0] == 1:  # the stand-in's record: which frame it fitted
            pose = np.asarray(r.pose, np.float64).copy()
            pose[model.joint_index("left_elbow")] += [0.0, 0.0, 2.0]  # 115 deg
            r.pose = pose
        return r

    monkeypatch.setattr(OPT, "fit_frame", opt)
    res, _ = _fit(cap_dir, tmp_path / "calm", "0:2")
    assert "pose_jump" not in _names(res[1].metrics["quality_flags"])  # negative control: the same run, no jump
    jump["on"] = True
    res, warned = _fit(cap_dir, tmp_path / "jump", "0:2")
    assert res[1].metrics["tracking"]
    flag = [f for f in res[1].metrics["quality_flags"] if f["flag"] == "pose_jump"]
    assert flag and flag[0]["joint"] == "left_elbow" and "since frame 000000" in flag[0]["reason"]
    assert any(w.startswith("frame 000001: doubtful fit:") for w in warned)
    assert "pose_jump" not in _names(res[0].metrics["quality_flags"])  # the first frame has no frame before it


def test_a_camera_that_drops_alone_is_flagged():
    ref = {"cam00": 0.95, "cam01": 0.94, "cam02": 0.93, "cam03": 0.95}
    moved = {c: v - 0.04 for c, v in ref.items()}  # tracking errors move every view: no flag
    assert quality.camera_drop_flag(moved, ref, 0) is None
    one = {**moved, "cam02": 0.70}
    flag = quality.camera_drop_flag(one, ref, 3)
    assert flag["cameras"] == ["cam02"] and "frame 000003" in flag["reason"] and "0.700 vs 0.930" in flag["reason"]
    assert quality.camera_drop_flag({"cam00": 0.2, "cam01": 0.9}, {"cam00": 0.9, "cam01": 0.9}, 0) is None


def test_the_cli_exits_0_on_a_flagged_fit(far_fit, cap_dir, tmp_path, monkeypatch, capsys):
    from warpfit.cli import main

    _defaults(monkeypatch, **FAST)
    out = tmp_path / "out"
    assert main(["fit", str(cap_dir), "--out", str(out), "--frames", "0", "--device", "cpu", "--no-progress"]) == 0
    assert "doubtful fit" in capsys.readouterr().err
    assert json.loads((out / "summary.json").read_text())["flagged_frames"]
