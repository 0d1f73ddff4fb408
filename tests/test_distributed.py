"""Fits on a Dask cluster (warpfit.pipeline.distributed): a 2-process LocalCluster against the serial run (chunks
started from the previous chunk, or from the spine), a worker killed mid-chunk, a 4-capture batch from the CLI on
--workers 2, warpfit merge. The expensive stages are deterministic stand-ins
(installed in every worker by a plugin), so the tests check the scheduling, the state handed between pieces and
the files in seconds."""

import json
import os
import signal
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed: pip install "
                                                        "'warpfit[dask]'")

import warpfit
from warpfit.pipeline.distributed import fit_distributed, merge_outputs

# the stand-in fits are poor (the pipeline says so) and synthetic captures have no frame rate
pytestmark = pytest.mark.filterwarnings("ignore:.*doubtful fit", "ignore:.*frame rate is unknown")

OPTS = {"hull_resolution": 48, "escape": False, "shape_frames": 2, "evaluate": False, "overlays": False,
        "body_image": False, "skeleton_recarve": False}
FRAME_FILES = ("body.ply", "joints.json", "visual_hull.ply", "hull_skeleton.json")
SLOW = "WARPFIT_TEST_SLOW_FIT"  # seconds each stand-in optimiser call takes (the killed-worker test: time to kill)


# --- stand-ins: each a deterministic function of the frame's masks and its start ---------------------------

def _code(views) -> float:
    m = np.asarray(views.masks, np.float64)
    return float(np.sum(m.mean(axis=(1, 2)) * np.arange(1, len(m) + 1)))


def _records(phases, eq5=0.1):
    return [types.SimpleNamespace(phase=s, stage=s, level=1, smooth_start=2.0, smooth_end=1.0, eq5_start=0.2,
                                  eq5_end=eq5, seconds=0.0) for s in phases]


def _opt(model, views, init=None, **kw):
    time.sleep(float(os.environ.get(SLOW, "0")))
    phases = tuple(kw.get("phases") or kw.get("stages") or ("pose",))
    c = _code(views)
    a, p, t = (np.asarray(x, np.float64).copy() for x in init)
    if any("shape" in s for s in phases):
        a = 0.5 * (a + 0.3 * np.sin(c * np.arange(1, a.size + 1)))
    p = 0.5 * (p + 0.05 * np.sin(c * np.arange(1, p.size + 1)).reshape(p.shape))
    t = t + 0.002 * np.sin(c * np.arange(1, 4))
    return types.SimpleNamespace(shape=a, pose=p, translation=t, eq5=0.1, iou=np.full(len(views.cameras), 0.99),
                                 history=_records(phases))


def _ik(model, skel, views, *, shape=None, fit_shape=True, device=None):
    a = np.zeros(int(model.num_shape)) if shape is None else np.asarray(shape, np.float64)
    pose = np.zeros((int(model.num_joints), 3))
    return (a, pose, np.asarray(skel.translation, np.float64)), {
        "candidate": 0, "candidates": 1, "scores": [0.1], "joints": dict(skel.joints)}


def _skeleton(grid, *, up=None, device=None, **kw):
    from warpfit.body.model import BodyModel

    model = BodyModel.load()
    rest = model.forward(shape=np.zeros(int(model.num_shape)), pose=np.zeros((int(model.num_joints), 3)),
                         translation=np.zeros(3)).canonical_joints
    z, y, x = np.nonzero(grid.occupancy)  # the hull's centre stands for the pelvis
    shift = np.asarray(grid.origin) + np.array([x.mean(), y.mean(), z.mean()]) * grid.voxel_size - rest["pelvis"]
    return types.SimpleNamespace(joints={k: np.asarray(v) + shift for k, v in rest.items()}, translation=shift)


def _sequence(model, frames, *, pyramid, max_iter, device=None, **kw):
    shapes = np.stack([np.asarray(p[0]) for _, p in frames])
    return types.SimpleNamespace(shape=0.5 * shapes.mean(axis=0) + 0.05,
                                 poses=np.stack([np.asarray(p[1]) for _, p in frames]),
                                 translations=np.stack([np.asarray(p[2]) for _, p in frames]),
                                 eq5_start=np.full(len(frames), 0.1), eq5=np.full(len(frames), 0.05))


