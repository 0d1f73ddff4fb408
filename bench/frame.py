"""A whole frame of ``warpfit.fit`` timed stage by stage, and a tracked walking sequence.

Method: a synthetic capture (``warpfit.synth.make_capture``, fixed seed 1001); one warm-up fit compiles every
kernel (and gives the accuracy quoted in the notes); then ``repeats`` fits of the same frame without the
ground-truth comparison, each stage timed on the host around calls that return NumPy results (so the device
is synchronised inside every timed region); median and IQR per stage; ``frame/total`` is the wall time of
``warpfit.fit``. Nothing is written (``out=None``). The sequence part fits a 10-frame
``walk`` capture in tracking mode: the first frame runs the whole pipeline, the others track (pose only).

``python bench/frame.py [--device cuda] [--quick] [--json OUT] [--profile OUT]``; ``run(device, quick) -> rows``
for ``python -m bench`` (its ``frame`` entry). ``--profile OUT``: after the bench, cProfile of one fit of the
frame and of the walk (``OUT.first.prof``, ``OUT.walk.prof``) and their top functions by cumulative and own time
in ``OUT`` (text).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``bench`` importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import _common  # noqa: E402

SEED = 1001


def _fit(cap, device, frames=None, evaluate=True):
    import warpfit

    return warpfit.fit(cap, frames, device=device, progress=False, evaluate=evaluate)


def frame_rows(device: str, quick: bool) -> list[dict]:
    from warpfit.synth import make_capture

    cams, size, repeats = (4, 256, 1) if quick else (8, 1004, 2)
    cap = make_capture(seed=SEED, cameras=cams, size=size, frames=1, device=device)
    warm = _fit(cap, device)  # warm-up (kernel compilation, caches) and the accuracy quoted in the notes
    per_stage: dict[str, list[float]] = {}
    totals = []
    results = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        results = _fit(cap, device, evaluate=False)  # the ground-truth comparison is not part of a frame
        totals.append(time.perf_counter() - t0)
        for k, v in results[0].metrics["timings_s"].items():
            per_stage.setdefault(k, []).append(v)
    m = warm[0].metrics
    gt = m.get("ground_truth") or {}
    note = (f"{cams} cams x {size} px, seed {SEED}; IoU {m['mean_iou']:.4f}; "
            f"surface {gt.get('surface_mean_mm', float('nan')):.2f} mm")
    rows = []
    for k, v in per_stage.items():
        s = np.asarray(v) * 1e3
        q1, med, q3 = np.percentile(s, [25, 50, 75])
        rows.append(_common.row(f"frame/{k}", "warpfit", med, q3 - q1, len(s), note))
    s = np.asarray(totals) * 1e3
    q1, med, q3 = np.percentile(s, [25, 50, 75])
    rows.append(_common.row("frame/total (warpfit.fit)", "warpfit", med, q3 - q1, len(s), note))
    return rows


def sequence_rows(device: str, quick: bool) -> list[dict]:
    from warpfit.synth import make_capture

    cams, size, n = (4, 256, 4) if quick else (8, 1004, 10)
    cap = make_capture(seed=SEED, cameras=cams, size=size, frames=n, motion="walk", device=device)
    results = _fit(cap, device)
    first = results[0].metrics["total_s"] * 1e3
    # the joint shape fit of the first frames (option shape_frames) runs once, in the window's last frame: its
    # own row, and left out of the tracked frames' times
    joint = [r.metrics["timings_s"].get("sequence") for r in results if "sequence" in r.metrics["timings_s"]]
    tracked = np.asarray([r.metrics["total_s"] - r.metrics["timings_s"].get("sequence", 0.0)
                          for r in results[1:]]) * 1e3
    q1, med, q3 = np.percentile(tracked, [25, 50, 75])
    ious = [r.metrics["mean_iou"] for r in results]
    surf = [(r.metrics.get("ground_truth") or {}).get("surface_mean_mm", float("nan")) for r in results]
    note = (f"walk, {n} frames, {cams} cams x {size} px; IoU min {min(ious):.4f}; "
            f"surface mean {np.nanmean(surf):.2f} mm, worst {np.nanmax(surf):.2f} mm")
    rows = [_common.row("sequence/first frame (full pipeline)", "warpfit", first, 0.0, 1, note),
            _common.row("sequence/tracked frame", "warpfit", med, q3 - q1, len(tracked),
                        note + f"; tracked < first: {bool(med < first)}")]
    if joint:
        n_joint = len(results[0].metrics["objective"]["sequence"].get("frames", []))
        rows.append(_common.row("sequence/joint shape fit (once)", "warpfit", joint[0] * 1e3, 0.0, 1,
                                note + f"; over the first {n_joint} frames"))
    return rows


def run(device: str, quick: bool) -> list[dict]:
    return frame_rows(device, quick) + sequence_rows(device, quick)


def profile(device: str, quick: bool, out: str) -> None:
    """cProfile of one fit of the bench's frame and one of its walk (after the bench: kernels compiled)."""
    import cProfile
    import io
    import pstats

    from warpfit.synth import make_capture

    cams, size, n = (4, 256, 4) if quick else (8, 1004, 10)
    caps = {"first": make_capture(seed=SEED, cameras=cams, size=size, frames=1, device=device),
            "walk": make_capture(seed=SEED, cameras=cams, size=size, frames=n, motion="walk", device=device)}
    text = io.StringIO()
    for name, cap in caps.items():
        prof = cProfile.Profile()
        prof.runcall(_fit, cap, device, evaluate=False)
        prof.dump_stats(f"{out}.{name}.prof")
        st = pstats.Stats(prof, stream=text)
        text.write(f"=== {name}: {cams} cams x {size} px on {device}\n")
        st.sort_stats("cumulative").print_stats(45)
        st.sort_stats("tottime").print_stats(25)
    with open(out, "w") as f:
        f.write(text.getvalue())


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(description="A whole frame of warpfit.fit, stage by stage, and a tracked walk.")
    p.add_argument("--device", default="cpu")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", default=None)
    p.add_argument("--profile", default=None, metavar="OUT", help="also write cProfile statistics (text) to OUT")
    a = p.parse_args(argv)
    rows = run(a.device, a.quick)
    _common.print_table(rows)
    if a.json:
        _common.write_json(a.json, rows, a.device)
    if a.profile:
        profile(a.device, a.quick, a.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
