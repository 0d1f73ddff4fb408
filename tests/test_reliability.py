"""The error boundary and the checks made before any work: special files refused unread, decode bombs refused
from their headers, frame specs never walked, arguments typed at the API entry, the output folder checked (and
recorded) before fitting. Bad inputs: one line, exit 2, under 1 s and 500 MB RSS each."""

import errno
import json
import os
import shlex
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import warpfit.pipeline.run  # noqa: F401  imported once here: the time limits are the inputs', not imports'
from warpfit.cli import main
from warpfit.errors import (
    InputError,
    OutputError,
    ResourceError,
    WarpfitError,
    as_warpfit_error,
    boundary,
)

CLEAN = Path(__file__).resolve().parent / "bad_inputs" / "cases" / "frames_absent"  # a clean 4-camera capture
LIMIT_S, LIMIT_RSS_MB = 1.0, 500

# a child that runs the CLI on each argv list given (as JSON) and reports, per run, its exit status, the time main()
# took and the peak RSS so far (a peak only grows: each figure bounds that run and every run before it)
CHILD = textwrap.dedent("""
    import json, resource, sys, time
    import warpfit.capture.folder, warpfit.commands.fit, warpfit.pipeline.run  # imports are not the inputs' cost
    import warpfit.runtime
    warpfit.runtime.warp()  # nor Warp's (imported where the device is resolved, before the output folder's checks)
    from warpfit.cli import main
    for argv in json.loads(sys.argv[1]):
        t = time.perf_counter()
        status = main(argv)
        dt = time.perf_counter() - t
        try:  # this process's own peak (getrusage keeps a forking parent's peak across exec)
            rss = next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM")) / 1024
        except (OSError, StopIteration):
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(json.dumps({"status": status, "s": dt, "rss_mb": rss}), file=sys.__stdout__, flush=True)
        print("---", file=sys.stderr, flush=True)
""")


def _capture(tmp_path) -> Path:
    cap = tmp_path / "cap"
    shutil.copytree(CLEAN, cap)
    return cap


def _children(argvs, timeout=60):
    """[(report, stderr)] of the CLI run on each argv list in one fresh interpreter (a hang fails at timeout)."""
    proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(argvs)], capture_output=True, text=True,
                          timeout=timeout, check=False)
    reports = [json.loads(line) for line in proc.stdout.strip().splitlines() if line.startswith("{")]
    errs = proc.stderr.split("---\n")
    assert len(reports) == len(argvs), proc.stderr
    return list(zip(reports, errs))


def _child(argv, timeout=60):
    return _children([argv], timeout)[0]


