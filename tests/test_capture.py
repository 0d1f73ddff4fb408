"""Capture folders: frames, mask reading rules, every error case, background subtraction with a shadow."""

import numpy as np
import pytest

from warpfit.capture.cameras import look_at
from warpfit.capture.calibration.warpfit_json import save_cameras_json
from warpfit.capture.calibration.easymocap import save_easymocap
from warpfit.capture.folder import Capture, background_subtract, mask_to_binary
from warpfit.errors import CalibrationError, InputError

W, H = 40, 30


def cameras(n=3, sizes=None):
    out = []
    for i in range(n):
        w, h = sizes[i] if sizes else (W, H)
        az = 2 * np.pi * i / n
        out.append(look_at(f"cam{i}", [3 * np.cos(az), 3 * np.sin(az), 1.5], [0, 0, 1], width=w, height=h,
                           focal=40.0))
    return out


def disc(w, h, cx, cy, r):
    ys, xs = np.mgrid[0:h, 0:w]
    return ((xs - cx) ** 2 + (ys - cy) ** 2 <= r * r).astype(np.uint8)


def write_png(path, img):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def make_capture(root, cams=None, frames=(0, 1), yml=False):
    cams = cams or cameras()
    root.mkdir(parents=True, exist_ok=True)
    if yml:
        save_easymocap(root, cams)
    else:
        save_cameras_json(root / "cameras.json", cams, up=[0, 0, 1])
    truth = {}
    for k, c in enumerate(cams):
        for fr in frames:
            m = disc(c.width, c.height, 10 + 3 * k + fr, 12 + k, 6)
            truth[(c.name, fr)] = m
            write_png(root / "masks" / c.name / f"{fr:06d}.png", m * 255)
    return cams, truth


def test_open_and_read(tmp_path):
    cams, truth = make_capture(tmp_path / "cap", frames=(0, 1, 7))
    (tmp_path / "cap/masks/cam0/notes.txt").write_text("ignored")
    cap = Capture.open(tmp_path / "cap")
    assert cap.root == tmp_path / "cap"
    assert [c.name for c in cap.cameras] == ["cam0", "cam1", "cam2"]
    assert cap.frames == [0, 1, 7]
    np.testing.assert_allclose(cap.up, [0, 0, 1])
    m = cap.masks(7)
    assert m.shape == (3, H, W) and m.dtype == np.uint8 and set(np.unique(m)) <= {0, 1}
    for k, c in enumerate(cap.cameras):
        np.testing.assert_array_equal(m[k], truth[(c.name, 7)])
    assert [p.name for p in cap.mask_paths(1)] == ["000001.png"] * 3
    assert not cap.has_images and cap.image(0, "cam0") is None
    with pytest.raises(InputError, match="frame 000003 is not in this capture"):
        cap.masks(3)


def test_subsets(tmp_path):
    make_capture(tmp_path / "cap", frames=(0, 1, 2))
    cap = Capture.open(tmp_path / "cap", cameras=["cam2", "cam0"], frames=[2, 0])
    assert [c.name for c in cap.cameras] == ["cam0", "cam2"] and cap.frames == [0, 2]
    assert cap.masks(2).shape == (2, H, W)
    with pytest.raises(InputError, match="no camera named 'cam9'"):
        Capture.open(tmp_path / "cap", cameras=["cam9"])
    with pytest.raises(InputError, match=r"cam0/000005.png: missing mask of camera 'cam0' for frame 000005"):
        Capture.open(tmp_path / "cap", frames=[5])


def test_easymocap_capture_size_from_masks(tmp_path):
    cams, truth = make_capture(tmp_path / "cap", yml=True)
    for name in ("intri.yml",):
        p = tmp_path / "cap" / name
        p.write_text("\n".join(line for line in p.read_text().splitlines() if not line.startswith(("H_", "W_"))))
    cap = Capture.open(tmp_path / "cap")
    assert all((c.width, c.height) == (W, H) for c in cap.cameras)
    np.testing.assert_array_equal(cap.masks(0)[1], truth[("cam1", 0)])


