"""Camera refinement over several frames (option refine_frames): the frames chosen, corrections shared by frames
of a walk, and the first frame's stage (the other frames fitted with the corrected cameras, then all refitted with
the corrections)."""

import types

import numpy as np
import pytest
from warpfit.capture.views import Views
from warpfit.errors import InputError, WarpfitError
from warpfit.fitting import camera_refine as CR
from warpfit.pipeline import FitOptions
from warpfit.pipeline import refine as RF

AXIS = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])


@pytest.mark.parametrize("frames, count, want", [(range(10), 4, (0, 3, 6, 9)), (range(10), 1, (0,)),
                                                 ([3, 4], 5, (3, 4)), ([7], 5, (7,)), ([2, 5, 9], 2, (2, 9))])
def test_spread_frames(frames, count, want):
    assert RF.spread_frames(list(frames), count) == want


@pytest.mark.parametrize("value", [0, -1, 1.5, "2"])
def test_option_refine_frames_refuses_bad_values(value):
    with pytest.raises(InputError, match="refine_frames"):
        FitOptions(refine_frames=value)


def test_refine_over_frames_shares_the_corrections(synth_device):
    """4 cameras at 160 px, two frames of a walk with their true bodies, camera 1 off by 1 deg and 1 cm, the
    second frame without camera 3: one correction for both frames pulls the camera back (reprojection of the
    true bodies), the others stay put, each frame keeps its own pose."""
    from warpfit.body.model import BodyModel
    from warpfit.synth import make_capture

    cap = make_capture(seed=5, cameras=4, size=160, frames=2, motion="walk", fps=5, device=synth_device)
    model = BodyModel.load()
    params = [[np.asarray(g.params[k], float) for k in ("shape", "pose", "translation")] for g in cap.gt]
    cams = list(cap.cameras)
    cams[1] = CR.corrected_camera(cams[1], np.radians(1.0) * AXIS, [0.0, 0.0, 0.01])
    views = [Views(tuple(cams), cap.masks[0]), Views(tuple(cams[:3]), cap.masks[1][:3])]

    def reprojection(c):
        return np.mean([np.linalg.norm(c.project(g.vertices)[0] - cap.cameras[1].project(g.vertices)[0], axis=1).mean()
                        for g in cap.gt])

    r = CR.refine_over_frames(model, views, params, ["cam01"], levels=(1,), iters={1: 15}, device=synth_device)
    before, after = reprojection(cams[1]), reprojection(r.cameras[1])
    assert before > 1.5 and after < 0.4 * before, (before, after)
    assert set(r.corrections) == {"cam01"} and all(r.cameras[k] is cams[k] for k in (0, 2, 3))
    assert len(r.frames) == 2 and np.abs(r.frames[0][0] - r.frames[1][0]).max() > 0.05
    with pytest.raises(InputError, match="cam09"):
        bad = Views(tuple(cams[:3]) + (CR.corrected_camera(cams[3], [0, 0, 0], [0, 0, 0]),), cap.masks[1])
        object.__setattr__(bad.cameras[3], "name", "cam09")
        CR.refine_over_frames(model, [views[0], bad], params, ["cam01"], levels=(1,), iters={1: 1},
                              device=synth_device)


def test_refine_first_over_frames(monkeypatch, rng):
    """The first frame's stage with frames (0, 2, 4): refine_frame on it; frames 2 and 4 fitted with the corrected
    cameras and its shape (a frame whose fit fails left out, with a warning); the corrections refitted over the
    frames fitted, from the first frame's, with the uncorrected cameras and each frame's masks."""
    from warpfit.capture.cameras import look_at

    cams = [look_at(f"cam{k:02d}", [3.0 * np.cos(k), 3.0 * np.sin(k), 1.2], [0, 0, 1], width=40, height=30,
                    focal=40.0) for k in range(3)]
    masks = {f: np.full((3, 30, 40), f, np.uint8) for f in (0, 2, 4)}
    first = CR.correction_figures([0.0, 0.01, 0.0], [0.0, 0.0, 0.003])
    later = CR.correction_figures([0.0, 0.002, 0.0], [0.004, 0.0, 0.0])
    shape = np.full(4, 0.5)
    calls = {"fit": [], "multi": None}

    def refine_frame(model, views, params, names, device=None, **kw):
        return (types.SimpleNamespace(shape=shape, pose=np.zeros((2, 3)), translation=np.zeros(3)),
                Views(tuple(CR.apply_corrections(views.cameras, {"cam01": first})), views.masks),
                {"refined": list(names), "corrections": {"cam01": first}, "eq5": 0.1, "seconds": 1.0,
                 "history": ["first"]})

    def fit(capture, frame, model, cameras, opts, device=None):
        calls["fit"].append((frame, cameras, opts))
        if frame == 4:
            raise WarpfitError("no hull")
        res = types.SimpleNamespace(shape=opts.shape, pose=np.full((2, 3), frame), translation=np.full(3, frame))
        return types.SimpleNamespace(views=Views(tuple(cameras[::-1]), masks[frame][::-1]), result=res)

    def refine_over_frames(model, views_list, params_list, names, **kw):
        calls["multi"] = (views_list, params_list, names, kw)
        return types.SimpleNamespace(shape=shape, pose=np.ones((2, 3)), translation=np.ones(3),
                                     cameras=CR.apply_corrections(views_list[0].cameras, {"cam01": later}),
                                     corrections={"cam01": later}, eq5=0.05, history=["multi"])

    monkeypatch.setattr(CR, "refine_frame", refine_frame)
    monkeypatch.setattr(CR, "refine_over_frames", refine_over_frames)
    opts = FitOptions(refine_cameras=("cam01",), detail=True)
    views = Views(tuple(cams), masks[0])
    with pytest.warns(UserWarning, match="frame 000004 left out"):
        params, out_views, record = RF.refine_first(None, 0, None, cams, views, None, ("cam01",), opts, fit=fit,
                                                    frames=(0, 2, 4))
    assert [f for f, _, _ in calls["fit"]] == [2, 4]
    _, fitted_cams, quick = calls["fit"][0]
    want = CR.corrected_camera(cams[1], first["rotation_vector"], first["translation_m"])
    assert np.allclose(fitted_cams[1].R, want.R) and np.allclose(fitted_cams[1].t, want.t)
    assert np.array_equal(quick.shape, shape) and not quick.detail and quick.refine_cameras is False
    views_list, params_list, names, kw = calls["multi"]
    assert len(views_list) == 2 and names == ["cam01"] and kw["start"] == {"cam01": first}
    assert [c.name for c in views_list[1].cameras] == ["cam02", "cam01", "cam00"]
    assert all(c is cams[k] for c, k in zip(views_list[1].cameras, (2, 1, 0)))  # uncorrected
    assert np.array_equal(views_list[1].masks, masks[2][::-1]) and np.array_equal(params_list[1][1], np.full((2, 3), 2))
    assert record["frames"] == [0, 2] and record["corrections"] == {"cam01": later}
    assert record["first_frame"] == {"cam01": first} and record["history"] == ["first", "multi"]
    assert np.array_equal(params.pose, np.ones((2, 3))) and np.array_equal(out_views.masks, masks[0])
    # one frame: the first frame's refinement alone
    calls["fit"].clear()
    _, _, alone = RF.refine_first(None, 0, None, cams, views, None, ("cam01",), opts, fit=fit, frames=(0,))
    assert alone["corrections"] == {"cam01": first} and "frames" not in alone and not calls["fit"]
