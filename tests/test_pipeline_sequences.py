"""warpfit.fit on sequences: tracking, a known shape, the shape window, two skeletons, the IK
hypotheses (the expensive stages replaced by the stand-ins of pipeline_standins)."""

import json
import types

import numpy as np
import pytest
import warpfit
import warpfit.fitting.optimize as OPT
import warpfit.fitting.sequence as SEQ
import warpfit.fitting.skeleton_ik as IK
import warpfit.hull.frame_skeletons as FS
import warpfit.hull.skeleton as SK
from warpfit.capture.masks import clean_masks
from warpfit.capture.views import Views
from warpfit.errors import InputError
from warpfit.pipeline import final_eq5

from pipeline_standins import (  # noqa: F401  (fixtures)
    FAST,
    REAL_FIT_SEQUENCE,
    _crash_at_png,
    _no_temp_files,
    _optimizer_scoring_the_start,
    _params_core,
    cap_dir,
    standin,
    synth_cap,
)

# --- sequences -----------------------------------------------------------------------------------------------

def test_tracking_starts_from_previous_frame_with_one_shape(standin, synth_cap):
    res = warpfit.fit(synth_cap, device="cpu", progress=False, **FAST)
    assert standin["ik"] == [0]  # only the first frame is initialised from its skeleton
    stages = [(k, s) for k, s, _ in standin["opt"]]
    # frame 0: the pose alone (coarsest level), then shape and pose + shape (coarsest), then pose + shape at the
    # finer levels; later frames: the pose from the last
    assert stages == [(0, ("pose",)), (0, ("shape", "pose_shape")), (0, ("pose_shape",)), (1, ("pose",)),
                      (2, ("pose",))]
    for i in (1, 2):
        k, _, start = standin["opt"][i + 2]
        np.testing.assert_array_equal(start[0], res[i - 1].shape)
        np.testing.assert_array_equal(start[1], res[i - 1].pose)
        np.testing.assert_array_equal(start[2], res[i - 1].translation)
        np.testing.assert_array_equal(res[i].shape, res[0].shape)  # one shape for the sequence
        assert res[i].metrics["tracking"] and "track" in res[i].metrics["timings_s"]
    assert not res[0].metrics["tracking"]


def test_a_known_shape_is_held_and_only_the_pose_fitted(standin, synth_cap, cap_dir, tmp_path):
    """Option shape (`--shape-from`): IK with that body (no stature fit), the pose alone at every level, no
    shape window even when shape_frames asks for one; every frame keeps the shape exactly."""
    known = np.linspace(-1.0, 1.0, 20)
    res = warpfit.fit(cap_dir, device="cpu", out=tmp_path / "o", progress=False,
                      **{**FAST, "shape_frames": 3, "shape": known})
    assert standin["sequence"] == []  # no window
    assert [s for _, s, _ in standin["opt"]] == [("pose",), ("pose",), ("pose",), ("pose",)]
    np.testing.assert_array_equal(standin["opt"][0][2][0], known)  # the first fit starts from the known body
    for r in res:
        np.testing.assert_array_equal(r.shape, known)
        assert "shape" not in r.metrics["objective"] and "sequence" not in r.metrics["objective"]
    assert set(res[0].metrics["objective"]) >= {"ik", "pose", "refine"}
    p = json.loads((tmp_path / "o" / "000000" / "params.json").read_text())
    assert p["shape_source"] == "given" and p["shape"] == known.tolist()
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["shape"] == known.tolist() and summary["options"]["shape"] == known.tolist()
    assert "Shape coefficients (units of sigma), given (held fixed)" in (tmp_path / "o" / "report.html").read_text()
    # the same run without it fits the shape (the stand-in moves it halfway to the truth)
    standin["opt"].clear()
    free = warpfit.fit(cap_dir, "0", device="cpu", out=tmp_path / "free", progress=False, **FAST)
    assert ("shape", "pose_shape") in [s for _, s, _ in standin["opt"]]
    assert not np.allclose(free[0].shape, known)
    html = (tmp_path / "free" / "report.html").read_text()
    assert "Shape coefficients (units of sigma)</h2>" in html and "held fixed" not in html