def install_standins(setattr_=setattr) -> None:
    import warpfit.fitting.optimize as OPT
    import warpfit.fitting.sequence as SEQ
    import warpfit.fitting.skeleton_ik as IK
    import warpfit.hull.frame_skeletons as FS
    from warpfit.pipeline import FitOptions

    for mod, name, fn in ((FS, "frame_skeleton", _skeleton), (IK, "skeleton_ik", _ik), (OPT, "fit_frame", _opt),
                          (SEQ, "fit_sequence", _sequence)):
        setattr_(mod, name, fn)
    # the CLI passes no such options: the workers' defaults for these tests
    if not getattr(FitOptions, "_test_defaults", False):
        build = FitOptions.from_kwargs.__func__
        setattr_(FitOptions, "from_kwargs", classmethod(lambda cls, options: build(cls, {**OPTS, **options})))
        setattr_(FitOptions, "_test_defaults", True)


class StandIns(distributed.WorkerPlugin):
    def setup(self, worker):
        install_standins()


# --- fixtures ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cluster():
    import logging

    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers need not import this test file
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=logging.ERROR) as c, distributed.Client(c) as client:
        client.register_plugin(StandIns(), name="standins")
        yield c, client


@pytest.fixture
def standins(monkeypatch):
    install_standins(lambda obj, name, value: monkeypatch.setattr(obj, name, value, raising=False))


def _capture(root, seed):
    from warpfit.synth import synthesize

    return synthesize(root, cameras=4, size=96, frames=6, seed=seed, motion="walk")


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return _capture(tmp_path_factory.mktemp("walk") / "cap", 11)


@pytest.fixture(scope="module")
def chunked(cluster, capture, tmp_path_factory):
    """The capture fitted in chunks of 2 on the 2 workers: window 0-1, chunk 2-3 (from frame 1), chunk 4-5 (from
    frame 3 of chunk 2-3: the frame rate is unknown, so no spine)."""
    out = tmp_path_factory.mktemp("dist") / "out"
    fit_distributed([capture], out=out, client=cluster[1], chunk=2, device="cpu", progress=False, **OPTS)
    return out


def _numbers(path):
    p = json.loads(Path(path).read_text())
    return [np.asarray(p[k], np.float64) for k in ("shape", "pose", "translation")]


def _frames(out):
    return sorted(d.name for d in Path(out).iterdir() if d.is_dir() and d.name.isdigit())


def _leftovers(out):
    from warpfit.output.files import RUN_RECORD

    return [p for p in Path(out).rglob("*") if (p.name.startswith(".") or p.name.endswith(".tmp"))
            and p.name != RUN_RECORD]


# --- tests -------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def serial(capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "serial"
    with pytest.MonkeyPatch.context() as mp:  # the stand-ins in this process too, as in the workers
        install_standins(lambda obj, name, value: mp.setattr(obj, name, value, raising=False))
        warpfit.fit(capture, device="cpu", out=out, progress=False, **OPTS)
    return out


def _same_files(a, b, frames):
    for f in frames:
        for name in FRAME_FILES:
            assert (a / f / name).read_bytes() == (b / f / name).read_bytes(), (f, name)
        for x, y in zip(_numbers(a / f / "params.json"), _numbers(b / f / "params.json")):
            np.testing.assert_array_equal(x, y)


def test_chunks_started_from_the_chunk_before_equal_the_serial_run(chunked, serial):
    assert _frames(chunked) == _frames(serial) == [f"{f:06d}" for f in range(6)]
    assert _leftovers(chunked) == []
    _same_files(chunked, serial, _frames(serial))  # every frame fitted from the serial run's state
    s, t = (json.loads((d / "summary.json").read_text()) for d in (chunked, serial))
    assert [f["frame"] for f in s["frames"]] == list(range(6)) and s["shape"] == t["shape"]
    assert [f["fitted_by"] for f in s["frames"]] == [f["fitted_by"] for f in t["frames"]]
    assert (chunked / "report.html").is_file()
    seq, ref = np.load(chunked / "sequence.npz"), np.load(serial / "sequence.npz")
    np.testing.assert_array_equal(seq["frames"], ref["frames"])
    np.testing.assert_array_equal(seq["poses"], ref["poses"])


