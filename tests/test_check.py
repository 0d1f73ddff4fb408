"""``warpfit check``: the silhouette consistency measurement against a dense NumPy reference, the decisions
on synthetic rigs of 3-10 cameras (clean rigs pass; one perturbed camera is named with what to fix), the
calibration-only figures, several frames, mixed image sizes, the CLI and the fit's precheck."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial.transform import Rotation

from warpfit.capture.cameras import Camera
from warpfit.capture.views import Views
from warpfit.errors import InputError
from warpfit.hull.camera_check import check_cameras, culprit, format_table, precheck, rig_figures, tied_cameras
from warpfit.hull.camera_diagnosis import describe, out_of_step, register
from warpfit.hull.consistency import FOOTPRINT, footprints, measure_frame, project_columns, working_factor
from warpfit.ops.carve import COARSE_FACTOR, VoxelGrid

SIZE = 240  # pixels: the person about 170 px tall, the working scale the image's own


def rotated(cam, deg, axis):
    """``cam`` turned by ``deg`` about its own x (tilt), y (pan) or z (roll) axis, its centre kept."""
    R = Rotation.from_euler(axis, deg, degrees=True).as_matrix() @ cam.R
    return dataclasses.replace(cam, R=R, t=-R @ cam.center)


def moved(cam, metres, axis):
    """``cam``'s centre moved by ``metres`` along its own x, y or z axis."""
    d = np.zeros(3)
    d["xyz".index(axis)] = metres
    return dataclasses.replace(cam, t=-cam.R @ (cam.center + cam.R.T @ d))


def zoomed(cam, factor):
    K = cam.K.copy()
    K[:2, :2] *= factor
    return dataclasses.replace(cam, K=K)


_CAPTURES = {}


def capture(cameras, seed=0, size=SIZE, frames=1):
    """A synthetic capture (cached: several tests share one)."""
    from warpfit.synth import make_capture

    key = (cameras, seed, size, frames)
    if key not in _CAPTURES:
        _CAPTURES[key] = make_capture(seed=seed, cameras=cameras, size=size, frames=frames,
                                      motion="walk" if frames > 1 else "static", device="cpu")
    return _CAPTURES[key]


def flagged(result):
    return [n for n, e in result["cameras"].items() if not e["ok"]]


# ---------------------------------------------------------------------------------------------- the measurement
def test_project_columns_is_camera_project():
    cam = capture(4).cameras[1]
    cam = dataclasses.replace(cam, dist=np.array([0.05, -0.01, 0.001, -0.002, 0.003]))
    pts = np.random.default_rng(0).uniform(-1.0, 1.0, (500, 3))
    pts[0] = cam.center + 0.01 * cam.forward  # nearer than the near plane: NaN pixels in both
    uv, z = cam.project(pts)
    u, v, zz = project_columns(cam, pts)
    np.testing.assert_allclose(np.stack([u, v], 1), uv, rtol=0, atol=1e-9)
    np.testing.assert_allclose(zz, z, atol=1e-12)
    assert np.isnan(u[0]) and np.isnan(uv[0, 0])


