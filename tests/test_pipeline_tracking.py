"""warpfit.fit's tracking: lost frames re-initialised (and when not), the extrapolated start, reselect rounds
(the expensive stages replaced by the stand-ins of pipeline_standins)."""

import numpy as np
import pytest
import warpfit
import warpfit.fitting.optimize as OPT
import warpfit.pipeline.tracking as T
from warpfit.errors import InputError
from warpfit.pipeline import FitOptions

from pipeline_standins import FAST, standin, synth_cap  # noqa: F401  (fixtures)


@pytest.mark.parametrize("full, recarve", [(True, False), (False, False), (True, "both")])
def test_lost_tracking_is_reinitialised_and_the_lowest_eq5_kept(standin, synth_cap, monkeypatch, full, recarve):
    stand_in = OPT.fit_frame
    tracked = []  # frame 1's tracking calls: the tracking itself, then the re-initialisation from its skeleton

    def opt(model, views, init=None, *, phases, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        r = stand_in(model, views, params, phases=phases, device=device, **extra)
        k = standin["opt"][-1][0]
        if k == 1 and extra.get("normalize") is False:  # frame 1 tracked: lost (IoU 0.5), then a better re-init
            tracked.append(phases)
            r.iou, r.eq5 = np.full(len(cameras), 0.5), 0.5 if len(tracked) == 1 else 0.4
        elif k == 1:  # frame 1 by the whole first-frame pipeline: Eq. 5 0.05 at the end, a shape of its own
            r.shape = np.asarray(r.shape) + 0.01
            for rec in r.history:
                rec.eq5_end = 0.05
        return r

    monkeypatch.setattr(OPT, "fit_frame", opt)
    res = warpfit.fit(synth_cap, device="cpu", progress=False,
                      **{**FAST, "reinit_full": full, "skeleton_recarve": recarve})
    assert tracked == [("pose",), ("pose",)]
    if recarve:  # 4 cameras, a 64-voxel hull: a first frame has two skeletons, and so has the full re-init, which
        # extracts only the re-carved one again (the hull's is the tracked frame's)
        assert standin["skeleton"] == [[], ["arm_grid"], [], ["arm_grid"], []]
        assert standin["ik"] == [0, 0, 1, 1, 1]
    else:  # one skeleton a frame, extracted once; the re-init's IK, then the full pipeline's
        assert standin["skeleton"] == [[], [], []]
        assert standin["ik"] == ([0, 1, 1] if full else [0, 1])
    t = res[1].metrics["objective"]["track"]
    assert t["reinitialised"] == ("full" if full else True)
    assert t["lost"]["eq5_tracked"] == 0.5 and t["lost"]["eq5_skeleton"] == 0.4
    assert t["lost"]["eq5_full"] == (0.05 if full else None)
    if full:  # the full fit's shape is kept and tracked on
        assert t["eq5"] == 0.05
        assert not np.array_equal(res[1].shape, res[0].shape)
        np.testing.assert_array_equal(res[2].shape, res[1].shape)
    else:
        np.testing.assert_array_equal(res[1].shape, res[0].shape)


@pytest.mark.parametrize("full, runs", [("auto", False), (True, True), (False, False)])
def test_with_a_known_shape_a_lost_frame_skips_the_whole_pipeline_unless_asked(standin, synth_cap, monkeypatch,
                                                                                full, runs):
    stand_in = OPT.fit_frame

    def opt(model, views, init=None, *, phases, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        r = stand_in(model, views, params, phases=phases, device=device, **extra)
        if standin["opt"][-1][0] == 1 and extra.get("normalize") is False:  # frame 1 tracked: lost
            r.iou = np.full(len(cameras), 0.5)
        return r

    monkeypatch.setattr(OPT, "fit_frame", opt)
    known = np.full(20, 0.1)
    res = warpfit.fit(synth_cap, "0:2", device="cpu", progress=False, **{**FAST, "reinit_full": full, "shape": known})
    t = res[1].metrics["objective"]["track"]
    assert "lost" in t and (t["lost"]["eq5_full"] is not None) == runs
    assert standin["ik"] == ([0, 1, 1] if runs else [0, 1])  # the skeleton re-init always; the full IK if run
    np.testing.assert_array_equal(res[1].shape, known)


def test_reinit_full_auto_still_runs_the_whole_pipeline_when_the_shape_is_fitted(standin, synth_cap, monkeypatch):
    stand_in = OPT.fit_frame

    def opt(model, views, init=None, *, phases, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        r = stand_in(model, views, params, phases=phases, device=device, **extra)
        if standin["opt"][-1][0] == 1 and extra.get("normalize") is False:
            r.iou = np.full(len(cameras), 0.5)
        return r

    monkeypatch.setattr(OPT, "fit_frame", opt)
    assert FitOptions().reinit_full == "auto"
    res = warpfit.fit(synth_cap, "0:2", device="cpu", progress=False, **FAST)
    assert res[1].metrics["objective"]["track"]["lost"]["eq5_full"] is not None
    with pytest.raises(InputError, match="option 'reinit_full' expects False, True or 'auto'"):
        warpfit.fit(synth_cap, "0", device="cpu", progress=False, reinit_full="yes")


def test_a_reinitialisation_must_beat_the_tracked_fit_by_the_gain(standin, synth_cap, monkeypatch):
    # noisy masks: a re-initialised fit a few per cent lower in Eq. 5 is not evidence of a better body
    from warpfit.pipeline.tracking import REINIT_GAIN

    stand_in = OPT.fit_frame
    tracked = []

    def opt(model, views, init=None, *, phases, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        r = stand_in(model, views, params, phases=phases, device=device, **extra)
        k = standin["opt"][-1][0]
        if k == 1 and extra.get("normalize") is False:  # tracked 0.5 (lost), from the skeleton just above 0.9 x
            tracked.append(phases)
            r.iou, r.eq5 = np.full(len(cameras), 0.5), 0.5 if len(tracked) == 1 else 0.5 * REINIT_GAIN + 0.01
        elif k == 1:  # the whole first-frame pipeline: lower, but not by the gain
            r.shape = np.asarray(r.shape) + 0.01
            for rec in r.history:
                rec.eq5_end = 0.5 * REINIT_GAIN + 0.005
        return r

    monkeypatch.setattr(OPT, "fit_frame", opt)
    res = warpfit.fit(synth_cap, device="cpu", progress=False, **FAST)
    assert tracked == [("pose",), ("pose",)]
    t = res[1].metrics["objective"]["track"]
    assert "reinitialised" not in t
    assert t["lost"] == pytest.approx({"eq5_tracked": 0.5, "eq5_skeleton": 0.5 * REINIT_GAIN + 0.01,
                                       "eq5_full": 0.5 * REINIT_GAIN + 0.005})
    np.testing.assert_array_equal(res[1].shape, res[0].shape)  # the sequence's shape, not the full fit's


@pytest.mark.parametrize("predict", [True, False])
def test_tracking_also_tries_the_extrapolated_pose(standin, synth_cap, predict):
    from warpfit.pipeline.tracking import predict_state

    res = warpfit.fit(synth_cap, device="cpu", progress=False, track_predict=predict, **FAST)
    extras = standin["extra"][3:]  # the tracking calls of frames 1 and 2
    assert "alternatives" not in extras[0]  # frame 1: only one frame behind it
    if predict:
        want = predict_state([(0, (res[0].shape, res[0].pose, res[0].translation)),
                              (1, (res[1].shape, res[1].pose, res[1].translation))], 2)
        (got,) = extras[1]["alternatives"]
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)
        assert res[2].metrics["objective"]["track"]["start"] == "previous"  # the stand-in reports no start
    else:
        assert "alternatives" not in extras[1]


def test_tracking_fits_in_reselect_rounds_unless_track_options_say_otherwise(standin, synth_cap):
    warpfit.fit(synth_cap, device="cpu", progress=False, **FAST)
    for e in standin["extra"][3:]:  # frames 1 and 2, tracked
        assert e["reselect_every"] == T.TRACK_RESELECT and e["max_iter"] == T.TRACK_ITERS
        assert e["normalize"] is False and e["eval_factor"] is None
    standin["extra"].clear()
    warpfit.fit(synth_cap, device="cpu", progress=False, track_options={"reselect_every": 0, "max_iter": {1: 5}},
                **FAST)
    for e in standin["extra"][3:]:
        assert e["reselect_every"] == 0 and e["max_iter"] == {1: 5}


def test_predict_state_extrapolates_evenly_spaced_frames():
    from warpfit.pipeline.tracking import PREDICT_MAX_STEP, predict_state

    rng = np.random.default_rng(3)
    a = rng.normal(size=20)
    p0, t0 = rng.normal(0.0, 0.3, (22, 3)), rng.normal(size=3)
    p1, t1 = p0 + rng.normal(0.0, 0.05, (22, 3)), t0 + [0.02, -0.01, 0.0]
    p1[5] = p0[5] + [PREDICT_MAX_STEP + 0.1, 0.0, 0.0]  # a joint that jumped: held, not extrapolated
    hist = [(4, (a * 0, p0, t0)), (6, (a, p1, t1))]
    shape, pose, trans = predict_state(hist, 8)
    np.testing.assert_array_equal(shape, a)
    want = 2 * p1 - p0
    want[5] = p1[5]
    np.testing.assert_allclose(pose, want, atol=1e-15)
    np.testing.assert_allclose(trans, 2 * t1 - t0, atol=1e-15)
    assert predict_state(hist, 7) is None  # not the same step
    assert predict_state(hist[1:], 8) is None  # one frame only
    assert predict_state([(6, hist[0][1]), (4, hist[1][1])], 2) is None  # not increasing


def test_a_skeleton_start_that_recovers_skips_the_whole_pipeline(standin, synth_cap, monkeypatch):
    stand_in = OPT.fit_frame
    tracked = []

    def opt(model, views, init=None, *, phases, device=None, **extra):
        r = stand_in(model, views, init, phases=phases, device=device, **extra)
        if standin["opt"][-1][0] == 1 and extra.get("normalize") is False:  # lost, then recovered from the skeleton
            tracked.append(phases)
            r.iou, r.eq5 = (np.full(len(views.cameras), 0.5), 0.5) if len(tracked) == 1 else (r.iou, 0.1)
        return r

    monkeypatch.setattr(OPT, "fit_frame", opt)
    res = warpfit.fit(synth_cap, "0:2", device="cpu", progress=False, **{**FAST, "reinit_full": True})
    t = res[1].metrics["objective"]["track"]
    assert t["reinitialised"] is True and t["lost"]["eq5_full"] is None
    assert standin["ik"] == [0, 1]  # the skeleton re-init's IK only: no whole pipeline


@pytest.mark.parametrize("hull_fall, lost", [(0.0, True), (0.2, False)])
def test_masks_that_got_worse_are_not_a_lost_track(standin, synth_cap, monkeypatch, hull_fall, lost):
    # the tracked fit's IoU falls by 0.15; the hull's own IoU falls by hull_fall in the same frame
    import warpfit.pipeline.quality as Q

    stand_in, real_hull_ious = OPT.fit_frame, Q.hull_ious
    calls = []

    def hull_ious(views, device=None):
        calls.append(1)
        out = real_hull_ious(views, device)
        return {c: x - (hull_fall if len(calls) == 2 else 0.0) for c, x in out.items()}

    def opt(model, views, init=None, *, phases, device=None, **extra):
        r = stand_in(model, views, init, phases=phases, device=device, **extra)
        if standin["opt"][-1][0] == 1 and extra.get("normalize") is False:
            r.iou = np.asarray(r.iou) - 0.15
        return r

    monkeypatch.setattr(Q, "hull_ious", hull_ious)
    monkeypatch.setattr(OPT, "fit_frame", opt)
    res = warpfit.fit(synth_cap, "0:2", device="cpu", progress=False, **{**FAST, "reinit_full": False})
    assert ("lost" in res[1].metrics["objective"]["track"]) == lost
    assert T.lost_threshold(0.9, 0.03, 0.7, 0.8) == pytest.approx(0.77)
    assert T.lost_threshold(0.9, 0.03, 0.9, 0.8) == pytest.approx(0.87)  # better masks do not raise the bar
    assert T.lost_threshold(0.9, 0.03) == pytest.approx(0.87)