def _one_line(err: str, pattern: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("warpfit: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    import re

    assert re.search(pattern, lines[0]), lines[0]
    return lines[0]


def _fast_and_small(report, err, pattern):
    assert report["status"] == 2, err
    _one_line(err, pattern)
    assert report["s"] < LIMIT_S, report
    assert report["rss_mb"] < LIMIT_RSS_MB, report


# --- special files, refused without reading them ------------------------------------------------------------
def _fifo(cap):
    p = cap / "masks" / "cam01" / "000000.png"
    p.unlink()
    os.mkfifo(p)


def _dev_zero(cap):
    p = cap / "masks" / "cam02" / "000000.png"
    p.unlink()
    p.symlink_to("/dev/zero")


def _bomb(w, h):
    def apply(cap):
        sys.path.insert(0, str(CLEAN.parent.parent))
        from make_corpus import _png_size

        _png_size(cap / "masks" / "cam03" / "000000.png", w, h)
    return apply


def _deep_json(cap):
    (cap / "cameras.json").write_text("[" * 100000 + "]" * 100000)


BATCH = [  # (name, how the capture is broken, the one line it must give)
    ("fifo", _fifo, r"cam01/000000\.png: the mask is a FIFO"),
    ("dev_zero", _dev_zero, r"cam02/000000\.png: the mask is a device \(a link to /dev/zero\)"),
    ("bomb_60000", _bomb(60000, 60000), r"cam03/000000\.png.*header says 60000x60000 pixels"),
    ("bomb_30000", _bomb(30000, 30000), r"cam03/000000\.png.*header says 30000x30000 pixels"),
    ("bomb_9000", _bomb(9000, 9000), r"cam03/000000\.png.*expects 64x64 .*9000x9000"),
    ("deep_json", _deep_json, r"cameras\.json: JSON nested too deeply"),
]


def test_special_files_and_bombs_refused_unread(tmp_path):
    """A mask that is a FIFO or a link to /dev/zero is refused without reading it; a PNG whose header promises a
    huge image is refused before it is decoded; a 100 000-deep JSON in one line: each under 1 s and 500 MB."""
    argvs = []
    for name, breaks, _ in BATCH:
        cap = _capture(tmp_path / name)
        breaks(cap)
        argvs.append(["fit", str(cap), "--out", str(tmp_path / name / "out"), "--device", "cpu", "--no-progress"])
    for (name, _, pattern), (report, err) in zip(BATCH, _children(argvs, timeout=60)):
        _fast_and_small(report, err, pattern)


def test_oversized_file_refused_before_reading(tmp_path, monkeypatch):
    from warpfit.capture import media

    cap = _capture(tmp_path)
    monkeypatch.setattr(media, "MAX_IMAGE_BYTES", 100)
    with pytest.raises(InputError, match=r"000000\.png: the mask is .* MiB, more than"):
        media.check_regular_file(cap / "masks" / "cam00" / "000000.png", "mask", media.MAX_IMAGE_BYTES)


def test_mask_size_change_at_frame_1_found_at_open(tmp_path):
    """Every frame's header is read at open: the bad frame 1 stops the run before frame 0 is fitted."""
    from warpfit.capture.folder import Capture
    from warpfit.fileio import write_png

    cap = _capture(tmp_path)
    for c in ("cam00", "cam01", "cam02", "cam03"):
        for f in range(1, 200):
            shutil.copy(cap / "masks" / c / "000000.png", cap / "masks" / c / f"{f:06d}.png")
    write_png(cap / "masks" / "cam02" / "000150.png", np.zeros((48, 64), np.uint8))
    t = time.perf_counter()
    with pytest.raises(InputError, match=r"cam02/000150\.png: camera 'cam02' expects 64x64 but the mask is 64x48"):
        Capture.open(cap)
    assert time.perf_counter() - t < LIMIT_S
    (cap / "masks" / "cam02" / "000150.png").unlink()
    shutil.copy(cap / "masks" / "cam02" / "000000.png", cap / "masks" / "cam02" / "000150.png")
    t = time.perf_counter()
    Capture.open(cap)  # 800 files pre-scanned
    assert time.perf_counter() - t < LIMIT_S


# --- frame specs and camera lists ---------------------------------------------------------------------------
def test_frame_spec_never_walks_the_range():
    from warpfit.capture.frames import parse_frames

    t = time.perf_counter()
    assert parse_frames("0:1000000000000", range(5)) == [0, 1, 2, 3, 4]
    assert parse_frames("1:1000000000000:2", range(5)) == [1, 3]
    with pytest.raises(InputError, match="selects no frame"):
        parse_frames("10:1000000000000", range(5))
    assert time.perf_counter() - t < 0.01
    with pytest.raises(InputError, match=r"argument '--frames': frame 7 is not in this capture"):
        parse_frames("7", range(5))
    with pytest.raises(InputError, match=r"expects e\.g\."):
        parse_frames("1:2:3:4", range(5))


def test_masks_command_huge_frame_range(tmp_path):
    """``warpfit masks --frames 0:1000000000000`` on a capture of colour images: the frames it has, at once."""
    import cv2

    cap = _capture(tmp_path)
    for c in ("cam00", "cam01", "cam02", "cam03"):
        (cap / "images" / c).mkdir(parents=True)
        (cap / "background").mkdir(exist_ok=True)
        img = np.full((64, 64, 3), 90, np.uint8)
        cv2.imwrite(str(cap / "background" / f"{c}.png"), img)
        img[20:40, 25:40] = 200
        cv2.imwrite(str(cap / "images" / c / "000000.png"), img)
    shutil.rmtree(cap / "masks")
    report, err = _child(["masks", str(cap), "--frames", "0:1000000000000", "--sheet-frames", "0"])
    assert report["status"] == 0, err
    assert report["s"] < LIMIT_S and report["rss_mb"] < LIMIT_RSS_MB, report
    assert (cap / "masks" / "cam00" / "000000.png").is_file()


# --- the API entry: argument types --------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs,pattern", [
    ({"cameras": 5}, r"argument 'cameras' expects"),
    ({"out": 5}, r"argument 'out' expects"),
    ({"device": 12345}, r"argument 'device' expects"),
    ({"frames": 2.5}, r"argument 'frames' expects"),
    ({"frames": [0, "1"]}, r"argument 'frames' expects a list of ints"),
    ({"resume": "yes"}, r"argument 'resume' expects True or False"),
    ({"model": "smpl"}, r"argument 'model' expects"),
    ({"fit_options": {"bogus": 1}}, r"option 'fit_options' has unknown key\(s\) bogus"),
    ({"out": ""}, r"--out is an empty path"),
    ({"cameras": ","}, r"argument '--cameras' expects comma-separated camera names"),
])
def test_fit_arguments_checked_before_work(tmp_path, kwargs, pattern):
    import warpfit

    cap = _capture(tmp_path)
    t = time.perf_counter()
    with pytest.raises(InputError, match=pattern):
        warpfit.fit(str(cap), **kwargs)
    assert time.perf_counter() - t < LIMIT_S


