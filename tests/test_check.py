"""``warpfit check``: leave-one-out hull IoU flags a rotated camera and passes clean ones."""

import json

import numpy as np
import pytest
from ref_carve import box_mask, masks_of, ring_cameras, sphere_mask
from scipy.spatial.transform import Rotation

from warpfit.capture.masks import downsample_masks
from warpfit.hull.camera_check import POOR_FIT, check_cameras, format_table, surface_voxels
from warpfit.metrics import iou
from warpfit.capture.cameras import Camera
from warpfit.errors import InputError


def body(c):
    """A body-like union: head, torso, two legs, one arm held out."""
    return (sphere_mask(c, (0, 0, 0.55), 0.12) | box_mask(c, (-0.18, -0.1, -0.3), (0.18, 0.1, 0.4))
            | box_mask(c, (-0.15, -0.08, -1.0), (-0.03, 0.05, -0.3)) | box_mask(c, (0.05, -0.08, -1.0), (0.15, 0.05, -0.3))
            | box_mask(c, (0.18, -0.05, 0.0), (0.6, 0.05, 0.35)))


@pytest.fixture(scope="module")
def scene():
    cams = ring_cameras(8, radius=3.0, size=160, focal=160.0, height=0.5)
    return cams, masks_of(cams, body)


def rotated(cam, deg, axis="y"):
    R = Rotation.from_euler(axis, deg, degrees=True).as_matrix() @ cam.R
    return Camera(cam.name, cam.width, cam.height, cam.K, R, -R @ cam.center)  # same centre, turned


def test_clean_capture_passes(device, scene):
    cams, masks = scene
    r = check_cameras(cams, masks, resolution=64, device=device)
    assert r["ok"], format_table(r)
    ious = [e["hull_iou"] for e in r["cameras"].values()]
    assert min(ious) > 0.7 and r["median_iou"] > 0.85
    json.dumps(r)  # serialisable


@pytest.mark.parametrize("deg, axis", [(5, "y"), (5, "x")])
def test_rotated_camera_is_flagged(device, scene, deg, axis):
    cams, masks = scene
    bad = list(cams)
    bad[3] = rotated(cams[3], deg, axis)
    r = check_cameras(bad, masks, resolution=64, device=device)
    assert not r["ok"]
    flagged = [n for n, e in r["cameras"].items() if not e["ok"]]
    assert flagged == ["cam03"], format_table(r)
    assert r["cameras"]["cam03"]["problems"] == [POOR_FIT]
    assert r["cameras"]["cam03"]["hull_iou"] < 0.6


def test_swapped_masks_are_flagged(device, scene):
    """Mislabelled cameras: the front (cam00) and side (cam02) masks swapped. (Swapping views whose
    silhouettes look alike, e.g. the mirror-similar 45 and 135 degree views of this symmetric body, is not
    detectable by silhouettes alone.)"""
    cams, masks = scene
    m = masks.copy()
    m[[0, 2]] = m[[2, 0]]
    r = check_cameras(cams, m, resolution=64, device=device)
    assert not r["ok"]
    assert {n for n, e in r["cameras"].items() if not e["ok"]} & {"cam00", "cam02"}


def test_empty_mask_and_geometry_only(device, scene):
    cams, masks = scene
    m = masks.copy()
    m[5] = 0
    r = check_cameras(cams, m, resolution=48, device=device)
    assert r["cameras"]["cam05"]["problems"] == ["mask is empty"] and not r["ok"]
    g = check_cameras(cams, None)
    assert g["ok"] and all(e["volume_in_view"] for e in g["cameras"].values())
    away = Camera("away", 160, 160, cams[0].K, rotated(cams[0], 180).R, -rotated(cams[0], 180).R @ cams[0].center)
    g = check_cameras(cams + [away], None)
    assert not g["cameras"]["away"]["ok"] and g["cameras"]["cam00"]["ok"]
    with pytest.raises(InputError):
        check_cameras(cams, masks[:3], device=device)


def test_helpers():
    m = np.zeros((1, 5, 5), np.uint8)
    m[0, :2, :2] = 1
    m[0, 4, 4] = 1
    d = downsample_masks(m, 2)
    np.testing.assert_array_equal(d[0], [[1, 0, 0], [0, 0, 0], [0, 0, 0]])
    assert iou(m[0], m[0])[0] == 1.0 and iou(np.zeros((2, 2)), np.zeros((2, 2)))[0] == 1.0
    assert iou(np.eye(3), np.ones((3, 3)))[0] == pytest.approx(1 / 3)
    o = np.zeros((5, 5, 5), np.uint8)
    o[1:4, 1:4, 1:4] = 1
    s = surface_voxels(o)
    assert s.sum() == 26 and not s[2, 2, 2]


def test_cli_check_exit_codes(device, tmp_path, scene, capsys):
    pytest.importorskip("warpfit.capture.folder")
    from ref_carve import write_capture

    from warpfit.cli import main

    cams, masks = scene
    assert main(["check", str(tmp_path / "missing")]) == 2
    good = write_capture(str(tmp_path / "good"), cams, masks)
    assert main(["check", good, "--resolution", "48", "--device", device]) == 0
    assert "cam07" in capsys.readouterr().out
    bad_cams = list(cams)
    bad_cams[3] = rotated(cams[3], 5)
    bad = write_capture(str(tmp_path / "bad"), bad_cams, masks)
    out = tmp_path / "report.json"
    assert main(["check", bad, "--resolution", "48", "--device", device, "--json", str(out)]) == 1
    r = json.loads(out.read_text())
    assert r["ok"] is False and r["cameras"]["cam03"]["ok"] is False and r["cameras"]["cam00"]["ok"] is True
    assert main(["check", bad, "--frame", "7", "--device", device]) == 2


def test_synth_capture_rotated_camera(device, synth_device):
    synth = pytest.importorskip("warpfit.synth")
    cap = synth.make_capture(seed=2, cameras=8, size=200, frames=1, device=synth_device)
    clean = check_cameras(cap.cameras, cap.masks[0], device=device)
    assert clean["ok"], format_table(clean)
    bad = list(cap.cameras)
    bad[5] = rotated(bad[5], 5, "x")
    r = check_cameras(bad, cap.masks[0], device=device)
    assert [n for n, e in r["cameras"].items() if not e["ok"]] == ["cam05"], format_table(r)
