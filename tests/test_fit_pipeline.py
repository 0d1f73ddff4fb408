"""warpfit.pipeline (warpfit.fit): the pipeline's orchestration, its outputs (FORMATS.md), atomic writes, resume, the CLI.

Most tests replace the two expensive stages (pose init, optimiser) by fast deterministic stand-ins computed
from the synthetic ground truth, so they test what this module does (order of stages, state passed between
frames, files, resume) in seconds. ``test_real_pipeline_tiny_capture`` runs every real stage.
"""

import json
import os
import types
from pathlib import Path

import numpy as np
import pytest

import warpfit
import warpfit.fitting.optimize as OPT
import warpfit.fitting.sequence as SEQ
import warpfit.fitting.skeleton_ik as IK
import warpfit.hull.frame_skeletons as FS
import warpfit.hull.skeleton as SK
import warpfit.pipeline.first_frame as FF
import warpfit.pipeline.tracking as T
from warpfit.capture.masks import clean_masks
from warpfit.capture.views import Views
from warpfit.pipeline import FitOptions, final_eq5
from warpfit.pipeline.timer import FIRST_FRAME_STAGES
from warpfit import fileio as outputs
from warpfit.errors import InputError

REAL_FIT_SEQUENCE = SEQ.fit_sequence  # before any stand-in replaces it

# the stand-in tests need neither gt errors nor a fine hull, and one skeleton per frame (the 4-camera capture's
# hull would be carved again for a second one: test_skeleton_recarve_both_...)
FAST = {"evaluate": False, "hull_resolution": 64, "skeleton_recarve": False, "shape_frames": 0,  # window: own tests
        "body_image": False}  # own test
CANONICAL = {"head", "neck", "thorax", "pelvis", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
             "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
             "right_ankle"}


@pytest.fixture(scope="module")
def synth_cap():
    from warpfit.synth import make_capture

    return make_capture(seed=11, cameras=4, size=160, frames=3, motion="walk", device="cpu")


@pytest.fixture(scope="module")
def cap_dir(synth_cap, tmp_path_factory):
    return synth_cap.write(tmp_path_factory.mktemp("cap") / "capture")


