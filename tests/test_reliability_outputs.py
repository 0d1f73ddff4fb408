"""The output folder held by one run (OUT/warpfit-run.lock), never mixed (a rerun with other cameras or on another
capture clears or refuses), a corrupt params.json met on resume, two cameras at one centre, and video headers
checked before decoding. Bad inputs: one line, exit 2, under 1 s and 500 MB RSS each."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from test_reliability import LIMIT_S, _capture, _child, _fast_and_small, _one_line
from warpfit.capture.folder import Capture
from warpfit.errors import InputError, OutputError
from warpfit.output import lock as run_lock
from warpfit.output.files import RUN_RECORD, check_out_folder
from warpfit.output.lock import LOCK_FILE, RunLock, inherited

CAMS = ["cam00", "cam01", "cam02", "cam03"]
HOLDER = textwrap.dedent("""
    import sys, time
    from warpfit.output.lock import RunLock
    lock = RunLock()
    lock.acquire(sys.argv[1])
    print("held", flush=True)
    time.sleep(120)
""")


def _hold(out: Path):
    """A child process holding OUT's lock (killed by the caller)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _ended_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# --- the lock -----------------------------------------------------------------------------------------------
def test_second_run_into_a_held_folder_refused_in_one_line(tmp_path):
    cap, out = _capture(tmp_path), tmp_path / "out"
    out.mkdir()
    holder = _hold(out)
    try:
        report, err = _child(["fit", str(cap), "--out", str(out), "--device", "cpu", "--no-progress"])
        _fast_and_small(report, err, rf"--out {out} is in use by another warpfit run \(pid {holder.pid}, since")
        assert not (out / RUN_RECORD).exists()  # refused before its record was written
    finally:
        holder.kill()
        holder.wait()
    with pytest.warns(UserWarning, match=rf"took over the lock of an ended run \(pid {holder.pid}"):
        lock = RunLock()
        lock.acquire(out)
    assert json.loads((out / LOCK_FILE).read_text())["pid"] == os.getpid()
    lock.release()
    assert not (out / LOCK_FILE).exists()


