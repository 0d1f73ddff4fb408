"""Camera refinement (option refine_cameras): the corrections' gradient kernel against NumPy and float64 central
differences, a perturbed camera recovered, the option, and the fit command's files."""

import json

import numpy as np
import pytest
from warpfit.capture.cameras import Camera, camera_args
from warpfit.errors import InputError
from warpfit.fitting import camera_refine as CR
from warpfit.ops.camera import camera_correction_gradient
from warpfit.pipeline import FitOptions
from warpfit.runtime import warp

from pipeline_standins import FAST, _defaults, cap_dir, standin, synth_cap  # noqa: F401  (fixtures)


def _rig(rng, K=3):
    cams = []
    for k in range(K):
        a = 2 * np.pi * k / K
        eye = np.array([3.0 * np.cos(a), 3.0 * np.sin(a), 1.2])
        from warpfit.capture.cameras import look_at

        c = look_at(f"cam{k:02d}", eye, [0.0, 0.0, 1.0], width=120, height=100, focal=110.0,
                    dist=[0.02 * (k - 1), -0.01, 0.003, -0.002, 0.001])
        K_ = c.K.copy()
        K_[0, 1] = 0.5 * k  # a little skew on some
        cams.append(Camera(c.name, c.width, c.height, K_, c.R, c.t, c.dist))
    X = rng.normal([0.0, 0.0, 1.0], 0.3, (40, 3))
    return cams, X


def _pixels(cam, X):
    return cam.project(X)[0]


def _reference(cams, X, g, W, T):
    """dE/dphi, dE/dtau of E = sum g . uv in float64 NumPy: a central-difference Jacobian of the pixels w.r.t.
    the camera-frame point, chained as in kernels/camera.py."""
    rot, trans = np.zeros((len(cams), 3)), np.zeros((len(cams), 3))
    for k, c0 in enumerate(cams):
        c = CR.corrected_camera(c0, W[k], T[k])
        P = c.to_camera(X)
        for v, p in enumerate(P):
            J = np.zeros((2, 3))
            for i in range(3):
                d = np.zeros(3)
                d[i] = 1e-6
                up = _pixels(c, (c.R.T @ (p + d - c.t))[None])[0]
                um = _pixels(c, (c.R.T @ (p - d - c.t))[None])[0]
                J[:, i] = (up - um) / 2e-6
            gc = J.T @ g[k, v]
            trans[k] += gc
            rot[k] += np.cross(p - T[k], gc)
    return rot, trans


def _kernel(cams, X, g, W, T, device):
    wp = warp()
    cc = [CR.corrected_camera(c, W[k], T[k]) for k, c in enumerate(cams)]
    verts = wp.array(X.astype(np.float32), dtype=wp.vec3, device=device)
    tau = wp.array(T.astype(np.float32), dtype=wp.vec3, device=device)
    adj = wp.array(g.reshape(-1, 2).astype(np.float32), dtype=wp.vec2, device=device)
    return camera_correction_gradient(verts, camera_args(cc, device), tau, adj, chunks=7)


def test_correction_gradient_kernel_matches_numpy(device, rng):
    cams, X = _rig(rng)
    g = rng.normal(0, 1, (len(cams), len(X), 2))
    W = np.radians(rng.normal(0, 1.0, (3, 3)))
    T = rng.normal(0, 0.02, (3, 3))
    rot, trans = _kernel(cams, X, g, W, T, device)
    ref_rot, ref_trans = _reference(cams, X, g, W, T)
    np.testing.assert_allclose(rot, ref_rot, rtol=2e-3, atol=2e-3 * np.abs(ref_rot).max())
    np.testing.assert_allclose(trans, ref_trans, rtol=2e-3, atol=2e-3 * np.abs(ref_trans).max())
    again = _kernel(cams, X, g, W, T, device)  # no atomics: the same bits on every run
    assert np.array_equal(again[0], rot) and np.array_equal(again[1], trans)