def test_fit_capture_argument_type():
    import warpfit

    with pytest.raises(InputError, match=r"argument 'capture_or_path' expects"):
        warpfit.fit(5)


# --- the boundary: OS, decode, memory and parse failures as one WarpfitError --------------------------------
@pytest.mark.parametrize("exc,cls,pattern", [
    (OSError(errno.ENOSPC, "No space left on device", "/data/out/000000/body.ply"), OutputError,
     r"/data/out/000000/body\.ply: no space left on the device.*\(ENOSPC\)"),
    (OSError(errno.EROFS, "Read-only file system", "/mnt/ro/x"), OutputError, r"/mnt/ro/x: read-only file system"),
    (PermissionError(errno.EACCES, "Permission denied", "/root/x"), InputError, r"/root/x: permission denied"),
    (NotADirectoryError(errno.ENOTDIR, "Not a directory", "/a/file/b"), InputError, r"/a/file/b: a part of the path is a file"),
    (MemoryError(), ResourceError, r"out of memory"),
    (RecursionError("maximum recursion depth exceeded"), ResourceError, r"nests too deeply"),
    (UnicodeDecodeError("utf-8", b"ab\xff", 2, 3, "invalid start byte"), InputError, r"not UTF-8 \(invalid start byte at byte 2"),
    (json.JSONDecodeError("Expecting value", "{x", 1), InputError, r"invalid JSON at line 1 column 2"),
])
def test_failures_become_warpfit_errors(exc, cls, pattern):
    import re

    err = as_warpfit_error(exc)
    assert isinstance(err, cls) and isinstance(err, WarpfitError)
    assert re.search(pattern, str(err)) and "\n" not in str(err), str(err)


def test_cv2_error_becomes_a_warpfit_error():
    import cv2

    try:
        cv2.resize(np.zeros((0, 0), np.uint8), (4, 4))
    except cv2.error as exc:
        err = as_warpfit_error(exc)
    assert isinstance(err, InputError) and "OpenCV" in str(err)


