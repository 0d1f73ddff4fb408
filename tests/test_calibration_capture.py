"""Calibrations of a capture folder: which file is found, images resized after calibration, and warpfit cameras (show,
convert)."""

import json
import re
import shutil

import numpy as np
import pytest

from warpfit.capture.calibration import (adapt_to_size, export_format, find_calibration, match_names,
                                         read_calibration, write_calibration)
from warpfit.capture.cameras import Camera
from warpfit.capture.calibration import load_cameras
from warpfit.capture.calibration.warpfit_json import save_cameras_json
from warpfit.capture.folder import Capture
from warpfit.errors import CalibrationError, InputError
from calibration_cases import named, qca_text, DEMO, assert_same, make_cameras, needs_demo, one_error_line  # noqa: F401


# --- finding the calibration of a capture ---------------------------------------------------------

def test_search_order_and_ambiguity(tmp_path, rng):
    cams = make_cameras(rng, 2)
    root = tmp_path / "cap"
    (root / "calibration").mkdir(parents=True)
    write_calibration(root / "calibration" / "Calib_scene.toml", cams)
    (root / "calibration" / "Calib.qca.txt").write_text(qca_text(cams, marker_camera=False))
    (root / "Config.toml").write_text("[project]\nx = 1\n")  # Pose2Sim's settings: never a calibration
    with pytest.warns(UserWarning, match=r"Calib.qca.txt used; also found calibration/Calib_scene.toml"):
        assert find_calibration(root).name == "Calib.qca.txt"
    save_cameras_json(root / "cameras.json", cams)
    with pytest.warns(UserWarning, match=r"cameras.json used; also found calibration/Calib.qca.txt"):
        assert find_calibration(root).name == "cameras.json"
    (root / "cameras.json").unlink()
    (root / "calibration" / "Calib.qca.txt").unlink()
    write_calibration(root / "calibration" / "Calib_board.toml", cams)
    with pytest.raises(CalibrationError, match=r"several calibrations of one kind \(calibration/Calib_board.toml, "
                                               r"calibration/Calib_scene.toml\): choose one with --calibration"):
        find_calibration(root)
    shutil.rmtree(root / "calibration")
    with pytest.raises(CalibrationError, match=r"no calibration found: expected one of cameras.json"):
        find_calibration(root)


def test_calibration_option_of_a_capture(tmp_path, rng):
    """--calibration picks the file (as given, or relative to the capture); the cameras take the mask
    folders' names."""
    import cv2

    cams = named(make_cameras(rng, 2, width=40, height=30), ["int_cam01_img", "int_cam02_img"])
    root = tmp_path / "cap"
    (root / "calibration").mkdir(parents=True)
    write_calibration(root / "calibration" / "Calib_scene.toml", cams)
    (root / "calibration" / "Calib.qca.txt").write_text(qca_text(cams, marker_camera=False).replace("int_", "x_"))
    for k, c in enumerate(cams):
        (root / "masks" / f"cam0{k + 1}").mkdir(parents=True)
        cv2.imwrite(str(root / "masks" / f"cam0{k + 1}" / "000000.png"), np.zeros((30, c.width), np.uint8))
    with pytest.warns(UserWarning, match=r"int_cam01_img -> cam01, int_cam02_img -> cam02"):
        cap = Capture.open(root, calibration="calibration/Calib_scene.toml")
    assert [c.name for c in cap.cameras] == ["cam01", "cam02"] and cap.calibration.name == "Calib_scene.toml"
    assert cap.open_options == {"calibration": "calibration/Calib_scene.toml", "units": None, "resized": None,
                                "up": None, "masks": None}
    np.testing.assert_allclose(cap.cameras[0].K, cams[0].K)
    cap2 = Capture.open(root, calibration=root / "calibration" / "Calib.qca.txt")
    assert cap2.calibration.name == "Calib.qca.txt" and [c.name for c in cap2.cameras] == ["cam01", "cam02"]
    with pytest.raises(CalibrationError, match="argument '--calibration': .*nope.toml does not exist"):
        Capture.open(root, calibration="nope.toml")


