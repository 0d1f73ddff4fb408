"""Many captures and long sequences on a Dask cluster (``pip install 'warpfit[dask]'``): ``warpfit fit CAPTURE...
--workers N`` (an embedded ``LocalCluster``), ``--scheduler tcp://host:8786`` (an existing cluster), ``--chunk N``.

How the work is cut (every piece is one :func:`warpfit.fit` call on a worker, a Dask future; retried elsewhere
when its worker dies):

1. the shape window: the first capture's frames up to its last shape-window frame, run serially as
   ``warpfit fit`` runs them (skipped when the shape is given: ``shape=`` / ``--shape-from``); its shape is held
   fixed (``shape=``) for every other frame of every capture (many captures of one subject);
2. seeds: the frame just before each chunk that has no fitted neighbour yet, fitted on its own with that shape
   (the first-frame pipeline, pose only) into OUT/.seeds/;
3. chunks of ``chunk`` frames, in parallel, each started warm (``start=``) from the frame before it: the last
   window frame, else its seed. A chunk is written into OUT/.chunks/<a>-<b>/ and its frame folders moved into OUT
   when it ends (each frame written once); a chunk run again (its worker died, or ``resume``) keeps its leading
   frames already complete and tracks on from the last of them, so it ends as a run never stopped;
4. :func:`merge_outputs`: summary.json, report.html and the motion files rebuilt from OUT's complete frames.

Which frames equal a serial ``warpfit fit`` run's, and which differ by design: the window's frames and the first
chunk after it are fitted from the same state as the serial run (the window's last frame, read back from its
params.json at full precision) and equal it to the bit (tests/test_distributed.py) while no frame is lost (a lost
frame is re-initialised with the shape held, where the serial run refits it) and the arithmetic is the same: Dask
workers run with one BLAS thread (OMP_NUM_THREADS=1): a serial run with one too gives the window's real fits to
the bit, one with several ends a few mm away. Every later chunk starts from its seed, a frame fitted from scratch instead of tracked from the frame before
it, so its frames differ from the serial run's. Measured (bench/distributed.py: 8 frames of a 96 px, 4-camera walk,
chunks of 3): the window 2 mm mean vertex distance (threads), the first chunk 19-46 mm (lost frames, shape held),
the seeded chunk 240-350 mm, its seed in another arm basin (mean IoU 0.79-0.81 against 0.83-0.87). Each frame's
params.json says ``shape_source`` "given" for chunk frames and "fitted" for the window's.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import read_shape
from ..output import files
from ..output.motion import read_motion, stored_settings, write_motion
from ..output.report import build_summary, write_report
from .options import FitOptions
from .records import FrameSummary
from .run import fit_iter, frames_of, open_capture

CHUNKS, SEEDS = ".chunks", ".seeds"  # OUT's work folders (hidden: not frame folders)
RETRIES = 2  # a piece whose worker raised (or died, Dask's allowed-failures) is run again elsewhere this often


def _client_module():
    try:
        import distributed
    except ImportError:
        raise InputError("--workers / --scheduler / --chunk and several captures run on Dask: "
                         "pip install 'warpfit[dask]'") from None
    return distributed


def start_client(workers=None, scheduler=None, device=None):
    """A ``distributed.Client``: joined to ``scheduler`` (an address), else on an embedded LocalCluster of
    ``workers`` processes with one thread each (with a CUDA ``device`` and no ``workers``: one per visible GPU)."""
    distributed = _client_module()
    if scheduler is not None:
        return distributed.Client(scheduler)
    if workers is None and str(device or "").startswith("cuda"):
        from ..runtime import warp

        workers = max(1, warp().get_cuda_device_count())
    n = 1 if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"--workers expects a whole number >= 1 but got {workers!r}")
    import logging

    cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=logging.ERROR)
    return distributed.Client(cluster)  # closed with its cluster by fit_distributed


def plan_chunks(frame_list, window_end: int | None, chunk: int | None) -> list[list[int]]:
    """The frames after the window (index ``window_end``, None: no window) cut into runs of ``chunk`` frames
    (None: one run)."""
    rest = frame_list if window_end is None else frame_list[window_end + 1:]
    size = len(rest) if chunk is None else int(chunk)
    return [rest[i:i + size] for i in range(0, len(rest), max(1, size))]


def fit_distributed(captures, frames=None, *, out, client=None, workers=None, scheduler=None, chunk=None,
                    device=None, resume: bool = False, independent: bool = False, cameras=None, retries=RETRIES,
                    progress=True, capture_options=None, **options) -> list[Path]:
    """Fit several captures (of one subject) and/or a long sequence in chunks on Dask; returns the output folders.

    captures: capture folders; out: the output folder (several captures: OUT/<capture folder name>/ each);
    client: a ``distributed.Client`` (else one from ``workers`` / ``scheduler``, :func:`start_client`);
    chunk: frames per chunk (None: one chunk per capture); retries: runs of a failed piece elsewhere;
    progress: one line on stderr per finished piece; other arguments as :func:`warpfit.fit`.
    """
    opts = FitOptions.from_kwargs(options)
    if chunk is not None and (not isinstance(chunk, (int, np.integer)) or int(chunk) < 1):
        raise InputError(f"--chunk expects a whole number >= 1 but got {chunk!r}")
    captures = [Path(c) for c in captures]
    if not captures:
        raise InputError("fit: no capture given")
    outs = _out_folders(captures, Path(out))
    capture_options = dict(capture_options or {})
    if isinstance(opts.shape, Path):  # a --shape-from file: read once here, the coefficients go to the workers
        from ..body.model import BodyModel

        options["shape"] = read_shape(opts.shape, BodyModel.load())
        opts = opts.replace(shape=options["shape"])
    own = client is None
    client = start_client(workers, scheduler, device) if own else client
    distributed = _client_module()
    try:
        jobs = _submit(client, captures, outs, frames, chunk, device, resume, independent, cameras, retries,
                       capture_options, options)
        total = sum(len(j["pieces"]) for j in jobs)
        pieces = distributed.as_completed([p for j in jobs for p in j["pieces"]])
        for done, fut in enumerate(pieces, 1):
            res = fut.result()  # a piece that failed after its retries raises here
            if progress:
                j = next(j for j in jobs if fut in j["pieces"])
                j["done"] += 1
                print(f"warpfit: {j['name']}: {res['what']} done ({j['done']}/{len(j['pieces'])} of this capture, "
                      f"{done}/{total} overall, {res['seconds']:.0f} s)", file=sys.stderr, flush=True)
        for j in jobs:
            shape = j["shape"].result() if hasattr(j["shape"], "result") else j["shape"]
            merge_outputs(j["out"], shape=_shape_of(shape), options=opts.as_dict(), capture=j["capture"])
            shutil.rmtree(j["out"] / SEEDS, ignore_errors=True)
            shutil.rmtree(j["out"] / CHUNKS, ignore_errors=True)
    finally:
        if own:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()
    return [j["out"] for j in jobs]


def _out_folders(captures, out: Path) -> list[Path]:
    if len(captures) == 1:
        return [out]
    names = [c.resolve().name for c in captures]
    seen = Counter()
    result = []
    for n in names:
        seen[n] += 1
        result.append(out / (n if seen[n] == 1 else f"{n}-{seen[n]}"))
    return result


def _submit(client, captures, outs, frames, chunk, device, resume, independent, cameras, retries, copts, options):
    """The Dask futures of every piece, per capture."""
    opts = FitOptions.from_kwargs(options)
    common = {"cameras": cameras, "device": device, "capture_options": copts}
    shape_fut = None if opts.shape is not None or independent else "window"
    jobs = []
    for i, (cap, out) in enumerate(zip(captures, outs)):
        capture = open_capture(cap, cameras, **copts)
        frame_list = frames_of(capture, frames)
        out = files.check_out_folder(out, capture, frames=frame_list, resume=resume, overlays=opts.overlays)
        if not resume:
            shutil.rmtree(out / CHUNKS, ignore_errors=True)
            shutil.rmtree(out / SEEDS, ignore_errors=True)
        pieces, window_end, window = [], None, None
        if shape_fut == "window" and i == 0:
            probe = frame_list[::opts.shape_stride][:max(1, opts.shape_frames)]
            window_end = frame_list.index(probe[-1])
            window = client.submit(_fit_window, str(cap), frame_list[:window_end + 1], str(out), resume, options,
                                   common, key=f"window-{out.name}-{time.time_ns()}", retries=retries)
            pieces.append(window)
            shape_fut = window
        shape = opts.shape if shape_fut is None else shape_fut
        for k, part in enumerate(plan_chunks(frame_list, window_end, chunk)):
            prev = frame_list.index(part[0]) - 1
            start = None
            complete = resume and all(files.frame_complete(out / f"{f:06d}") for f in part)
            if not independent and prev >= 0 and not complete:
                if window is not None and prev == window_end:
                    start = window
                else:
                    start = client.submit(_fit_seed, str(cap), frame_list[prev], str(out), shape, options, common,
                                          key=f"seed-{out.name}-{frame_list[prev]}-{time.time_ns()}",
                                          retries=retries)
            pieces.append(client.submit(_fit_chunk, str(cap), part, str(out), start, shape, resume, independent,
                                        options, common, key=f"chunk-{out.name}-{part[0]}-{time.time_ns()}",
                                        retries=retries))
        jobs.append({"name": cap.name, "capture": str(cap.resolve()), "out": out, "pieces": pieces, "done": 0,
                     "shape": shape})
    return jobs


# --- the pieces (run on the workers) -----------------------------------------------------------------------

def _worker_device(device):
    """``device`` on this worker: a bare "cuda" on an embedded LocalCluster is this worker's own GPU."""
    if device != "cuda":
        return device
    try:
        from distributed import get_worker

        name = get_worker().name
    except (ImportError, ValueError):
        return device
    from ..runtime import warp

    count = warp().get_cuda_device_count()
    return f"cuda:{int(name) % count}" if isinstance(name, int) and count > 0 else device