def test_bugs_keep_their_traceback():
    assert as_warpfit_error(KeyError("x")) is None
    assert as_warpfit_error(ZeroDivisionError()) is None


@pytest.mark.parametrize("exc,pattern", [
    (OSError(errno.ENOSPC, "No space left on device", "/out/x.ply"), r"/out/x\.ply: no space left"),
    (MemoryError(), r"out of memory"),
    (RecursionError(), r"nests too deeply"),
])
def test_cli_one_line_exit_2(monkeypatch, capsys, tmp_path, exc, pattern):
    from warpfit.commands import cameras

    def boom(args):
        raise exc

    monkeypatch.setattr(cameras, "run", boom)
    assert main(["cameras", str(tmp_path)]) == 2
    _one_line(capsys.readouterr().err, pattern)


def test_cli_bug_still_raises(monkeypatch, tmp_path):
    from warpfit.commands import cameras

    monkeypatch.setattr(cameras, "run", lambda args: {}["missing"])
    with pytest.raises(KeyError):
        main(["cameras", str(tmp_path)])


def test_fit_boundary(monkeypatch, tmp_path):
    """An OS or memory failure inside warpfit.fit leaves as a WarpfitError, its cause chained."""
    import warpfit
    from warpfit.pipeline import run

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "out" / "x"))

    monkeypatch.setattr(run, "resolve_device", full)
    with pytest.raises(OutputError, match=r"no space left") as info:
        warpfit.fit(str(_capture(tmp_path)), out=tmp_path / "out")
    assert isinstance(info.value.__cause__, OSError)
    monkeypatch.setattr(run, "resolve_device", lambda d: (_ for _ in ()).throw(MemoryError()))
    with pytest.raises(ResourceError):
        next(warpfit.fit_iter(str(_capture(tmp_path / "b"))))


def test_boundary_keeps_generators_lazy_and_closable():
    seen = []

    @boundary
    def gen():
        try:
            yield 1
            yield 2
        finally:
            seen.append("closed")

    g = gen()
    assert next(g) == 1
    g.close()
    assert seen == ["closed"]