def test_correction_gradient_central_differences(device, rng):
    """dE/dw (kernel + the left Jacobian on the host) and dE/dtau against float64 central differences of
    E(w, tau) = sum g . uv; negative controls: the rotation gradient without the left Jacobian, and one
    camera's gradient given to another, both fail the same check."""
    cams, X = _rig(rng)
    g = rng.normal(0, 1, (len(cams), len(X), 2))
    W = np.radians([[12.0, -8.0, 15.0], [0.5, 0.2, -0.3], [-10.0, 6.0, 4.0]])  # large enough to see J_l
    T = rng.normal(0, 0.02, (3, 3))

    def energy(W_, T_):
        return sum(float((g[k] * _pixels(CR.corrected_camera(c, W_[k], T_[k]), X)).sum()) for k, c in enumerate(cams))

    fd_w, fd_t = np.zeros((3, 3)), np.zeros((3, 3))
    for k in range(3):
        for i in range(3):
            for fd, which in ((fd_w, 0), (fd_t, 1)):
                h = 1e-6
                A = [W.copy(), T.copy()]
                B = [W.copy(), T.copy()]
                A[which][k, i] += h
                B[which][k, i] -= h
                fd[k, i] = (energy(*A) - energy(*B)) / (2 * h)
    dphi, dtau = _kernel(cams, X, g, W, T, device)
    dw = np.stack([CR.left_jacobian(W[k]).T @ dphi[k] for k in range(3)])

    def close(a, b):
        return np.allclose(a, b, rtol=3e-3, atol=3e-3 * np.abs(b).max())

    assert close(dw, fd_w) and close(dtau, fd_t)
    assert not close(dphi, fd_w)  # negative control: the left Jacobian matters
    assert not close(dtau[[1, 2, 0]], fd_t)  # negative control: the wrong camera's gradient


def test_so3_helpers():
    w = np.radians([1.0, -2.0, 0.5])
    R = CR.so3_exp(w)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.degrees(np.arccos((np.trace(R) - 1) / 2)),
                                                           np.degrees(np.linalg.norm(w)))
    d = np.array([1e-7, -2e-7, 3e-7])
    lhs = CR.so3_exp(w + d) @ R.T
    rhs = CR.so3_exp(CR.left_jacobian(w) @ d)
    assert np.abs(lhs - rhs).max() < 1e-12


def test_refine_recovers_a_perturbed_camera(synth_device):
    """4 cameras at 160 px, the body fitted from the truth: one camera off by 1 deg and 1 cm is pulled back to
    well within half its image-space error (reprojection of the true body), the others stay put."""
    from warpfit.body.model import BodyModel
    from warpfit.capture.views import Views
    from warpfit.synth import make_capture

    cap = make_capture(seed=5, cameras=4, size=160, device=synth_device)
    model = BodyModel.load()
    gt = cap.gt[0]
    params = [np.asarray(gt.params[k], float) for k in ("shape", "pose", "translation")]
    axis = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
    cams = list(cap.cameras)
    cams[1] = CR.corrected_camera(cams[1], np.radians(1.0) * axis, [0.0, 0.0, 0.01])

    def reprojection(c, true):
        return float(np.linalg.norm(c.project(gt.vertices)[0] - true.project(gt.vertices)[0], axis=1).mean())

    before = reprojection(cams[1], cap.cameras[1])
    r = CR.refine_cameras(model, Views(tuple(cams), cap.masks[0]), params, ["cam01"], levels=(1,), iters={1: 15},
                          device=synth_device)
    after = reprojection(r.cameras[1], cap.cameras[1])
    assert before > 1.5 and after < 0.4 * before, (before, after)  # measured: 3.35 px -> 0.92 px
    assert set(r.corrections) == {"cam01"} and 0.3 < r.corrections["cam01"]["rotation_deg"] <= CR.MAX_DEG
    assert all(r.cameras[k] is cams[k] for k in (0, 2, 3))


@pytest.mark.parametrize("value, want", [(False, False), (None, False), ("off", False), (True, "auto"),
                                         ("auto", "auto"), ("ALL", "all"), ("cam01,cam03", ("cam01", "cam03")),
                                         (["cam02"], ("cam02",))])
def test_option_values(value, want):
    assert FitOptions(refine_cameras=value).refine_cameras == want


@pytest.mark.parametrize("value", [3, ["cam01", 2], [], ",", {"cam01": 1}])
def test_option_refuses_bad_values(value):
    with pytest.raises(InputError, match="refine_cameras"):
        FitOptions(refine_cameras=value)


