"""warpfit.fit's outputs (FORMATS.md), atomic writes and resume, argument checks, and the mask pieces the hull
does not explain (the expensive stages replaced by the stand-ins of pipeline_standins)."""

import json
import types

import numpy as np
import pytest
import warpfit
import warpfit.fitting.optimize as OPT
from warpfit import fileio as outputs
from warpfit.capture.views import Views
from warpfit.errors import InputError

from pipeline_standins import (  # noqa: F401  (fixtures)
    CANONICAL,
    FAST,
    _crash_at_png,
    _no_temp_files,
    _params_core,
    _read_png_size,
    cap_dir,
    standin,
    synth_cap,
)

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
        if r.frame == 0:
            assert CANONICAL <= set(skel)
        else:  # a tracked frame that was not lost: its hull skeleton not extracted (option hull_skeleton)
            assert skel["_meta"]["extracted"] is False and not CANONICAL & set(skel)
        for n in names:
            img = _read_png_size(d / "overlay" / f"{n}.png")
            assert img.shape == (160, 160, 3)
        # the stand-in optimiser leaves the fit near the truth: the overlay shows mostly "both"
        assert r.metrics["mean_iou"] > 0.7
    summary = json.loads((out / "summary.json").read_text())
    assert [f["frame"] for f in summary["frames"]] == [0, 1]
    assert "lost" not in res[1].metrics["objective"]["track"]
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


@pytest.mark.parametrize("work_size, side", [(80, 80), (None, 160), (160, 160)])
def test_work_size_fits_downsampled_masks_and_the_overlay_keeps_the_image(standin, synth_cap, tmp_path, work_size,
                                                                          side):
    cap = tmp_path / "cap"
    synth_cap.write(cap)
    for k in range(4):
        img = np.zeros((160, 160, 3), np.uint8)
        img[:, :, 1] = 200
        outputs.write_png(cap / "images" / f"cam{k:02d}" / "000000.png", img)
    out = tmp_path / "out"
    (r,) = warpfit.fit(cap, "0", device="cpu", out=out, progress=False, **{**FAST, "work_size": work_size})
    over = _read_png_size(out / "000000" / "overlay" / "cam00.png")[..., ::-1]
    assert over.shape == (side, side, 3)
    assert np.median(over[..., 1]) == pytest.approx(200 * 0.55, abs=2)  # the scene, resized with the masks
    assert 0.5 < r.metrics["mean_iou"] <= 1.0


def test_work_size_is_checked():
    from warpfit.pipeline.frame import work_factor

    cams = [types.SimpleNamespace(width=1080, height=1920), types.SimpleNamespace(width=1004, height=1004)]
    assert [work_factor(cams, s) for s in (None, 1920, 1400, 960, 959, 640)] == [1, 1, 2, 2, 3, 3]
    with pytest.raises(warpfit.WarpfitError, match="work_size"):
        warpfit.fit("unused", work_size=10)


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

    def opt(model, views, init=None, *, phases, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        seen.append(np.asarray(masks).copy())
        return stand_in(model, views, params, phases=phases, device=device, **extra)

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


def test_fit_names_a_camera_the_others_do_not_explain_before_fitting(standin, synth_cap):
    """The camera check's cheap part runs first (option camera_check): one camera turned by 10 degrees is named in a
    warning; with the true calibration, or camera_check=False, nothing is said."""
    import dataclasses

    from warpfit.body.rotations import rotvec_to_matrix

    cams = list(synth_cap.cameras)
    cams[2] = dataclasses.replace(cams[2], R=rotvec_to_matrix([0.0, np.deg2rad(10.0), 0.0]) @ cams[2].R)
    turned = types.SimpleNamespace(cameras=cams, frames=synth_cap.frames, masks=synth_cap.masks, gt=synth_cap.gt)
    opts = {**FAST, "camera_check": True}
    with pytest.warns(UserWarning, match=cams[2].name):
        warpfit.fit(turned, "0", device="cpu", progress=False, **opts)
    import warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        warpfit.fit(synth_cap, "0", device="cpu", progress=False, **opts)
    assert not [w for w in seen if "cam0" in str(w.message)], [str(w.message) for w in seen]
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        warpfit.fit(turned, "0", device="cpu", progress=False, **FAST)
    said = [str(w.message) for w in seen if "cam0" in str(w.message)]
    # no check before fitting; the fitted frame's quality flag still names the camera the hull disagrees with
    assert all(s.startswith("frame 000000: doubtful fit:") and "cam02" in s for s in said), said


def test_tracked_hull_skeleton_on_request(standin, cap_dir, tmp_path):
    """hull_skeleton="all": a tracked frame's hull skeleton is extracted and written as a first frame's."""
    out = tmp_path / "out"
    warpfit.fit(cap_dir, "0:2", device="cpu", out=out, progress=False, hull_resolution=64, evaluate=False,
                overlays=False, body_image=False, hull_skeleton="all")
    skel = json.loads((out / "000001" / "hull_skeleton.json").read_text())
    assert CANONICAL <= set(skel)
    with pytest.raises(warpfit.WarpfitError, match="hull_skeleton"):
        warpfit.fit(cap_dir, "0", device="cpu", progress=False, hull_skeleton="some")