def _reference_counts(cameras, masks, carving, bounds, factor, h_fine):
    """measure_frame by brute force: every voxel of the fine grid (no coarse pre-carve), Camera.project, the
    footprint pixels found by testing a window of pixels around each voxel, the leave-one-out hulls made
    one by one."""
    from warpfit.capture.masks import downsample_masks

    K = len(cameras)
    ext = bounds[1] - bounds[0]
    coarse = VoxelGrid.from_bounds(bounds[0], bounds[1], int(np.ceil(ext.max() / (2 * h_fine))), multiple=COARSE_FACTOR)
    h = coarse.voxel_size / 2
    nx, ny, nz = coarse.dims
    iz, iy, ix = np.indices((2 * nz, 2 * ny, 2 * nx)).reshape(3, -1)
    centres = coarse.origin - 0.25 * coarse.voxel_size + np.stack([ix, iy, iz], 1) * h
    reject = np.zeros((len(centres), K), bool)
    seen = np.zeros(len(centres), int)
    for k, c in enumerate(cameras):
        if not carving[k]:
            continue
        uv, _ = c.project(centres)
        with np.errstate(invalid="ignore"):
            p = np.floor(uv + 0.5)
            ok = (p[:, 0] >= 0) & (p[:, 1] >= 0) & (p[:, 0] <= c.width - 1) & (p[:, 1] <= c.height - 1)
        pi = np.where(ok[:, None], p, 0).astype(int)
        reject[:, k] = ok & (masks[k][pi[:, 1], pi[:, 0]] == 0)
        seen += ok
    small = downsample_masks(masks, factor)
    scams = [c.scaled(factor) for c in cameras]
    U = np.zeros((K + 1, K))
    for row in range(K + 1):
        others = np.ones(K, bool) if row == K else np.arange(K) != row
        inside = ~(reject & others[None]).any(1) & (reject.sum(1) <= 1) & (seen >= 2)
        pts = centres[inside]
        for i, cam in enumerate(scams):
            drawn = np.zeros((cam.height, cam.width), bool)
            uv, z = cam.project(pts)
            r = FOOTPRINT * h * max(cam.K[0, 0], cam.K[1, 1]) / z
            for du in range(-2, 3):
                for dv in range(-2, 3):
                    pu, pv = np.round(uv[:, 0]) + du, np.round(uv[:, 1]) + dv
                    m = ((np.abs(pu - uv[:, 0]) <= r) & (np.abs(pv - uv[:, 1]) <= r) & (pu >= 0) & (pv >= 0)
                         & (pu < cam.width) & (pv < cam.height))
                    drawn[pv[m].astype(int), pu[m].astype(int)] = True
            U[row, i] = np.count_nonzero(small[i, : cam.height, : cam.width].astype(bool) & ~drawn)
    return U


@pytest.mark.parametrize("bad", [None, "rotated"])
def test_measure_frame_matches_the_dense_reference(device, bad):
    cap = capture(4, size=96)
    cams = list(cap.cameras)
    if bad:
        cams[2] = rotated(cams[2], 4, "x")
    masks = cap.masks[0]
    bounds = np.array([[-0.8, -0.8, -0.1], [0.8, 0.8, 2.2]])
    carving = np.array([True, True, True, True])
    fc = measure_frame(cams, masks, carving, device=device, factor=1, bounds=bounds)
    ref = _reference_counts(cams, masks, carving, bounds, 1, fc.voxel_size)
    # float32 (carve) and float64 (NumPy) may differ on a voxel centre at a pixel border: a pixel or two
    np.testing.assert_allclose(fc.unexplained, ref, atol=2)
    assert fc.pixels.sum() > 0
    if bad:  # negative control: the rotated camera's own row leaves the others explained, the full hull not
        assert ref[2, [0, 1, 3]].sum() < 0.2 * ref[4, [0, 1, 3]].sum() and ref[4].sum() > 50
    else:
        assert ref.max() <= 0.02 * fc.pixels.min()  # the discretisation floor of a 96-px view


def test_footprints_cover_a_voxel_face_without_holes():
    cam = capture(4, size=96).cameras[0]
    h = 0.01
    # a wall of voxel centres facing the camera, 0.5 m in front of the target: its drawing has no hole
    target = cam.center + 4.0 * cam.forward
    right, down = cam.R[0], cam.R[1]
    a, b = np.meshgrid(np.arange(-20, 21), np.arange(-20, 21))
    pts = target + (a.ravel()[:, None] * right + b.ravel()[:, None] * down) * h
    rows, cols, vox = footprints(cam, pts, h)
    img = np.zeros((cam.height, cam.width), bool)
    img[rows, cols] = True
    filled = ndimage.binary_fill_holes(img)
    assert img.sum() > 20 and (filled == img).all()
    assert set(vox.tolist()) <= set(range(len(pts)))


