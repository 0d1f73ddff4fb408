"""Per-camera weights of the silhouette objective: the objective's multiplier, fit_frame's keyword, and the first
frame's weights from the camera check (a camera the others contradict pulls less)."""

import numpy as np
import pytest

from objective_scenes import _scene
from pipeline_standins import FAST, standin, synth_cap  # noqa: F401  (fixtures)
from warpfit.capture.views import Views
from warpfit.errors import ShapeError
from warpfit.fitting.optimize import fit_frame
from warpfit.pipeline import FitOptions
from warpfit.pipeline.first_frame import CAMERA_WEIGHT, FirstFrameFit


@pytest.fixture(scope="module")
def capture():
    from warpfit.synth import make_capture

    return make_capture(seed=11, cameras=4, size=128, frames=1, device="cpu")


@pytest.fixture(scope="module")
def model():
    from warpfit.body.model import BodyModel

    return BodyModel.load()


def _shifted(masks, camera: int, px: int):
    """The masks with one camera's silhouette moved ``px`` pixels sideways (a camera the others contradict)."""
    out = np.array(masks, copy=True)
    out[camera] = np.roll(out[camera], px, axis=1)
    return out


def test_camera_weights_scale_each_cameras_terms(device):
    V, _, _, _, obj = _scene(device, n_cams=3)
    verts = V * 1.02
    obj.value(verts)
    base = obj.terms()
    m = np.array([1.0, 0.25, 3.0])
    obj.set_camera_weights(m)
    obj.value(verts, frozen=True)
    got = obj.terms()
    for key in ("model_to_image", "image_to_model"):
        assert np.all(base[key] > 0.0)
        np.testing.assert_allclose(got[key], base[key] * m, rtol=1e-5)
    assert obj.exact(verts)["eq5"] == pytest.approx(float(np.sum(obj.exact(verts)["eq5_per_camera"])))
    obj.set_camera_weights(None)
    obj.value(verts, frozen=True)
    np.testing.assert_allclose(obj.terms()["model_to_image"], base["model_to_image"], rtol=1e-6)


@pytest.mark.parametrize("bad", [np.ones(2), np.array([1.0, 0.0, 1.0]), np.array([1.0, np.nan, 1.0]),
                                 np.array([1.0, -1.0, 1.0])])
def test_camera_weights_refuse_bad_values(bad):
    *_, obj = _scene("cpu", n_cams=3)
    with pytest.raises(ShapeError, match="camera_weights"):
        obj.set_camera_weights(bad)


def test_fit_frame_weighted_camera_pulls_less_and_weights_reset(model, capture):
    """One camera's silhouette 3 px off: weighted 0.25 it moves the fitted body less off the truth; a later call
    without weights on the same (shared) objectives is unweighted again."""
    gt = capture.gt[0].params
    truth = (np.asarray(gt["shape"]), np.asarray(gt["pose"]), np.asarray(gt["translation"]))
    views = Views(tuple(capture.cameras), _shifted(capture.masks[0], 1, 3))
    kw = dict(init=truth, phases=("pose",), pyramid=(2,), max_iter=15, device="cpu", robust="l2",
              reselect_every=5)
    shared = {}
    plain = fit_frame(model, views, objectives=shared, **kw)
    w = np.array([1.0, CAMERA_WEIGHT, 1.0, 1.0])
    weighted = fit_frame(model, views, objectives=shared, camera_weights=w, **kw)
    off = [float(np.linalg.norm(r.translation - truth[2])) for r in (plain, weighted)]
    assert off[1] < 0.7 * off[0]
    o = shared[2].objective
    np.testing.assert_allclose(o.weights.numpy(), o.weights_np * w, rtol=1e-6)
    fit_frame(model, views, objectives=shared, **dict(kw, max_iter=1))
    np.testing.assert_array_equal(o.weights.numpy(), o.weights_np)


def test_first_frame_weighs_down_a_displaced_camera_only(model, capture):
    masks = capture.masks[0]
    fit = FirstFrameFit(model, Views(tuple(capture.cameras), _shifted(masks, 1, 6)), FitOptions(), "cpu")
    info = fit.weigh_cameras()
    assert info["flagged"] == ["cam01"] and min(info["unexplained"]["cam01"], info["cuts"]["cam01"]) > 0.01
    assert info["weights"] == {"cam00": 1.0, "cam01": CAMERA_WEIGHT, "cam02": 1.0, "cam03": 1.0}
    np.testing.assert_array_equal(fit.camera_w, [1.0, CAMERA_WEIGHT, 1.0, 1.0])
    consistent = FirstFrameFit(model, Views(tuple(capture.cameras), masks), FitOptions(), "cpu")
    info = consistent.weigh_cameras()
    assert info["flagged"] == [] and set(info["weights"].values()) == {1.0} and consistent.camera_w is None
    # a part lost in one view (its lower half): flagged, it cuts the others, but nothing of it lies outside
    # their hull: left to the robust terms
    lost = np.array(masks, copy=True)
    rows = np.flatnonzero(lost[1].any(axis=1))
    lost[1, (rows[0] + rows[-1]) // 2:] = 0
    fit = FirstFrameFit(model, Views(tuple(capture.cameras), lost), FitOptions(), "cpu")
    info = fit.weigh_cameras()
    assert info["flagged"] == ["cam01"] and info["cuts"]["cam01"] > 0.01 > info["unexplained"]["cam01"]
    assert set(info["weights"].values()) == {1.0} and fit.camera_w is None
    off = FirstFrameFit(model, Views(tuple(capture.cameras), _shifted(masks, 1, 6)),
                        FitOptions(camera_weights=False), "cpu")
    assert off.weigh_cameras() is None and off.camera_w is None


def test_first_frame_weights_need_three_cameras(model, capture):
    two = Views(tuple(capture.cameras[:2]), capture.masks[0][:2])
    fit = FirstFrameFit(model, two, FitOptions(), "cpu")
    assert fit.weigh_cameras() is None and fit.camera_w is None


def test_pipeline_passes_the_weights_to_every_first_frame_fit_and_records_them(standin, synth_cap, monkeypatch):
    import warpfit
    import warpfit.pipeline.first_frame as FF

    def check(cameras, masks, **kw):  # the camera check flagging cam01 (its own test above)
        return {"rig": {"flagged": ["cam01"]}, "cameras": {c.name: {"unexplained": 0.12, "cuts": 0.02} if c.name == "cam01"
                                                             else {"unexplained": 0.0, "cuts": 0.0} for c in cameras}}

    monkeypatch.setattr(FF, "check_cameras", check)
    res = warpfit.fit(synth_cap, "0:2", device="cpu", progress=False, **{**FAST, "camera_weights": True})
    w = res[0].metrics["objective"]["ik"]["camera_weights"]
    assert w["flagged"] == ["cam01"] and w["weights"]["cam01"] == CAMERA_WEIGHT and w["weights"]["cam00"] == 1.0
    assert "weights" in res[0].metrics["timings_s"]
    first = [e for e, (k, _, _) in zip(standin["extra"], standin["opt"]) if k == 0]
    assert first and all(np.array_equal(e["camera_weights"], [1.0, CAMERA_WEIGHT, 1.0, 1.0]) for e in first)
    tracked = [e for e, (k, _, _) in zip(standin["extra"], standin["opt"]) if k == 1]
    assert tracked and all(e.get("camera_weights") is None for e in tracked)  # tracked frames: unweighted
    off = warpfit.fit(synth_cap, "0", device="cpu", progress=False, **FAST)[0]
    assert "camera_weights" not in off.metrics["objective"]["ik"]
