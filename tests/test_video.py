"""Video input: videos/<cam>.mp4|avi|mov decoded on demand (seek or decode forward), frames numbered by video
frame, fps from the container; with masks, background plates, or alone (masks made by segment or median). Synthetic videos written
with cv2.VideoWriter, and the real four-camera recording when it is present."""

from pathlib import Path

import numpy as np
import pytest

from warpfit.capture.cameras import look_at
from warpfit.capture.calibration.warpfit_json import save_cameras_json
from warpfit.capture.folder import Capture
from warpfit.capture.frames import SKIP_MAX, VideoReader
from warpfit.errors import CalibrationError, InputError

DEMO = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "pose2sim_demo"
needs_demo = pytest.mark.skipif(not DEMO.is_dir(), reason=f"the real recording is not here ({DEMO})")

W, H, N, FPS = 64, 48, 12, 10.0
CODECS = {".avi": "MJPG", ".mp4": "mp4v", ".mov": "mp4v"}


def plate(w=W, h=H):
    ys, xs = np.mgrid[0:h, 0:w]
    return np.stack([60 + 80 * xs / w, 90 + 60 * ys / h, 150 - 50 * xs / w], -1).astype(np.uint8)


def person(i, w=W, h=H):
    """A disc moving right by 2 px a frame: every frame differs."""
    ys, xs = np.mgrid[0:h, 0:w]
    return ((xs - (16 + 2 * i)) ** 2 + (ys - h // 2) ** 2 <= 9 ** 2)


def frame_image(i, w=W, h=H):
    img = plate(w, h).copy()
    img[person(i, w, h)] = (200, 40, 220)
    return img


def write_video(path, n=N, w=W, h=H, fps=FPS):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*CODECS[path.suffix]), fps, (w, h))
    if not out.isOpened():
        pytest.skip(f"this OpenCV cannot write {path.suffix} ({CODECS[path.suffix]})")
    for i in range(n):
        out.write(frame_image(i, w, h))
    out.release()
    return path


def sequential(path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            return frames
        frames.append(img)


def cameras(n=2, w=W, h=H):
    return [look_at(f"cam{i}", [3 * np.cos(2 * np.pi * i / n), 3 * np.sin(2 * np.pi * i / n), 1.5], [0, 0, 1],
                    width=w, height=h, focal=40.0) for i in range(n)]


@pytest.mark.parametrize("ext", sorted(CODECS))
def test_reader_any_order_equals_sequential_decoding(tmp_path, ext):
    path = write_video(tmp_path / f"cam0{ext}")
    ref = sequential(path)
    assert len(ref) == N
    r = VideoReader(path)
    assert (r.count, r.fps, r.size) == (N, FPS, (W, H))
    for i in [0, 1, 2, 7, 3, 11, 5, 5, 6, 0, 10, 9]:  # forward, backward, repeated, jumps
        np.testing.assert_array_equal(r.read(i), ref[i], err_msg=f"frame {i}")
    # the decoded frames are the written ones (lossy codec: close, and the moving disc where it was drawn)
    for i in (0, 6, 11):
        img = r.read(i).astype(int)
        assert np.abs(img - frame_image(i).astype(int)).mean() < 8
    assert r._last[0] == 11 and not any(isinstance(v, (list, dict)) for v in vars(r).values())  # one frame held
    with pytest.raises(InputError, match=r"frame 12 is not in the video \(12 frames, 0..11\)"):
        r.read(12)
    np.testing.assert_array_equal(r.read(4), ref[4])  # still usable after a refused frame


def test_reader_long_jump_seeks(tmp_path):
    n = SKIP_MAX + 20
    path = write_video(tmp_path / "cam0.avi", n=n)
    ref = sequential(path)
    r = VideoReader(path)
    for i in (n - 1, 3, n - 2, SKIP_MAX + 5):
        np.testing.assert_array_equal(r.read(i), ref[i], err_msg=f"frame {i}")


def test_reader_errors(tmp_path):
    with pytest.raises(InputError, match="video file does not exist"):
        VideoReader(tmp_path / "nope.mp4")
    (tmp_path / "bad.mp4").write_bytes(b"this is not a video")
    with pytest.raises(InputError, match=r"bad.mp4: cannot"):
        VideoReader(tmp_path / "bad.mp4")


def video_capture(root, masks=False, background=False, n=N, sizes=None):
    cams = cameras(2)
    save_cameras_json(root / "cameras.json", cams)
    import cv2

    for k, c in enumerate(cams):
        w, h = sizes[k] if sizes else (W, H)
        write_video(root / "videos" / f"{c.name}{'.mp4' if k else '.avi'}", n=n, w=w, h=h)
        if background:
            (root / "background").mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / "background" / f"{c.name}.png"), plate(w, h))
        if masks:
            (root / "masks" / c.name).mkdir(parents=True, exist_ok=True)
            for i in range(0, 8, 2):
                cv2.imwrite(str(root / "masks" / c.name / f"{i:06d}.png"), person(i, w, h).astype(np.uint8) * 255)
    return cams