@pytest.fixture
def standin(monkeypatch, synth_cap):
    """Fast stand-ins for skeleton, IK and the optimiser (halfway from the start towards the ground truth)."""
    calls = {"ik": [], "opt": [], "skeleton": [], "extra": []}
    gts = [g.params for g in synth_cap.gt]

    def frame_of(masks):  # which synthetic frame these observed masks are (cleaned, maybe a camera subset)
        def score(m):
            return sum(max(int(np.count_nonzero((o != 0) == (v != 0))) for v in m) for o in masks)

        return int(np.argmax([score(m) for m in synth_cap.masks]))

    def ik(model, skel, views, *, shape=None, fit_shape=True, device=None):
        masks, cameras = views.masks, views.cameras
        g = gts[frame_of(masks)]
        calls["ik"].append(frame_of(masks))
        params = (np.zeros(20) if shape is None else np.asarray(shape), np.asarray(g["pose"]) * 0.9,
                  np.asarray(g["translation"]) + 0.01)
        return params, {"candidate": 0, "candidates": 1, "scores": [0.1], "joints": dict(synth_cap.gt[0].joints)}

    def opt(model, views, init=None, *, stages, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        k = frame_of(masks)
        g = gts[k]
        calls["opt"].append((k, stages, tuple(np.asarray(x).copy() for x in params)))
        calls["extra"].append(extra)
        a, p, t = (np.asarray(x, np.float64) for x in params)
        if "shape" in stages or "pose_shape" in stages:
            a = 0.5 * (a + np.asarray(g["shape"]))
        p = 0.5 * (p + np.asarray(g["pose"]))
        t = 0.5 * (t + np.asarray(g["translation"]))
        rec = [types.SimpleNamespace(stage=s, level=1, smooth_start=2.0, smooth_end=1.0, eq5_start=0.2,
                                     eq5_end=0.1, seconds=0.01) for s in stages]
        return types.SimpleNamespace(shape=a, pose=p, translation=t, eq5=0.1, iou=np.full(len(cameras), 0.99),
                                     history=rec)

    def skeleton(grid, *, up=None, device=None, **kwargs):
        assert grid.occupancy.any()
        calls["skeleton"].append(sorted(kwargs))
        return types.SimpleNamespace(joints=dict(synth_cap.gt[0].joints))

    def sequence(model, frames, *, pyramid, max_iter, device=None):
        frames = [(v.cameras, v.masks, p) for v, p in frames]
        ks = [frame_of(m) for _, m, _ in frames]
        calls["sequence"].append(ks)
        a = 0.5 * (np.asarray(frames[-1][2][0]) + np.asarray(gts[ks[0]]["shape"]))
        poses = np.stack([0.5 * (np.asarray(p) + np.asarray(gts[k]["pose"]))
                          for k, (_, _, (_, p, _)) in zip(ks, frames)])
        trans = np.stack([np.asarray(t) for _, _, (_, _, t) in frames])
        eq5_start = np.full(len(frames), 0.1)
        return types.SimpleNamespace(shape=a, poses=poses, translations=trans, eq5_start=eq5_start,
                                     eq5=eq5_start * calls["sequence_gain"])

    calls["sequence"], calls["sequence_gain"] = [], 0.5
    monkeypatch.setattr(FS, "frame_skeleton", skeleton)
    monkeypatch.setattr(IK, "skeleton_ik", ik)
    monkeypatch.setattr(OPT, "fit_frame", opt)
    monkeypatch.setattr(SEQ, "fit_sequence", sequence)
    return calls


def _defaults(monkeypatch, **defaults):
    """Run the CLI (which passes no such options) with other FitOptions defaults."""
    build = FitOptions.from_kwargs
    monkeypatch.setattr(FitOptions, "from_kwargs", classmethod(lambda cls, options: build({**defaults, **options})))


def _no_temp_files(root: Path):
    left = [p for p in Path(root).rglob("*") if p.name.startswith(".") or p.name.endswith(".tmp")]
    assert left == [], f"temporary files left: {left}"


def _crash_at_png(monkeypatch, n, run):
    """run() with outputs.write_png dying at its n-th call (KeyboardInterrupt inside the atomic write, a
    half-written temporary left behind); the real write_png is back afterwards."""
    real_png = outputs.write_png
    count = {"n": 0}

    def crashing_png(path, image):
        count["n"] += 1
        if count["n"] == n:
            with outputs.atomic_write(path, "wb") as fh:
                fh.write(b"\x89PNG half")
                raise KeyboardInterrupt
        real_png(path, image)

    monkeypatch.setattr(outputs, "write_png", crashing_png)
    with pytest.raises(KeyboardInterrupt):
        run()
    monkeypatch.setattr(outputs, "write_png", real_png)


def _read_png_size(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint8
    return img


def _params_core(path):
    p = json.loads(Path(path).read_text())
    return p["shape"], p["pose"], p["translation"], p["iou"]


# --- outputs -------------------------------------------------------------------------------------------------

def test_outputs_exist_and_follow_formats(standin, cap_dir, tmp_path):
    from warpfit.body.model import BodyModel

    out = tmp_path / "out"
    res = warpfit.fit(cap_dir, "0:2", device="cpu", out=out, progress=False, hull_resolution=64, gt_samples=2000)
    model = BodyModel.load()
    assert [r.frame for r in res] == [0, 1]
    names = [f"cam{k:02d}" for k in range(4)]
    for r in res:
        d = out / f"{r.frame:06d}"
        v, f = outputs.read_ply(d / "body.ply")
        assert v.shape == (model.num_vertices, 3) and len(f) == len(model.faces)
        np.testing.assert_allclose(v, r.vertices, atol=1e-6)  # float32 on disk
        joints = json.loads((d / "joints.json").read_text())
        assert set(joints) == CANONICAL and all(len(x) == 3 for x in joints.values())
        p = json.loads((d / "params.json").read_text())
        assert len(p["shape"]) == 20 and np.shape(p["pose"]) == (model.num_joints, 3) and len(p["translation"]) == 3
        assert set(p["iou"]) == set(names) and all(0 <= x <= 1 for x in p["iou"].values())
        assert {"eq5", "smooth"} <= set(next(iter(p["objective"].values())))
        assert p["frame"] == r.frame and p["mode"] == "tracking"
        hv, hf = outputs.read_ply(d / "visual_hull.ply")
        assert len(hv) > 100 and len(hf) > 100
        skel = json.loads((d / "hull_skeleton.json").read_text())
        assert CANONICAL <= set(skel)
        for n in names:
            img = _read_png_size(d / "overlay" / f"{n}.png")
            assert img.shape == (160, 160, 3)
        # the stand-in optimiser leaves the fit near the truth: the overlay shows mostly "both"
        assert r.metrics["mean_iou"] > 0.7
    summary = json.loads((out / "summary.json").read_text())
    assert [f["frame"] for f in summary["frames"]] == [0, 1]
    assert summary["device"] == "cpu" and len(summary["shape"]) == 20
    assert {"warpfit", "warp", "numpy", "scipy", "opencv", "trimesh"} <= set(summary["versions"])
    for f in summary["frames"]:
        assert {"masks", "hull", "skeleton", "outputs"} <= set(f["timings_s"])
    assert summary["frames"][0]["ground_truth"]["surface_mean_mm"] > 0  # the capture has gt/
    html = (out / "report.html").read_text()
    assert "000001/overlay/cam03.png" in html
    _no_temp_files(out)


def test_overlays_lie_over_the_colour_images(standin, synth_cap, tmp_path):
    import shutil

    cap = tmp_path / "cap"
    synth_cap.write(cap)
    for k in range(4):
        img = np.zeros((160, 160, 3), np.uint8)
        img[:, :, 1] = 200  # a green scene: the background of the overlay must show it (dimmed)
        outputs.write_png(cap / "images" / f"cam{k:02d}" / "000000.png", img)
    shutil.rmtree(cap / "gt")
    warpfit.fit(cap, "0", device="cpu", out=tmp_path / "out", progress=False, **FAST)
    over = _read_png_size(tmp_path / "out" / "000000" / "overlay" / "cam00.png")[..., ::-1]  # RGB
    m = synth_cap.masks[0][0] > 0
    bg = over[~m]
    assert np.median(bg[:, 1]) == pytest.approx(200 * 0.55, abs=2) and np.median(bg[:, 0]) < 5


@pytest.mark.parametrize("on", [True, False])
def test_body_picture_is_written_and_shown_in_the_report(standin, cap_dir, tmp_path, on):
    out = tmp_path / "o"
    warpfit.fit(cap_dir, "0:2", device="cpu", out=out, progress=False, **{**FAST, "body_image": on})
    html = (out / "report.html").read_text()
    for f in ("000000", "000001"):
        assert (out / f / "body.png").is_file() == on
        assert (f"src='{f}/body.png'" in html) == on
    if on:
        img = _read_png_size(out / "000000" / "body.png")
        assert img.shape[0] == 480 and img.shape[1] > 100 and img.shape[2] == 3
    assert not list(out.rglob("*.tmp"))


def test_without_out_nothing_is_written(standin, synth_cap, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = warpfit.fit(synth_cap, [0], device="cpu", progress=False, hull_resolution=64, gt_samples=1000)
    assert len(res) == 1 and list(tmp_path.iterdir()) == []
    r = res[0]
    assert r.vertices.shape[1] == 3 and set(r.joints) == CANONICAL and r.shape.shape == (20,)
    assert r.metrics["ground_truth"] is not None  # in-memory ground truth is used too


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
    """stage_ik gets the known shape and fit_shape=False, on the first frame and in the restarts' legs start."""
    seen = []
    real = IK.skeleton_ik

    def spy(model, skel, views, *, shape=None, fit_shape=True, device=None):
        masks, cameras = views.masks, views.cameras
        seen.append((None if shape is None else np.asarray(shape).copy(), fit_shape))
        return real(model, skel, views, shape=shape, fit_shape=fit_shape, device=device)

    monkeypatch.setattr(IK, "skeleton_ik", spy)
    monkeypatch.setattr(OPT, "fit_frame", lambda model, views, init=None, *, stages, device=None, **extra:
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


@pytest.mark.parametrize("full, recarve", [(True, False), (False, False), (True, "both")])
def test_lost_tracking_is_reinitialised_and_the_lowest_eq5_kept(standin, synth_cap, monkeypatch, full, recarve):
    stand_in = OPT.fit_frame
    tracked = []  # frame 1's tracking calls: the tracking itself, then the re-initialisation from its skeleton

    def opt(model, views, init=None, *, stages, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        r = stand_in(model, views, params, stages=stages, device=device, **extra)
        k = standin["opt"][-1][0]
        if k == 1 and extra.get("normalize") is False:  # frame 1 tracked: lost (IoU 0.5), then a better re-init
            tracked.append(stages)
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

    def opt(model, views, init=None, *, stages, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        r = stand_in(model, views, params, stages=stages, device=device, **extra)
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

    def opt(model, views, init=None, *, stages, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        r = stand_in(model, views, params, stages=stages, device=device, **extra)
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

    def opt(model, views, init=None, *, stages, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        r = stand_in(model, views, params, stages=stages, device=device, **extra)
        k = standin["opt"][-1][0]
        if k == 1 and extra.get("normalize") is False:  # tracked 0.5 (lost), from the skeleton just above 0.9 x
            tracked.append(stages)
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


@pytest.mark.parametrize("recarve", [False, True])
def test_skeleton_recarve_option_passes_masks_and_cameras(standin, synth_cap, recarve):
    warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, "skeleton_recarve": recarve})
    assert standin["skeleton"] == [["min_views", "tolerance", "views"] if recarve else []]


def _optimizer_scoring_the_start(true_pose, starts, coarse_misleads=lambda: False):
    """Stand-in for stages.stage_optimize that leaves the parameters where they are and scores them by their
    distance from ``true_pose`` (closer: lower Eq. 5; inverted at the coarsest level while ``coarse_misleads()``);
    appends (stages, start pose, pyramid) to ``starts``."""
    def opt(model, views, init=None, *, stages, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        pyramid = tuple(extra.get("pyramid", ()))
        starts.append((stages, np.asarray(params[1]).copy(), pyramid))
        err = 0.1 + float(np.abs(np.asarray(params[1]) - np.asarray(true_pose)).mean())
        if coarse_misleads() and pyramid == (4,):
            err = 1.0 / err
        rec = [types.SimpleNamespace(stage=s, level=4, smooth_start=1.0, smooth_end=err, eq5_start=1.0,
                                     eq5_end=err, seconds=0.0) for s in stages]
        return types.SimpleNamespace(shape=params[0], pose=params[1], translation=params[2], eq5=err,
                                     iou=np.full(len(cameras), 0.99), history=rec)

    return opt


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
    r = warpfit.fit(synth_cap, "0:2", device="cpu", progress=False, **{**FAST, "skeleton_recarve": "both"})
    # the tight hull extracted as it is (arm_grid given, tight_hull not run on it again); the tracked frame: the
    # hull's only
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
def test_stage_skeletons_marks_only_the_recarved_skeleton(monkeypatch, recarve):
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


# --- atomic writes and resume --------------------------------------------------------------------------------

def test_crash_mid_frame_then_resume_gives_identical_results(standin, cap_dir, tmp_path, monkeypatch):
    ref = tmp_path / "ref"
    warpfit.fit(cap_dir, device="cpu", out=ref, progress=False, **FAST)

    out = tmp_path / "out"
    # frame 1, second overlay: the process dies mid-frame
    _crash_at_png(monkeypatch, 6, lambda: warpfit.fit(cap_dir, device="cpu", out=out, progress=False, **FAST))
    _no_temp_files(out)
    assert (out / "000000" / "params.json").is_file()
    assert not (out / "000001" / "params.json").exists()  # incomplete: no marker
    assert not (out / "000001" / "overlay" / "cam01.png").exists()  # nothing half-written under its name
    assert not (out / "summary.json").exists()

    # what a SIGKILL leaves: temporaries that atomic_write could not remove; the next run sweeps them
    for stale in (out / ".summary.json.k2j3.tmp", out / "000001" / ".body.ply.x8a.tmp",
                  out / "000001" / "overlay" / ".cam02.png.q1.tmp"):
        stale.parent.mkdir(parents=True, exist_ok=True)
        stale.write_bytes(b"partial")
    (out / "000001" / "keep.tmp").write_bytes(b"not ours")  # not a warpfit temporary: left alone
    standin["ik"].clear()
    standin["opt"].clear()
    res = warpfit.fit(cap_dir, device="cpu", out=out, resume=True, progress=False, **FAST)
    assert (out / "000001" / "keep.tmp").read_bytes() == b"not ours"
    (out / "000001" / "keep.tmp").unlink()
    assert standin["ik"] == []  # frame 0 was not fitted again
    assert [k for k, _, _ in standin["opt"]] == [1, 2]  # tracking: one pose-only call per frame
    assert res[0].metrics["resumed"] and not res[1].metrics["resumed"]
    for f in ("000000", "000001", "000002"):
        assert _params_core(out / f / "params.json") == _params_core(ref / f / "params.json")
        assert (out / f / "body.ply").read_bytes() == (ref / f / "body.ply").read_bytes()
        assert (out / f / "joints.json").read_bytes() == (ref / f / "joints.json").read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    assert [f["resumed"] for f in summary["frames"]] == [True, False, False]
    _no_temp_files(out)

    # everything complete now: a second resume fits nothing and returns the same numbers
    standin["opt"].clear()
    again = warpfit.fit(cap_dir, device="cpu", out=out, resume=True, progress=False, **FAST)
    assert standin["opt"] == []
    for a, b in zip(res, again):
        np.testing.assert_array_equal(a.shape, b.shape)
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_allclose(a.vertices, b.vertices, rtol=0, atol=1e-12)


def test_resume_refuses_folder_of_other_mode(standin, cap_dir, tmp_path):
    out = tmp_path / "out"
    warpfit.fit(cap_dir, "0", device="cpu", out=out, progress=False, **FAST)
    with pytest.raises(InputError, match="mode"):
        warpfit.fit(cap_dir, "0", device="cpu", out=out, progress=False, resume=True, independent=True, **FAST)


# --- argument checks -----------------------------------------------------------------------------------------

def test_out_inside_masks_is_refused(cap_dir):
    for bad in (cap_dir / "masks", cap_dir / "masks" / "cam00" / "x"):
        with pytest.raises(InputError, match="masks"):
            warpfit.fit(cap_dir, "0", device="cpu", out=bad, progress=False)
    assert sorted(p.name for p in (cap_dir / "masks").iterdir()) == ["cam00", "cam01", "cam02", "cam03"]


def test_bad_arguments(cap_dir, tmp_path):
    with pytest.raises(InputError, match="unknown option"):
        warpfit.fit(cap_dir, "0", device="cpu", progress=False, hull_resolutoin=64)
    for bad in ({"hypothesis_prune": 0.5}, {"hypothesis_prune": "x"}, {"hypothesis_ratio": float("nan")},
                {"hypothesis_ratio": None}):
        with pytest.raises(InputError, match=f"option '{next(iter(bad))}' expects a factor >= 1"):
            warpfit.fit(cap_dir, "0", device="cpu", progress=False, **bad)
    for bad in (-1, 2.5, "6", True, None):
        with pytest.raises(InputError, match="option 'shape_frames' expects a whole number >= 0"):
            warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape_frames=bad)
    for bad in (0, -2, 1.5, "2", False, None):
        with pytest.raises(InputError, match="option 'shape_stride' expects a whole number >= 1"):
            warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape_stride=bad)
    with pytest.raises(InputError, match="resume"):
        warpfit.fit(cap_dir, "0", device="cpu", progress=False, resume=True)
    with pytest.raises(InputError, match="frame"):
        warpfit.fit(cap_dir, "7", device="cpu", progress=False)
    with pytest.raises(InputError, match="nocam"):
        warpfit.fit(cap_dir, "0", cameras="cam00,nocam", device="cpu", progress=False)
    with pytest.raises(InputError):
        warpfit.fit(tmp_path / "nothing", device="cpu", progress=False)


def test_camera_subset(standin, synth_cap, cap_dir):
    for src in (synth_cap, cap_dir):
        res = warpfit.fit(src, "0", cameras=["cam03", "cam01", "cam02"], device="cpu", progress=False, **FAST)
        assert list(res[0].metrics["iou"]) == ["cam01", "cam02", "cam03"]


# --- CLI -----------------------------------------------------------------------------------------------------

def test_cli_fit_writes_report(standin, cap_dir, tmp_path, capsys, monkeypatch):
    from warpfit.cli import main

    _defaults(monkeypatch, evaluate=False)

    out = tmp_path / "cli"
    rc = main(["fit", str(cap_dir), "--out", str(out), "--frames", "0:2", "--device", "cpu", "--no-progress",
               "--hull-resolution", "64"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "report:" in text and str(out / "report.html") in text
    assert (out / "report.html").is_file() and (out / "000001" / "params.json").is_file()
    rc = main(["fit", str(cap_dir), "--out", str(out), "--frames", "0:2", "--device", "cpu", "--no-progress",
               "--resume"])
    assert rc == 0 and "(resumed)" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["fit", "{cap}", "--out", "{cap}/masks/out"],
    ["fit", "{tmp}/missing", "--out", "{tmp}/o"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--frames", "x:y"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--cameras", "camXX"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--device", "tpu"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--escape-iou", "1.5"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--shape-frames", "-1"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--shape-from", "{tmp}/missing.json"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--shape-from", "{cap}/cameras.json"],
    ["fit", "{cap}", "--out", "{tmp}/o", "--shape-from", "{cap}"],
])
def test_cli_bad_input_exits_2_with_one_line(cap_dir, tmp_path, capsys, argv):
    from warpfit.cli import main

    argv = [a.format(cap=cap_dir, tmp=tmp_path) for a in argv]
    assert main(argv + ["--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("warpfit: error:") and "\n" not in err
    assert not (cap_dir / "masks" / "out").exists()


@pytest.mark.parametrize("argv, expected", [
    ([], {}),
    (["--escape", "never"], {"escape": False}),
    (["--escape", "always", "--escape-iou", "0.9"], {"escape": True, "escape_iou": 0.9}),
    (["--escape", "auto"], {"escape": "auto"}),
    (["--shape-frames", "0"], {"shape_frames": 0}),
    (["--shape-frames", "12", "--escape", "never"], {"shape_frames": 12, "escape": False}),
    (["--shape-frames", "6", "--shape-stride", "3"], {"shape_frames": 6, "shape_stride": 3}),
])
def test_cli_fit_passes_the_escape_and_window_options(tmp_path, monkeypatch, capsys, argv, expected):
    import warpfit.pipeline as P
    from warpfit.cli import main

    seen = {}
    monkeypatch.setattr(P, "fit", lambda *a, **kw: seen.update(kw) or [])
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress"] + argv) == 0
    assert {k: seen[k] for k in ("escape", "escape_iou", "shape_frames", "shape_stride") if k in seen} == expected


def test_cli_fit_shape_from_passes_the_path(tmp_path, monkeypatch):
    import warpfit.pipeline as P
    from warpfit.cli import main

    seen = {}
    monkeypatch.setattr(P, "fit", lambda *a, **kw: seen.update(kw) or [])
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "o"), "--no-progress",
                 "--shape-from", str(tmp_path / "x.json")]) == 0
    assert seen["shape"] == str(tmp_path / "x.json")


def test_shape_from_a_summary_params_file_or_folder(standin, cap_dir, tmp_path):
    """option shape as a path: an earlier fit's summary.json, a frame's params.json or its output folder, read
    once the model is loaded; a file naming another body model is refused."""
    first = tmp_path / "first"
    warpfit.fit(cap_dir, "0:2", device="cpu", out=first, progress=False, **FAST)
    summary = json.loads((first / "summary.json").read_text())
    model = warpfit.BodyModel.load()
    assert summary["model"] == model.fingerprint and len(model.fingerprint) == 16
    p1 = json.loads((first / "000001" / "params.json").read_text())
    assert p1["model"] == model.fingerprint
    for src, want in ((first, summary["shape"]), (first / "summary.json", summary["shape"]),
                      (str(first / "000001" / "params.json"), p1["shape"])):
        r = warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape=src, **FAST)[0]
        np.testing.assert_array_equal(r.shape, want)
    other = dict(summary, model="0123456789abcdef")
    (tmp_path / "other.json").write_text(json.dumps(other))
    with pytest.raises(InputError, match="other.json: its shape was fitted with body model 0123456789abcdef"):
        warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape=tmp_path / "other.json", **FAST)
    del other["model"]  # a file from before the fingerprint: taken as it is
    (tmp_path / "old.json").write_text(json.dumps(other))
    r = warpfit.fit(cap_dir, "0", device="cpu", progress=False, shape=tmp_path / "old.json", **FAST)[0]
    np.testing.assert_array_equal(r.shape, summary["shape"])


@pytest.mark.parametrize("text, match", [
    ('{"mode": "independent", "shape": null}', "an --independent fit has no sequence shape"),
    ('{"frames": []}', 'no "shape" list'),
    ('[1, 2]', 'no "shape" list'),
    ("{not json", "not a JSON file"),
    ('{"shape": [1, "x"]}', "expects a list of shape coefficients"),
])
def test_read_shape_names_the_file_and_the_problem(tmp_path, text, match):
    f = tmp_path / "summary.json"
    f.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        outputs.read_shape(f)
    assert str(f) in str(info.value)


def test_fit_table_shows_the_final_eq5_when_a_restart_was_not_kept(capsys):
    from warpfit.commands.fit import print_table

    r = types.SimpleNamespace(frame=0, metrics={
        "iou": {"cam00": 0.9}, "mean_iou": 0.9, "total_s": 1.0, "ground_truth": None,
        "objective": {"shape": {"eq5": 0.01}, "refine": {"eq5": 0.004},
                      "escape": {"kept": False, "eq5": None, "eq5_before": 0.004}}})
    print_table([r])
    row = capsys.readouterr().out.splitlines()[1].split()
    assert row[3] == "0.004"  # the refinement's, not the escape record's None (nan)


# --- the real pipeline ---------------------------------------------------------------------------------------

def test_real_pipeline_tiny_capture(tmp_path):
    """Every real stage (hull, skeleton, IK, shape fit, refinement) on 4 cameras x 160 px (an A-pose: at
    this size the hull skeleton of harder poses is not reliable)."""
    from warpfit.synth import make_capture

    cap = make_capture(seed=11, cameras=4, size=160, pose="apose", device="cpu")
    res = warpfit.fit(cap, device="cpu", out=tmp_path / "real", progress=False, gt_samples=4000)
    r = res[0]
    assert r.metrics["mean_iou"] > 0.8, r.metrics
    assert set(r.metrics["objective"]) >= {"ik", "pose", "shape", "refine"}
    # 4 cameras: the hull was carved again and the frame fitted from both skeletons (skeleton_recarve="both")
    a = r.metrics["objective"]["ik"]["assignment"]
    assert a["skeleton"] in ("hull", "recarved") and a["skeleton_eq5"][a["skeleton"]] == min(a["skeleton_eq5"].values())
    doc = json.loads((tmp_path / "real" / "000000" / "hull_skeleton.json").read_text())
    assert doc["_meta"]["diagnostics"]["recarved"] == (a["skeleton"] == "recarved")
    # the optimiser lowered the paper's Eq. 5 from the initial pose
    assert r.metrics["objective"]["refine"]["eq5"] < r.metrics["objective"]["ik"]["eq5"]
    g = r.metrics["ground_truth"]
    assert g["surface_mean_mm"] < 30.0  # 160 px images: about 1.5 cm per pixel
    assert (tmp_path / "real" / "report.html").is_file()


def test_real_pipeline_with_a_known_shape(tmp_path):
    """Every real stage with the subject's shape given (the truth's): the shape is not moved, the pose is fitted
    coarse to fine (Eq. 5 down from the IK start) and the body lands on the truth."""
    from warpfit.synth import make_capture

    cap = make_capture(seed=11, cameras=4, size=160, pose="apose", device="cpu")
    known = np.asarray(cap.gt[0].params["shape"], np.float64)
    r = warpfit.fit(cap, device="cpu", progress=False, gt_samples=4000, shape=known, skeleton_recarve=False,
                    hull_resolution=64, escape=False)[0]
    np.testing.assert_array_equal(r.shape, known)
    o = r.metrics["objective"]
    assert "shape" not in o and o["refine"]["level"] == 1 and o["refine"]["eq5"] < o["ik"]["eq5"]
    assert r.metrics["ground_truth"]["surface_mean_mm"] < 30.0 and r.metrics["mean_iou"] > 0.8


def test_real_escape_restarts_never_raise_eq5(tmp_path):
    """The escape step with every real stage (the restarts' IK and coarse fits, the refinement): forced on a tiny
    capture, it records its rounds, and the frame's Eq. 5 is never above the fit it started from."""
    from warpfit.pipeline import final_eq5
    from warpfit.synth import make_capture

    cap = make_capture(seed=11, cameras=4, size=160, pose="apose", device="cpu")
    r = warpfit.fit(cap, device="cpu", out=tmp_path / "esc", progress=False, evaluate=False, escape=True,
                    skeleton_recarve=False, hull_resolution=64, hypotheses=1, overlays=False)[0]
    e = r.metrics["objective"]["escape"]
    assert set(e["rounds"][0]["tried"]) == {"arms", "left-arm", "right-arm", "yaw-", "yaw+", "legs"}
    assert all(np.isfinite(v) for rnd in e["rounds"] for v in rnd["tried"].values())
    assert 1 <= len(e["rounds"]) <= FF.ESCAPE_ROUNDS and len(e["taken"]) <= len(e["rounds"])
    assert final_eq5(r.metrics["objective"]) <= e["eq5_before"]
    assert (e["eq5"] is not None) == e["kept"]
    assert "escape" in r.metrics["timings_s"] and (tmp_path / "esc" / "report.html").is_file()
    p = json.loads((tmp_path / "esc" / "000000" / "params.json").read_text())
    assert p["objective"]["escape"]["taken"] == e["taken"]


def test_cli_demo_prints_errors_and_report(standin, tmp_path, capsys, monkeypatch):
    _defaults(monkeypatch, gt_samples=1000, hull_resolution=64)  # stand-in fits are far from the truth: slow

    from warpfit.cli import main

    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--size", "160", "--cameras", "4", "--seed", "11", "--device", "cpu",
               "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "surface distance mean" in text and "joints mean" in text and "IoU" in text
    assert f"report: {out / 'fit' / 'report.html'}" in text
    assert f"fitted body: {out / 'fit' / '000000' / 'body.png'}" in text and (out / "fit" / "000000" / "body.png").is_file()
    assert (out / "capture" / "cameras.json").is_file() and (out / "fit" / "000000" / "body.ply").is_file()
    # a second run into the same folder works (the capture is regenerated)
    assert main(["demo", "--out", str(out), "--size", "160", "--cameras", "4", "--device", "cpu", "--no-progress"]) == 0


def _optimizer_preferring_rested_arms(fine_eq5, calls):
    """Stand-in for stages.stage_optimize: parameters unchanged; Eq. 5 0.1 (IoU 0.9: a poor fit), except from a
    mean-shape start with both arms at rest, 0.01 at the coarsest level; ``fine_eq5`` at the finer levels for
    such a start (0.1 for any other). Appends (stages, pyramid, arms at rest) to ``calls``."""
    from warpfit.fitting.escape import arms_at_rest
    from warpfit.body.model import BodyModel

    model = BodyModel.load()

    def opt(model_, views, init=None, *, stages, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        pyramid = tuple(extra.get("pyramid", ()))
        rested = bool(np.all(np.asarray(params[0]) == 0)
                      and np.array_equal(arms_at_rest(model, params[1]), np.asarray(params[1])))
        calls.append((stages, pyramid, rested))
        err = (0.01 if pyramid == (4,) else fine_eq5) if rested else 0.1
        rec = [types.SimpleNamespace(stage=s, level=pyramid[-1] if pyramid else 1, smooth_start=1.0, smooth_end=err,
                                     eq5_start=1.0, eq5_end=err, seconds=0.0) for s in stages]
        return types.SimpleNamespace(shape=np.asarray(params[0]).copy(), pose=np.asarray(params[1]).copy(),
                                     translation=np.asarray(params[2]).copy(), eq5=err,
                                     iou=np.full(len(cameras), 0.9), history=rec)

    return opt


@pytest.mark.parametrize("fine_eq5, kept", [(0.05, True), (0.2, False)])
def test_escape_restarts_a_poor_first_frame_and_keeps_a_lower_eq5(standin, synth_cap, monkeypatch, capsys, fine_eq5,
                                                                  kept):
    calls = []
    monkeypatch.setattr(OPT, "fit_frame", _optimizer_preferring_rested_arms(fine_eq5, calls))
    rng = np.random.default_rng(3)
    pose0 = rng.normal(0.0, 0.2, (22, 3))
    monkeypatch.setattr(IK, "skeleton_ik", lambda model, skel, views, *, shape=None, fit_shape=True, device=None: (
        (np.full(20, 0.5), pose0.copy(), np.zeros(3)), {"candidate": 0, "candidates": 1, "scores": [0.1],
                                                         "joints": None}))
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=True, **FAST)[0]  # escape="auto", IoU 0.9 < 0.98
    assert f"{len(FIRST_FRAME_STAGES) + 1}/{len(FIRST_FRAME_STAGES) + 1}" in capsys.readouterr().err  # the bar counts it
    e = r.metrics["objective"]["escape"]
    # round 1: six starts (arms, left-arm, right-arm, yaw-, yaw+, legs), each the pose alone then shape + pose +
    # shape (coarsest); "arms" lowers Eq. 5 from 0.1 to 0.01 and is taken; round 2 finds nothing 10 % lower; then
    # the finer levels
    assert [s for s, p, _ in calls[3:]] == [("pose",), ("shape", "pose_shape")] * 12 + [("pose_shape",)]
    assert e["taken"] == ["arms"] and len(e["rounds"]) == 2 and e["rounds"][0]["tried"]["arms"] == 0.01
    assert set(e["rounds"][0]["tried"]) == {"arms", "left-arm", "right-arm", "yaw-", "yaw+", "legs"}
    assert e["kept"] is kept and e["eq5_before"] == 0.1 and e["eq5_after"] == fine_eq5
    assert e["eq5"] == (fine_eq5 if kept else None)
    assert "escape" in r.metrics["timings_s"]
    from warpfit.fitting.escape import arms_at_rest
    from warpfit.body.model import BodyModel

    if kept:
        np.testing.assert_array_equal(r.pose, arms_at_rest(BodyModel.load(), pose0))
        assert np.all(r.shape == 0) and r.metrics["objective"]["refine"]["eq5"] == fine_eq5
    else:
        np.testing.assert_array_equal(r.pose, pose0)
        np.testing.assert_array_equal(r.shape, np.full(20, 0.5))
    # "auto" stays off above escape_iou, False never runs, True always does (the first frame's 3 calls, then
    # 2 rounds of 6 starts x 2 fits and the finer levels)
    for opt, runs in (({"escape_iou": 0.85}, False), ({"escape": False}, False),
                      ({"escape": True, "escape_iou": 0.5}, True)):
        calls.clear()
        r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, **opt})[0]
        assert ("escape" in r.metrics["objective"]) is runs and len(calls) == (3 + 25 if runs else 3)
    # the gate is the lower of escape_iou and the IoU quantisation leaves a perfect fit (160 px: ~0.95)
    from warpfit.fitting import escape as E

    calls.clear()
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **FAST)[0]
    q = E.quantisation_iou(synth_cap.masks[0])
    assert 0.9 < q < 0.98 and r.metrics["objective"]["escape"]["gate_iou"] == pytest.approx(q)
    monkeypatch.setattr(E, "quantisation_iou", lambda masks: 0.85)  # a fit at IoU 0.9 is then as good as it gets
    calls.clear()
    r = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **FAST)[0]
    assert "escape" not in r.metrics["objective"] and len(calls) == 3
    for bad in ({"escape": "yes"}, {"escape_iou": 1.5}, {"escape_iou": "x"}):
        with pytest.raises(InputError, match="escape"):
            warpfit.fit(synth_cap, "0", device="cpu", progress=False, **{**FAST, **bad})


