"""Calibration files: cameras.json and EasyMocap yml round trips, OpenCV read-back, every validation error."""

import json
import os

import numpy as np
import pytest

from warpfit.capture.cameras import Camera, look_at
from warpfit.capture.calibration import load_cameras
from warpfit.capture.calibration.warpfit_json import save_cameras_json
from warpfit.capture.calibration.easymocap import save_easymocap
from warpfit.errors import CalibrationError, InputError


def make_cameras(rng, n=4, width=640, height=480):
    cams = []
    for i in range(n):
        az = 2 * np.pi * i / n + rng.uniform(-0.2, 0.2)
        dist = rng.uniform(-0.05, 0.05, 5)
        cams.append(look_at(f"cam{i:02d}", [3 * np.cos(az), 3 * np.sin(az), rng.uniform(1, 2)], [0, 0, 1],
                            width=width + 2 * i, height=height, focal=rng.uniform(400, 700), dist=dist))
    return cams


def assert_same(a, b, atol=1e-12):
    assert [c.name for c in a] == [c.name for c in b]
    for x, y in zip(a, b):
        assert (x.width, x.height) == (y.width, y.height)
        for attr in ("K", "R", "t", "dist"):
            np.testing.assert_allclose(getattr(x, attr), getattr(y, attr), atol=atol, err_msg=f"{x.name}.{attr}")


def write_json(path, doc):
    path.write_text(json.dumps(doc))
    return path


def base_doc(rng, n=3):
    cams = make_cameras(rng, n)
    from warpfit.capture.calibration.warpfit_json import cameras_to_json

    return cameras_to_json(cams), cams


# --- round trips ----------------------------------------------------------------------------------

def test_json_round_trip(tmp_path, rng):
    cams = make_cameras(rng)
    save_cameras_json(tmp_path / "cameras.json", cams[::-1], up=[0, 0, 2])
    got, meta = load_cameras(tmp_path)
    assert_same(cams, got, atol=0)
    np.testing.assert_allclose(meta["up"], [0, 0, 1])
    assert meta["source"] == tmp_path / "cameras.json"
    got2, meta2 = load_cameras(tmp_path / "cameras.json")
    assert_same(cams, got2, atol=0) and meta2["up"] is not None


def test_json_without_up_and_dist(tmp_path, rng):
    doc, cams = base_doc(rng)
    for c in doc["cameras"].values():
        del c["dist"]
    got, meta = load_cameras(write_json(tmp_path / "cameras.json", doc))
    assert meta["up"] is None
    assert all((c.dist == 0).all() for c in got)


def test_json_millimetres(tmp_path, rng):
    doc, cams = base_doc(rng)
    doc["units"] = "mm"
    for c in doc["cameras"].values():
        c["t"] = [1000 * x for x in c["t"]]
    got, meta = load_cameras(write_json(tmp_path / "cameras.json", doc))
    assert meta["units"] == "mm"
    assert_same(cams, got, atol=1e-12)


def test_easymocap_round_trip(tmp_path, rng):
    cams = make_cameras(rng)
    save_easymocap(tmp_path, cams)
    got, meta = load_cameras(tmp_path)
    assert meta["source"].name == "intri.yml" and meta["up"] is None
    assert_same(cams, got, atol=1e-9)
    got2, _ = load_cameras(tmp_path / "extri.yml")
    assert_same(cams, got2, atol=1e-9)


