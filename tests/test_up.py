"""The world's up axis: found from the cameras (image up, the ring of their centres), snapped to a world axis
when close, given with --up or by the calibration; the floor under a hull; the real demo's two calibrations."""

from pathlib import Path

import numpy as np
import pytest

from warpfit.body.rotations import rotvec_to_matrix
from warpfit.capture.calibration.warpfit_json import save_cameras_json
from warpfit.capture.cameras import Camera, look_at
from warpfit.capture.folder import Capture
from warpfit.capture.up import find_up, floor_from_hull, parse_up, snap, up_from_cameras
from warpfit.errors import InputError

DEMO = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "pose2sim_demo"
needs_demo = pytest.mark.skipif(not DEMO.is_dir(), reason=f"the real recording is not here ({DEMO})")


def ring(n=4, rng=None, radius=3.0, height=1.9, jitter=0.0, target=(0.0, 0.0, 1.0), **kw):
    """n z-up cameras on a ring looking at ``target``, heights jittered by up to ``jitter`` m."""
    rng = rng or np.random.default_rng(0)
    out = []
    for i in range(n):
        az = 2 * np.pi * i / n + 0.3
        z = height + rng.uniform(-jitter, jitter)
        out.append(look_at(f"cam{i}", [radius * np.cos(az), radius * np.sin(az), z], target, width=108,
                           height=192, focal=170.0, **kw))
    return out


def moved(cams, R, t=(0.0, 0.0, 0.0)):
    """The same rig in a world whose points are x' = R x + t (a lab frame with another up and origin)."""
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    # x_cam = Rc x + tc = Rc R^T (x' - t) + tc
    return [Camera(c.name, c.width, c.height, c.K, c.R @ R.T, c.t - c.R @ R.T @ t, c.dist) for c in cams]