@pytest.mark.parametrize("calibrated, media, expected", [
    (["cam01", "cam02"], ["cam01", "cam02"], {"cam01": "cam01", "cam02": "cam02"}),
    (["int_cam01_img", "int_cam02_img"], ["cam01", "cam02"], {"int_cam01_img": "cam01", "int_cam02_img": "cam02"}),
    (["cam_01", "Cam-02"], ["cam01", "cam02"], {"cam_01": "cam01", "Cam-02": "cam02"}),
    (["00_00", "00_01", "01_01"], ["hd_00_01"], {"00_01": "hd_00_01"}),
    (["camera_1", "camera_2"], ["cam01", "cam02"], {"camera_1": "cam01", "camera_2": "cam02"}),
    (["cam1", "cam10"], ["cam1", "cam10"], {"cam1": "cam1", "cam10": "cam10"}),
    (["cam00", "cam01", "cam02"], ["cam00", "cam01", "cam9"], {"cam00": "cam00", "cam01": "cam01"}),  # cam9 is not cam02
    (["left", "right"], ["a", "b"], {}),
])
def test_match_names(calibrated, media, expected):
    assert match_names(calibrated, media) == expected


# --- images resized after calibration -------------------------------------------------------------

def test_adapt_to_size_moves_pixels_as_the_resize_does(rng):
    """A calibrated pixel u lands at s (u + 1/2) - 1/2 + offset: checked on the projection of random points
    and on an image resized with OpenCV (cv2.resize + even padding), the centroid of a small blob."""
    import cv2

    cam = Camera("c", 1088, 1920, [[1680.0, 0.5, 540.0], [0, 1681.0, 950.0], [0, 0, 1]], np.eye(3), [0, 0, 3.0],
                 [-0.05, 0.1, 0.001, -0.001, 0.0])
    pts = rng.uniform([-0.8, -1.4, -0.5], [0.8, 1.4, 0.5], (200, 3))
    uv, _ = cam.project(pts)
    for mode, (w, h) in (("letterbox", (1080, 1920)), ("scale", (544, 1000)), ("letterbox", (1088, 2000))):
        new = adapt_to_size(cam, w, h, mode)
        assert (new.width, new.height) == (w, h)
        if mode == "scale":
            sx, sy, ox, oy = w / 1088, h / 1920, 0.0, 0.0
        else:
            sx = sy = min(w / 1088, h / 1920)
            ox, oy = (w - sx * 1088) / 2, (h - sy * 1920) / 2
        want = np.stack([sx * (uv[:, 0] + 0.5) - 0.5 + ox, sy * (uv[:, 1] + 0.5) - 0.5 + oy], 1)
        np.testing.assert_allclose(new.project(pts)[0], want, atol=1e-9)
        np.testing.assert_allclose(new.dist, cam.dist)
    assert adapt_to_size(cam, 1088, 1920, "scale") is cam
    with pytest.raises(InputError, match="letterbox or scale"):
        adapt_to_size(cam, 10, 10, "stretch")
    # against OpenCV's resizer: a 9x9 blob at a calibrated pixel, scaled by 1/2 then padded by 12 rows top and bottom
    img = np.zeros((200, 100), np.float32)
    img[101:110, 31:40] = 1.0  # centre (35, 105)
    small = cv2.resize(img, (50, 100), interpolation=cv2.INTER_AREA)
    boxed = np.pad(small, ((12, 12), (0, 0)))
    ys, xs = np.mgrid[: boxed.shape[0], : boxed.shape[1]]
    got = np.array([(xs * boxed).sum(), (ys * boxed).sum()]) / boxed.sum()
    c100 = Camera("c", 100, 200, [[100.0, 0, 35.0], [0, 100.0, 105.0], [0, 0, 1]], np.eye(3), [0, 0, 1.0])
    new = adapt_to_size(c100, 50, 124, "letterbox")
    np.testing.assert_allclose(new.K[:2, 2], got, atol=0.05)


def sized_capture(root, cams, sizes):
    import cv2

    save_cameras_json(root / "cameras.json", cams)
    for c, (w, h) in zip(cams, sizes):
        (root / "masks" / c.name).mkdir(parents=True)
        for fr in (0, 1):
            cv2.imwrite(str(root / "masks" / c.name / f"{fr:06d}.png"), np.zeros((h, w), np.uint8))