def test_fit_command_writes_refined_cameras(standin, cap_dir, tmp_path, monkeypatch, capsys):  # noqa: F811
    """--refine-cameras cam01 --refine-frames 1 on the stand-ins (the refinement itself stood in by a fixed
    correction): the corrected calibration written beside the results and in summary.json, the later frames fitted
    with it."""
    import warpfit.pipeline.frame as FR
    from warpfit.cli import main

    _defaults(monkeypatch, **FAST)
    w, tau = np.radians([0.0, 0.5, 0.0]), np.array([0.0, 0.0, 0.004])
    seen, spread = [], []
    real_fit_frame = FR.fit_frame

    def refine(model, views, params, names, device=None, **kw):
        corr = {n: CR.correction_figures(w, tau) for n in names}
        return params, views, {"refined": list(names), "corrections": corr, "eq5": 0.1}

    def fit_frame(capture, frame, model, cameras, opts, device=None, **kw):
        seen.append((frame, {c.name: c for c in cameras}["cam01"], kw.get("refine")))
        spread.append(kw.get("refine_frames"))
        return real_fit_frame(capture, frame, model, cameras, opts, device, **kw)

    monkeypatch.setattr(CR, "refine_frame", refine)
    monkeypatch.setattr(FR, "fit_frame", fit_frame)
    out = tmp_path / "out"
    rc = main(["fit", str(cap_dir), "--out", str(out), "--frames", "0:2", "--device", "cpu", "--no-progress",
               "--refine-cameras", "cam01", "--refine-frames", "1"])
    assert rc == 0 and "camera 'cam01' refined: 0.500 deg, 4.0 mm" in capsys.readouterr().err
    doc = json.loads((out / "cameras_refined.json").read_text())
    original = json.loads((cap_dir / "cameras.json").read_text())
    assert set(doc["cameras"]) == set(original["cameras"])
    (_, cam_first, ask0), (_, cam_later, ask1) = seen
    assert ask0 == ("cam01",) and ask1 is None
    assert spread == [(0,), (0,)]  # --refine-frames 1: the first frame alone
    want = CR.corrected_camera(cam_first, w, tau)
    assert np.allclose(cam_later.R, want.R) and np.allclose(cam_later.t, want.t)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["camera_refinement"]["cam01"]["translation_mm"] == pytest.approx(4.0)
    assert any("cam01" in line and "refined" in line for line in summary["warnings"])
    assert main(["fit", str(cap_dir), "--out", str(tmp_path / "o2"), "--refine-cameras", "camXX",
                 "--no-progress"]) == 2
    assert "camXX" in capsys.readouterr().err


def test_refined_calibration_on_resume_and_rerun(tmp_path, rng):
    """A resume takes OUT/cameras_refined.json and refines nothing; a new run removes an earlier one's files."""
    from warpfit.output import files
    from warpfit.pipeline import refine

    cams, _ = _rig(rng)
    moved = [CR.corrected_camera(cams[0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.003])] + cams[1:]
    files.write_refined_cameras(tmp_path, moved, None)
    got, names = refine.start_cameras(tmp_path, True, cams, ("cam00",))
    assert names is None and np.allclose(got[0].R, moved[0].R) and np.allclose(got[0].t, moved[0].t)
    assert refine.start_cameras(tmp_path, False, cams, ("cam00",)) == (cams, ("cam00",))
    assert not (tmp_path / files.CAMERAS_REFINED).exists()
    with pytest.raises(InputError, match="refine_cameras"):
        refine.check_names(FitOptions(refine_cameras="auto"), None, start=object())


def test_refined_calibration_in_the_capture_format(tmp_path, rng):
    """A capture calibrated in another format gets the refined cameras in it too, read back as written."""
    import types

    from warpfit.capture.calibration import read_calibration
    from warpfit.output import files

    cams, _ = _rig(rng)
    cams[1] = CR.corrected_camera(cams[1], [0.01, 0.0, -0.02], [0.003, 0.0, 0.0])
    capture = types.SimpleNamespace(calibration=tmp_path / "in" / "Calib_scene.toml", up=None)
    paths = files.write_refined_cameras(tmp_path, cams, capture)
    assert paths[0] == tmp_path / files.CAMERAS_REFINED
    toml = tmp_path / files.CALIBRATION_REFINED / "Calib_scene.toml"
    assert toml in paths
    back = {c.name: c for c in read_calibration(toml)[0]}
    assert np.allclose(back["cam01"].R, cams[1].R, atol=1e-6) and np.allclose(back["cam01"].t, cams[1].t, atol=1e-6)