def test_a_chunk_started_from_the_spine_differs_from_the_serial_run_by_design(cluster, capture, serial, tmp_path,
                                                                            capsys):
    out = tmp_path / "spine"
    fit_distributed([capture], out=out, client=cluster[1], chunk=2, spine_stride=2, device="cpu", **OPTS)
    err = capsys.readouterr().err
    assert "spine 000003 done" in err and "4/4 overall" in err
    assert _frames(out) == _frames(serial) and _leftovers(out) == []
    _same_files(out, serial, [f"{f:06d}" for f in range(4)])  # the window, and the chunk from its last frame
    # frames 4-5 track from frame 3 tracked from frame 1 (the spine at stride 2), not from the tracked frame 3
    for f in ("000004", "000005"):
        a, b = _numbers(out / f / "params.json"), _numbers(serial / f / "params.json")
        np.testing.assert_array_equal(a[0], b[0])  # one shape held throughout
        assert not np.array_equal(a[1], b[1])


def test_the_spine_steps_at_most_the_stride_and_ends_before_each_chunk():
    from warpfit.pipeline.distributed import plan_chunks, plan_spine, spine_stride_of

    frames = list(range(0, 40, 2))
    chunks = plan_chunks(frames, 1, 5)
    assert [c[0] for c in chunks] == [4, 14, 24, 34]
    assert plan_spine(frames, 1, chunks, 3) == [[6, 12], [16, 22], [26, 32]]
    assert plan_spine(frames, 1, chunks, 9) == [[12], [22], [32]]
    assert [spine_stride_of(types.SimpleNamespace(fps=r)) for r in (None, 24.0, 30.0, 50.0, 100.0)] == [1, 1, 1, 2, 4]


def test_a_worker_killed_mid_chunk_still_gives_complete_outputs(cluster, capture, chunked, tmp_path):
    client = cluster[1]
    out = tmp_path / "out"
    killed = {}

    def kill_when_a_chunk_is_halfway():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            for d in (out / ".chunks").glob("*"):
                first = d.name.split("-")[0]
                if (d / first / "params.json").exists():  # its first frame written, the next one under way
                    pids = client.run(os.getpid)
                    for addr, keys in client.processing().items():
                        if any(str(k).startswith(f"chunk-out-{int(first)}-") for k in keys):
                            os.kill(pids[addr], signal.SIGKILL)
                            killed[d.name] = addr
                    break
            time.sleep(0.01)

    client.run(os.environ.__setitem__, SLOW, "0.15")  # a restarted worker starts without it
    watcher = threading.Thread(target=kill_when_a_chunk_is_halfway)
    watcher.start()
    try:
        fit_distributed([capture], out=out, client=client, chunk=2, device="cpu", progress=False, **OPTS)
    finally:
        watcher.join()
        client.run(os.environ.pop, SLOW, None)
    assert killed, "no chunk was caught halfway"
    assert _frames(out) == _frames(chunked) and _leftovers(out) == []
    for f in _frames(out):  # the rerun chunk resumed from the frames it had written: the same numbers
        for name in FRAME_FILES:
            assert (out / f / name).read_bytes() == (chunked / f / name).read_bytes(), (f, name)
    assert len(json.loads((out / "summary.json").read_text())["frames"]) == 6
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed one