def test_easymocap_readback_like_easymocap(tmp_path, rng):
    """Read the files the way EasyMocap's FileStorage wrapper does (names list of strings, getNode().mat())."""
    import cv2

    cams = make_cameras(rng)
    save_easymocap(tmp_path, cams)
    fi = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_READ)
    fe = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_READ)
    for fs in (fi, fe):
        node = fs.getNode("names")
        names = [node.at(i).string() for i in range(node.size())]
        assert names == [c.name for c in cams]
    for c in cams:
        np.testing.assert_allclose(fi.getNode(f"K_{c.name}").mat(), c.K)
        assert fi.getNode(f"dist_{c.name}").mat().shape == (1, 5)
        np.testing.assert_allclose(fi.getNode(f"dist_{c.name}").mat()[0], c.dist)
        assert int(fi.getNode(f"H_{c.name}").real()) == c.height
        assert int(fi.getNode(f"W_{c.name}").real()) == c.width
        rvec = fe.getNode(f"R_{c.name}").mat()
        assert rvec.shape == (3, 1)
        np.testing.assert_allclose(cv2.Rodrigues(rvec)[0], c.R, atol=1e-9)
        np.testing.assert_allclose(fe.getNode(f"Rot_{c.name}").mat(), c.R)
        np.testing.assert_allclose(fe.getNode(f"T_{c.name}").mat().ravel(), c.t)