def test_a_known_shape_reaches_the_ik_unfitted(monkeypatch, synth_cap):
    """skeleton_ik gets the known shape and fit_shape=False, on the first frame and in the restarts' legs start."""
    seen = []
    real = IK.skeleton_ik

    def spy(model, skel, views, *, shape=None, fit_shape=True, device=None):
        masks, cameras = views.masks, views.cameras
        seen.append((None if shape is None else np.asarray(shape).copy(), fit_shape))
        return real(model, skel, views, shape=shape, fit_shape=fit_shape, device=device)

    monkeypatch.setattr(IK, "skeleton_ik", spy)
    monkeypatch.setattr(OPT, "fit_frame", lambda model, views, init=None, *, phases, device=None, **extra:
                        types.SimpleNamespace(shape=np.asarray(init[0]), pose=np.asarray(init[1]),
                                              translation=np.asarray(init[2]), eq5=0.1, iou=np.full(4, 0.5),
                                              history=[]))
    known = np.full(20, 0.25)
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, escape=True, **{**FAST, "shape": known})[0]
    assert len(seen) >= 2 and all(f is False and np.array_equal(a, known) for a, f in seen)  # IK + legs start
    np.testing.assert_array_equal(r.shape, known)


@pytest.mark.parametrize("bad, match", [
    (np.zeros(7), "option 'shape' has 7 coefficients but the body model has 20"),
    ([0.0] * 19 + [float("nan")], "NaN/inf"),
    ([[0.0] * 20], "shape \\(S,\\)"),
    ({"tall": 1.0}, "expects a list of shape coefficients"),
    ([0.0] * 19 + [-12.5], "a coefficient of 12.5 sigma"),
    ("tall", "tall: cannot read"),  # a path
])
def test_a_bad_known_shape_is_refused(cap_dir, bad, match):
    with pytest.raises(InputError, match=match):
        warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape=bad)


def test_resume_refuses_a_folder_of_the_other_shape_source_or_model(standin, cap_dir, tmp_path):
    out = tmp_path / "out"
    warpfit.fit(cap_dir, "0", device="cpu", out=out, progress=False, **FAST)
    with pytest.raises(InputError, match="shape_source = 'fitted' but this run uses 'given'"):
        warpfit.fit(cap_dir, "0", device="cpu", out=out, progress=False, resume=True, shape=np.zeros(20), **FAST)
    p = out / "000000" / "params.json"  # a folder from before the keys existed counts as fitted, this model
    doc = json.loads(p.read_text())
    del doc["shape_source"], doc["model"]
    p.write_text(json.dumps(doc))
    r = warpfit.fit(cap_dir, "0", device="cpu", out=out, progress=False, resume=True, **FAST)[0]
    assert r.metrics["resumed"]
    p.write_text(json.dumps(dict(doc, model="0123456789abcdef")))  # fitted with another body model
    with pytest.raises(InputError, match="model = '0123456789abcdef'"):
        warpfit.fit(cap_dir, "0", device="cpu", out=out, progress=False, resume=True, **FAST)


@pytest.mark.parametrize("gain, kept", [(0.5, True), (2.0, False)])
def test_shape_frames_fits_one_shape_to_the_first_frames(standin, synth_cap, gain, kept):
    """shape_frames=3: frames 0-2 are fitted (frame 0 in full, 1 and 2 tracked from the frame before, as without
    the window), then one shape and their poses are fitted together; kept only when the summed Eq. 5 falls."""
    standin["sequence_gain"] = gain
    opts = {**FAST, "shape_frames": 3}
    res = warpfit.fit(synth_cap, device="cpu", progress=False, **opts)
    plain = warpfit.fit(synth_cap, device="cpu", progress=False, **FAST)
    assert standin["sequence"] == [[0, 1, 2]]  # once, over the three frames
    # tracking inside the window ran from the frames as fitted before the joint fit, as without it
    for i in (1, 2):
        k, _, start = standin["opt"][i + 2]
        np.testing.assert_array_equal(start[1], plain[i - 1].pose)
    for r, p in zip(res, plain):
        seq = r.metrics["objective"]["sequence"]
        assert seq["frames"] == [0, 1, 2] and seq["kept"] is kept and seq["eq5_before"] == pytest.approx(0.1)
        if kept:
            assert seq["eq5"] == pytest.approx(0.05) and final_eq5(r.metrics["objective"]) == pytest.approx(0.05)
            np.testing.assert_array_equal(r.shape, res[0].shape)  # one shape for the window
            assert not np.allclose(r.pose, p.pose)
            body = warpfit.BodyModel.load().forward(r.shape, r.pose, r.translation)
            np.testing.assert_allclose(r.vertices, body.vertices, atol=1e-9)
        else:
            assert seq["eq5"] is None and final_eq5(r.metrics["objective"]) == pytest.approx(0.1)
            np.testing.assert_array_equal(r.pose, p.pose)
            np.testing.assert_array_equal(r.shape, p.shape)
    assert "sequence" in res[2].metrics["timings_s"] and "sequence" not in res[0].metrics["timings_s"]
    # shape_frames 0 and 1, and independent fits, have no window
    for extra in ({"shape_frames": 1}, {"shape_frames": 0}, {"shape_frames": 3, "independent": True}):
        standin["sequence"].clear()
        warpfit.fit(synth_cap, "0:2", device="cpu", progress=False, **{**FAST, **extra})
        assert standin["sequence"] == []