def test_working_factor():
    m = np.zeros((2, 1000, 600), np.uint8)
    m[0, 100:820] = 1
    m[1, 200:700] = 1
    cams = [Camera(f"c{i}", 600, 1000, np.array([[900.0, 0, 300], [0, 900, 500], [0, 0, 1]]), np.eye(3), np.zeros(3))
            for i in range(2)]
    assert working_factor(m, cams, 240) == 3  # median height 610 px
    assert working_factor(m, cams, 1000) == 1
    assert working_factor(np.zeros_like(m), cams) == 1


# ---------------------------------------------------------------------------------------------- decisions
def test_culprit_rules():
    fig = {"inconsistency": 0.02, "without": np.array([0.019, 0.0001, 0.018, 0.017])}
    trusted = np.ones(4, bool)
    assert culprit(fig, trusted) == 1
    # negative controls: no camera explains it; two explain it equally; too small to matter
    assert culprit({"inconsistency": 0.02, "without": np.array([0.019, 0.018, 0.018, 0.017])}, trusted) is None
    assert culprit({"inconsistency": 0.02, "without": np.array([0.0001, 0.0002, 0.018, 0.017])}, trusted) is None
    assert culprit({"inconsistency": 0.002, "without": np.array([0.0019, 0.0, 0.0018, 0.0017])}, trusted) is None
    assert culprit(fig, np.array([False, True, True, False])) is None  # fewer than 3 trusted


def test_tied_cameras():
    trusted = np.ones(3, bool)
    # removing cam00 or cam02 leaves the rest consistent, removing cam01 does not: one of cam00, cam02 is off
    assert tied_cameras({"inconsistency": 0.05, "without": np.array([0.0, 0.04, 0.001])}, trusted) == [0, 2]
    # negative controls: one camera explains it (a culprit, not a tie); too small to matter
    assert tied_cameras({"inconsistency": 0.05, "without": np.array([0.0, 0.04, 0.045])}, trusted) == []
    assert tied_cameras({"inconsistency": 0.005, "without": np.array([0.0, 0.004, 0.0])}, trusted) == []


def test_rig_figures():
    # 3 cameras of 100 pixels; the full hull leaves 30 of camera 1's and 20 of camera 2's unexplained, the
    # hull without camera 1 leaves nothing of camera 2 and 40 of camera 1 itself
    U = np.zeros((4, 3))
    U[3] = [0, 30, 20]
    U[0] = [5, 30, 20]
    U[1] = [0, 40, 0]
    U[2] = [0, 30, 20]
    f = rig_figures(U, np.full(3, 100.0), np.ones(3, bool))
    assert f["inconsistency"] == pytest.approx(50 / 300)
    assert f["without"][1] == 0 and f["without"][0] == pytest.approx(50 / 200)
    assert f["unexplained"].tolist() == pytest.approx([0.05, 0.4, 0.2])
    assert f["cuts"][1] == pytest.approx(20 / 200) and f["cuts"][0] == 0


@pytest.mark.parametrize("k", [3, 4, 5, 6, 8, 10])
def test_clean_rig_passes(device, k):
    cap = capture(k, seed=k)
    r = check_cameras(cap.cameras, cap.masks[0], device=device)
    assert r["ok"] and flagged(r) == [], format_table(r)
    assert r["rig"]["inconsistency"] < 0.01 and r["rig"]["flagged"] == []
    json.dumps(r)  # serialisable


PERTURBATIONS = {
    "tilt 2 deg": (lambda c: rotated(c, 2, "x"), "extrinsic"),
    "pan 2 deg": (lambda c: rotated(c, 2, "y"), "extrinsic"),
    "roll 2 deg": (lambda c: rotated(c, 2, "z"), "extrinsic"),
    "sideways 5 cm": (lambda c: moved(c, 0.05, "x"), "extrinsic"),
    "up 5 cm": (lambda c: moved(c, 0.05, "y"), "extrinsic"),
    "focal +3 %": (lambda c: zoomed(c, 1.03), None),
    "focal -3 %": (lambda c: zoomed(c, 0.97), None),
}