def test_videos_with_masks(tmp_path):
    video_capture(tmp_path, masks=True)
    cap = Capture.open(tmp_path)
    assert cap.source == "masks" and cap.frames == [0, 2, 4, 6] and cap.fps == FPS and cap.has_images
    ref = sequential(tmp_path / "videos" / "cam1.mp4")
    np.testing.assert_array_equal(cap.image(4, "cam1"), ref[4])
    np.testing.assert_array_equal(cap.masks(6)[0], person(6))
    with pytest.raises(InputError, match="frame 000003 is not in this capture"):
        cap.image(3, "cam0")


def test_videos_with_background_plates(tmp_path):
    from warpfit.cli import main

    video_capture(tmp_path, background=True)
    cap = Capture.open(tmp_path)
    assert cap.source == "background" and cap.frames == list(range(N)) and cap.fps == FPS
    for fr in (0, 9):
        m = cap.masks(fr)
        for k in range(2):
            truth = person(fr)
            iou = (m[k].astype(bool) & truth).sum() / (m[k].astype(bool) | truth).sum()
            assert iou > 0.85, (fr, k, iou)
    with pytest.raises(InputError, match=r"comes from .*videos/cam0.avi, not a file"):
        cap.mask_paths(0)
    # warpfit masks writes masks/<cam>/<video frame>.png for the frames asked
    assert main(["masks", str(tmp_path), "--frames", "2:9:3"]) == 0
    assert sorted(p.name for p in (tmp_path / "masks" / "cam1").iterdir()) == ["000002.png", "000005.png", "000008.png"]
    cap = Capture.open(tmp_path)
    assert cap.source == "masks" and cap.frames == [2, 5, 8] and cap.has_images


def test_videos_alone_make_their_masks(tmp_path, capsys):
    """Videos without masks/ or background/: masks made by segment when MediaPipe is there, else median, and
    said; a method the capture cannot serve is one line."""
    from warpfit.capture import segmentation
    from warpfit.cli import main

    video_capture(tmp_path)
    expected = "segment" if segmentation.available()[0] else "median"
    with pytest.warns(UserWarning, match=f"no masks/.*masks made from the videos by {expected}"):
        cap = Capture.open(tmp_path)
    assert cap.mask_method == expected and cap.source == expected
    with pytest.raises(InputError, match=r"background: argument '--masks plate' needs an empty-scene plate"):
        Capture.open(tmp_path, masks="plate")
    assert main(["check", str(tmp_path), "--masks", "plate"]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("warpfit: error:")]
    assert len(lines) == 1 and "needs an empty-scene plate" in lines[0]