def test_mis_sized_images_need_resized(tmp_path, rng):
    cams = make_cameras(rng, 2, width=40, height=30)
    sized_capture(tmp_path, cams, [(40, 30), (21, 15)])
    with pytest.raises(CalibrationError, match=r"cam01/000000.png: camera 'cam01' expects 42x30 \(calibration "
                                               r"cameras.json\) but the mask is 21x15: .*--resized letterbox") as info:
        Capture.open(tmp_path)
    assert "\n" not in str(info.value)
    with pytest.warns(UserWarning, match=r"camera 'cam01': calibrated at 42x30, images 21x15: K adapted \(scale"):
        cap = Capture.open(tmp_path, resized="scale")
    assert cap.sizes == [(40, 30), (21, 15)] and cap.masks(1).shape == (2, 30, 40)
    np.testing.assert_allclose(cap.cameras[1].K, adapt_to_size(cams[1], 21, 15, "scale").K)
    np.testing.assert_allclose(cap.cameras[0].K, cams[0].K)
    with pytest.raises(InputError, match="letterbox or scale"):
        Capture.open(tmp_path, resized="crop")


@needs_demo
def test_demo_size_mismatch_is_one_line_through_the_cli(tmp_path, capsys):
    from warpfit.cli import main

    line = one_error_line(main, ["check", str(DEMO)], capsys)
    assert re.search(r"videos/cam01.mp4: camera 'cam01' expects 1088x1920 .* the video is 1080x1920: .*--resized", line)
    line = one_error_line(main, ["fit", str(DEMO), "--out", str(tmp_path / "o"), "--calibration",
                                 "calibration/Calib_scene.toml", "--no-progress"], capsys)
    assert re.search(r"camera 'cam01' expects 1088x1920 \(calibration Calib_scene.toml\) but the video is 1080x1920", line)
    # told how the videos were resized, the next missing piece is a plate for --masks plate
    line = one_error_line(main, ["check", str(DEMO), "--resized", "letterbox", "--masks", "plate"], capsys)
    assert "'--masks plate' needs an empty-scene plate" in line
    assert not (tmp_path / "o").exists()


# --- warpfit cameras: show and convert -----------------------------------------------------------------

def test_cameras_command_converts(tmp_path, rng, capsys):
    from warpfit.cli import main

    cams = make_cameras(rng, 3)
    save_cameras_json(tmp_path / "a" / "cameras.json", cams, up=[0, 0, 1])
    chain = [tmp_path / "b" / "calib.toml", tmp_path / "c" / "intri.yml", tmp_path / "d" / "calibration_x.json",
             tmp_path / "e" / "setting1.json", tmp_path / "f" / "cameras.json"]
    src = tmp_path / "a" / "cameras.json"
    for dst in chain:
        assert main(["cameras", str(src), "--export", str(dst)]) == 0
        src = dst
    out = capsys.readouterr().out
    assert "3 camera(s)" in out and "cam02" in out
    got, meta = load_cameras(tmp_path / "f")
    assert_same(cams, got, atol=1e-9)
    assert (tmp_path / "c" / "extri.yml").is_file()
    assert export_format("x/calibration_seq.json") == "panoptic" and export_format("x/setting3.json") == "aist"
    # --format overrides the name: an AIST++ list under a plain .json name is read back by its content
    assert main(["cameras", str(tmp_path / "a"), "--export", str(tmp_path / "g" / "cams.json"), "--format", "aist"]) == 0
    assert isinstance(json.loads((tmp_path / "g" / "cams.json").read_text()), list)
    got, meta = read_calibration(tmp_path / "g" / "cams.json")
    assert meta["format"] == "aist"
    assert_same(cams, got, atol=1e-9)
    line = one_error_line(main, ["cameras", str(tmp_path / "a"), "--export", str(tmp_path / "x.qca.txt")], capsys)
    assert "does not write Qualisys" in line
    line = one_error_line(main, ["cameras", str(tmp_path / "nope")], capsys)
    assert "does not exist" in line


@needs_demo
def test_cameras_command_on_the_demo(tmp_path, capsys):
    from warpfit.cli import main

    assert main(["cameras", str(DEMO), "--resized", "letterbox", "--export", str(tmp_path / "cameras.json")]) == 0
    err = capsys.readouterr().err
    assert "also found calibration/Calib_scene.toml" in err and "camera 'cam01': calibrated at 1088x1920" in err
    got, _ = load_cameras(tmp_path / "cameras.json")
    assert [(c.name, c.width, c.height) for c in got] == [("cam01", 1080, 1920), ("cam02", 1080, 1920),
                                                           ("cam03", 1088, 1920), ("cam04", 1088, 1920)]
    assert main(["cameras", str(DEMO), "--calibration", "calibration/Calib_scene.toml", "--resized", "scale",
                 "--export", str(tmp_path / "calib.toml")]) == 0
    got, _ = read_calibration(tmp_path / "calib.toml")
    assert [c.name for c in got] == ["cam01", "cam02", "cam03", "cam04"]
