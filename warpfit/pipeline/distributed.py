"""Many captures and long sequences on a Dask cluster (``pip install 'warpfit[dask]'``): ``warpfit fit CAPTURE...
--workers N`` (an embedded ``LocalCluster``), ``--scheduler tcp://host:8786`` (an existing cluster), ``--chunk N``.

How the work is cut (every piece is one :func:`warpfit.fit_iter` call on a worker, a Dask future; retried elsewhere
when its worker dies; no piece writes a summary):

1. the head of each capture, fitted first as ``warpfit fit`` fits it: the shape capture's shape window (the one
   with the most cameras, the first given on ties; none when the shape is given: ``shape=`` / ``--shape-from``),
   whose shape is then held fixed (``shape=``) for every other frame of every capture (one subject), or, for
   the other captures, their first frame (the first-frame pipeline, shape held);
2. chunks of ``chunk`` frames after the head, each started warm (``start=``) from a tracked fit of the frame
   before it: the first from the head's last frame, each later one from the previous chunk's last frame (by
   default: chunks of one capture run one after another, captures in parallel) or, with ``spine_stride`` K
   (``--spine-stride``), from the spine, so that the chunks of one capture run in parallel. The spine tracks
   serially from the head's last frame to the frame before each chunk, fitting every K-th frame (tracked fits,
   into OUT/.seeds/; "auto": K from the frame rate, so that the motion between spine frames is the size
   tracking takes, :func:`spine_stride_of`); spine pieces run before chunks. On the 2-core CPU machine the
   chained chunks were both faster and exact (docs/DECISIONS.md "Scale-out on Dask");
3. a chunk is written into OUT/.chunks/<a>-<b>/ and its frame folders moved into OUT when it ends (each frame
   written once); a chunk run again (its worker died, or ``resume``) keeps its leading frames already complete
   and tracks on from the last of them, so it ends as a run never stopped;
4. :func:`merge_outputs`: summary.json, report.html and the motion files rebuilt from OUT's complete frames.

Which frames equal a serial ``warpfit fit`` run's (tests/test_distributed.py), and which differ by design: every
piece starts from the state the serial run has there (the neighbouring frame's params.json, read back at full
precision, and the sequence's first frame's as the lost test's references), so chained chunks equal the serial run
to the bit, every frame (measured with lost frames too, bench/distributed.py), while the arithmetic is the same:
Dask workers run with one BLAS thread (OMP_NUM_THREADS=1), as a serial run must to match (one with several threads
ends a few mm away); a lost frame is re-initialised with the shape held (``shape_source`` "given"), where the
serial run may refit its shape (option reinit_full), and a chunk frame's shape is never flagged at its bound. A
chunk seeded from the spine starts from a frame tracked from K frames back, not 1, and differs by that: 18-22 mm
mean vertex distance on an 8-frame 100 fps test walk at K = 4 (docs/DECISIONS.md "Scale-out on Dask").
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

from ..errors import InputError, OutputError
from ..fileio import read_shape
from ..output import files
from ..output.lock import RunLock, inherited
from ..output.motion import capture_fps, read_motion, stored_settings, write_motion
from ..output.report import build_summary, write_report
from .options import FitOptions
from .records import FrameSummary
from .run import fit_iter, frames_of, open_capture, recent_of
from .tracking import RECENT_FRAMES

CHUNKS, SEEDS = ".chunks", ".seeds"  # OUT's work folders (hidden: not frame folders)
RETRIES = 2  # a piece whose worker raised (or died, Dask's allowed-failures) is run again elsewhere this often
SPINE_FPS = 25.0  # the frame rate whose steps tracking is made and tested for (a walk: 4.8 cm a frame)
SPINE_PRIORITY = 10  # Dask priority of spine pieces over chunks: every chunk waits for its spine frame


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


def spine_stride_of(capture) -> int:
    """Frames between spine fits: the capture's frame rate over SPINE_FPS (1 when the rate is unknown)."""
    fps = capture_fps(capture)
    return max(1, int(fps // SPINE_FPS)) if fps else 1


def plan_chunks(frame_list, head_end: int | None, chunk: int | None) -> list[list[int]]:
    """The frames after the head (index ``head_end``, None: no head) cut into runs of ``chunk`` frames (None: one
    run)."""
    rest = frame_list if head_end is None else frame_list[head_end + 1:]
    size = len(rest) if chunk is None else int(chunk)
    return [rest[i:i + size] for i in range(0, len(rest), max(1, size))]


def _positions(frames_apart: int, frame_list) -> int:
    """A stride in frame numbers as one in the selected frames (``--frames 0:1000:2`` takes every other)."""
    gap = int(np.median(np.diff(frame_list))) if len(frame_list) > 1 else 1
    return max(1, frames_apart // max(1, gap))


def plan_spine(frame_list, head_end: int, chunks, stride: int) -> list[list[int]]:
    """Per chunk after the first: the spine frames tracked from the previous one's last spine frame (the head's
    last frame for the second chunk) to the frame before it, at most ``stride`` frames apart."""
    ends = [head_end] + [frame_list.index(c[0]) - 1 for c in chunks[1:]]
    return [[frame_list[p] for p in range(b, a, -stride)][::-1] for a, b in zip(ends, ends[1:])]


def shape_capture(captures) -> int:
    """The index of the capture whose shape window gives every capture's shape: the most cameras, then the most
    frames, the first given on ties."""
    return max(range(len(captures)), key=lambda i: (len(captures[i].cameras), len(captures[i].frames), -i))


def fit_distributed(captures, frames=None, *, out, client=None, workers=None, scheduler=None, chunk=None,
                    device=None, resume: bool = False, independent: bool = False, cameras=None, retries=RETRIES,
                    progress=True, capture_options=None, spine_stride=None, **options) -> list[Path]:
    """Fit several captures (of one subject) and/or a long sequence in chunks on Dask; returns the output folders.

    captures: capture folders; out: the output folder (several captures: OUT/<capture folder name>/ each);
    client: a ``distributed.Client`` (else one from ``workers`` / ``scheduler``, :func:`start_client`);
    chunk: frames per chunk (None: one chunk per capture); retries: runs of a failed piece elsewhere;
    progress: one line on stderr per finished piece; spine_stride: frames between spine fits ("auto": from the
    frame rate, :func:`spine_stride_of`; None or 1: each chunk from the previous one's last frame); other
    arguments as :func:`warpfit.fit`.
    """
    opts = FitOptions.from_kwargs(options)
    for name, value in (("--chunk", chunk), ("--spine-stride", None if spine_stride == "auto" else spine_stride)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1):
            raise InputError(f"{name} expects a whole number >= 1{' or auto' if 'spine' in name else ''} but got "
                             f"{value!r}")
    captures = [Path(c) for c in captures]
    if not captures:
        raise InputError("fit: no capture given")
    if str(out).strip() == "":
        raise OutputError("--out is an empty path: give the output folder (e.g. --out results)")
    outs = _out_folders(captures, Path(out))
    capture_options = dict(capture_options or {})
    if isinstance(opts.shape, Path):  # a --shape-from file: read once here, the coefficients go to the workers
        from ..body.model import BodyModel

        options["shape"] = read_shape(opts.shape, BodyModel.load())
        opts = opts.replace(shape=options["shape"])
    own = client is None
    client = start_client(workers, scheduler, device) if own else client
    distributed = _client_module()
    jobs = []
    try:
        jobs = _submit(client, captures, outs, frames, chunk, spine_stride, device, resume, independent, cameras,
                       retries, capture_options, options)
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
        for j in jobs:  # each capture's OUT, locked by _submit for the whole run
            j["lock"].release()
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


def _submit(client, captures, outs, frames, chunk, stride, device, resume, independent, cameras, retries, copts,
            options):
    """The Dask futures of every piece, per capture (the shape capture's first)."""
    opts = FitOptions.from_kwargs(options)
    common = {"cameras": cameras, "device": device, "capture_options": copts}
    opened = [open_capture(cap, cameras, **copts) for cap in captures]
    first = shape_capture(opened) if opts.shape is None and not independent else 0
    shape = opts.shape
    jobs = []
    for i in [first] + [i for i in range(len(captures)) if i != first]:
        cap, out, capture = captures[i], outs[i], opened[i]
        frame_list = frames_of(capture, frames)
        lock = RunLock()  # the top-level run's: its pieces work under it (lock.inherited in _run)
        out = files.check_out_folder(out, capture, frames=frame_list, resume=resume, overlays=opts.overlays, lock=lock)
        common = {**common, "lock": lock.spec()}
        if not resume:
            shutil.rmtree(out / CHUNKS, ignore_errors=True)
            shutil.rmtree(out / SEEDS, ignore_errors=True)
        stamp = time.time_ns()

        def submit(fn, *args, name, **kw):
            return client.submit(fn, *args, key=f"{name}-{stamp}", retries=retries, **kw)

        pieces, head, head_end = [], None, None
        if not independent:  # the shape window, else the first frame
            if shape is None:
                probe = frame_list[::opts.shape_stride][:max(1, opts.shape_frames)]
                head_end = frame_list.index(probe[-1])
            else:
                head_end = 0
            head = submit(_fit_head, str(cap), frame_list[:head_end + 1], str(out), shape, resume, options, common,
                          name=f"head-{out.name}")
            pieces.append(head)
            shape = head if shape is None else shape
        chunks = plan_chunks(frame_list, head_end, chunk)
        step = 1 if len(chunks) < 2 or independent or stride is None else int(
            _positions(spine_stride_of(capture), frame_list) if stride == "auto" else stride)
        spine = plan_spine(frame_list, head_end, chunks, step) if step > 1 else []
        todo = [k for k, part in enumerate(chunks)
                if not (resume and all(files.frame_complete(out / f"{f:06d}") for f in part))]
        seed = head
        for k, part in enumerate(chunks):
            start = None
            if independent:
                pass
            elif k == 0 or step == 1:  # the head's last frame, or the previous chunk's
                start = seed
            elif todo and k <= todo[-1]:  # the spine to this chunk, after the spine to the one before
                seed = submit(_fit_spine, str(cap), spine[k - 1], str(out), seed, shape, options, common,
                              name=f"spine-{out.name}-{spine[k - 1][0]}", priority=SPINE_PRIORITY)
                pieces.append(seed)
                start = seed
            if k not in todo and (step > 1 or independent):
                continue
            pieces.append(submit(_fit_chunk, str(cap), part, str(out), start, shape, resume, independent, options,
                                 common, name=f"chunk-{out.name}-{part[0]}"))
            if step == 1:
                seed = pieces[-1]
        jobs.append({"name": cap.name, "capture": str(cap.resolve()), "out": out, "pieces": pieces, "done": 0,
                     "shape": shape, "order": i, "lock": lock})
    return sorted(jobs, key=lambda j: j["order"])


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
    """One fit over ``frame_list`` into ``out`` (no summary), its results dropped as they come (one chunk in
    memory)."""
    n = 0
    with inherited(common.get("lock")):
        for _ in fit_iter(cap, frame_list, cameras=common["cameras"], device=_worker_device(common["device"]),
                          out=out, progress=False, write_summary=False, **common["capture_options"], **kw):
            n += 1
    return n


def _shape_of(shape):
    return shape["shape"] if isinstance(shape, dict) else shape


def _start_of(start):
    """A piece's result -> fit_iter's ``start``: (the frame's params.json, the sequence's first frame's, the
    recent frames' IoUs: the lost test's references as the serial run has them there)."""
    return None if start is None else (start["start"], start["reference"], start.get("recent") or [])


def _handed_on(out, frame_list, reference, start=None) -> dict:
    """What a piece hands the next one (call once its frames are in ``out``): its last frame's params.json, the
    reference, and the recent window (the one it started with, then its own frames)."""
    recent = list((start or {}).get("recent") or [])
    for f in frame_list[-RECENT_FRAMES:]:
        recent.append(recent_of(json.loads((Path(out) / f"{f:06d}" / "params.json").read_text())))
    return {"start": str(Path(out) / f"{frame_list[-1]:06d}" / "params.json"), "reference": reference,
            "recent": recent[-RECENT_FRAMES:]}


def _fit_head(cap, frame_list, out, shape, resume, options, common) -> dict:
    """A capture's first frames, as warpfit fit runs them: the shape window (``shape`` None) or the first frame
    with ``shape`` held; returns the sequence's shape and the state its last frame hands on."""
    t0 = time.perf_counter()
    kw = {} if shape is None else {"shape": _shape_of(shape)}
    _run(cap, frame_list, out, common, resume=resume, **{**options, **kw})
    first = Path(out) / f"{frame_list[0]:06d}" / "params.json"  # the sequence's shape and lost-test references
    what = f"shape window {frame_list[0]:06d}-{frame_list[-1]:06d}" if shape is None else \
        f"first frame {frame_list[0]:06d}"
    return {"what": what, "seconds": time.perf_counter() - t0, "shape": read_shape(first),
            **_handed_on(out, frame_list, str(first))}


def _fit_spine(cap, frame_list, out, start, shape, options, common) -> dict:
    """Spine frames: tracked one from the other from ``start`` with the sequence's shape, into OUT/.seeds/; the
    last starts the next chunk."""
    t0 = time.perf_counter()
    work = Path(out) / SEEDS / f"{frame_list[0]:06d}-{frame_list[-1]:06d}"
    _run(cap, frame_list, work, common, resume=True, start=_start_of(start), **{**options, "shape": _shape_of(shape)})
    what = f"spine {frame_list[0]:06d}"
    what += f"-{frame_list[-1]:06d} ({len(frame_list)} frames)" if len(frame_list) > 1 else ""
    return {"what": what, "seconds": time.perf_counter() - t0,
            **_handed_on(work, frame_list, start["reference"], start)}


def _fit_chunk(cap, frame_list, out, start, shape, resume, independent, options, common) -> dict:
    """A chunk: fitted into OUT/.chunks/<a>-<b>/, then its frame folders moved into OUT in frame order. Run again
    (its worker died: the work folder exists) or with ``resume``, its frames already complete in OUT go back into
    the work folder and are resumed there, the chunk tracking on from the same start as a run never stopped."""
    t0 = time.perf_counter()
    out = Path(out)
    what = f"chunk {frame_list[0]:06d}-{frame_list[-1]:06d}"
    def done():
        return {} if start is None else _handed_on(out, frame_list, start["reference"], start)
    work = out / CHUNKS / f"{frame_list[0]:06d}-{frame_list[-1]:06d}"
    if resume or work.exists():
        if all(files.frame_complete(out / f"{f:06d}") for f in frame_list):
            shutil.rmtree(work, ignore_errors=True)
            return {"what": what + " (complete)", "seconds": 0.0, **done()}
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
    return {"what": what, "seconds": time.perf_counter() - t0, **done()}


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