def rolled(cam, deg):
    """The camera turned about its optical axis (a portrait camera mounted on its side)."""
    a = np.radians(deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return Camera(cam.name, cam.width, cam.height, cam.K, Rz @ cam.R, Rz @ cam.t, cam.dist)


Z_TO_Y = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # z-up world -> y-up world (z -> y)
Z_TO_MINUS_Y = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # z-up -> y-down (Panoptic-like)


def angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_parse_up():
    np.testing.assert_array_equal(parse_up("+z"), [0, 0, 1])
    np.testing.assert_array_equal(parse_up("y"), [0, 1, 0])
    np.testing.assert_array_equal(parse_up("-X"), [-1, 0, 0])
    np.testing.assert_allclose(parse_up([0, 0, 2]), [0, 0, 1])
    assert parse_up(None) is None
    with pytest.raises(InputError, match=r"argument '--up' expects \+z, -z, \+y, -y, \+x or -x but got 'up'"):
        parse_up("up")
    with pytest.raises(InputError, match="not all zero"):
        parse_up([0, 0, 0])


@pytest.mark.parametrize("frame,expected", [("z-up", "+z"), ("y-up", "+y"), ("y-down", "-y")])
def test_axis_aligned_lab_frames_are_found(frame, expected):
    R = {"z-up": np.eye(3), "y-up": Z_TO_Y, "y-down": Z_TO_MINUS_Y}[frame]
    cams = moved(ring(4, jitter=0.3, rng=np.random.default_rng(1)), R, t=(0.4, -1.2, 2.5))
    up, source = find_up(cams)
    np.testing.assert_array_equal(up, parse_up(expected))
    assert source.startswith(f"{expected} found from the image-up of 4 cameras and the plane of their centres")
    # the raw estimate is a few degrees off (cameras at different heights): the snap makes it the axis
    est, _ = up_from_cameras(cams)
    assert 0.0 < angle(est, up) < 10.0


def test_an_arbitrary_frame_is_not_snapped():
    R = rotvec_to_matrix(np.array([0.5, 0.3, 0.0]) * 1.0)  # 33 deg off every axis
    true_up = R @ np.array([0.0, 0.0, 1.0])
    cams = moved(ring(5, jitter=0.05), R, t=(0.0, 0.0, -1.4))
    up, source = find_up(cams)
    assert angle(up, true_up) < 3.0 and "no world axis within 20 deg" in source
    assert snap(up)[1] is None


def test_cameras_rolled_on_their_sides_use_the_ring():
    """Portrait cameras mounted rolled +-90 deg: the image-up vote cancels; the plane of the centres, signed by
    the cameras looking down, still gives up."""
    cams = ring(4, target=(0.0, 0.0, 0.9))
    cams = [rolled(c, 90 if i % 2 else -90) for i, c in enumerate(cams)]
    up, source = find_up(cams)
    np.testing.assert_array_equal(up, [0, 0, 1])
    assert "plane of the centres" in source and "image-up" not in source
    # negative control: the same cameras looking up at the subject give the opposite sign
    low = [rolled(c, 90 if i % 2 else -90) for i, c in enumerate(ring(4, height=0.2, target=(0.0, 0.0, 1.6)))]
    np.testing.assert_array_equal(find_up(low)[0], [0, 0, -1])


def test_two_cameras_and_a_line_of_cameras_use_the_image_up():
    two = moved(ring(2), Z_TO_Y)
    up, source = find_up(two)
    np.testing.assert_array_equal(up, [0, 1, 0])
    assert "image-up of 2 cameras" in source
    line = [look_at(f"c{i}", [x, -3.0, 1.6], [x, 0.0, 1.0], width=64, height=64, focal=60.0)
            for i, x in enumerate((-1.0, 0.0, 1.0))]
    up, source = find_up(line)
    np.testing.assert_array_equal(up, [0, 0, 1])
    assert "plane" not in source  # three cameras in a line define no plane


def test_no_clear_up_falls_back_to_z_and_says_so():
    cams = [rolled(c, 90 * i) for i, c in enumerate(ring(4, height=1.0, target=(0.0, 0.0, 1.0)))]
    up, source = find_up(cams)  # image axes all round, centres on a level ring but looking level
    np.testing.assert_array_equal(up, [0, 0, 1])
    assert source.startswith("+z by default") and "--up" in source


def test_precedence_given_then_calibration_then_cameras():
    cams = moved(ring(4), Z_TO_Y)
    assert find_up(cams, given="-x")[1] == "-x from --up"
    np.testing.assert_array_equal(find_up(cams, given="-x")[0], [-1, 0, 0])
    up, source = find_up(cams, calibration_up=[0, 0, 1], calibration_name="cameras.json")
    np.testing.assert_array_equal(up, [0, 0, 1])
    assert source == "+z from cameras.json"
    assert find_up(cams)[1].startswith("+y found")


def test_floor_from_hull():
    rng = np.random.default_rng(3)
    pts = rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 1.8], (20000, 3))
    pts[0] = (0.0, 0.0, -0.5)  # one stray vertex does not move the floor
    assert abs(floor_from_hull(pts, [0, 0, 1]) - 0.0) < 0.02
    # y-down world with the floor at y = +1.2
    flipped = pts @ Z_TO_MINUS_Y.T + [0.0, 1.2, 0.0]
    assert abs(floor_from_hull(flipped, [0, -1, 0]) - (-1.2)) < 0.02
    with pytest.raises(InputError, match="hull is empty"):
        floor_from_hull(np.zeros((0, 3)), [0, 0, 1])


def masks_capture(root, cams, up=None):
    import cv2

    save_cameras_json(root / "cameras.json", cams, up=up)
    for c in cams:
        (root / "masks" / c.name).mkdir(parents=True)
        m = np.zeros((c.height, c.width), np.uint8)
        m[40:150, 40:70] = 255
        cv2.imwrite(str(root / "masks" / c.name / "000000.png"), m)


