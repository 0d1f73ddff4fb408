"""Property tests: whatever bytes or JSON a user hands the calibration and mask loaders, they either load or raise
a WarpfitError (one line), never another exception."""

import json

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from warpfit.capture.calibration import load_cameras
from warpfit.capture.folder import Capture, mask_to_binary, read_image_file
from warpfit.errors import WarpfitError

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6))
leaves = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=8))
json_values = st.recursive(leaves, lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c, max_size=4)),
                           max_leaves=20)


def _matrix(rows, cols):
    return st.lists(st.lists(numbers, min_size=cols, max_size=cols), min_size=rows, max_size=rows)


camera = st.fixed_dictionaries(
    {"width": st.one_of(st.integers(-5, 5000), numbers), "height": st.one_of(st.integers(-5, 5000), numbers),
     "K": st.one_of(_matrix(3, 3), json_values), "R": st.one_of(_matrix(3, 3), json_values),
     "t": st.one_of(st.lists(numbers, min_size=3, max_size=3), json_values)},
    optional={"dist": st.one_of(st.lists(numbers, max_size=6), json_values)},
)
calibration = st.fixed_dictionaries(
    {"cameras": st.one_of(st.dictionaries(st.text(min_size=0, max_size=10), camera, max_size=3), json_values)},
    optional={"units": st.one_of(st.sampled_from(["m", "mm", "cm", ""]), json_values), "up": json_values},
)


def _valid_camera(rng):
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    return {"width": 64, "height": 48, "K": [[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]], "R": R.tolist(),
            "t": [0.0, 0.0, 3.0]}


@SETTINGS
@given(doc=calibration)
def test_any_cameras_json_loads_or_raises_warpfit_error(tmp_path, doc):
    p = tmp_path / "cameras.json"
    p.write_text(json.dumps(doc, allow_nan=True))
    try:
        cams, _ = load_cameras(p)
    except WarpfitError as exc:
        assert "\n" not in str(exc).strip()
    else:  # whatever loaded is usable
        for c in cams:
            assert np.all(np.isfinite(c.K)) and abs(np.linalg.det(c.R) - 1) < 1e-3


@SETTINGS
@given(data=st.binary(max_size=400))
def test_any_bytes_as_cameras_json_loads_or_raises(tmp_path, data):
    p = tmp_path / "cameras.json"
    p.write_bytes(data)
    with pytest.raises(WarpfitError):
        load_cameras(p)


@SETTINGS
@given(seed=st.integers(0, 10**6), cut=st.integers(0, 2000), flip=st.integers(0, 2000))
def test_valid_json_with_random_damage(tmp_path, seed, cut, flip):
    rng = np.random.default_rng(seed)
    text = json.dumps({"units": "m", "cameras": {"cam00": _valid_camera(rng), "cam01": _valid_camera(rng)}})
    b = bytearray(text.encode())
    if flip < len(b):
        b[flip] = int(rng.integers(32, 127))
    p = tmp_path / "cameras.json"
    p.write_bytes(bytes(b[: max(1, len(b) - cut)] if cut % 3 == 0 else b))
    try:
        load_cameras(p)
    except WarpfitError:
        pass


@SETTINGS
@given(data=st.binary(max_size=300), png_header=st.booleans())
def test_any_bytes_as_mask_png_read_or_raise(tmp_path, data, png_header):
    p = tmp_path / "000000.png"
    p.write_bytes((b"\x89PNG\r\n\x1a\n" if png_header else b"") + data)
    try:
        img = read_image_file(p, png_only=True)
        mask_to_binary(img)
    except WarpfitError:
        pass


@SETTINGS
@given(h=st.integers(1, 12), w=st.integers(1, 12), channels=st.sampled_from([0, 1, 3, 4]),
       dtype=st.sampled_from([np.uint8, np.uint16]), seed=st.integers(0, 2**31))
def test_any_real_png_becomes_a_binary_mask(tmp_path, h, w, channels, dtype, seed):
    rng = np.random.default_rng(seed)
    shape = (h, w) if channels in (0, 1) else (h, w, channels)
    img = rng.integers(0, np.iinfo(dtype).max + 1, size=shape, dtype=dtype)
    p = tmp_path / "000000.png"
    cv2.imwrite(str(p), img)
    m = mask_to_binary(read_image_file(p, png_only=True))
    assert m.shape == (h, w) and m.dtype == np.uint8 and set(np.unique(m)) <= {0, 1}


@SETTINGS
@given(names=st.lists(st.text(min_size=0, max_size=12), min_size=1, max_size=3, unique=True), seed=st.integers(0, 99))
def test_any_camera_names_open_or_raise(tmp_path_factory, names, seed):
    """Names become folder names: hostile ones are refused before anything touches the file system."""
    root = tmp_path_factory.mktemp("cap")
    rng = np.random.default_rng(seed)
    (root / "cameras.json").write_text(json.dumps({"cameras": {n: _valid_camera(rng) for n in names}}))
    for n in names:
        try:
            d = root / "masks" / n
            d.mkdir(parents=True)
            cv2.imwrite(str(d / "000000.png"), np.zeros((48, 64), np.uint8))
        except (OSError, ValueError):
            pass  # a name the file system refuses: the loader must still answer with a WarpfitError
    try:
        cap = Capture.open(root)
        cap.masks(cap.frames[0])
    except WarpfitError:
        pass