def test_shape_frames_joint_fit_failure_keeps_the_tracked_frames(standin, synth_cap, monkeypatch):
    def failing(*args, **kwargs):
        raise warpfit.WarpfitError("optimiser: line search failed")

    monkeypatch.setattr(SEQ, "fit_sequence", failing)
    with pytest.warns(UserWarning, match="joint shape fit failed"):
        res = warpfit.fit(synth_cap, device="cpu", progress=False, **{**FAST, "shape_frames": 3})
    plain = warpfit.fit(synth_cap, device="cpu", progress=False, **FAST)
    for r, p in zip(res, plain):
        np.testing.assert_array_equal(r.pose, p.pose)
        seq = r.metrics["objective"]["sequence"]
        assert seq["kept"] is False and "line search failed" in seq["error"]


def test_shape_frames_window_longer_than_the_frames_and_then_tracking(standin, synth_cap):
    """A window longer than the sequence takes every frame; a window of 2 is fitted after frame 1 and frame 2
    is tracked from the refitted frame 1, with the refitted shape."""
    res = warpfit.fit(synth_cap, device="cpu", progress=False, **{**FAST, "shape_frames": 10})
    assert standin["sequence"] == [[0, 1, 2]]
    standin["sequence"].clear()
    standin["opt"].clear()
    res = warpfit.fit(synth_cap, device="cpu", progress=False, **{**FAST, "shape_frames": 2})
    assert standin["sequence"] == [[0, 1]]
    k, stages_, start = standin["opt"][-1]
    assert k == 2 and stages_ == ("pose",)
    np.testing.assert_array_equal(start[0], res[1].shape)
    np.testing.assert_array_equal(start[1], res[1].pose)
    np.testing.assert_array_equal(res[2].shape, res[0].shape)
    assert "sequence" not in res[2].metrics["objective"]


def test_shape_stride_fits_every_other_frame_then_tracks_those_between(standin, synth_cap):
    """shape_frames=2, shape_stride=2: frames 0 and 2 are fitted first (2 tracked from 0 as fitted), their shape
    fitted together, then frame 1 is tracked from the refitted frame 0 with the refitted shape; results come
    in frame order."""
    res = warpfit.fit(synth_cap, device="cpu", progress=False, **{**FAST, "shape_frames": 2, "shape_stride": 2})
    assert standin["sequence"] == [[0, 2]] and [r.frame for r in res] == [0, 1, 2]
    stages_ = [(k, s) for k, s, _ in standin["opt"]]
    assert stages_ == [(0, ("pose",)), (0, ("shape", "pose_shape")), (0, ("pose_shape",)), (2, ("pose",)),
                       (1, ("pose",))]
    k, _, start = standin["opt"][3]
    assert not np.array_equal(start[1], res[0].pose)  # frame 2 from frame 0 as fitted, before the joint fit
    k, _, start = standin["opt"][4]  # frame 1 from the refitted frame 0
    np.testing.assert_array_equal(start[0], res[0].shape)
    np.testing.assert_array_equal(start[1], res[0].pose)
    np.testing.assert_array_equal(start[2], res[0].translation)
    for r in res:
        np.testing.assert_array_equal(r.shape, res[0].shape)  # one shape, the refitted one
    assert [r.metrics["objective"]["sequence"]["frames"] for r in (res[0], res[2])] == [[0, 2], [0, 2]]
    assert "sequence" not in res[1].metrics["objective"] and res[1].metrics["tracking"]
    assert "sequence" in res[2].metrics["timings_s"]
    # a stride that leaves one frame in the window: no joint fit
    standin["sequence"].clear()
    warpfit.fit(synth_cap, device="cpu", progress=False, **{**FAST, "shape_frames": 4, "shape_stride": 3})
    assert standin["sequence"] == []