def test_capture_up_from_cameras_option_and_file(tmp_path):
    cams = moved(ring(4, jitter=0.2), Z_TO_Y, t=(0.0, -0.3, 0.0))
    masks_capture(tmp_path / "a", cams)
    with pytest.warns(UserWarning, match=r"up axis: \+y found from the image-up of 4 cameras"):
        cap = Capture.open(tmp_path / "a")
    np.testing.assert_array_equal(cap.up, [0, 1, 0])
    assert cap.up_source.startswith("+y found")
    cap = Capture.open(tmp_path / "a", up="-z")
    np.testing.assert_array_equal(cap.up, [0, 0, -1])
    assert cap.up_source == "-z from --up" and cap.open_options["up"] == "-z"
    with pytest.raises(InputError, match="argument '--up'"):
        Capture.open(tmp_path / "a", up="sideways")
    masks_capture(tmp_path / "b", cams, up=[0, 1, 0])
    cap = Capture.open(tmp_path / "b")
    assert cap.up_source == "+y from cameras.json"


def test_up_option_on_the_command_line(tmp_path, capsys):
    from warpfit.cli import main

    masks_capture(tmp_path, moved(ring(4), Z_TO_Y))
    with pytest.raises(SystemExit) as info:
        main(["check", str(tmp_path), "--up", "+q"])
    assert info.value.code == 2
    assert "invalid choice: '+q'" in capsys.readouterr().err
    from warpfit.cli import build_parser

    args = build_parser().parse_args(["fit", str(tmp_path), "--out", "o", "--up", "-y", "--masks", "median"])
    from warpfit.commands import capture_options

    opts = capture_options(args)
    assert opts["up"] == "-y" and opts["masks"] == "median"
    args = build_parser().parse_args(["hull", str(tmp_path), "--out", "o", "--up", "+x"])
    assert capture_options(args)["up"] == "+x"


@needs_demo
@pytest.mark.parametrize("calibration", [None, "calibration/Calib_scene.toml"])
def test_demo_calibrations_are_z_up(calibration):
    """The Pose2Sim demo's Qualisys and TOML calibrations share the lab's z-up frame: found, not given."""
    from warpfit.capture.folder import calibrated_cameras

    with pytest.warns(UserWarning):
        cams, meta, _ = calibrated_cameras(DEMO, calibration=calibration, resized="letterbox")
    assert meta["up"] is None
    up, source = find_up(cams)
    np.testing.assert_array_equal(up, [0, 0, 1])
    est, _ = up_from_cameras(cams)
    assert angle(est, up) < 8.0, source
    heights = np.array([c.center[2] for c in cams])
    assert (heights > 1.5).all() and (heights < 2.3).all()  # cameras ~1.7-2.1 m above a floor at z ~ 0


def test_floor_cut_of_a_world_whose_zero_is_not_the_floor(monkeypatch):
    """A calibration in a camera's frame puts the floor 1.5 m below the world's zero: the hull skeleton's floor
    cut (at height 0) must not take the legs off; a hull reaching only a few cm below 0 is still cut."""
    from test_skeleton import TPL, Grid, _err, posed_points, voxelise

    import warpfit.hull.skeleton as skeleton_module
    from warpfit.hull.skeleton import extract_skeleton

    gt = posed_points("elbows_bent", yaw_deg=20)
    grid = voxelise(gt, 64)
    low = Grid(grid.occupancy, np.asarray(grid.origin) - [0.0, 0.0, 1.5], grid.voxel_size)
    gt_low = {n: np.asarray(p) - [0.0, 0.0, 1.5] for n, p in gt.items()}
    ref = _err(extract_skeleton(grid, template=TPL).joints, gt)
    got = _err(extract_skeleton(low, template=TPL).joints, gt_low)
    assert got.mean() < 0.05 and abs(got.mean() - _err(extract_skeleton(low, template=TPL, floor=None).joints,
                                                        gt_low).mean()) < 1e-9, (got.mean(), ref.mean())
    # negative control: cutting at the world's zero anyway leaves the upper body only
    monkeypatch.setattr(skeleton_module, "FLOOR_SLAB_MAX", 10.0)
    try:
        bad = _err(extract_skeleton(low, template=TPL).joints, gt_low)
    except InputError:
        bad = np.array([np.inf])
    assert bad.mean() > 0.15