def _run(cap, frame_list, out, common, **kw) -> int:
    """One fit over ``frame_list`` into ``out``, its results dropped as they come (one chunk in memory)."""
    n = 0
    for _ in fit_iter(cap, frame_list, cameras=common["cameras"], device=_worker_device(common["device"]),
                      out=out, progress=False, **common["capture_options"], **kw):
        n += 1
    return n


def _fit_window(cap, frame_list, out, resume, options, common) -> dict:
    """The shape window (the capture's first frames, as warpfit fit runs them); returns its shape and the state
    its last frame hands on."""
    t0 = time.perf_counter()
    _run(cap, frame_list, out, common, resume=resume, **options)
    shape = read_shape(Path(out) / "summary.json")
    return {"what": f"shape window {frame_list[0]:06d}-{frame_list[-1]:06d}", "seconds": time.perf_counter() - t0,
            "shape": shape, "start": str(Path(out) / f"{frame_list[-1]:06d}" / "params.json")}


def _shape_of(shape):
    return shape["shape"] if isinstance(shape, dict) else shape


def _start_of(start):
    return start["start"] if isinstance(start, dict) else start


def _fit_seed(cap, frame, out, shape, options, common) -> dict:
    """A chunk's seed: the frame before it, fitted on its own with the sequence's shape, into OUT/.seeds/."""
    t0 = time.perf_counter()
    seed_dir = Path(out) / SEEDS / f"{frame:06d}"
    _run(cap, [frame], seed_dir, common, resume=True, **{**options, "shape": _shape_of(shape)})
    return {"what": f"seed {frame:06d}", "seconds": time.perf_counter() - t0,
            "start": str(seed_dir / f"{frame:06d}" / "params.json")}