@pytest.mark.parametrize("png", [5, 9])  # frame 1's first overlay (window frames 0 and 2 fitted) / frame 2's
def test_shape_stride_resume_fits_the_window_again_and_keeps_frames_between(standin, cap_dir, tmp_path,
                                                                           monkeypatch, png):
    """Stopped while writing frame 1 (between the window's frames) or frame 2 (the window's last): the resume
    fits the window (0, 2) again; frame 1, when complete, is loaded as written; the files equal a run never
    stopped."""
    opts = {**FAST, "shape_frames": 2, "shape_stride": 2}
    ref = tmp_path / "ref"
    warpfit.fit(cap_dir, device="cpu", out=ref, progress=False, **opts)
    out = tmp_path / "out"
    _crash_at_png(monkeypatch, png, lambda: warpfit.fit(cap_dir, device="cpu", out=out, progress=False, **opts))
    one_done = (out / "000001" / "params.json").is_file()
    assert (out / "000000" / "params.json").is_file() and one_done is (png == 9)
    standin["opt"].clear()
    standin["sequence"].clear()
    res = warpfit.fit(cap_dir, device="cpu", out=out, resume=True, progress=False, **opts)
    assert standin["sequence"] == [[0, 2]]
    assert (1 in {k for k, _, _ in standin["opt"]}) is not one_done
    assert [r.metrics["resumed"] for r in res] == [False, one_done, False]
    for f in ("000000", "000001", "000002"):
        assert _params_core(out / f / "params.json") == _params_core(ref / f / "params.json")
        assert (out / f / "body.ply").read_bytes() == (ref / f / "body.ply").read_bytes()
    _no_temp_files(out)


def test_shape_frames_real_joint_fit_after_stand_in_frames(standin, synth_cap, monkeypatch):
    """The real joint fit (warpfit.fitting.optimize.fit_sequence) on the stand-in frames (each halfway to the truth,
    160 px): kept, one shape, the summed Eq. 5 lower, and the frames' IoU measured again on the refitted
    bodies. (What it does to the surface error is measured at 1004 px by bench/accuracy.py --frames 6: at
    160 px, 1.5 cm a pixel, the shape is too loosely determined for a stable threshold.)"""
    from warpfit.metrics import iou
    from warpfit.ops import rasterize_masks

    monkeypatch.setattr(SEQ, "fit_sequence", REAL_FIT_SEQUENCE)
    res = warpfit.fit(synth_cap, device="cpu", progress=False, **{**FAST, "shape_frames": 3})
    model = warpfit.BodyModel.load()
    seqs = [r.metrics["objective"]["sequence"] for r in res]
    assert all(s["kept"] for s in seqs) and seqs[0]["eq5_frames_after"] < seqs[0]["eq5_frames_before"]
    assert sum(s["eq5"] for s in seqs) == pytest.approx(seqs[0]["eq5_frames_after"])
    for k, r in enumerate(res):
        np.testing.assert_array_equal(r.shape, res[0].shape)
        got = iou(rasterize_masks(r.vertices, model.faces, synth_cap.cameras, device="cpu"),
                  clean_masks(synth_cap.masks[k]))
        assert r.metrics["mean_iou"] == pytest.approx(float(np.mean(got)), abs=1e-9)