def test_lock_refusals_and_takeovers(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    first = RunLock()
    first.acquire(out)
    with pytest.raises(OutputError, match=rf"in use by another warpfit run \(pid {os.getpid()},"):
        RunLock().acquire(out)  # the same process: a run still going (a generator not finished)
    first.release()
    first.release()  # twice: nothing more
    assert not (out / LOCK_FILE).exists()

    (out / LOCK_FILE).write_text(json.dumps({"pid": 1, "host": "elsewhere", "since": "t"}))
    with pytest.raises(OutputError, match=r"pid 1 on host elsewhere.*delete .*warpfit-run\.lock if that run is over"):
        RunLock().acquire(out)
    (out / LOCK_FILE).write_text("")  # created, not yet written: a run starting now
    with pytest.raises(OutputError, match="starting now"):
        RunLock().acquire(out)
    os.utime(out / LOCK_FILE, (time.time() - 60, time.time() - 60))
    with pytest.warns(UserWarning, match="took over an unreadable lock"):
        RunLock().acquire(out)
    # a dropped lock (an abandoned run) is released with its object
    assert not (out / LOCK_FILE).exists()
    import socket

    (out / LOCK_FILE).write_text(json.dumps({"pid": _ended_pid(), "host": socket.gethostname()}))
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        kept = RunLock()
        kept.acquire(out)
    assert [str(w.message) for w in seen if "took over the lock of an ended run" in str(w.message)]
    assert [p.name for p in out.iterdir()] == [LOCK_FILE]  # nothing set aside left behind
    kept.release()


def test_pieces_of_a_run_work_under_its_lock(tmp_path):
    """Dask pieces (other processes) write into OUT and OUT/.chunks/... under the top-level run's lock."""
    out = tmp_path / "out"
    out.mkdir()
    top = RunLock()
    top.acquire(out)
    with inherited(top.spec()):
        for where in (out, out / ".chunks" / "000002-000003"):
            where.mkdir(parents=True, exist_ok=True)
            piece = RunLock()
            piece.acquire(where)
            piece.release()
            assert (where / LOCK_FILE).exists() == (where == out)  # none taken below OUT
    assert json.loads((out / LOCK_FILE).read_text())["token"] == top.token  # still the top-level run's
    with inherited((str(out), "another-token")):
        with pytest.raises(OutputError, match="no longer holds the folder"):
            RunLock().acquire(out)
    with pytest.raises(OutputError, match="in use"):  # not inherited: refused
        RunLock().acquire(out)
    top.release()


def test_fit_releases_the_lock_when_it_stops(tmp_path, monkeypatch):
    import warpfit
    from warpfit.pipeline import run

    def failing(*a, **k):
        raise InputError("stop here")

    monkeypatch.setattr(run, "precheck", failing)
    cap, out = _capture(tmp_path), tmp_path / "out"
    for _ in range(2):  # the second is not refused: the first let go
        with pytest.raises(InputError, match="stop here"):
            warpfit.fit(str(cap), out=out, device="cpu", progress=False)
        assert not (out / LOCK_FILE).exists()


def test_lock_token_guards_release(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    mine = RunLock()
    mine.acquire(out)
    (out / LOCK_FILE).write_text(json.dumps({"pid": os.getpid(), "token": "someone-else"}))
    mine.release()  # not ours any more: left alone
    assert (out / LOCK_FILE).is_file()
    assert run_lock._alive({"pid": os.getpid(), "host": run_lock.socket.gethostname(),
                            "start": run_lock._start_ticks(os.getpid())})
    assert not run_lock._alive({"pid": os.getpid(), "host": run_lock.socket.gethostname(), "start": -5})  # reused


# --- the folder never mixed ---------------------------------------------------------------------------------
def _fake_frame(out: Path, frame: int, cameras, extra=()):
    d = out / f"{frame:06d}"
    (d / "overlay").mkdir(parents=True)
    for name in ("visual_hull.ply", "hull_skeleton.json", "body.ply", "joints.json", "body.png", *extra):
        (d / name).write_bytes(b"x")
    for c in cameras:
        (d / "overlay" / f"{c}.png").write_bytes(b"x")
    (d / "params.json").write_text(json.dumps({"frame": frame, "cameras": list(cameras)}))
    return d


def test_rerun_with_other_cameras_clears_the_old_results(tmp_path):
    cap = _capture(tmp_path)
    out = tmp_path / "out"
    check_out_folder(out, Capture.open(cap))
    for f in (0, 1):
        _fake_frame(out, f, CAMS, extra=("notes.txt",) if f == 1 else ())
    for name in ("summary.json", "report.html", "motion.bvh"):
        (out / name).write_text("{}")
    three = Capture.open(cap, cameras=CAMS[:3])
    t = time.perf_counter()
    with pytest.raises(InputError, match=r"holds the results of cameras cam00, cam01, cam02, cam03 but this run "
                                         r"uses cam00, cam01, cam02: rerun without --resume"):
        check_out_folder(out, three, resume=True)
    assert (out / "000000" / "params.json").is_file()  # a refused resume changes nothing
    with pytest.warns(UserWarning, match=r"cleared the 2 frame folder\(s\) of another capture or camera set"):
        check_out_folder(out, three)
    assert time.perf_counter() - t < LIMIT_S
    assert not (out / "000000").exists() and not (out / "summary.json").exists() and not (out / "motion.bvh").exists()
    assert sorted(p.name for p in (out / "000001").iterdir()) == ["notes.txt"]  # a file of the user's stays
    assert json.loads((out / RUN_RECORD).read_text())["cameras"] == CAMS[:3]


def test_rerun_of_other_frames_keeps_the_frames_and_clears_the_summary(tmp_path):
    cap = _capture(tmp_path)
    out = tmp_path / "out"
    check_out_folder(out, Capture.open(cap))
    _fake_frame(out, 5, CAMS)
    (out / "summary.json").write_text("{}")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing cleared, nothing said
        check_out_folder(out, Capture.open(cap))
    assert (out / "000005" / "params.json").is_file() and not (out / "summary.json").exists()
    (out / "summary.json").write_text("{}")
    check_out_folder(out, Capture.open(cap), resume=True)  # a resume rebuilds it at its end: kept meanwhile
    assert (out / "summary.json").is_file()


def test_folder_without_record_cleared_by_its_frames_cameras(tmp_path):
    cap = _capture(tmp_path)
    out = tmp_path / "out"
    _fake_frame(out, 0, CAMS[:2])
    _fake_frame(out, 1, CAMS)
    with pytest.warns(UserWarning, match=r"cleared the 1 frame folder\(s\) of another camera set"):
        check_out_folder(out, Capture.open(cap))
    assert not (out / "000000").exists() and (out / "000001" / "params.json").is_file()


def test_rewritten_frame_drops_what_this_run_does_not_write(tmp_path):
    from warpfit.output.run_record import clear_unwritten

    d = _fake_frame(tmp_path, 0, CAMS)
    clear_unwritten(d, CAMS[:2], overlays=True, body_image=False)
    assert sorted(p.name for p in (d / "overlay").iterdir()) == ["cam00.png", "cam01.png"]
    assert not (d / "body.png").exists() and (d / "body.ply").exists()
    clear_unwritten(d, CAMS, overlays=False, body_image=True)
    assert not (d / "overlay").exists()


def test_resume_refuses_a_capture_whose_masks_differ(tmp_path):
    """Same rig, same frame numbers, other masks (another take): the frame files' fingerprint tells them apart; the
    same capture moved elsewhere resumes."""
    a = _capture(tmp_path / "a")
    out = tmp_path / "out"
    check_out_folder(out, Capture.open(a))
    moved = tmp_path / "moved"
    shutil.copytree(a, moved)
    check_out_folder(out, Capture.open(moved), resume=True)
    b = _capture(tmp_path / "b")
    import cv2

    m = cv2.imread(str(b / "masks" / "cam01" / "000000.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(b / "masks" / "cam01" / "000000.png"), np.roll(m, 3, axis=1))
    with pytest.raises(InputError, match=r"holds the results of another capture .*frame files differ"):
        check_out_folder(out, Capture.open(b), resume=True)
    with pytest.warns(UserWarning, match="cleared the 1 frame folder"):  # a rerun replaces the other take's
        _fake_frame(out, 0, CAMS)
        check_out_folder(out, Capture.open(b))


def test_empty_out_refused_everywhere(tmp_path):
    import warpfit
    from warpfit.pipeline.distributed import fit_distributed

    cap = _capture(tmp_path)
    for call in (lambda: warpfit.fit(str(cap), out=""), lambda: warpfit.fit(str(cap), out="  "),
                 lambda: fit_distributed([cap], out="", workers=1)):
        with pytest.raises(OutputError, match=r"--out is an empty path: give the output folder"):
            call()
    assert not (Path.cwd() / RUN_RECORD).exists()


# --- resume from a corrupt params.json ----------------------------------------------------------------------
def _params(model):
    return {"frame": 0, "shape": [0.0] * int(model.num_shape), "pose": np.zeros((int(model.num_joints), 3)).tolist(),
            "translation": [0.0, 0.0, 1.0], "iou": {c: 0.9 for c in CAMS}, "mean_iou": 0.9, "mode": "tracking",
            "cameras": CAMS, "shape_source": "fitted", "model": model.fingerprint}


@pytest.mark.parametrize("edit,pattern", [
    (lambda p: "{", r"params\.json: unreadable params\.json \(JSONDecodeError\)"),
    (lambda p: "[]", r"params\.json: not a params\.json of warpfit fit \(a JSON array"),
    (lambda p: "null", r"a JSON null, not an object"),
    (lambda p: {**p, "shape": [0.0, 0.0]}, r"corrupt params\.json: 'shape' is of shape \(2,\), expected .* \(\d+,\)"),
    (lambda p: {**p, "pose": "x"}, r"corrupt params\.json: 'pose' is not numbers"),
    (lambda p: {k: v for k, v in p.items() if k != "translation"}, r"'translation' is missing"),
    (lambda p: {**p, "translation": [0, float("nan"), 1]}, r"'translation' is not finite"),
    (lambda p: {**p, "mean_iou": "high"}, r"'mean_iou' and 'iou' must be numbers"),
])
def test_corrupt_params_json_on_resume(tmp_path, edit, pattern):
    import warpfit
    from warpfit.body.model import BodyModel

    cap, out, model = _capture(tmp_path), tmp_path / "out", BodyModel.load()
    d = _fake_frame(out, 0, CAMS)
    doc = edit(_params(model))
    (d / "params.json").write_text(doc if isinstance(doc, str) else json.dumps(doc))
    t = time.perf_counter()
    with pytest.raises(InputError, match=pattern) as info:
        warpfit.fit(str(cap), out=out, resume=True, device="cpu", progress=False, camera_check=False, model=model)
    assert time.perf_counter() - t < LIMIT_S
    assert str(d / "params.json") in str(info.value)
    assert f"delete the frame folder {d} (it is fitted again) or rerun without --resume" in str(info.value)
    assert "argument" not in str(info.value) and not (out / LOCK_FILE).exists()


# --- cameras at one centre ----------------------------------------------------------------------------------
def test_cameras_at_one_centre_named_at_calibration_read(tmp_path, capsys):
    from warpfit.cli import main

    cases = Path(__file__).resolve().parent / "bad_inputs" / "cases"
    t = time.perf_counter()
    assert main(["cameras", str(cases / "identical_extrinsics")]) == 2
    assert time.perf_counter() - t < LIMIT_S
    _one_line(capsys.readouterr().err, r"cameras\.json: cameras 'cam01' and 'cam02' have identical extrinsics \(R and "
                                       r"t\): a copied extrinsic\? Each camera needs its own R and t")
    assert main(["cameras", str(cases / "same_camera_centre")]) == 2
    _one_line(capsys.readouterr().err, r"'cam00' and 'cam03' have the same centre \(\d.* mm apart\)")
    assert main(["cameras", str(cases / "frames_absent")]) == 0  # the clean rig passes


# --- videos: the header before any decoding -----------------------------------------------------------------
def _avi(path: Path, n=3, w=64, h=48):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (w, h))
    if not writer.isOpened():
        pytest.skip("this OpenCV cannot write MJPG .avi")
    for i in range(n):
        writer.write(np.full((h, w, 3), 40 * i, np.uint8))
    writer.release()
    return path


def _claim_frames(path: Path, count: int) -> None:
    """Rewrite an AVI's frame counts (main header and stream header) to ``count``."""
    import struct

    data = bytearray(path.read_bytes())
    avih, strh = data.find(b"avih"), data.find(b"strh")
    struct.pack_into("<I", data, avih + 8 + 16, count)
    struct.pack_into("<I", data, strh + 8 + 32, count)
    path.write_bytes(bytes(data))


def test_video_headers_checked_before_decoding(tmp_path, monkeypatch):
    from warpfit.capture import frames
    from warpfit.capture.frames import VideoReader

    good = _avi(tmp_path / "good.avi")
    assert VideoReader(good).count == 3
    bad = _avi(tmp_path / "claims.avi")
    _claim_frames(bad, 4_000_000_000)
    fifo = tmp_path / "fifo.avi"
    os.mkfifo(fifo)
    (tmp_path / "junk.mp4").write_bytes(b"not a video " * 10)
    (tmp_path / "empty.mp4").write_bytes(b"")
    cases = [(bad, r"claims\.avi: the video's header says 4000000000 frames in a \d+-byte file"),
             (fifo, r"fifo\.avi: the video is a FIFO \(named pipe\), not a regular file"),
             (tmp_path / "junk.mp4", r"junk\.mp4: cannot open the video"),
             (tmp_path / "empty.mp4", r"empty\.mp4: empty video file"),
             (tmp_path / "none.mp4", r"none\.mp4: video file does not exist")]
    for path, pattern in cases:
        t = time.perf_counter()
        with pytest.raises(InputError, match=pattern):
            VideoReader(path)
        assert time.perf_counter() - t < LIMIT_S
    monkeypatch.setattr(frames, "MAX_VIDEO_PIXELS", 1000)
    with pytest.raises(InputError, match=r"good\.avi: the video's header says 64x48 pixels a frame, more than"):
        VideoReader(good)


def test_frames_past_the_end_said(tmp_path):
    from warpfit.capture.frames import parse_frames

    with pytest.warns(UserWarning, match=r"'0:100' reaches past the last frame \(11\): using the 12 frame\(s\)"):
        assert parse_frames("0:100", range(12)) == list(range(12))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert parse_frames("0:12", range(12))[-1] == 11 and parse_frames("3:", range(12))[0] == 3
    with pytest.raises(InputError, match=r"frame 50 is not in this capture \(it has 12 frames, 0\.\.11\)"):
        parse_frames("50", range(12))


def test_video_capture_with_a_fifo_or_a_lying_header_refused_at_open(tmp_path):
    from test_reliability import CLEAN

    cap = tmp_path / "cap"
    (cap / "videos").mkdir(parents=True)
    shutil.copy(CLEAN / "cameras.json", cap / "cameras.json")
    for c in CAMS[:3]:
        _avi(cap / "videos" / f"{c}.avi", w=64, h=64)
    os.mkfifo(cap / "videos" / "cam03.avi")
    t = time.perf_counter()
    with pytest.raises(InputError, match=r"videos/cam03\.avi: the video is a FIFO"):
        Capture.open(cap, masks="median")
    (cap / "videos" / "cam03.avi").unlink()
    _claim_frames(_avi(cap / "videos" / "cam03.avi", w=64, h=64), 10**9)
    with pytest.raises(InputError, match=r"videos/cam03\.avi: the video's header says 1000000000 frames"):
        Capture.open(cap, masks="median")
    assert time.perf_counter() - t < 2 * LIMIT_S


def test_merge_refused_while_a_run_holds_the_folder(tmp_path, capsys):
    from warpfit.cli import main

    out = tmp_path / "out"
    out.mkdir()
    holder = _hold(out)
    try:
        assert main(["merge", str(out)]) == 2
        _one_line(capsys.readouterr().err, rf"--out {out} is in use by another warpfit run \(pid {holder.pid},")
    finally:
        holder.kill()
        holder.wait()
    assert main(["merge", str(out)]) == 2  # the lock taken over, then the folder's own error
    err = capsys.readouterr().err
    assert f"warpfit: warning: --out {out}: took over the lock of an ended run (pid {holder.pid}" in err
    _one_line(err, r"no complete frame folder")
    assert not (out / LOCK_FILE).exists()