@pytest.mark.parametrize("k", [4, 8])
@pytest.mark.parametrize("case", list(PERTURBATIONS))
def test_one_perturbed_camera_is_named(device, k, case):
    cap = capture(k, seed=k)
    perturb, kind = PERTURBATIONS[case]
    cams = list(cap.cameras)
    bad = 1
    cams[bad] = perturb(cams[bad])
    r = check_cameras(cams, cap.masks[0], device=device)
    assert flagged(r) == [cams[bad].name], format_table(r)
    e = r["cameras"][cams[bad].name]
    assert e["status"] in ("suspect", "bad") and e["figure"] >= 0.003
    if kind == "extrinsic":
        assert "extrinsic calibration of cam01" in e["fix"], e["fix"]
    assert r["rig"]["inconsistency_without_flagged"] < r["rig"]["inconsistency"]


@pytest.mark.parametrize("bad, axis", [(0, "x"), (1, "y"), (2, "z")])
def test_three_cameras(device, bad, axis):
    """With 3 cameras, removing one leaves a pair, which checks the silhouettes' extent across its epipolar
    lines: the camera is named when only the pair without it agrees (here for a tilt, a pan and a roll of 3
    degrees)."""
    cap = capture(3, seed=3)
    cams = list(cap.cameras)
    cams[bad] = rotated(cams[bad], 3, axis)
    r = check_cameras(cams, cap.masks[0], device=device)
    assert flagged(r) == [cams[bad].name], format_table(r)


def test_swapped_masks_are_flagged(device):
    """Two neighbouring cameras' masks swapped. (Opposite cameras of a ring see near-mirror silhouettes: their
    swap is not what silhouettes can tell.)"""
    cap = capture(6, seed=6)
    m = cap.masks[0].copy()
    m[[0, 1]] = m[[1, 0]]
    r = check_cameras(cap.cameras, m, device=device)
    assert not r["ok"] and set(flagged(r)) & {"cam00", "cam01"}, format_table(r)


def test_several_frames_are_pooled(device):
    cap = capture(5, seed=1, frames=3)
    r = check_cameras(cap.cameras, cap.masks, device=device, frames=[0, 1, 2])
    assert r["ok"] and r["frames"] == [0, 1, 2], format_table(r)
    cams = list(cap.cameras)
    cams[4] = rotated(cams[4], 2, "y")
    r = check_cameras(cams, np.stack(cap.masks), device=device)
    assert flagged(r) == ["cam04"] and r["cameras"]["cam04"]["status"] == "bad", format_table(r)
    assert "frames 0, 1, 2" in format_table(r)


def test_mixed_image_sizes(device):
    """One view 20 px narrower (its image cropped at the right, where no person is): no crash, no alarm; the
    batch is padded as Capture.masks pads it."""
    cap = capture(4, seed=4)
    cams = list(cap.cameras)
    cams[2] = dataclasses.replace(cams[2], width=SIZE - 20)
    masks = cap.masks[0].copy()
    assert not masks[2, :, SIZE - 20:].any()
    r = check_cameras(cams, masks, device=device)
    assert r["ok"], format_table(r)
    assert r["cameras"]["cam02"]["width"] == SIZE - 20
    cams[0] = rotated(cams[0], 3, "x")
    r = check_cameras(cams, masks, device=device)
    assert flagged(r) == ["cam00"], format_table(r)


# ---------------------------------------------------------------------------------------------- calibration only
def test_calibration_figures_without_masks():
    cams = list(capture(4).cameras)
    r = check_cameras(cams, None)
    assert r["ok"] and r["frames"] is None and all(e["volume_in_view"] for e in r["cameras"].values())
    away = rotated(cams[0], 180, "y")
    off = dataclasses.replace(cams[1], K=cams[1].K + np.array([[0, 0, 3 * SIZE], [0, 0, 0], [0, 0, 0]]))
    r = check_cameras([away, off] + cams[2:], None)
    assert r["cameras"]["cam00"]["status"] == "bad" and "not in its view" in r["cameras"]["cam00"]["problems"][0]
    assert r["cameras"]["cam01"]["status"] == "bad" and "principal point" in r["cameras"]["cam01"]["problems"][0]
    assert "intrinsic calibration of cam01" in r["cameras"]["cam01"]["fix"]
    assert r["cameras"]["cam02"]["ok"] and not r["ok"]