def test_shape_frames_are_written_after_the_joint_fit_and_resume_fits_them_again(standin, cap_dir, tmp_path,
                                                                                  monkeypatch):
    """The window's frames reach the disk and the caller only after the joint fit; a run stopped while they
    were being written is resumed by fitting the window again: the same files as a run never stopped."""
    opts = {**FAST, "shape_frames": 3}
    ref = tmp_path / "ref"
    warpfit.fit(cap_dir, device="cpu", out=ref, progress=False, **opts)
    it = warpfit.fit_iter(cap_dir, device="cpu", out=tmp_path / "streamed", progress=False, **opts)
    first = next(it)
    assert first.frame == 0 and first.metrics["objective"]["sequence"]["kept"]  # yielded after the joint fit
    it.close()

    out = tmp_path / "out"
    # frame 1's second overlay
    _crash_at_png(monkeypatch, 6, lambda: warpfit.fit(cap_dir, device="cpu", out=out, progress=False, **opts))
    assert (out / "000000" / "params.json").is_file() and not (out / "000001" / "params.json").exists()
    standin["ik"].clear()
    standin["sequence"].clear()
    res = warpfit.fit(cap_dir, device="cpu", out=out, resume=True, progress=False, **opts)
    assert standin["ik"] == [0] and standin["sequence"] == [[0, 1, 2]]  # the window again, frame 0 included
    assert not any(r.metrics["resumed"] for r in res)
    for f in ("000000", "000001", "000002"):
        assert _params_core(out / f / "params.json") == _params_core(ref / f / "params.json")
        assert (out / f / "body.ply").read_bytes() == (ref / f / "body.ply").read_bytes()
    # all written: a resume fits nothing
    standin["opt"].clear()
    standin["sequence"].clear()
    warpfit.fit(cap_dir, device="cpu", out=out, resume=True, progress=False, **opts)
    assert standin["opt"] == [] and standin["sequence"] == []


@pytest.mark.parametrize("recarve", [False, True])
def test_skeleton_recarve_option_passes_masks_and_cameras(standin, synth_cap, recarve):
    warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, "skeleton_recarve": recarve})
    assert standin["skeleton"] == [["min_views", "tolerance", "views"] if recarve else []]


def test_skeleton_recarve_both_fits_each_skeleton_and_keeps_the_better(standin, synth_cap, monkeypatch):
    g = synth_cap.gt[0].params
    good = (np.zeros(20), np.asarray(g["pose"]), np.asarray(g["translation"]))
    bad = (np.zeros(20), np.asarray(g["pose"]) + 0.3, np.asarray(g["translation"]))
    winner = {"recarved": good, "hull": bad}

    def skeleton(grid, *, up=None, device=None, **kwargs):
        standin["skeleton"].append(sorted(kwargs))
        tag = "recarved" if kwargs else "hull"
        if winner[tag] is None:
            raise InputError(f"visual hull ({tag}): found 3 extremities")
        return types.SimpleNamespace(joints=dict(synth_cap.gt[0].joints), tag=tag)

    def ik(model, skel, views, *, shape=None, fit_shape=True, device=None):
        masks, cameras = views.masks, views.cameras
        p = winner[skel.tag]
        return p, {"candidate": 0, "candidates": 1, "scores": [0.1], "joints": None, "ranked": [(0, 0.1, p)]}

    starts = []
    monkeypatch.setattr(FS, "frame_skeleton", skeleton)
    monkeypatch.setattr(IK, "skeleton_ik", ik)
    monkeypatch.setattr(OPT, "fit_frame",
                        _optimizer_scoring_the_start(g["pose"], starts, lambda: winner.get("coarse_misleads")))
    # 4 cameras, a 64-voxel hull: coarse enough to be carved again, so two skeletons, each fitted through every
    # level; the re-carved one's fits better and is kept
    r = warpfit.fit(synth_cap, "0:2", device="cpu", progress=False,
                    **{**FAST, "skeleton_recarve": "both", "hull_skeleton": "all"})
    # the tight hull extracted as it is (arm_grid given, tight_hull not run on it again); the tracked frame (its
    # skeleton asked for: hull_skeleton "all"): the hull's only
    assert standin["skeleton"] == [[], ["arm_grid"], []]
    assert [st for st, _, _ in starts[:6]] == [("pose",), ("pose",), ("shape", "pose_shape"), ("shape", "pose_shape"),
                                            ("pose_shape",), ("pose_shape",)]
    np.testing.assert_array_equal(starts[4][1], bad[1])
    np.testing.assert_array_equal(starts[5][1], good[1])
    np.testing.assert_array_equal(r[0].pose, good[1])
    a = r[0].metrics["objective"]["ik"]["assignment"]
    assert a["skeleton"] == "recarved" and a["skeleton_eq5"]["recarved"] < a["skeleton_eq5"]["hull"]
    assert len(r) == 2
    # the finest level decides, not the coarsest
    winner["coarse_misleads"] = True
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, "skeleton_recarve": "both"})[0]
    np.testing.assert_array_equal(r.pose, good[1])
    winner["coarse_misleads"] = False
    # the other way round: the hull's skeleton wins
    starts.clear()
    standin["skeleton"].clear()
    winner.update(recarved=bad, hull=good)
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, "skeleton_recarve": "both"})[0]
    np.testing.assert_array_equal(r.pose, good[1])
    assert r.metrics["objective"]["ik"]["assignment"]["skeleton"] == "hull"
    # the hull's skeleton fails: the re-carved one alone
    starts.clear()
    standin["skeleton"].clear()
    winner.update(recarved=good, hull=None)
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, "skeleton_recarve": "both"})[0]
    assert [st for st, _, _ in starts] == [("pose",), ("shape", "pose_shape"), ("pose_shape",)]
    assert "skeleton" not in r.metrics["objective"]["ik"]["assignment"]
    winner.update(recarved=None)  # both fail: the hull's error
    with pytest.raises(InputError, match=r"\(hull\): found 3"):
        warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, "skeleton_recarve": "both"})
    # a hull fine enough already (tight_hull gives the grid itself, as for 8 cameras): one skeleton
    standin["skeleton"].clear()
    winner.update(hull=good)
    monkeypatch.setattr(SK, "tight_hull", lambda grid, *a, **k: grid)
    warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, "skeleton_recarve": "both"})
    assert standin["skeleton"] == [[]]
    with pytest.raises(InputError, match="skeleton_recarve"):
        warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, "skeleton_recarve": "yes"})


