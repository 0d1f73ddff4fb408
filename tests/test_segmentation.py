"""Masks made from colour frames: the person's clean-up, temporal-median plates, contact sheets, ``warpfit masks
--method``, and person segmentation (MediaPipe, an optional extra: those tests skip without it) on the real
four-camera recording when it is present."""

import builtins
from pathlib import Path

import numpy as np
import pytest

from warpfit.capture import segmentation
from warpfit.capture.calibration.warpfit_json import save_cameras_json
from warpfit.capture.cameras import look_at
from warpfit.capture.folder import Capture
from warpfit.capture.masks import clean_person
from warpfit.capture.plates import (
    median_plate,
    moving_frames,
    plate_for_camera,
    subtract_plate,
)
from warpfit.capture.sheets import contact_sheet, person_box, tile
from warpfit.errors import InputError

DEMO = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "pose2sim_demo"
needs_demo = pytest.mark.skipif(not DEMO.is_dir(), reason=f"the real recording is not here ({DEMO})")
HAVE_SEGMENT, WHY = segmentation.available()
needs_segment = pytest.mark.skipif(not HAVE_SEGMENT, reason=f"optional extra not installed: {WHY}")

W, H = 120, 90


def iou(a, b):
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    return (a & b).sum() / max((a | b).sum(), 1)


def figure(h=H, w=W, x=40):
    """A person-like shape: torso, head, two legs with a gap between them, an arm."""
    m = np.zeros((h, w), np.uint8)
    m[20:55, x:x + 16] = 1  # torso
    m[8:20, x + 4:x + 12] = 1  # head
    m[55:85, x:x + 6] = 1  # legs, a 4 px gap between
    m[55:85, x + 10:x + 16] = 1
    m[22:26, x + 16:x + 30] = 1  # arm
    return m


# --- clean-up ---------------------------------------------------------------------------------------

def test_clean_person_keeps_the_person_and_pieces_next_to_it():
    truth = figure()
    m = truth.copy()
    m[21:27, 72:76] = 1  # a hand cut off at the wrist (2 px from the arm, which ends at column 70)
    hand = np.zeros_like(m)
    hand[21:27, 72:76] = 1
    m[30:33, 48:51] = 0  # a small hole in the torso
    m[5:20, 100:115] = 1  # a blob far away
    out = clean_person(m)
    assert out.dtype == np.uint8 and set(np.unique(out)) <= {0, 1}
    assert out[hand == 1].all()  # the hand kept
    assert out[30:33, 48:51].all()  # the hole filled
    assert not out[5:20, 100:115].any()  # the far blob gone
    assert not out[60:85, 46:50].any()  # the gap between the legs stays open
    # negative control: a hand farther than ``near`` x the person's height is dropped
    assert not clean_person(m, near=0.0)[hand == 1].any()
    assert not clean_person(np.zeros_like(m)).any()


def test_clean_person_joins_a_cut_off_foot_to_its_ankle():
    m = figure()
    marks = np.zeros((33, 3))
    marks[:, 2] = 0.0
    ankle, tip = segmentation.LANDMARKS["left_ankle"], segmentation.LANDMARKS["left_foot_index"]
    marks[ankle] = (43, 82, 0.9)  # inside the left leg
    marks[tip] = (43, 88, 0.9)  # below the mask: the segmentation cut the foot
    bones = segmentation.EXTREMITY_BONES
    out = clean_person(m, marks, bones=bones)
    assert out[88, 43] == 1 and out[86, 43] == 1
    assert (out[:, :] >= m).all()  # only added to
    # negative controls: a tip the model is unsure of, or no bones, adds nothing
    low = marks.copy()
    low[tip, 2] = 0.2
    assert clean_person(m, low, bones=bones)[88, 43] == 0
    assert clean_person(m, marks)[88, 43] == 0


# --- median plates ----------------------------------------------------------------------------------

def scene(h=H, w=W):
    ys, xs = np.mgrid[0:h, 0:w]
    return np.stack([70 + 90 * xs / w, 100 + 60 * ys / h, 160 - 60 * xs / w], -1).astype(np.uint8)


def walking(i, n, h=H, w=W):
    """Frame i of n: the figure walking across the image (each pixel is covered in few frames)."""
    x = int(round(2 + (w - 36) * i / max(1, n - 1)))
    truth = figure(h, w, x)
    img = scene(h, w).copy()
    img[truth == 1] = (200, 50, 40)
    return img, truth