def test_video_size_against_calibration(tmp_path):
    video_capture(tmp_path, background=True, sizes=[(W, H), (W // 2, H // 2)])
    with pytest.raises(CalibrationError, match=r"videos/cam1.mp4: camera 'cam1' expects 64x48 .* the video is 32x24"):
        Capture.open(tmp_path)
    with pytest.warns(UserWarning, match="K adapted"):
        cap = Capture.open(tmp_path, resized="scale")
    assert cap.sizes == [(W, H), (W // 2, H // 2)] and cap.masks(3).shape == (2, H, W)


def test_videos_of_different_lengths_use_the_common_frames(tmp_path):
    video_capture(tmp_path, background=True)
    write_video(tmp_path / "videos" / "cam1.mp4", n=N - 3)
    with pytest.warns(UserWarning, match=f"different numbers of frames: using the {N - 3}"):
        cap = Capture.open(tmp_path)
    assert cap.frames == list(range(N - 3))
    with pytest.raises(InputError, match=r"cam1.mp4: frame 10 is not in the video of camera 'cam1' \(9 frames"):
        Capture.open(tmp_path, frames=[10])


def test_jpeg_masks_and_frames_from_images(tmp_path):
    """JPEG is accepted where PNG is: masks, images, plates."""
    import cv2

    cams = cameras(2)
    save_cameras_json(tmp_path / "cameras.json", cams)
    for c in cams:
        (tmp_path / "masks" / c.name).mkdir(parents=True)
        cv2.imwrite(str(tmp_path / "masks" / c.name / "000004.jpg"), person(4).astype(np.uint8) * 255)
    cap = Capture.open(tmp_path)
    assert cap.frames == [4]
    m = cap.masks(4)[1].astype(bool)
    assert (m ^ person(4)).sum() <= 4  # JPEG ringing stays under the half-range threshold but at a few edge pixels


@needs_demo
def test_demo_videos():
    r = VideoReader(DEMO / "videos" / "cam01.mp4")
    assert (r.count, r.fps, r.size) == (100, 60.0, (1080, 1920))
    want = {10, 11, 55, 99}
    ref = {}
    seq = VideoReader(DEMO / "videos" / "cam01.mp4")
    for i in range(100):
        img = seq.read(i)
        if i in want:
            ref[i] = img.copy()
    for i in (55, 10, 99, 11):
        np.testing.assert_array_equal(r.read(i), ref[i], err_msg=f"frame {i}")
    assert VideoReader(DEMO / "videos" / "cam03.mp4").size == (1088, 1920)


@needs_demo
def test_demo_capture_with_masks(tmp_path):
    """The real recording with masks beside its videos (empty masks here: what is read is checked, not what is
    seen): the letterboxed cameras are adapted, frames are video frames, fps 60."""
    import cv2

    root = tmp_path / "demo"
    root.mkdir()
    for sub in ("videos", "calibration"):
        (root / sub).symlink_to(DEMO / sub)
    for cam, w in (("cam01", 1080), ("cam02", 1080), ("cam03", 1088), ("cam04", 1088)):
        (root / "masks" / cam).mkdir(parents=True)
        for fr in (10, 25):
            cv2.imwrite(str(root / "masks" / cam / f"{fr:06d}.png"), np.zeros((1920, w), np.uint8))
    with pytest.raises(CalibrationError, match=r"masks/cam01/000010.png: camera 'cam01' expects 1088x1920"):
        Capture.open(root)
    with pytest.warns(UserWarning, match=r"camera 'cam02': calibrated at 1088x1920, images 1080x1920"):
        cap = Capture.open(root, resized="letterbox")
    assert cap.frames == [10, 25] and cap.fps == 60.0 and cap.calibration.name == "Calib.qca.txt"
    assert cap.sizes == [(1080, 1920), (1080, 1920), (1088, 1920), (1088, 1920)]
    img = cap.image(25, "cam02")
    assert img.shape == (1920, 1080, 3) and img.dtype == np.uint8
    assert img[:5].mean() < 10 and img[-5:].mean() < 10 and img[900:1000].mean() > 30  # the letterbox bars