@pytest.mark.parametrize("recarve", [False, True])
def test_skeletons_for_frame_marks_only_the_recarved_skeleton(monkeypatch, recarve):
    grid, tight = types.SimpleNamespace(name="hull"), types.SimpleNamespace(name="tight")
    monkeypatch.setattr(SK, "tight_hull", lambda g, *a, **k: tight if recarve else g)
    monkeypatch.setattr(FS, "frame_skeleton", lambda g, up, device, **kw: types.SimpleNamespace(
        grid=g.name, diagnostics={"recarved": False}))
    views = Views((None,) * 4, np.zeros((4, 2, 2), np.uint8))
    sks = FS.skeletons_for_frame(grid, views, recarve="both", device="cpu")
    assert [(sk.grid, sk.diagnostics["recarved"]) for sk in sks] == (
        [("hull", False), ("tight", True)] if recarve else [("hull", False)])
    assert len(FS.skeletons_for_frame(grid, views, recarve="both", device="cpu", first=False)) == 1


def test_independent_fits_each_frame_on_its_own(standin, synth_cap):
    res = warpfit.fit(synth_cap, "0:2", device="cpu", progress=False, independent=True, **FAST)
    assert standin["ik"] == [0, 1]
    assert [s for _, s, _ in standin["opt"]] == [("pose",), ("shape", "pose_shape"), ("pose_shape",)] * 2
    assert all("ik" in r.metrics["timings_s"] and not r.metrics["tracking"] for r in res)


def test_fit_iter_streams_and_reports_on_early_stop(standin, cap_dir, tmp_path):
    out = tmp_path / "it"
    it = warpfit.fit_iter(cap_dir, device="cpu", out=out, progress=False, **FAST)
    first = next(it)
    assert first.frame == 0 and (out / "000000" / "params.json").is_file()
    assert not (out / "000001").exists()  # nothing ahead of the consumer
    assert not (out / "summary.json").exists()
    it.close()  # the caller stops: the report covers the frame done
    summary = json.loads((out / "summary.json").read_text())
    assert [f["frame"] for f in summary["frames"]] == [0]
    assert (out / "report.html").is_file()