def test_broken_pipe_exits_quietly(tmp_path):
    code = textwrap.dedent("""
        import sys
        from warpfit.commands import cameras
        def spam(args):
            for _ in range(100000):
                print("x" * 100)
            return 0
        cameras.run = spam
        from warpfit.cli import main
        sys.exit(main(["cameras", "."]))
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.read(10)
    proc.stdout.close()  # the reader goes away, as `| head` does
    err = proc.stderr.read().decode()
    proc.wait(timeout=30)
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert proc.returncode == 141


def test_check_json_destination_checked_first(tmp_path, capsys):
    cap = _capture(tmp_path)
    t = time.perf_counter()
    assert main(["check", str(cap), "--device", "cpu", "--json", str(cap / "cameras.json" / "r.json")]) == 2
    assert time.perf_counter() - t < LIMIT_S
    _one_line(capsys.readouterr().err, r"argument '--json': cannot write .*cameras\.json/r\.json")


# --- the output folder, before any work ---------------------------------------------------------------------
def test_out_folder_checks(tmp_path):
    from warpfit.capture.folder import Capture
    from warpfit.output.files import check_out_folder

    cap = Capture.open(_capture(tmp_path))
    with pytest.raises(OutputError, match="empty path"):
        check_out_folder("", cap)
    with pytest.raises(OutputError, match="is a file"):
        check_out_folder(cap.root / "cameras.json", cap)
    with pytest.raises(OutputError, match="lies under the file"):
        check_out_folder(cap.root / "cameras.json" / "a" / "b", cap)
    with pytest.raises(OutputError, match="system folder /proc"):
        check_out_folder("/proc/self/out", cap)
    with pytest.raises(OutputError, match="system folder /sys"):
        check_out_folder("/sys/warpfit", cap)
    out = check_out_folder(tmp_path / "a" / "out", cap)
    assert out.is_dir() and not [p for p in out.iterdir() if p.name != "warpfit-run.json"]  # probe removed


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only-permission folders")
def test_out_folder_without_permission(tmp_path):
    from warpfit.capture.folder import Capture
    from warpfit.output.files import check_out_folder

    cap = Capture.open(_capture(tmp_path))
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="not writable"):
            check_out_folder(locked / "out", cap)
    finally:
        locked.chmod(0o700)


def _in_namespace(script: str, timeout=60):
    """Run a shell script as root of a new user + mount namespace (tmpfs mounts without privileges), or None."""
    if shutil.which("unshare") is None:
        return None
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                           capture_output=True, check=False)
    if probe.returncode != 0:
        return None
    return subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=timeout,
                          check=False)


@pytest.mark.parametrize("setup,pattern", [
    ("", r"MB free but 1 frame\(s\) need about"),  # the estimate refuses a tiny disk
    ("head -c 1M /dev/zero > $D/fill 2>/dev/null;", r"is on a full disk"),  # a full one refuses the probe
    ("mount -o remount,ro $D;", r"is on a read-only file system"),
])
def test_out_folder_on_small_full_or_read_only_tmpfs(tmp_path, setup, pattern):
    cap = _capture(tmp_path)
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    argv = ["fit", str(cap), "--out", f"{mnt}/out", "--device", "cpu", "--no-progress"]
    script = (f"D={mnt}; mount -t tmpfs -o size=256k tmpfs $D && {setup} "
              f"{shlex.quote(sys.executable)} -c {shlex.quote(CHILD)} {shlex.quote(json.dumps([argv]))}")
    proc = _in_namespace(script)
    if proc is None:
        pytest.skip("no unprivileged tmpfs mount here (unshare -rm refused)")
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(reports) == 1, proc.stderr
    _fast_and_small(reports[0], proc.stderr, pattern)


def test_resume_refuses_another_captures_results(tmp_path):
    import warpfit
    from warpfit.capture.folder import Capture
    from warpfit.output.files import RUN_RECORD, check_out_folder

    a = _capture(tmp_path / "a")
    b = _capture(tmp_path / "b")
    doc = json.loads((b / "cameras.json").read_text())
    doc["cameras"]["cam00"]["K"][0][0] *= 1.01
    (b / "cameras.json").write_text(json.dumps(doc))
    out = tmp_path / "out"
    check_out_folder(out, Capture.open(a))
    record = json.loads((out / RUN_RECORD).read_text())
    assert record["capture"] == str(a.resolve()) and len(record["fingerprint"]) == 32
    check_out_folder(out, Capture.open(a), resume=True)  # the same capture: resumed
    t = time.perf_counter()
    with pytest.raises(InputError, match=r"holds the results of another capture"):
        warpfit.fit(str(b), out=out, resume=True, device="cpu", progress=False)
    assert time.perf_counter() - t < LIMIT_S
    (out / RUN_RECORD).write_text("{")
    with pytest.raises(InputError, match=r"unreadable run record"):
        check_out_folder(out, Capture.open(a), resume=True)


# --- calibration values -------------------------------------------------------------------------------------
def test_numbers_as_strings_refused_in_every_reader():
    from warpfit.capture.calibration.common import array, distortion, rotation
    from warpfit.errors import CalibrationError

    with pytest.raises(CalibrationError, match=r"cam: K must be numbers but has '1'"):
        array("cam", "K", [["1", 0, 0], [0, 1, 0], [0, 0, 1]], (3, 3))
    with pytest.raises(CalibrationError, match=r"dist must be numbers but has True"):
        distortion("cam", "dist", [True, 0, 0, 0])
    with pytest.raises(CalibrationError, match=r"R must be numbers"):
        rotation("cam", "R", ["0.1", 0, 0])
    assert array("cam", "K", np.eye(3), (3, 3)).shape == (3, 3)