# --- masks: pieces the visual hull does not explain -------------------------------------------------------------
def test_drop_unsupported_pieces_removes_a_one_view_blob_and_keeps_the_person(synth_cap):
    """The true body as the hull: a blob away from the person in one view is dropped; the person's own pieces
    (one view cut in two by a background line) stay; views with one piece come back untouched; with
    min_support=0 (negative control) the blob stays; a hull that explains nothing leaves the view as it is."""
    from warpfit.hull.visual_hull import drop_unsupported_pieces

    g = synth_cap.gt[0]
    masks = np.asarray(synth_cap.masks[0]).copy()
    clean = masks.copy()
    assert not masks[1, :14, :14].any()
    masks[1, 2:10, 2:10] = 1  # a blob in a corner, away from the person
    row = int(np.median(np.nonzero(masks[2])[0]))  # view 2: the person in two pieces (a background row through it)
    masks[2, row, :] = 0
    out = drop_unsupported_pieces(Views(synth_cap.cameras, masks), g.vertices, g.faces, "cpu")
    np.testing.assert_array_equal(out[1], clean[1])
    np.testing.assert_array_equal(out[2], masks[2])
    np.testing.assert_array_equal(out[[0, 3]], masks[[0, 3]])
    kept = drop_unsupported_pieces(Views(synth_cap.cameras, masks), g.vertices, g.faces, "cpu", min_support=0.0)
    assert kept is masks
    assert drop_unsupported_pieces(Views(synth_cap.cameras, clean), g.vertices, g.faces, "cpu") is clean  # one piece each
    far = g.vertices + np.array([50.0, 0.0, 0.0])  # a hull far outside every view: no piece supported
    np.testing.assert_array_equal(drop_unsupported_pieces(Views(synth_cap.cameras, masks), far, g.faces, "cpu"), masks)
    empty = np.zeros((0, 3), np.int32)
    assert drop_unsupported_pieces(Views(synth_cap.cameras, masks), g.vertices, empty, "cpu") is masks