def _fit_chunk(cap, frame_list, out, start, shape, resume, independent, options, common) -> dict:
    """A chunk: fitted into OUT/.chunks/<a>-<b>/, then its frame folders moved into OUT in frame order. Run again
    (its worker died: the work folder exists) or with ``resume``, its frames already complete in OUT go back into
    the work folder and are resumed there, the chunk tracking on from the same start as a run never stopped."""
    t0 = time.perf_counter()
    out = Path(out)
    what = f"chunk {frame_list[0]:06d}-{frame_list[-1]:06d}"
    work = out / CHUNKS / f"{frame_list[0]:06d}-{frame_list[-1]:06d}"
    if resume or work.exists():
        if all(files.frame_complete(out / f"{f:06d}") for f in frame_list):
            shutil.rmtree(work, ignore_errors=True)
            return {"what": what + " (complete)", "seconds": 0.0}
        work.mkdir(parents=True, exist_ok=True)
        for f in frame_list:
            if files.frame_complete(out / f"{f:06d}") and not (work / f"{f:06d}").exists():
                os.replace(out / f"{f:06d}", work / f"{f:06d}")
    kw = {"independent": True} if independent else {"start": _start_of(start), "shape": _shape_of(shape)}
    _run(cap, frame_list, work, common, resume=True,
         **{**options, **{k: v for k, v in kw.items() if v is not None}})
    for f in frame_list:
        dest = out / f"{f:06d}"
        if dest.exists():
            shutil.rmtree(dest)
        os.replace(work / f"{f:06d}", dest)
    shutil.rmtree(work, ignore_errors=True)
    return {"what": what, "seconds": time.perf_counter() - t0}