def test_different_sizes_are_padded(tmp_path):
    cams, truth = make_capture(tmp_path / "cap", cameras(3, [(40, 30), (36, 34), (41, 29)]), frames=(0,))
    cap = Capture.open(tmp_path / "cap")
    m = cap.masks(0)
    assert m.shape == (3, 34, 41)
    np.testing.assert_array_equal(m[1, :34, :36], truth[("cam1", 0)])
    assert not m[1, :, 36:].any() and not m[0, 30:].any()
    assert cap.sizes == [(40, 30), (36, 34), (41, 29)]


# --- mask pixel rules -------------------------------------------------------------------------------

def test_mask_formats(tmp_path):
    import cv2

    truth = disc(W, H, 20, 15, 8)
    grey = np.where(truth, 200, 40).astype(np.uint8)
    variants = {
        "8bit": grey,
        "8bit_edge": np.where(truth, 128, 127).astype(np.uint8),  # 128 is person, 127 is not
        "16bit": truth.astype(np.uint16) * 40000 + 20000,
        "bgr": np.stack([np.zeros_like(grey), np.zeros_like(grey), truth * 255], -1),  # red on black
        "rgba": np.dstack([np.repeat((truth * 255)[..., None], 3, 2), np.full((H, W), 255, np.uint8)]),
        "alpha_only": np.dstack([np.zeros((H, W, 3), np.uint8), truth * 255]),
    }
    for name, img in variants.items():
        p = tmp_path / f"{name}.png"
        write_png(p, img)
        got = mask_to_binary(cv2.imread(str(p), cv2.IMREAD_UNCHANGED))
        np.testing.assert_array_equal(got, truth, err_msg=name)
    # 16-bit below half range is background
    assert not mask_to_binary(np.full((4, 4), 32767, np.uint16)).any()
    assert mask_to_binary(np.full((4, 4), 32768, np.uint16)).all()
    with pytest.raises(InputError, match="8- or 16-bit"):
        mask_to_binary(np.zeros((4, 4), np.float32))


def test_16bit_and_rgba_capture(tmp_path):
    cams, truth = make_capture(tmp_path / "cap", frames=(0,))
    write_png(tmp_path / "cap/masks/cam0/000000.png", truth[("cam0", 0)].astype(np.uint16) * 65535)
    rgba = np.dstack([np.repeat((truth[("cam1", 0)] * 255)[..., None], 3, 2), np.full((H, W), 255, np.uint8)])
    write_png(tmp_path / "cap/masks/cam1/000000.png", rgba)
    m = Capture.open(tmp_path / "cap").masks(0)
    np.testing.assert_array_equal(m[0], truth[("cam0", 0)])
    np.testing.assert_array_equal(m[1], truth[("cam1", 0)])


# --- errors -----------------------------------------------------------------------------------------

def test_capture_path_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        Capture.open(tmp_path / "nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is a file, expected a capture folder"):
        Capture.open(tmp_path / "file")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CalibrationError, match="no calibration found"):
        Capture.open(tmp_path / "empty")
    save_cameras_json(tmp_path / "empty/cameras.json", cameras())
    with pytest.raises(InputError, match="no masks/ folder"):
        Capture.open(tmp_path / "empty")


def test_missing_frame_in_one_camera(tmp_path):
    make_capture(tmp_path / "cap", frames=(0, 1))
    (tmp_path / "cap/masks/cam1/000001.png").unlink()
    with pytest.raises(InputError, match=r"masks/cam1/000001.png: missing mask of camera 'cam1' for frame 000001"):
        Capture.open(tmp_path / "cap")


def test_camera_without_mask_folder_and_folder_without_camera(tmp_path):
    make_capture(tmp_path / "cap")
    (tmp_path / "cap/masks/cam1").rename(tmp_path / "cap/masks/camX")
    with pytest.raises(InputError, match=r"masks/camX: mask folder of a camera that is not in the calibration"):
        Capture.open(tmp_path / "cap")
    import shutil

    shutil.rmtree(tmp_path / "cap/masks/camX")
    with pytest.raises(InputError, match=r"masks/cam1: camera 'cam1' has no mask folder"):
        Capture.open(tmp_path / "cap")


def test_mis_sized_mask(tmp_path):
    make_capture(tmp_path / "cap")
    cap = Capture.open(tmp_path / "cap")
    write_png(tmp_path / "cap/masks/cam2/000001.png", np.zeros((H, W + 1), np.uint8))
    cap.masks(0)
    with pytest.raises(InputError, match=r"cam2/000001.png: camera 'cam2' expects 40x30 but the mask is 41x30"):
        cap.masks(1)  # a file changed after the capture was opened: found when it is read
    with pytest.raises(InputError, match=r"cam2/000001.png: camera 'cam2' expects 40x30 but the mask is 41x30"):
        Capture.open(tmp_path / "cap")  # found at open, from the header, before frame 0 is read