def test_resume_refits_only_what_is_missing_and_ends_as_the_run_never_stopped(cluster, chunked, capture, tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(chunked, out)
    for f in ("000003", "000004", "000005"):
        shutil.rmtree(out / f)
    (out / "summary.json").unlink()
    kept = (out / "000002" / "body.ply").stat().st_mtime_ns
    fit_distributed([capture], out=out, client=cluster[1], chunk=2, device="cpu", progress=False, resume=True,
                    **OPTS)
    assert (out / "000002" / "body.ply").stat().st_mtime_ns == kept  # complete: not fitted again
    for f in _frames(chunked):
        for name in FRAME_FILES:
            assert (out / f / name).read_bytes() == (chunked / f / name).read_bytes(), (f, name)
    assert len(json.loads((out / "summary.json").read_text())["frames"]) == 6 and _leftovers(out) == []


def test_cli_batch_of_four_captures_on_two_workers_one_shape_and_merge(capture, tmp_path, capsys, monkeypatch):
    import cloudpickle

    import warpfit.pipeline.distributed as D
    from warpfit.cli import main
    from warpfit.synth import synthesize

    start = D.start_client

    def with_standins(*args, **kw):  # the embedded LocalCluster of --workers 2, its workers given the stand-ins
        client = start(*args, **kw)
        client.register_plugin(StandIns(), name="standins")
        return client

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    monkeypatch.setattr(D, "start_client", with_standins)
    # the shape capture: the most cameras (5), though given third
    caps = [capture] + [synthesize(tmp_path / n, cameras=c, size=64, frames=3, seed=s, motion="walk")
                        for n, c, s in (("cap2", 3, 12), ("cap3", 5, 13), ("cap4", 3, 14))]
    out = tmp_path / "batch"
    rc = main(["fit", *map(str, caps), "--out", str(out), "--frames", "0,1,2", "--workers", "2", "--chunk", "1",
               "--device", "cpu", "--hull-resolution", "48", "--escape", "never", "--shape-frames", "2"])
    assert rc == 0
    err = capsys.readouterr().err
    # pieces: cap3 window 0-1 + chunk 2; cap, cap2, cap4 first frame + chunk 1 + chunk 2 (from chunk 1's frame)
    for line in ("cap3: shape window 000000-000001 done", "cap3: chunk 000002-000002 done (2/2 of this capture",
                 "cap: first frame 000000 done", "cap: chunk 000002-000002 done (3/3 of this capture",
                 "cap2: chunk 000001-000001 done", "cap4: first frame 000000 done", "/11 overall"):
        assert line in err, line
    assert "11/11 overall" in err
    summaries = {n: json.loads((out / n / "summary.json").read_text()) for n in ("cap", "cap2", "cap3", "cap4")}
    assert [len(s["frames"]) for s in summaries.values()] == [3, 3, 3, 3]
    shape = summaries["cap3"]["shape"]
    for n, s in summaries.items():  # cap3's window shape, held in every frame of every capture
        assert s["shape"] == shape and (out / n / "report.html").is_file() and _leftovers(out / n) == []
        assert {tuple(json.loads((out / n / f"{f['frame']:06d}" / "params.json").read_text())["shape"])
                for f in s["frames"]} == {tuple(shape)}
    # warpfit merge rebuilds the same summary from the frame folders
    (out / "cap" / "summary.json").unlink()
    (out / "cap" / "sequence.npz").unlink()
    assert main(["merge", str(out / "cap")]) == 0
    again = json.loads((out / "cap" / "summary.json").read_text())
    assert [f["mean_iou"] for f in again["frames"]] == [f["mean_iou"] for f in summaries["cap"]["frames"]]
    assert (out / "cap" / "sequence.npz").is_file()


def test_a_given_shape_runs_no_window_and_is_held_in_every_chunk(cluster, chunked, capture, tmp_path):
    out = tmp_path / "given"
    fit_distributed([capture], "0:3", out=out, client=cluster[1], chunk=2, device="cpu", progress=False,
                    **{**OPTS, "shape": str(chunked / "summary.json")})
    given = json.loads((chunked / "summary.json").read_text())["shape"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["shape"] == summary["options"]["shape"] == given
    assert [f["fitted_by"] for f in summary["frames"]] == ["full", "tracked", "tracked"]
    for f in range(3):
        p = json.loads((out / f"{f:06d}" / "params.json").read_text())
        assert p["shape"] == given and p["shape_source"] == "given"


def test_a_piece_writes_its_frame_folders_and_no_summary(standins, capture, tmp_path):
    from warpfit.pipeline.run import fit_iter

    for write, out in ((False, tmp_path / "piece"), (True, tmp_path / "run")):  # the run: the negative control
        list(fit_iter(capture, "0", device="cpu", out=out, progress=False, write_summary=write, **OPTS))
        assert (out / "000000" / "params.json").is_file()
        assert [(out / n).exists() for n in ("summary.json", "report.html", "sequence.npz")] == [write] * 3


def test_merge_refuses_a_folder_without_frames(tmp_path):
    from warpfit.errors import InputError

    with pytest.raises(InputError, match="no complete frame folder"):
        merge_outputs(tmp_path)


@pytest.mark.parametrize("flags, message", [(["--chunk", "0"], "--chunk expects"),
                                            (["--chunk", "2", "--spine-stride", "0"], "--spine-stride expects"),
                                            (["--spine-stride", "x"], "--spine-stride expects"),
                                            (["--workers", "0"], "--workers expects")])
def test_cli_bad_flags_exit_2_with_one_line(capture, tmp_path, capsys, flags, message):
    from warpfit.cli import main

    assert main(["fit", str(capture), "--out", str(tmp_path / "o"), "--no-progress", *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warpfit: error:") and message in err[0]