def test_empty_mask_and_bad_shapes(device):
    cap = capture(5, seed=5)
    m = cap.masks[0].copy()
    m[3] = 0
    r = check_cameras(cap.cameras, m, device=device)
    assert r["cameras"]["cam03"]["status"] == "bad" and "empty" in r["cameras"]["cam03"]["problems"][0]
    assert flagged(r) == ["cam03"], format_table(r)
    with pytest.raises(InputError):
        check_cameras(cap.cameras, m[:3], device=device)
    m[:3] = 0
    with pytest.raises(InputError, match="at least 3 cameras"):
        check_cameras(cap.cameras, m, device=device)
    with pytest.raises(InputError):
        check_cameras([], None)


# ---------------------------------------------------------------------------------------------- diagnosis
def test_register_recovers_a_similarity():
    rng = np.random.default_rng(1)
    person = np.zeros((160, 120), bool)
    person[20:150, 45:75] = True  # body
    person[35:45, 20:100] = True  # arms
    person[150:155, 30:50] = rng.random((5, 20)) > 0.5
    centre = (58.0, 82.0)
    import cv2

    M = cv2.getRotationMatrix2D(centre, 3.0, 1.04)
    M[:, 2] += (4, -3)
    predicted = cv2.warpAffine(person.astype(np.float32), M, (120, 160)) > 0.5
    reg = register(person, predicted, centre)
    assert reg["angle_deg"] == pytest.approx(3.0, abs=0.3) and reg["scale"] == pytest.approx(1.04, abs=0.006)
    assert reg["iou_after"] > 0.9 > reg["iou_before"]
    shows, fix = describe("cam07", register(person, np.roll(person, 9, axis=1), centre), person, centre, 200.0)
    assert "9 px off" in shows and "extrinsic calibration of cam07" in fix
    lying = np.zeros_like(person)
    lying[60:90, 0:120] = True  # negative control: no small turn, move or zoom makes the person lie down
    shows, fix = describe("cam07", register(person, lying, centre), person, centre, 200.0)
    assert "masks of cam07" in fix, shows


def test_describe_masks_and_sync():
    person = np.zeros((100, 60), bool)
    person[10:95, 20:40] = True
    centre = (30.0, 50.0)
    lost = {"angle_deg": 0.0, "scale": 1.0, "shift_px": (0, 0), "iou_before": 0.8, "iou_after": 0.8,
            "outside_before": 0.05, "outside_after": 0.05}  # nothing moves it closer
    assert "shadow, a blob" in describe("cam02", lost, person, centre, 100.0, 1, unexplained=0.05, cuts=0.0)[1]
    assert "part the segmentation lost" in describe("cam02", lost, person, centre, 100.0, 1, 0.0, 0.05)[1]
    assert "then re-run its calibration" in describe("cam02", lost, person, centre, 100.0, 1, 0.04, 0.03)[1]
    shows, fix = out_of_step("cam02", [(0, 0), (6, 0), (1, 9)], factor=2)
    assert "(12, 0)" in shows and "synchronisation of cam02" in fix
    assert out_of_step("cam02", [(8, 1), (8, 0), (9, 1)], factor=2) is None  # negative control: steady
    assert out_of_step("cam02", [(8, 1)]) is None


