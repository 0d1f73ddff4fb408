"""Calibration formats beyond cameras.json / EasyMocap: anipose TOML, Qualisys .qca.txt, CMU Panoptic, AIST++;
the search of a capture folder, units, name pairing, images resized after calibration, ``warpfit cameras``.

The real files are Pose2Sim's demo (``shared/realdata/pose2sim_demo`` beside the repository); those tests skip
when it is absent."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from warpfit.capture.calibration import (
    load_cameras,
    read_calibration,
    write_calibration,
)
from warpfit.capture.folder import Capture
from warpfit.errors import CalibrationError, InputError

from calibration_cases import (  # noqa: F401
    DEMO,
    assert_same,
    make_cameras,
    named,
    needs_demo,
    one_error_line,
    qca_text,
)

# --- anipose TOML ---------------------------------------------------------------------------------

@pytest.mark.parametrize("k3", [True, False])
def test_toml_round_trip(tmp_path, rng, k3):
    cams = make_cameras(rng, k3=k3)
    write_calibration(tmp_path / "calibration.toml", cams)
    text = (tmp_path / "calibration.toml").read_text()
    assert "[metadata]" in text and "fisheye = false" in text
    first = text.split("distortions = [")[1].split("]")[0]
    assert text.count("distortions = [") == 4 and first.count(",") == (4 if k3 else 3)  # k1 k2 p1 p2 (k3)
    got, meta = read_calibration(tmp_path / "calibration.toml")
    assert meta["format"] == "toml" and meta["units"] == "m" and meta["up"] is None
    assert_same(cams, got)
    got2, _ = load_cameras(tmp_path)  # found in the folder by name
    assert_same(cams, got2)


def test_toml_millimetres_detected_or_given(tmp_path, rng):
    cams = make_cameras(rng)
    p = tmp_path / "calibration.toml"
    write_calibration(p, cams)
    doc = p.read_text()
    # rewrite the translations in millimetres, as Anipose / FreeMoCap write them

    def mm(m):
        return "translation = [ " + ", ".join(repr(1000 * float(v)) for v in m.group(1).split(",")) + "]"

    p.write_text(re.sub(r"translation = \[ ([^\]]*)\]", mm, doc))
    got, meta = read_calibration(p)
    assert meta["units"] == "mm"
    assert_same(cams, got, atol=1e-9)
    got, meta = read_calibration(p, units="mm")
    assert meta["units"] == "mm"
    with pytest.raises(CalibrationError, match=r"km from their centre: is 'units' really 'm'.*--units mm"):
        read_calibration(p, units="m")
    with pytest.raises(CalibrationError, match="must be m, cm or mm"):
        read_calibration(p, units="inch")
    # a metre file declared millimetres: the ring is 3 mm
    write_calibration(p, cams)
    with pytest.raises(CalibrationError, match=r"look like metres already \(pass --units m\)"):
        read_calibration(p, units="mm")


def test_toml_skips_other_tables_and_reads_the_name(tmp_path, rng):
    cams = make_cameras(rng, 2)
    write_calibration(tmp_path / "Calib_board.toml", cams)
    text = (tmp_path / "Calib_board.toml").read_text()
    text = text.replace("[cam00]", "[cam_0]").replace("[cam01]", "[cam_1]")  # Anipose keys, names inside
    text = "[charuco]\nsquare_length = 25\n\n[settings]\nverbose = true\n\n" + text + "\n[capture_volume]\nx = 1\n"
    (tmp_path / "Calib_board.toml").write_text(text)
    got, _ = read_calibration(tmp_path / "Calib_board.toml")
    assert_same(cams, got)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("[cam01]", "[cam01"), r"invalid TOML"),
    (lambda t: t.replace("matrix = ", "matrx = ", 1), r"camera 'cam00': missing matrix"),
    (lambda t: t.replace("fisheye = false", "fisheye = true", 1), r"fisheye"),
    (lambda t: t.replace("size = [ 640, 480]", "size = [ 640.5, 480]"), r"size must be whole pixels"),
    (lambda t: t.replace('name = "cam01"', 'name = "cam00"'), r"camera 'cam00' appears twice"),
    (lambda t: re.sub(r"distortions = \[ ([^,]*), ([^,]*), [^\]]*\]", r"distortions = [ \1, \2, 0.0]", t, count=1),
     r"distortions must be \[k1, k2, p1, p2\(, k3\)\] but has 3 values"),
    (lambda t: t.replace('name = "cam00"', 'name = "cam 00"'), r"not allowed"),
    (lambda t: "[metadata]\nerror = 0.0\n", r"no camera tables"),
    (lambda t: re.sub(r"rotation = \[[^\]]*\]", "rotation = [ 0.1, 0.2]", t, count=1), r"rotation must have shape \(3,\)"),
])
def test_toml_errors(tmp_path, rng, edit, message):
    p = tmp_path / "calibration.toml"
    write_calibration(p, make_cameras(rng, 2))
    p.write_text(edit(p.read_text()))
    with pytest.raises(CalibrationError, match=message) as info:
        read_calibration(p)
    assert "\n" not in str(info.value) and "calibration.toml" in str(info.value)


@needs_demo
def test_pose2sim_toml_of_the_demo():
    cams, meta = read_calibration(DEMO / "calibration" / "Calib_scene.toml")
    assert [c.name for c in cams] == ["int_cam01_img", "int_cam02_img", "int_cam03_img", "int_cam04_img"]
    assert meta["units"] == "m" and all((c.width, c.height) == (1088, 1920) for c in cams)
    c = cams[0]
    np.testing.assert_allclose(c.K, [[1671.5012042021037, 0, 564.6403499852015], [0, 1671.3866928599075,
                                      933.0074897877159], [0, 0, 1]], rtol=0, atol=0)
    np.testing.assert_allclose(c.t, [0.2609476905995074, 0.9641586618892432, 2.932963441842366], rtol=0, atol=0)
    np.testing.assert_allclose(c.dist, [-0.05310342256182765, 0.1510044676505964, -0.00011989435671705446,
                                        0.0006503403122568441, 0.0], rtol=0, atol=0)
    import cv2

    np.testing.assert_allclose(c.R, cv2.Rodrigues(np.array([1.678784562972848, 1.031972654261743,
                                                            -0.3910235872501538]))[0], atol=1e-15)
    # written and read again
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        write_calibration(Path(d) / "calib.toml", cams)
        again, _ = read_calibration(Path(d) / "calib.toml")
    assert_same(cams, again, atol=1e-12)


# --- Qualisys --------------------------------------------------------------------------------------

# Pose2Sim's calib_qca_fun on the demo's Calib.qca.txt (its read_qca, world_to_camera_persp and rotate_cam by pi
# about x, run on this file): name, size, fx fy cx cy, k1 k2 p1 p2, Rodrigues rotation, translation (m)
POSE2SIM_QCA = {
    "cam01": ((1088, 1920), (1681.244873046875, 1681.075439453125, 532.97369384375, 948.137390140625),
              (-0.000721609375, 0.002187234375, 9.5e-06, 1.078125e-05),
              (1.6882754799999993, 1.0483220499999997, -0.41955852000000016),
              (0.3211048899999996, 0.9563320600000009, 2.8907130499999996)),
    "cam03": ((1088, 1920), (1681.598388671875, 1681.509887703125, 513.20837403125, 955.005126953125),
              (-0.000729765625, 0.00215034375, -8.46875e-06, -8.078125e-06),
              (0.8109654899999995, -2.1972129299999996, 1.3760277799999996),
              (-0.7934803899999995, 0.32283594000000126, 4.353514870000001)),
}


@needs_demo
def test_qualisys_demo_matches_pose2sim():
    import cv2

    cams, meta = read_calibration(DEMO / "calibration" / "Calib.qca.txt")
    assert meta["format"] == "qualisys" and meta["units"] == "mm"
    assert [c.name for c in cams] == ["cam01", "cam02", "cam03", "cam04"]
    by = {c.name: c for c in cams}
    for name, (size, k, dist, rvec, t) in POSE2SIM_QCA.items():
        c = by[name]
        assert (c.width, c.height) == size
        np.testing.assert_allclose([c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]], k, rtol=0, atol=1e-9)
        np.testing.assert_allclose(c.dist, list(dist) + [0.0], rtol=0, atol=1e-15)
        np.testing.assert_allclose(cv2.Rodrigues(np.ascontiguousarray(c.R))[0].ravel(), rvec, atol=1e-9)
        np.testing.assert_allclose(c.t, t, atol=1e-12)


@needs_demo
def test_demo_qualisys_and_toml_are_one_rig():
    """The two calibrations of the demo describe the same four cameras: centres within 15 cm, viewing
    directions within 3 degrees, focal lengths within 1 % (they are two calibrations, not one converted)."""
    q, _ = read_calibration(DEMO / "calibration" / "Calib.qca.txt")
    t, _ = read_calibration(DEMO / "calibration" / "Calib_scene.toml")
    for a, b in zip(q, t):
        assert np.linalg.norm(a.center - b.center) < 0.15
        assert np.degrees(np.arccos(np.clip(a.forward @ b.forward, -1, 1))) < 3.0
        assert abs(a.K[0, 0] / b.K[0, 0] - 1) < 0.01


def test_qualisys_small_file(tmp_path, rng):
    cams = make_cameras(rng, 3, k3=False)
    p = tmp_path / "Calib.qca.txt"
    p.write_text(qca_text(cams, left=16, top=8))
    got, meta = read_calibration(p)
    assert [c.name for c in got] == ["cam00", "cam01", "cam02"]  # the marker camera is left out
    assert_same(cams, got, atol=1e-9)
    got2, _ = load_cameras(tmp_path)  # found by name
    assert_same(cams, got2, atol=1e-9)
    with pytest.raises(CalibrationError, match="millimetres by definition: drop --units cm"):
        read_calibration(p, units="cm")


@pytest.mark.parametrize("edit, message", [
    (lambda t: t[: len(t) // 2], r"not a readable Qualisys"),
    (lambda t: t.replace('focalLengthU="', 'focalLengthX="', 1), r"camera 'cam00': <intrinsic> has no focalLengthU="),
    (lambda t: t.replace('x="', 'x="abc', 1), r"<transform x='abc"),
    (lambda t: re.sub(r"<fov_video[^>]*/>", "", t, count=1), r"camera 'cam00': no <fov_video> element"),
    (lambda t: t.replace('model="none"', 'model="Miqus M3"'), r"no video camera"),
    (lambda t: "<calibration/>", r"no <cameras><camera> elements"),
    (lambda t: t.replace('r11="', 'r11="2', 1), r"R is not a rotation"),
])
def test_qualisys_errors(tmp_path, rng, edit, message):
    p = tmp_path / "Calib.qca.txt"
    p.write_text(edit(qca_text(make_cameras(rng, 2, k3=False))))
    with pytest.raises(CalibrationError, match=message) as info:
        read_calibration(p)
    assert "\n" not in str(info.value) and "Calib.qca.txt" in str(info.value)


def test_no_qualisys_writer(tmp_path, rng):
    with pytest.raises(InputError, match="does not write Qualisys"):
        write_calibration(tmp_path / "out.qca.txt", make_cameras(rng, 2))


# --- CMU Panoptic and AIST++ (files laid out as their toolboxes document) ----------------------------

def panoptic_doc(cams):
    return {"calibDataSource": "160224_calib5", "cameras": [
        {"name": c.name, "type": "hd" if c.name.startswith("00_") else "vga", "resolution": [c.width, c.height],
         "panel": int(c.name[:2]), "node": int(c.name[3:]), "K": c.K.tolist(), "distCoef": c.dist.tolist(),
         "R": c.R.tolist(), "t": [[100 * x] for x in c.t]} for c in cams]}


def test_panoptic_file(tmp_path, rng):
    cams = named(make_cameras(rng, 3), ["00_00", "00_01", "01_01"])
    p = tmp_path / "calibration_160224_haggling1.json"
    p.write_text(json.dumps(panoptic_doc(cams)))
    got, meta = read_calibration(p)
    assert meta["format"] == "panoptic" and meta["units"] == "cm" and meta["partial"]
    assert_same(cams, got, atol=1e-12)
    write_calibration(tmp_path / "out" / "calibration_x.json", got)  # the writer, read back
    again, _ = read_calibration(tmp_path / "out" / "calibration_x.json")
    assert_same(cams, again, atol=1e-12)
    doc = json.loads((tmp_path / "out" / "calibration_x.json").read_text())
    assert [c["t"] for c in doc["cameras"]][0] == [[100 * x] for x in cams[0].t]
    assert [(c["panel"], c["node"]) for c in doc["cameras"]] == [(0, 0), (0, 1), (1, 1)]


def test_panoptic_capture_uses_the_cameras_it_has(tmp_path, rng):
    """A Panoptic calibration lists the whole dome: the capture takes the cameras with masks, named after
    their folders (hd_00_01 -> 00_01)."""
    import cv2

    cams = named(make_cameras(rng, 3, width=40, height=30), ["00_00", "00_01", "00_02"])
    root = tmp_path / "cap"
    (root).mkdir()
    (root / "calibration_seq.json").write_text(json.dumps(panoptic_doc(cams)))
    for folder, c in (("hd_00_00", cams[0]), ("hd_00_01", cams[1])):
        (root / "masks" / folder).mkdir(parents=True)
        cv2.imwrite(str(root / "masks" / folder / "000000.png"), np.zeros((c.height, c.width), np.uint8))
    with pytest.warns(UserWarning, match="2 of its 3 cameras"):
        cap = Capture.open(root)
    assert [c.name for c in cap.cameras] == ["hd_00_00", "hd_00_01"]
    np.testing.assert_allclose(cap.cameras[1].t, cams[1].t, atol=1e-12)


@pytest.mark.parametrize("edit, message", [
    (lambda d: {"cameras": []}, r"expected \{\"cameras\""),
    (lambda d: d["cameras"][0].pop("K") and d, r"camera '00_00': missing K"),
    (lambda d: d["cameras"][0].update(t=[[1], [2]]) or d, r"camera '00_00': t must have shape \(3,\)"),
    (lambda d: d["cameras"][1].update(resolution=[640]) or d, r"camera '00_01': resolution must be \[width, height\]"),
    (lambda d: d["cameras"][1].update(distCoef=[0.1, 0.2, 0.0]) or d, r"distCoef must be"),
])
def test_panoptic_errors(tmp_path, rng, edit, message):
    p = tmp_path / "calibration_seq.json"
    p.write_text(json.dumps(edit(panoptic_doc(named(make_cameras(rng, 2), ["00_00", "00_01"])))))
    with pytest.raises(CalibrationError, match=message):
        read_calibration(p)


def aist_doc(cams):
    import cv2

    return [{"name": c.name, "size": [c.width, c.height], "matrix": c.K.tolist(), "distortions": c.dist.tolist(),
             "rotation": cv2.Rodrigues(np.ascontiguousarray(c.R))[0].ravel().tolist(),
             "translation": (100 * c.t).tolist()} for c in cams]


def test_aist_file(tmp_path, rng):
    cams = named(make_cameras(rng, 3), ["c01", "c02", "c03"])
    (tmp_path / "setting1.json").write_text(json.dumps(aist_doc(cams)))
    got, meta = load_cameras(tmp_path)
    assert meta["format"] == "aist" and meta["units"] == "cm" and meta["source"].name == "setting1.json"
    assert_same(cams, got, atol=1e-9)
    write_calibration(tmp_path / "o" / "setting2.json", got)
    again, _ = read_calibration(tmp_path / "o" / "setting2.json")
    assert_same(cams, again, atol=1e-9)
    got_m, meta = read_calibration(tmp_path / "setting1.json", units="mm")  # --units overrides the cm default
    np.testing.assert_allclose(got_m[0].t, cams[0].t / 10, atol=1e-12)


def test_aist_errors(tmp_path, rng):
    p = tmp_path / "setting1.json"
    doc = aist_doc(named(make_cameras(rng, 2), ["c01", "c02"]))
    del doc[1]["rotation"]
    p.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match=r"setting1.json: camera 'c02': missing rotation"):
        read_calibration(p)
    p.write_text(json.dumps([1, 2]))
    with pytest.raises(CalibrationError, match=r"camera #1 must be an object"):
        read_calibration(p)
    p.write_text(json.dumps({"x": 1}))
    with pytest.raises(CalibrationError, match="not a known calibration JSON"):
        read_calibration(p)