# --- merging -----------------------------------------------------------------------------------------------

def merge_outputs(out_dir, *, shape=None, options=None, capture=None, device=None, model=None) -> Path:
    """summary.json, report.html and the motion files of ``out_dir`` rebuilt from its complete frame folders
    (outputs of several runs or chunks into one folder). shape / options / capture / device: the run's, else those
    the folder's summary.json (or its first frame's params.json) recorded. Returns the report's path."""
    from ..body.model import BodyModel

    out = Path(out_dir)
    if not out.is_dir():
        raise InputError(f"{out}: no such output folder (expected the --out folder of warpfit fit)")
    frames = sorted(int(d.name) for d in out.iterdir()
                    if d.is_dir() and len(d.name) == 6 and d.name.isdigit() and files.frame_complete(d))
    if not frames:
        raise InputError(f"{out}: no complete frame folder (OUT/<frame>/ with params.json) to merge")
    old = {}
    if (out / "summary.json").is_file():
        try:
            old = json.loads((out / "summary.json").read_text())
        except ValueError:
            old = {}
    summaries, meta = [], None
    for f in frames:
        path = out / f"{f:06d}" / "params.json"
        try:
            p = json.loads(path.read_text())
            metrics = {k: p.get(k) for k in ("objective", "iou", "mean_iou", "timings_s", "total_s", "tracking",
                                             "ground_truth", "warnings")}
            summaries.append(FrameSummary(f, np.asarray(p["shape"], np.float64),
                                          np.asarray(p["translation"], np.float64), {**metrics, "resumed": False}))
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"{path}: not a params.json of warpfit fit ({exc})") from None
        meta = meta or p
    mode = meta.get("mode", old.get("mode", "tracking"))
    if shape is None and mode != "independent":
        shape = old.get("shape")
        if shape is None:  # the shape most frames have
            shape = Counter(tuple(s.shape) for s in summaries).most_common(1)[0][0]
    model = BodyModel.load() if model is None else model
    summary = build_summary(summaries, capture=capture or old.get("capture", "<unknown>"), out=str(out),
                            device=device or meta.get("device") or old.get("device"),
                            cameras=meta.get("cameras") or old.get("cameras") or [], mode=mode,
                            options=options if options is not None else old.get("options", {}),
                            sequence_shape=None if mode == "independent" else shape,
                            model=meta.get("model") or model.fingerprint)
    report = write_report(out, summary)
    fps = None
    if capture is not None and Path(capture).is_dir():
        from ..output.motion import capture_fps

        try:
            fps = capture_fps(open_capture(capture, None))
        except InputError:
            fps = None
    fps = stored_settings(out).get("fps") if fps is None else fps
    write_motion(out, read_motion(out, model, frames, fps=fps))
    return report