def test_broken_png_files(tmp_path):
    import cv2

    make_capture(tmp_path / "cap")
    p = tmp_path / "cap/masks/cam0/000001.png"
    data = p.read_bytes()
    cap = Capture.open(tmp_path / "cap")
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cam0/000001.png: truncated PNG"):
        cap.masks(1)
    with pytest.raises(InputError, match=r"cam0/000001.png: truncated PNG"):
        Capture.open(tmp_path / "cap")
    ok, jpg = cv2.imencode(".jpg", np.zeros((H, W), np.uint8))
    p.write_bytes(jpg.tobytes())
    with pytest.raises(InputError, match=r"cam0/000001.png: not a PNG file"):
        cap.masks(1)
    p.write_bytes(b"")
    with pytest.raises(InputError, match=r"000001.png: not a PNG"):
        cap.masks(1)
    # a valid PNG header with a corrupted body
    bad = bytearray(data)
    bad[40:60] = b"\0" * 20
    p.write_bytes(bytes(bad))
    with pytest.raises(InputError, match=r"000001.png: unreadable image"):
        cap.masks(1)


def test_badly_named_frames(tmp_path):
    make_capture(tmp_path / "cap")
    write_png(tmp_path / "cap/masks/cam0/frame1.png", np.zeros((H, W), np.uint8))
    with pytest.raises(InputError, match=r"frame1.png: mask files must be named by six-digit frame number"):
        Capture.open(tmp_path / "cap")
    (tmp_path / "cap/masks/cam0/frame1.png").unlink()
    write_png(tmp_path / "cap/masks/cam0/00001.png", np.zeros((H, W), np.uint8))
    with pytest.raises(InputError, match="six-digit"):
        Capture.open(tmp_path / "cap")


def test_calibration_error_names_file(tmp_path):
    make_capture(tmp_path / "cap")
    p = tmp_path / "cap/cameras.json"
    p.write_text(p.read_text().replace('"K"', '"k"', 1))
    with pytest.raises(CalibrationError, match=r"cameras.json: camera 'cam0': missing K"):
        Capture.open(tmp_path / "cap")


# --- background subtraction -------------------------------------------------------------------------