def test_fit_drops_a_blob_the_hull_does_not_explain(standin, synth_cap, monkeypatch):
    """In the pipeline (clean_masks on): frame 0's masks as fitted lose a one-view blob larger than
    clean_masks' size test; with clean_masks=False the blob reaches the fit."""
    seen = []
    stand_in = OPT.fit_frame

    def opt(model, views, init=None, *, stages, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        seen.append(np.asarray(masks).copy())
        return stand_in(model, views, params, stages=stages, device=device, **extra)

    monkeypatch.setattr(OPT, "fit_frame", opt)
    frames = [np.asarray(m).copy() for m in synth_cap.masks]
    area = int(frames[0][1].sum())
    side = int(np.ceil(np.sqrt(0.1 * area)))  # 10 % of the person: kept by clean_masks (5 %)
    frames[0][1, 1:1 + side, 1:1 + side] = 1
    assert not np.any(synth_cap.masks[0][1, 1:1 + side, 1:1 + side])
    cap = types.SimpleNamespace(cameras=synth_cap.cameras, frames=synth_cap.frames, masks=frames, gt=synth_cap.gt)
    warpfit.fit(cap, frames=[0], device="cpu", progress=False, **FAST)
    assert not seen[0][1, 1:1 + side, 1:1 + side].any()
    seen.clear()
    warpfit.fit(cap, frames=[0], device="cpu", progress=False, **{**FAST, "clean_masks": False})
    assert seen[0][1, 1:1 + side, 1:1 + side].all()