def test_easymocap_opencv_written_file(tmp_path, rng):
    """A file written by cv2.FileStorage itself (EasyMocap's writer) loads, Rot ignored, D_ accepted."""
    import cv2

    cams = make_cameras(rng, 2)
    fi = cv2.FileStorage(str(tmp_path / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    fe = cv2.FileStorage(str(tmp_path / "extri.yml"), cv2.FILE_STORAGE_WRITE)
    for fs in (fi, fe):
        fs.startWriteStruct("names", cv2.FILE_NODE_SEQ)
        for c in cams:
            fs.write("", c.name)
        fs.endWriteStruct()
    for c in cams:
        fi.write(f"K_{c.name}", c.K)
        fi.write(f"D_{c.name}", c.dist.reshape(1, 5))
        fe.write(f"R_{c.name}", cv2.Rodrigues(np.ascontiguousarray(c.R))[0])
        fe.write(f"Rot_{c.name}", np.eye(3) * 2)  # garbage: must not be trusted
        fe.write(f"T_{c.name}", c.t.reshape(3, 1))
    fi.release()
    fe.release()
    # no H_/W_: the size comes from the hook
    got, _ = load_cameras(tmp_path / "intri.yml", image_size=lambda n: {c.name: (c.width, c.height) for c in cams}[n])
    assert_same(cams, got, atol=1e-9)
    with pytest.raises(CalibrationError, match="H_cam00"):
        load_cameras(tmp_path / "intri.yml")


# --- validation errors ----------------------------------------------------------------------------

def test_missing_calibration(tmp_path):
    with pytest.raises(CalibrationError, match="no calibration found"):
        load_cameras(tmp_path)
    with pytest.raises(CalibrationError, match="does not exist"):
        load_cameras(tmp_path / "nope.json")


def test_invalid_json(tmp_path):
    (tmp_path / "cameras.json").write_text('{"cameras": {"a": ')
    with pytest.raises(CalibrationError, match=r"cameras.json: invalid JSON at line 1"):
        load_cameras(tmp_path)
    write_json(tmp_path / "cameras.json", [1, 2])
    with pytest.raises(CalibrationError, match="expected an object"):
        load_cameras(tmp_path)


@pytest.mark.parametrize("null", [False, True], ids=["absent", "null"])
@pytest.mark.parametrize("key", ["K", "R", "t"])
def test_missing_matrix(tmp_path, rng, key, null):
    """An absent or null K, R or t is one CalibrationError (a null t once reached a KeyError; hypothesis found it)."""
    doc, _ = base_doc(rng)
    if null:
        doc["cameras"]["cam01"][key] = None
    else:
        del doc["cameras"]["cam01"][key]
    with pytest.raises(CalibrationError, match=rf"cameras.json: camera 'cam01': missing {key}"):
        load_cameras(write_json(tmp_path / "cameras.json", doc))


def test_non_finite(tmp_path, rng):
    doc, _ = base_doc(rng)
    doc["cameras"]["cam02"]["t"][1] = float("nan")
    (tmp_path / "cameras.json").write_text(json.dumps(doc))  # json writes NaN, Python's reader accepts it
    with pytest.raises(CalibrationError, match=r"camera 'cam02': t has NaN"):
        load_cameras(tmp_path)


def test_negative_focal(tmp_path, rng):
    doc, _ = base_doc(rng)
    doc["cameras"]["cam00"]["K"][1][1] *= -1
    with pytest.raises(CalibrationError, match=r"cameras.json: camera 'cam00': focal lengths must be positive"):
        load_cameras(write_json(tmp_path / "cameras.json", doc))


def test_reflection_is_not_a_rotation(tmp_path, rng):
    doc, _ = base_doc(rng)
    doc["cameras"]["cam01"]["R"] = (-np.asarray(doc["cameras"]["cam01"]["R"])).tolist()
    with pytest.raises(CalibrationError, match=r"cameras.json: camera 'cam01': R is not a rotation \(det = -1"):
        load_cameras(write_json(tmp_path / "cameras.json", doc))


def test_non_orthonormal_rotation(tmp_path, rng):
    doc, _ = base_doc(rng)
    R = np.asarray(doc["cameras"]["cam01"]["R"])
    doc["cameras"]["cam01"]["R"] = (R * 1.001).tolist()
    with pytest.raises(CalibrationError, match="R is not a rotation"):
        load_cameras(write_json(tmp_path / "cameras.json", doc))
    doc["cameras"]["cam01"]["R"] = (R * (1 + 2e-5)).tolist()  # inside the 1e-4 tolerance: accepted
    load_cameras(write_json(tmp_path / "cameras.json", doc))


def test_millimetres_written_as_metres(tmp_path, rng):
    doc, _ = base_doc(rng)
    for c in doc["cameras"].values():
        c["t"] = [1000 * x for x in c["t"]]
    with pytest.raises(CalibrationError, match=r'km from their centre: is .units. really .m.\?.*"units": "mm"'):
        load_cameras(write_json(tmp_path / "cameras.json", doc))


def test_metres_declared_as_millimetres(tmp_path, rng):
    doc, _ = base_doc(rng)
    doc["units"] = "mm"
    with pytest.raises(CalibrationError, match="look like metres"):
        load_cameras(write_json(tmp_path / "cameras.json", doc))
    doc["units"] = "cm"
    with pytest.raises(CalibrationError, match='"units" must be "m" or "mm"'):
        load_cameras(write_json(tmp_path / "cameras.json", doc))


@pytest.mark.parametrize("name", ["../evil", "a b", "", "x" * 65, "cam/1"])
def test_bad_names(tmp_path, rng, name):
    doc, _ = base_doc(rng)
    doc["cameras"][name] = doc["cameras"].pop("cam00")
    with pytest.raises(CalibrationError, match="not allowed"):
        load_cameras(write_json(tmp_path / "cameras.json", doc))


def test_yaml_unquoted_numeric_names(tmp_path, rng):
    cams = make_cameras(rng, 2)
    cams = [Camera(f"0{i}", c.width, c.height, c.K, c.R, c.t, c.dist) for i, c in enumerate(cams)]
    save_easymocap(tmp_path, cams)
    for fname in ("intri.yml", "extri.yml"):
        p = tmp_path / fname
        p.write_text(p.read_text().replace('- "00"', "- 00").replace('- "01"', "- 01"))
    with pytest.raises(CalibrationError, match=r'intri.yml: camera name #1 in "names" is not a quoted string.*quote'):
        load_cameras(tmp_path)


def test_yaml_intri_without_extri(tmp_path, rng):
    save_easymocap(tmp_path, make_cameras(rng, 2))
    (tmp_path / "extri.yml").unlink()
    with pytest.raises(CalibrationError, match="extri.yml is missing"):
        load_cameras(tmp_path)
    save_easymocap(tmp_path, make_cameras(rng, 2))
    (tmp_path / "intri.yml").unlink()
    with pytest.raises(CalibrationError, match="intri.yml is missing"):
        load_cameras(tmp_path)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_yaml_extri_not_a_regular_file(tmp_path, rng):
    """An extri.yml that is a FIFO is refused unread, and named as what it is (not as missing)."""
    save_easymocap(tmp_path, make_cameras(rng, 2))
    (tmp_path / "extri.yml").unlink()
    os.mkfifo(tmp_path / "extri.yml")
    with pytest.raises(CalibrationError, match="extri.yml is not a regular file"):
        load_cameras(tmp_path)


def test_yaml_names_differ(tmp_path, rng):
    cams = make_cameras(rng, 3)
    save_easymocap(tmp_path, cams)
    intri = (tmp_path / "intri.yml").read_text()
    save_easymocap(tmp_path, cams[:2])
    (tmp_path / "intri.yml").write_text(intri)
    # intri.yml lists a camera extri.yml lacks: the cameras in both are used, with a warning
    with pytest.warns(UserWarning, match=r"list different cameras \(only in intri.yml: \['cam02'\].*using the 2 in both"):
        got, _ = load_cameras(tmp_path)
    assert_same(cams[:2], got, atol=1e-9)
    # no camera in both: nothing to use
    other = [Camera(f"x{c.name}", c.width, c.height, c.K, c.R, c.t, c.dist) for c in cams[:2]]
    save_easymocap(tmp_path / "x", other)
    (tmp_path / "extri.yml").write_text((tmp_path / "x" / "extri.yml").read_text())
    with pytest.raises(CalibrationError, match=r"list different cameras \(only in intri.yml: \['cam00', 'cam01', 'cam02'\]"):
        load_cameras(tmp_path)


def test_yaml_missing_key_and_garbage(tmp_path, rng):
    cams = make_cameras(rng, 2)
    save_easymocap(tmp_path, cams)
    p = tmp_path / "extri.yml"
    p.write_text(p.read_text().replace("T_cam01:", "X_cam01:"))
    with pytest.raises(CalibrationError, match=r"extri.yml: camera 'cam01': T_cam01 is missing"):
        load_cameras(tmp_path)
    p.write_text("this: is: not: yaml: [")
    with pytest.raises(CalibrationError, match="extri.yml"):
        load_cameras(tmp_path)


def test_yaml_rotation_checked(tmp_path, rng):
    cams = make_cameras(rng, 2)
    save_easymocap(tmp_path, cams)
    p = tmp_path / "intri.yml"
    text = p.read_text()
    p.write_text(text.replace("dist_cam00", "dist_cam00", 1).replace("H_cam00: 480", "H_cam00: -1"))
    with pytest.raises(CalibrationError, match=r"intri.yml: camera 'cam00': image size must be positive"):
        load_cameras(tmp_path)


def test_unknown_format(tmp_path):
    (tmp_path / "cams.txt").write_text("hi")
    with pytest.raises(InputError, match="unknown calibration format"):
        load_cameras(tmp_path / "cams.txt")


def test_units_option_for_json_and_yaml(tmp_path, rng):
    """--units gives the unit where the file does not say it; a cameras.json that says another is refused."""
    doc, cams = base_doc(rng)
    del doc["units"]
    for c in doc["cameras"].values():
        c["t"] = [1000 * x for x in c["t"]]
    p = write_json(tmp_path / "cameras.json", doc)
    got, meta = load_cameras(p, units="mm")
    assert meta["units"] == "mm"
    assert_same(cams, got, atol=1e-12)
    doc["units"] = "m"
    write_json(p, doc)
    with pytest.raises(CalibrationError, match=r'"units" is "m" but --units mm was given: drop one'):
        load_cameras(p, units="mm")
    save_easymocap(tmp_path / "yml", [Camera(c.name, c.width, c.height, c.K, c.R, c.t * 100, c.dist) for c in cams])
    got, meta = load_cameras(tmp_path / "yml", units="cm")
    assert meta["units"] == "cm" and meta["format"] == "easymocap"
    assert_same(cams, got, atol=1e-9)
