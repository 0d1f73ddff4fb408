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
    # frame 2, tracked and not lost, extracts no hull skeleton (option hull_skeleton "first")
    if recarve:  # 4 cameras, a 64-voxel hull: a first frame has two skeletons, and so has the full re-init, which
        # extracts only the re-carved one again (the hull's is the tracked frame's)
        assert standin["skeleton"] == [[], ["arm_grid"], [], ["arm_grid"]]
        assert standin["ik"] == [0, 0, 1, 1, 1]
    else:  # one skeleton for frames 0 and 1 (lost), extracted once; the re-init's IK, then the full pipeline's
        assert standin["skeleton"] == [[], []]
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
    with pytest.raises(InputError, match="option 'reinit_full' expects one of False, True, 'auto'"):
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

    def hull_ious(views, device=None, defer=False):
        calls.append(1)
        out = real_hull_ious(views, device)
        out = {c: x - (hull_fall if len(calls) == 2 else 0.0) for c, x in out.items()}
        return Q.PendingHullIous(lambda: out) if defer else out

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


def test_lost_threshold_sudden_fall_only():
    """With the recent frames' IoUs, a slow drift below the first frame's reference is not a loss; a sudden fall
    below both references is; the hull's fall is allowed against each."""
    drift = [(0.895, 0.986)] * 5  # the sequence drifted 0.925 -> 0.895 while the hull stayed
    t = T.lost_threshold(0.925, 0.03, 0.986, 0.986, drift)
    assert t == pytest.approx(0.895 - 0.015)
    assert 0.89 >= t  # the drifted fit is not lost (the first-frame test alone would call it lost)
    assert 0.89 < T.lost_threshold(0.925, 0.03, 0.986, 0.986)
    fell = T.lost_threshold(0.925, 0.03, 0.986, 0.986, [(0.925, 0.986)] * 5)  # no drift: the first-frame test
    assert fell == pytest.approx(0.895)
    # the hull fell 0.02 this frame: both references allow it
    assert T.lost_threshold(0.925, 0.03, 0.966, 0.986, drift) == pytest.approx(0.895 - 0.015 - 0.02)
    # hull IoUs unknown for some recent frame: the recent test without the allowance
    assert T.lost_threshold(0.925, 0.03, 0.976, 0.986, [(0.895, None)] + drift[1:]) == pytest.approx(0.88)
    assert T.lost_threshold(0.925, 0.03, None, None, []) == pytest.approx(0.895)


def test_recent_window_checked():
    """fit_iter's start[2], the recent window: numbers kept as floats, the last RECENT_FRAMES only; a malformed
    window is one clear error."""
    from warpfit.pipeline.run import check_recent

    window = [[0.9 + 0.01 * i, None if i % 2 else 0.98] for i in range(T.RECENT_FRAMES + 3)]
    got = check_recent(window)
    assert len(got) == T.RECENT_FRAMES
    assert got[-1] == (pytest.approx(0.9 + 0.01 * (T.RECENT_FRAMES + 2)), None if (T.RECENT_FRAMES + 2) % 2 else 0.98)
    assert got[0][0] == pytest.approx(0.93)
    with pytest.raises(InputError, match="start's third item"):
        check_recent([0.9])


def test_lazy_skeleton_extracted_once_and_only_when_asked():
    """A tracked frame's LazySkeleton runs its job only at the first get (tracking lost), once; extract=False
    leaves an unasked one unextracted; a failing job gives None with one warning."""
    from warpfit.hull import frame_skeletons as FS

    calls = []
    lazy = FS.LazySkeleton(lambda: calls.append(1) or "skeleton")
    assert FS.resolve_skeleton(lazy, 4, extract=False) is None and calls == [] and not lazy.started
    assert FS.resolve_skeleton(lazy, 4) == "skeleton" and lazy.started
    assert FS.resolve_skeleton(lazy, 4, extract=False) == "skeleton" and calls == [1]  # asked once: kept
    failing = FS.LazySkeleton(lambda: (_ for _ in ()).throw(InputError("visual hull: found 3 extremities")))
    with pytest.warns(UserWarning, match="frame 000005: hull skeleton failed"):
        assert FS.resolve_skeleton(failing, 5) is None
    assert FS.resolve_skeleton(failing, 5) is None