def test_close_ik_candidates_are_both_aligned_and_the_better_kept(standin, synth_cap, monkeypatch):
    g = synth_cap.gt[0].params
    good = (np.zeros(20), np.asarray(g["pose"]), np.asarray(g["translation"]))
    bad = (np.zeros(20), np.asarray(g["pose"]) + 0.3, np.asarray(g["translation"]))
    far = (np.zeros(20), np.asarray(g["pose"]) - 0.3, np.asarray(g["translation"]))
    ranked = [(4, 0.100, bad), (1, 0.120, good), (2, 0.5, far)]  # IK ranks the wrong one first, by a little

    def ik(model, skel, views, *, shape=None, fit_shape=True, device=None):
        masks, cameras = views.masks, views.cameras
        return bad, {"candidate": 4, "candidates": 3, "scores": [0.1, 0.12, 0.5], "joints": None, "ranked": ranked}

    starts = []
    monkeypatch.setattr(IK, "skeleton_ik", ik)
    monkeypatch.setattr(OPT, "fit_frame", _optimizer_scoring_the_start(g["pose"], starts))
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **FAST)[0]
    # 'far' is not tried; 'bad' aligns much worse than 'good' and gets no shape fit
    assert [st for st, _, _ in starts] == [("pose",), ("pose",), ("shape", "pose_shape"), ("pose_shape",)]
    assert [lv for _, _, lv in starts] == [(4,), (4,), (4,), (2, 1)]  # coarsest level, then the finer ones
    np.testing.assert_array_equal(starts[2][1], good[1])  # the shape fit starts from the better alignment
    hyps = r.metrics["objective"]["pose"]["hypotheses"]
    assert [h["candidate"] for h in hyps] == [1, 4]
    assert r.metrics["objective"]["ik"]["assignment"]["candidate"] == 1
    # both aligned about as well: both are shape-fitted at the coarsest level, the better one goes on
    starts.clear()
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, hypothesis_prune=1e9, **FAST)[0]
    assert [st for st, _, _ in starts] == [("pose",), ("pose",), ("shape", "pose_shape"), ("shape", "pose_shape"),
                                          ("pose_shape",)]
    np.testing.assert_array_equal(starts[4][1], good[1])
    assert [h["candidate"] for h in r.metrics["objective"]["pose"]["refined"]] == [1, 4]
    # one hypothesis only: no second alignment
    starts.clear()
    warpfit.fit(synth_cap, "0", device="cpu", progress=False, hypotheses=1, **FAST)
    assert [st for st, _, _ in starts] == [("pose",), ("shape", "pose_shape"), ("pose_shape",)]
    # two skeletons (this 4-camera hull is carved again): the default prunes nothing, both of each skeleton's
    # hypotheses are shape-fitted; 1.1 given explicitly prunes as with one skeleton
    for prune, shape_fits in ((None, 4), (1.1, 2)):
        starts.clear()
        warpfit.fit(synth_cap, "0", device="cpu", progress=False,
                    **{**FAST, "skeleton_recarve": "both", "hypothesis_prune": prune})
        assert [st for st, _, _ in starts] == ([("pose",)] * 4 + [("shape", "pose_shape")] * shape_fits
                                               + [("pose_shape",)] * 2)


def test_a_run_started_warm_tracks_its_first_frame_as_the_whole_run_does(standin, cap_dir, tmp_path):
    """start= (a chunk of a long sequence): frame 1 fitted from frame 0's params.json gives what the run over both
    frames gave it, with no first-frame pipeline (no IK); a bad start file is refused naming it."""
    whole = warpfit.fit(cap_dir, "0:2", device="cpu", out=tmp_path / "whole", progress=False, **FAST)
    standin["ik"].clear()
    warm = warpfit.fit(cap_dir, "1", device="cpu", out=tmp_path / "warm", progress=False,
                       start=tmp_path / "whole" / "000000" / "params.json", **FAST)
    assert standin["ik"] == [] and warm[0].metrics["tracking"] is True
    for a, b in zip((whole[1].shape, whole[1].pose, whole[1].translation), (warm[0].shape, warm[0].pose,
                                                                            warm[0].translation)):
        np.testing.assert_array_equal(a, b)
    cold = warpfit.fit(cap_dir, "1", device="cpu", progress=False, **FAST)  # negative control: from scratch
    assert standin["ik"] != [] and not np.array_equal(cold[0].pose, warm[0].pose)
    with pytest.raises(InputError, match="cannot start from this file"):
        warpfit.fit(cap_dir, "1", device="cpu", progress=False, start=tmp_path / "nothing.json", **FAST)
    with pytest.raises(InputError, match="give one of them"):
        warpfit.fit(cap_dir, "1", device="cpu", progress=False, start=whole[0], independent=True, **FAST)