def test_foreground_only_one_camera_sees(device):
    """A bag-sized block stuck to the person in one camera's masks (kept by the clean-up: it touches the
    person): that camera is flagged, and the fix is its masks'."""
    cap = capture(6, seed=6)
    m = cap.masks[0].copy()
    rows = np.flatnonzero(m[2].any(1))
    cols = np.flatnonzero(m[2][rows[len(rows) // 2]])
    mid = rows[len(rows) // 2]
    m[2, mid - 12: mid + 12, cols[-1]: cols[-1] + 14] = 1
    r = check_cameras(cap.cameras, m, device=device)
    assert flagged(r) == ["cam02"], format_table(r)
    assert "masks of cam02" in r["cameras"]["cam02"]["fix"], r["cameras"]["cam02"]["fix"]


# ---------------------------------------------------------------------------------------------- precheck
def test_precheck(device):
    cap = capture(6, seed=6)
    assert precheck(cap, device=device) == []
    views = Views(tuple(cap.cameras), cap.masks[0])
    assert precheck(views, device=device) == []
    cams = list(cap.cameras)
    cams[5] = rotated(cams[5], 3, "y")
    warnings = precheck(Views(tuple(cams), cap.masks[0]), device=device)
    assert len(warnings) == 1 and "camera 'cam05'" in warnings[0] and "extrinsic calibration of cam05" in warnings[0]
    cams = list(cap.cameras)
    cams[2] = dataclasses.replace(cams[2], K=cams[2].K + np.array([[0, 0, -5 * SIZE], [0, 0, 0], [0, 0, 0]]))
    warnings = precheck(Views(tuple(cams), cap.masks[0]), device=device)
    assert any("camera 'cam02'" in w and "principal point" in w for w in warnings)


# ---------------------------------------------------------------------------------------------- the CLI
@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    cap = capture(4, seed=4)
    root = tmp_path_factory.mktemp("check")
    good = cap.write(root / "good")
    bad = dataclasses.replace(cap, cameras=[rotated(cap.cameras[0], 3, "x")] + list(cap.cameras[1:]))
    return str(good), str(bad.write(root / "bad"))


def test_cli_exit_codes_and_json(device, folders, tmp_path, capsys):
    from warpfit.cli import main

    good, bad = folders
    assert main(["check", good, "--device", device]) == 0
    out = capsys.readouterr().out
    assert "all cameras look consistent" in out and "cam03" in out
    report = tmp_path / "report.json"
    assert main(["check", bad, "--device", device, "--json", str(report)]) == 1
    r = json.loads(report.read_text())
    assert r["cameras"]["cam00"]["status"] in ("suspect", "bad") and r["cameras"]["cam01"]["ok"]
    assert "extrinsic calibration of cam00" in capsys.readouterr().out
    assert main(["check", bad, "--device", device, "--json"]) == 1
    r = json.loads(capsys.readouterr().out)
    assert r["ok"] is False and r["rig"]["flagged"] == ["cam00"]
    assert main(["check", bad, "--cameras", "cam01,cam02,cam03", "--device", device]) == 0
    assert "cam00" not in capsys.readouterr().out


def test_cli_errors(device, folders, tmp_path, capsys):
    from warpfit.cli import main

    good, _ = folders
    assert main(["check", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["check", str(tmp_path / "missing"), "--json"]) == 2  # the error as JSON on stdout
    captured = capsys.readouterr()
    err = json.loads(captured.out)
    assert err["ok"] is False and err["error"]["type"] == "InputError" and "does not exist" in err["error"]["message"]
    assert main(["check", good, "--frame", "7", "--json", str(tmp_path / "e.json")]) == 2
    assert "frame 7" in json.loads((tmp_path / "e.json").read_text())["error"]["message"]
    assert main(["check", good, "--cameras", "cam09", "--json"]) == 2
    assert "cam09" in json.loads(capsys.readouterr().out)["error"]["message"]


def test_cli_json_into_a_closed_pipe(folders):
    """``warpfit check --json | head``: a reader that has gone before the report comes (``true`` reads
    nothing) gets no BrokenPipe traceback, and the exit status is the check's."""
    good, _ = folders
    for reader, out in (("head -1", "{"), ("true", "")):
        line = f"{sys.executable} -m warpfit check {good} --device cpu --json | {reader}; exit ${{PIPESTATUS[0]}}"
        proc = subprocess.run(["bash", "-c", line], capture_output=True, text=True, timeout=300)
        assert proc.stdout.strip() == out
        assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr
        assert proc.returncode == 0