def synthetic_scene(rng, h=120, w=160):
    """A smooth textured plate, a person-like blob in other colours, and a cast shadow on the floor."""
    import cv2

    noise = rng.uniform(0, 1, (h // 8, w // 8, 3)).astype(np.float32)
    tex = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    ys, xs = np.mgrid[0:h, 0:w]
    base = np.stack([90 + 60 * xs / w, 120 + 40 * ys / h, 150 - 50 * xs / w], -1)
    plate = np.clip(base + 40 * (tex - 0.5), 0, 255)
    person = np.zeros((h, w), bool)
    person |= ((xs - 80) / 14.0) ** 2 + ((ys - 55) / 32.0) ** 2 <= 1  # body
    person |= ((xs - 80) / 8.0) ** 2 + ((ys - 18) / 9.0) ** 2 <= 1  # head
    person |= (np.abs(xs - 73) < 4) & (ys > 70) & (ys < 105)  # legs
    person |= (np.abs(xs - 87) < 4) & (ys > 70) & (ys < 105)
    shadow = (((xs - 115) / 30.0) ** 2 + ((ys - 100) / 10.0) ** 2 <= 1) & ~person
    img = plate.copy()
    img[shadow] *= 0.55  # a shadow darkens, keeps the colour
    clothes = np.stack([40 + 20 * np.sin(xs / 5.0), 60 + 0 * xs, 170 + 20 * np.cos(ys / 7.0)], -1)
    img[person] = clothes[person]
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255)
    return img.astype(np.uint8), plate.astype(np.uint8), person, shadow


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_background_subtraction_with_shadow(rng):
    img, plate, person, shadow = synthetic_scene(rng)
    m = background_subtract(img, plate)
    assert m.dtype == np.uint8 and set(np.unique(m)) <= {0, 1}
    assert iou(m.astype(bool), person) > 0.95
    assert m[shadow].mean() < 0.02  # the shadow stays background
    # the negative control: a plain RGB difference threshold takes the shadow as person
    naive = np.abs(img.astype(int) - plate.astype(int)).sum(2) > 60
    assert naive[shadow].mean() > 0.5


def test_background_subtraction_empty_and_sizes(rng):
    _, plate, _, _ = synthetic_scene(rng)
    assert not background_subtract(plate, plate).any()
    with pytest.raises(InputError, match="background plate is"):
        background_subtract(plate, plate[:-1])


def background_capture(tmp_path, rng, image_name):
    """Two cameras with images/ + background/ plates and no masks/: (capture root, true person masks by camera)."""
    cams = cameras(2, [(160, 120)] * 2)
    root = tmp_path / "cap"
    save_cameras_json(root / "cameras.json", cams)
    truths = {}
    for c in cams:
        img, plate, person, _ = synthetic_scene(rng)
        write_png(root / "images" / c.name / image_name, img)
        write_png(root / "background" / f"{c.name}.png", plate)
        truths[c.name] = person
    return root, truths


def test_capture_from_backgrounds(tmp_path, rng):
    root, truths = background_capture(tmp_path, rng, "000003.png")
    cap = Capture.open(root)
    assert cap.source == "background" and cap.frames == [3] and cap.has_images
    m = cap.masks(3)
    for k, c in enumerate(cap.cameras):
        assert iou(m[k].astype(bool), truths[c.name]) > 0.95
    assert cap.image(3, "cam1").shape == (120, 160, 3)
    (root / "background/cam1.png").unlink()
    with pytest.raises(InputError, match="no background plate for camera 'cam1'"):
        Capture.open(root)


def test_masks_command(tmp_path, rng):
    from warpfit.cli import main

    root, truths = background_capture(tmp_path, rng, "000000.jpg")
    assert main(["masks", str(root)]) == 0
    cap = Capture.open(root)
    assert cap.source == "masks"
    m = cap.masks(0)
    import cv2

    for k, c in enumerate(cap.cameras):
        got, want = m[k].astype(bool), truths[c.name]
        assert iou(got, want) > 0.88  # JPEG ringing widens the 160x120 silhouette a little ...
        far = cv2.distanceTransform((~want).astype(np.uint8), cv2.DIST_L2, 5) > 3
        assert not (got & far).any()  # ... but only at its boundary
        assert (want & ~got).sum() < 0.02 * want.sum()
    assert not list((root / "masks").rglob(".*"))  # no temporary files left
    assert main(["masks", str(root)]) == 2  # masks/ exists now: refused without --out


def test_images_beside_masks_are_optional(tmp_path):
    make_capture(tmp_path / "cap", frames=(0, 1))
    img = np.full((H, W, 3), 90, np.uint8)
    write_png(tmp_path / "cap/images/cam1/000001.png", img)
    cap = Capture.open(tmp_path / "cap")
    assert cap.has_images
    np.testing.assert_array_equal(cap.image(1, "cam1"), img)
    assert cap.image(0, "cam1") is None and cap.image(1, "cam0") is None


def test_mask_method_and_up_of_a_capture(tmp_path, rng):
    make_capture(tmp_path / "cap")
    cap = Capture.open(tmp_path / "cap")
    assert cap.mask_method == "files" and cap.masks_note == "" and cap.up_source == "+z from cameras.json"
    root, truths = background_capture(tmp_path / "b", rng, "000000.png")
    with pytest.warns(UserWarning, match=r"up axis: \+z found from the image-up of 2 cameras"):
        cap = Capture.open(root)
    assert cap.mask_method == "plate" and cap.source == "background" and cap.masks_note == ""
    # masks/ beside the images: used by default; a method given makes them from the images instead, and says so
    write_png(root / "masks" / "cam0" / "000000.png", np.zeros((120, 160), np.uint8))
    write_png(root / "masks" / "cam1" / "000000.png", np.zeros((120, 160), np.uint8))
    assert Capture.open(root).mask_method == "files"
    with pytest.warns(UserWarning, match=r"masks made from the images by plate \(mask files in masks/ not used\)"):
        cap = Capture.open(root, masks="plate")
    assert iou(cap.mask(0, "cam1").astype(bool), truths["cam1"]) > 0.95