def test_median_plate_of_a_walk_is_the_empty_scene():
    n = 9
    frames = [walking(i, n) for i in range(n)]
    plate, used = plate_for_camera(lambda f: frames[f][0], list(range(n)), n=9)
    assert used == list(range(n))
    assert np.abs(plate.astype(int) - scene().astype(int)).max() <= 1
    for i in (0, 4, 8):
        img, truth = frames[i]
        assert iou(subtract_plate(img, plate), truth) > 0.95
    # negative control: a person who stands still is in the plate, and the subtraction misses them
    still = walking(4, n)[0]
    plate_still = median_plate([still] * 5)
    assert iou(subtract_plate(still, plate_still), walking(4, n)[1]) < 0.1


def test_moving_frames_prefers_frames_that_differ():
    n = 40
    # standing still for 30 frames, then walking for 10
    imgs = [walking(0, 10)[0]] * 30 + [walking(i, 10)[0] for i in range(10)]
    chosen = moving_frames(lambda f: imgs[f], list(range(n)), n=7)
    assert len(chosen) == 7 and chosen == sorted(chosen)
    assert sum(f < 30 for f in chosen) <= 1  # at most one of the still frames
    with pytest.raises(InputError, match="needs frames where the person moved"):
        plate_for_camera(lambda f: imgs[f], [0, 1])


def test_median_plate_is_a_true_median():
    rng = np.random.default_rng(0)
    stack = rng.integers(0, 256, (7, 33, 17, 3), dtype=np.uint8)
    np.testing.assert_array_equal(median_plate(list(stack)), np.median(stack, axis=0).astype(np.uint8))
    with pytest.raises(InputError, match="8-bit"):
        median_plate([np.zeros((2, 2, 3), np.float32)] * 3)


# --- capture folders, the command, contact sheets ------------------------------------------------------

def cameras(n=2):
    return [look_at(f"cam{i}", [3 * np.cos(2 * np.pi * i / n), 3 * np.sin(2 * np.pi * i / n), 1.5], [0, 0, 1],
                    width=W, height=H, focal=60.0) for i in range(n)]


def image_capture(root, n=9):
    import cv2

    cams = cameras(2)
    save_cameras_json(root / "cameras.json", cams, up=[0, 0, 1])
    truths = {}
    for c in cams:
        (root / "images" / c.name).mkdir(parents=True)
        for i in range(n):
            img, truth = walking(i, n)
            cv2.imwrite(str(root / "images" / c.name / f"{i:06d}.png"), img)
            truths[(c.name, i)] = truth
    return truths


def test_capture_masks_by_median(tmp_path):
    truths = image_capture(tmp_path)
    with pytest.warns(UserWarning, match="masks made from the images by median"):
        cap = Capture.open(tmp_path, masks="median")
    assert cap.source == "median" and cap.mask_method == "median" and cap.open_options["masks"] == "median"
    m = cap.masks(3)
    for k, c in enumerate(cap.cameras):
        assert iou(m[k], truths[(c.name, 3)]) > 0.95
    assert cap.plate_frames["cam0"] == list(range(9))
    # a subset of frames still makes its plate from every frame of the camera
    with pytest.warns(UserWarning):
        sub = Capture.open(tmp_path, frames=[3], masks="median")
    assert iou(sub.mask(3, "cam1"), truths[("cam1", 3)]) > 0.95
    with pytest.raises(InputError, match=r"argument '--masks' expects segment, plate, median or auto but got 'grabcut'"):
        Capture.open(tmp_path, masks="grabcut")


