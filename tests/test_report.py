"""warpfit.output.report (overlays, summary.json, report.html) and the atomic writers of warpfit.fileio."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from warpfit import fileio as outputs
from warpfit.errors import InputError, ShapeError
from warpfit.output.report import (COLOUR_BOTH, COLOUR_MODEL_ONLY, COLOUR_OBSERVED_ONLY, build_summary, downscale,
                            overlay, render_html, write_report)


def _read_png(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img.ndim == 3:  # OpenCV: BGR / BGRA
        img = np.concatenate([img[..., 2::-1], img[..., 3:]], axis=-1)
    return img


# --- overlays --------------------------------------------------------------------------------------------

def test_overlay_colours_over_black():
    obs = np.zeros((5, 7), np.uint8)
    fit = np.zeros((5, 7), np.uint8)
    obs[1, 1] = fit[1, 1] = 1  # both
    obs[2, 2] = 1  # observed only
    fit[3, 3] = 1  # model only
    img = overlay(obs, fit)
    assert img.shape == (5, 7, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img[1, 1], COLOUR_BOTH)
    np.testing.assert_array_equal(img[2, 2], COLOUR_OBSERVED_ONLY)
    np.testing.assert_array_equal(img[3, 3], COLOUR_MODEL_ONLY)
    np.testing.assert_array_equal(img[0, 0], [0, 0, 0])
    # the three classes are told apart
    assert len({tuple(img[1, 1]), tuple(img[2, 2]), tuple(img[3, 3]), tuple(img[0, 0])}) == 4


def test_overlay_over_colour_image_keeps_image_visible(rng):
    image = rng.integers(0, 256, (6, 6, 3)).astype(np.uint8)
    obs = np.zeros((6, 6), np.uint8)
    fit = np.zeros((6, 6), np.uint8)
    obs[0, 0] = 1
    out = overlay(obs, fit, image)
    # background: dimmed image, not black and not the raw image
    np.testing.assert_allclose(out[3, 3], np.rint(image[3, 3] * 0.55), atol=1)
    # a difference pixel is mostly its colour but still carries the image
    expect = image[0, 0] * 0.55 * 0.4 + COLOUR_OBSERVED_ONLY * 0.6
    np.testing.assert_allclose(out[0, 0], np.rint(expect), atol=1)
    with pytest.raises(ShapeError):
        overlay(obs, fit, image[:5])
    with pytest.raises(ShapeError):
        overlay(obs, fit[:5])


def test_downscale_bounds_size_and_averages(rng):
    img = rng.integers(0, 256, (2009, 1500, 3)).astype(np.uint8)
    small = downscale(img, 1004)
    assert max(small.shape[:2]) <= 1004
    assert small.shape[:2] == (-(-2009 // 3), -(-1500 // 3))  # factor 3: ceil(2009/2) = 1005 > 1004
    np.testing.assert_allclose(small[0, 0], np.rint(img[:3, :3].reshape(-1, 3).mean(0)), atol=0.51)
    same = rng.integers(0, 256, (1004, 1004)).astype(np.uint8)
    assert downscale(same, 1004) is same  # already small enough: untouched
    assert max(overlay(np.ones((1300, 40)), np.zeros((1300, 40))).shape[:2]) <= 1004


# --- PNG / PLY / atomic writes ---------------------------------------------------------------------------

@pytest.mark.parametrize("shape", [(1, 1), (7, 5), (4, 9, 3), (3, 2, 4)])
def test_png_round_trip(tmp_path, rng, shape):
    img = rng.integers(0, 256, shape).astype(np.uint8)
    outputs.write_png(tmp_path / "a.png", img)
    back = _read_png(tmp_path / "a.png")
    np.testing.assert_array_equal(back, img)


def test_png_refuses_bad_input(tmp_path):
    with pytest.raises(InputError):
        outputs.write_png(tmp_path / "a.png", np.zeros((3, 3), np.float32))
    with pytest.raises(InputError):
        outputs.write_png(tmp_path / "a.png", np.zeros((0, 3), np.uint8))
    assert not (tmp_path / "a.png").exists()


def test_ply_round_trip_binary_and_ascii(tmp_path, rng):
    v = rng.normal(size=(30, 3))
    f = rng.integers(0, 30, (40, 3))
    outputs.write_ply(tmp_path / "m.ply", v, f)
    v2, f2 = outputs.read_ply(tmp_path / "m.ply")
    np.testing.assert_allclose(v2, v.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_array_equal(f2, f)
    # an ASCII PLY with a quad and an extra vertex property
    text = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "property uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
            "0 0 0 1\n1 0 0 1\n1 1 0 1\n0 1 0 1\n4 0 1 2 3\n")
    (tmp_path / "q.ply").write_text(text)
    v3, f3 = outputs.read_ply(tmp_path / "q.ply")
    assert v3.shape == (4, 3) and f3.tolist() == [[0, 1, 2], [0, 2, 3]]
    (tmp_path / "bad.ply").write_bytes(b"not a ply")
    with pytest.raises(InputError):
        outputs.read_ply(tmp_path / "bad.ply")
    raw = (tmp_path / "m.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError):
        outputs.read_ply(tmp_path / "cut.ply")


def test_atomic_write_crash_leaves_no_file(tmp_path, monkeypatch):
    target = tmp_path / "sub" / "params.json"
    # a crash in the middle of writing: nothing under the final name, no temporary left behind
    with pytest.raises(RuntimeError):
        with outputs.atomic_write(target, "w") as f:
            f.write('{"half": ')
            raise RuntimeError("simulated crash")
    assert not target.exists()
    assert os.listdir(target.parent) == []
    # an old complete file survives a crashed rewrite unchanged
    outputs.write_json(target, {"v": 1})

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(KeyboardInterrupt):
        outputs.write_json(target, {"v": 2})
    with pytest.raises(KeyboardInterrupt):
        outputs.write_png(tmp_path / "sub" / "o.png", np.zeros((4, 4), np.uint8))
    monkeypatch.undo()
    assert json.loads(target.read_text()) == {"v": 1}
    assert sorted(os.listdir(target.parent)) == ["params.json"]


# --- summary.json / report.html ------------------------------------------------------------------------

class _R:  # a FrameResult stand-in: only what the report reads
    def __init__(self, frame, iou, gt=None, resumed=False, track=None):
        self.frame = frame
        self.shape = np.linspace(-1, 1, 20)
        self.translation = np.array([0.1, 0.2, 0.0])
        self.metrics = {"iou": iou, "mean_iou": float(np.mean(list(iou.values()))),
                        "objective": {"shape": {"smooth": 1.0, "eq5": 2.0}, "refine": {"smooth": 0.5, "eq5": 1.0}},
                        "timings_s": {"masks": 0.1, "hull": 0.2, "refine": 1.5}, "total_s": 1.8,
                        "tracking": frame > 0, "ground_truth": gt, "resumed": resumed}
        if track is not None:
            self.metrics["objective"]["track"] = track


def test_summary_and_report(tmp_path):
    cams = ["cam00", "cam01"]
    res = [_R(0, {"cam00": 0.99, "cam01": 0.98}, gt={"surface_mean_mm": 3.0, "surface_p95_mm": 9.0}),
           _R(1, {"cam00": 0.97, "cam01": 0.90}, gt={"surface_mean_mm": 5.0, "surface_p95_mm": 11.0}, resumed=True)]
    for r in res:
        outputs.write_png(tmp_path / f"{r.frame:06d}" / "overlay" / "cam00.png", np.zeros((4, 4, 3), np.uint8))
    s = build_summary(res, capture="cap", out=str(tmp_path), device="cpu", cameras=cams, mode="tracking",
                      options={"hull_resolution": 128}, sequence_shape=res[0].shape)
    path = write_report(tmp_path, s)
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert doc["device"] == "cpu" and len(doc["shape"]) == 20 and doc["mode"] == "tracking"
    assert set(doc["versions"]) >= {"warpfit", "warp", "numpy", "scipy", "opencv", "trimesh"}
    assert [f["frame"] for f in doc["frames"]] == [0, 1]
    assert doc["frames"][1]["resumed"] is True
    assert doc["totals"]["mean_iou"] == pytest.approx(np.mean([0.985, 0.935]))
    assert doc["totals"]["min_iou"] == pytest.approx(0.90)
    assert doc["totals"]["seconds_per_frame"] == pytest.approx(1.8)  # the resumed frame is not counted
    assert doc["totals"]["ground_truth"]["surface_mean_mm"] == pytest.approx(4.0)
    assert doc["totals"]["stage_mean_s"]["refine"] == pytest.approx(1.5)
    html = path.read_text()
    assert html.startswith("<!doctype html>") and html.rstrip().endswith("</html>")
    # overlays present are linked relatively; missing ones are not
    assert "000000/overlay/cam00.png" in html and "000001/overlay/cam00.png" in html
    assert "overlay/cam01.png" not in html
    assert "http://" not in html and "https://" not in html  # opens offline
    assert "class='bad'" in html  # the 0.90 view is flagged
    assert "surface mean (mm)" in html


def test_summary_says_where_tracking_was_lost(tmp_path):
    lost = {"eq5_tracked": 0.5, "eq5_skeleton": 0.6, "eq5_full": 0.48}
    res = [_R(0, {"cam00": 0.99}), _R(1, {"cam00": 0.98}, track={"eq5": 0.1}),
           _R(2, {"cam00": 0.90}, track={"eq5": 0.5, "lost": lost}),
           _R(3, {"cam00": 0.97}, track={"eq5": 0.3, "reinitialised": True, "lost": lost}),
           _R(4, {"cam00": 0.97}, track={"eq5": 0.3, "reinitialised": "full", "lost": lost})]
    s = build_summary(res, capture="cap", out=str(tmp_path), device="cpu", cameras=["cam00"], mode="tracking",
                      options={})
    assert [f["fitted_by"] for f in s["frames"]] == ["full", "tracked", "lost", "reinitialised",
                                                     "reinitialised-full"]
    assert s["totals"]["lost_frames"] == [2, 3, 4]
    html = write_report(tmp_path, s).read_text()
    assert "<td>tracking lost at frames</td><td>2, 3, 4</td>" in html
    assert "<td>reinitialised-full</td>" in html
    s = build_summary(res[:2], capture="cap", out=str(tmp_path), device="cpu", cameras=["cam00"],
                      mode="tracking", options={})
    assert s["totals"]["lost_frames"] == []
    assert "<td>tracking lost at frames</td><td>none</td>" in render_html(s, {})


def test_render_html_escapes_names():
    r = _R(0, {"<cam>": 0.99})
    s = build_summary([r], capture="<script>", out="o", device="cpu", cameras=["<cam>"], mode="tracking",
                      options={})
    text = render_html(s, {"000000": [("<cam>", "000000/overlay/x.png")]})
    assert "<script>" not in text and "&lt;script&gt;" in text


def test_summary_and_report_list_the_doubtful_fits(tmp_path):
    res = [_R(0, {"cam00": 0.99}), _R(1, {"cam00": 0.60}), _R(2, {"cam00": 0.98})]
    res[0].metrics["hull_iou"] = res[2].metrics["hull_iou"] = {"cam00": 0.99}
    res[1].metrics["hull_iou"] = {"cam00": 0.97}
    res[1].metrics["quality_flags"] = [{"flag": "iou_below_hull", "reason": "fitted IoU far below <cam00>'s"},
                                       {"flag": "shape_at_bound", "reason": "shape #0 at +3"}]
    s = build_summary(res, capture="cap", out=str(tmp_path), device="cpu", cameras=["cam00"], mode="tracking",
                      options={})
    assert s["flagged_frames"] == [{"frame": 1, "flags": ["iou_below_hull", "shape_at_bound"],
                                    "reasons": ["fitted IoU far below <cam00>'s", "shape #0 at +3"]}]
    assert s["frames"][1]["hull_iou"] == {"cam00": 0.97} and s["frames"][0]["quality_flags"] == []
    html = write_report(tmp_path, s).read_text()
    assert "<td>doubtful fits at frames</td><td>1</td>" in html
    assert "<h2>Doubtful fits</h2>" in html and "frame 000001: fitted IoU far below &lt;cam00&gt;" in html
    assert json.loads((tmp_path / "summary.json").read_text())["flagged_frames"][0]["frame"] == 1
    # negative control: no flag, no list, no section (frames written before the key have none either)
    for r in res:
        r.metrics.pop("quality_flags", None)
    s = build_summary(res, capture="cap", out=str(tmp_path), device="cpu", cameras=["cam00"], mode="tracking",
                      options={})
    assert s["flagged_frames"] == []
    html = render_html(s, {})
    assert "<td>doubtful fits at frames</td><td>none</td>" in html and "Doubtful fits" not in html
