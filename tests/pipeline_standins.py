"""Shared by the pipeline's tests: a tiny synthetic capture, and fast deterministic stand-ins for the expensive
stages (skeleton, IK, optimiser, the joint shape fit) computed from its ground truth, so the tests check what the
pipeline does (order of stages, state passed between frames, files, resume) in seconds."""

import json
import types
from pathlib import Path

import numpy as np
import pytest
import warpfit.fitting.optimize as OPT
import warpfit.fitting.sequence as SEQ
import warpfit.fitting.skeleton_ik as IK
import warpfit.hull.frame_skeletons as FS
from warpfit import fileio as outputs
from warpfit.pipeline import FitOptions

REAL_FIT_SEQUENCE = SEQ.fit_sequence  # before any stand-in replaces it

# the stand-in tests need neither gt errors nor a fine hull, and one skeleton per frame (the 4-camera capture's
# hull would be carved again for a second one: test_skeleton_recarve_both_...)
FAST = {"evaluate": False, "hull_resolution": 64, "skeleton_recarve": False, "shape_frames": 0, "camera_check": False,  # window: own tests
        "body_image": False, "detail": False,  # own tests (body.png, test_detail)
        "camera_weights": False}  # own tests (test_camera_weights): the camera check costs ~1 s a first frame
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
            if m.shape[-1] != masks.shape[-1]:  # the fit's masks were downsampled (option work_size)
                from warpfit.capture.masks import downsample_masks

                m = downsample_masks(m, m.shape[-1] // masks.shape[-1])
            return sum(max(int(np.count_nonzero((o != 0) == (v != 0))) for v in m) for o in masks)

        return int(np.argmax([score(m) for m in synth_cap.masks]))

    def ik(model, skel, views, *, shape=None, fit_shape=True, device=None):
        masks, cameras = views.masks, views.cameras
        g = gts[frame_of(masks)]
        calls["ik"].append(frame_of(masks))
        params = (np.zeros(20) if shape is None else np.asarray(shape), np.asarray(g["pose"]) * 0.9,
                  np.asarray(g["translation"]) + 0.01)
        return params, {"candidate": 0, "candidates": 1, "scores": [0.1], "joints": dict(synth_cap.gt[0].joints)}

    def opt(model, views, init=None, *, phases, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        k = frame_of(masks)
        g = gts[k]
        calls["opt"].append((k, phases, tuple(np.asarray(x).copy() for x in params)))
        calls["extra"].append(extra)
        a, p, t = (np.asarray(x, np.float64) for x in params)
        if "shape" in phases or "pose_shape" in phases:
            a = 0.5 * (a + np.asarray(g["shape"]))
        p = 0.5 * (p + np.asarray(g["pose"]))
        t = 0.5 * (t + np.asarray(g["translation"]))
        rec = [types.SimpleNamespace(phase=s, level=1, smooth_start=2.0, smooth_end=1.0, eq5_start=0.2,
                                     eq5_end=0.1, seconds=0.01) for s in phases]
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



def _optimizer_scoring_the_start(true_pose, starts, coarse_misleads=lambda: False):
    """Stand-in for warpfit.fitting.optimize.fit_frame that leaves the parameters where they are and scores them by their
    distance from ``true_pose`` (closer: lower Eq. 5; inverted at the coarsest level while ``coarse_misleads()``);
    appends (phases, start pose, pyramid) to ``starts``."""
    def opt(model, views, init=None, *, phases, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        pyramid = tuple(extra.get("pyramid", ()))
        starts.append((phases, np.asarray(params[1]).copy(), pyramid))
        err = 0.1 + float(np.abs(np.asarray(params[1]) - np.asarray(true_pose)).mean())
        if coarse_misleads() and pyramid == (4,):
            err = 1.0 / err
        rec = [types.SimpleNamespace(phase=s, level=4, smooth_start=1.0, smooth_end=err, eq5_start=1.0,
                                     eq5_end=err, seconds=0.0) for s in phases]
        return types.SimpleNamespace(shape=params[0], pose=params[1], translation=params[2], eq5=err,
                                     iou=np.full(len(cameras), 0.99), history=rec)

    return opt


def _optimizer_preferring_rested_arms(fine_eq5, calls):
    """Stand-in for warpfit.fitting.optimize.fit_frame: parameters unchanged; Eq. 5 0.1 (IoU 0.9: a poor fit), except from a
    mean-shape start with both arms at rest, 0.01 at the coarsest level; ``fine_eq5`` at the finer levels for
    such a start (0.1 for any other). Appends (phases, pyramid, arms at rest) to ``calls``."""
    from warpfit.body.model import BodyModel
    from warpfit.fitting.escape import arms_at_rest

    model = BodyModel.load()

    def opt(model_, views, init=None, *, phases, device=None, **extra):
        masks, cameras, params = views.masks, views.cameras, init
        pyramid = tuple(extra.get("pyramid", ()))
        rested = bool(np.all(np.asarray(params[0]) == 0)
                      and np.array_equal(arms_at_rest(model, params[1]), np.asarray(params[1])))
        calls.append((phases, pyramid, rested))
        err = (0.01 if pyramid == (4,) else fine_eq5) if rested else 0.1
        rec = [types.SimpleNamespace(phase=s, level=pyramid[-1] if pyramid else 1, smooth_start=1.0, smooth_end=err,
                                     eq5_start=1.0, eq5_end=err, seconds=0.0) for s in phases]
        return types.SimpleNamespace(shape=np.asarray(params[0]).copy(), pose=np.asarray(params[1]).copy(),
                                     translation=np.asarray(params[2]).copy(), eq5=err,
                                     iou=np.full(len(cameras), 0.9), history=rec)

    return opt