def test_segment_without_mediapipe_is_one_line(tmp_path, monkeypatch):
    image_capture(tmp_path, n=3)
    real_import = builtins.__import__

    def no_mediapipe(name, *args, **kwargs):
        if name == "mediapipe" or name.startswith("mediapipe."):
            raise ImportError("No module named 'mediapipe'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mediapipe)
    with pytest.raises(InputError, match=r"--masks segment needs MediaPipe, which is not installed: pip install "
                                         r"'warpfit\[segment\]'") as info:
        Capture.open(tmp_path, masks="segment")
    assert "\n" not in str(info.value)
    assert segmentation.available()[0] is False
    with pytest.warns(UserWarning, match="by median .*segment is not available"):
        cap = Capture.open(tmp_path)  # automatic: falls back to median, and says why
    assert cap.mask_method == "median"


def test_masks_command_median_writes_masks_plates_and_sheets(tmp_path, capsys):
    import cv2

    from warpfit.cli import main

    truths = image_capture(tmp_path / "cap")
    assert main(["masks", str(tmp_path / "cap"), "--method", "median", "--frames", "0:9:2"]) == 0
    err = capsys.readouterr().err
    assert "method median (--method)" in err and "contact sheet:" in err
    out = tmp_path / "cap" / "masks"
    assert sorted(p.name for p in (out / "cam1").iterdir()) == [f"{i:06d}.png" for i in (0, 2, 4, 6, 8)]
    got = cv2.imread(str(out / "cam1" / "000004.png"), cv2.IMREAD_UNCHANGED)
    assert iou(got > 127, truths[("cam1", 4)]) > 0.95
    plate = cv2.imread(str(out / "plate_cam0.png"))
    assert np.abs(plate.astype(int) - scene().astype(int)).max() <= 1
    sheet = cv2.imread(str(out / "contact_cam0.png"))
    assert sheet.shape[0] == 480 and sheet.shape[1] > 4 * 100  # 5 frames side by side
    cap = Capture.open(tmp_path / "cap")  # the written masks are a capture's masks (the sheets are ignored)
    assert cap.source == "masks" and cap.frames == [0, 2, 4, 6, 8]
    # plate needs background/, refused in one line
    assert main(["masks", str(tmp_path / "cap"), "--method", "plate", "--out", str(tmp_path / "o")]) == 2
    assert "needs an empty-scene plate" in capsys.readouterr().err


def test_contact_sheet_tiles():
    img, truth = walking(3, 9)
    t = tile(img, truth, "cam0 000003", height=180)
    assert t.shape == (180, 240, 3) and t.dtype == np.uint8
    inside = t[40 * 2, (34 + 8) * 2]  # the torso (its RGB is (40, 50, 200))
    outside = t[170, 230]
    assert inside[1] > 100 and abs(int(outside[1]) - int(scene()[85, 115, 1])) < 8  # tinted green where person
    box = person_box([truth, walking(5, 9)[1]])
    assert box is not None and box[0].start < 8 and box[0].stop > 85
    assert person_box([np.zeros_like(truth)]) is None
    sheet = contact_sheet([t, t])
    assert sheet.shape == (180, 2 * 240 + 4, 3)


# --- person segmentation (optional extra) -------------------------------------------------------------

@needs_segment
def test_segmenter_on_an_empty_scene():
    seg = segmentation.PersonSegmenter()
    mask, marks = seg(scene(192, 108))
    assert mask.shape == (192, 108) and mask.dtype == np.uint8 and not mask.any() and marks is None


@needs_segment
@needs_demo
def test_segment_on_the_real_recording_agrees_across_cameras():
    """Each camera's mask is one person of plausible size, and the four agree: the hull carved from them
    covers most of every mask (a wrong person, or a lost limb, in one view would not be in the others)."""
    from warpfit.capture.views import Views
    from warpfit.hull.visual_hull import carve_hull
    from warpfit.metrics import iou as mask_iou
    from warpfit.ops import rasterize_masks

    with pytest.warns(UserWarning):
        cap = Capture.open(DEMO, frames=[40], resized="letterbox", masks="segment")
    m = cap.masks(40)
    frac = m.reshape(len(m), -1).mean(axis=1)
    assert ((frac > 0.03) & (frac < 0.12)).all(), frac
    import cv2

    for k in range(len(m)):
        n, _, stats, _ = cv2.connectedComponentsWithStats(m[k], connectivity=8)
        assert stats[1:, cv2.CC_STAT_AREA].max() > 0.97 * m[k].sum()  # one person
    views = Views(tuple(cap.cameras), m)
    # the hull's mesh lies up to a voxel inside the carved volume, so its silhouettes cover ~0.7-0.75 of the
    # masks at this resolution (a wrongly placed mask in one view: ~0.5, the negative control below)
    _, v, f = carve_hull(views, resolution=160, tolerance=0, min_views=None, device="cpu")
    hull = rasterize_masks(v, f, list(cap.cameras), device="cpu")[:, : m.shape[1], : m.shape[2]]
    ious = mask_iou(hull, m)
    assert (ious > 0.68).all(), ious
    # negative control: a camera's mask shifted by a tenth of the person's height disagrees with the others
    shifted = m.copy()
    rows = np.flatnonzero(m[2].any(axis=1))
    shifted[2] = np.roll(m[2], (rows[-1] - rows[0]) // 10, axis=1)
    _, v2, f2 = carve_hull(Views(tuple(cap.cameras), shifted), resolution=160, tolerance=0, min_views=None,
                           device="cpu")
    hull2 = rasterize_masks(v2, f2, list(cap.cameras), device="cpu")[:, : m.shape[1], : m.shape[2]]
    assert mask_iou(hull2, shifted)[2] < ious[2] - 0.1
