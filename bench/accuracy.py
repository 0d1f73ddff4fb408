"""Accuracy of ``warpfit.fit`` on fresh synthetic captures against their ground truth.

Seeds 1001-1005 and three conditions by default: 8 cameras clean, 8 cameras with realistic mask noise, 4
cameras clean (on request also ``walk8`` / ``walk4``: the first frame of a synthetic walk, 8 / 4 cameras clean;
``noisy4``: 4 cameras with realistic mask noise; ``noisywalk4``: a 4-camera walk with it; one condition per harder
noise preset and camera count: ``shadow8``, ``shadow4``, ``wobble8``, ... ``calib4``; out-of-family bodies
(``body="offfamily"`` of warpfit.synth: the seed's body with smooth patches, bulges, hair the PCA cannot express):
``offfamily8`` / ``offfamily4`` clean, ``offfamilynoisy8`` with realistic mask noise); one frame each at
1004 x 1004. Per seed and condition: symmetric surface distance fitted vs ground truth (mean and 95th
percentile, exact point-to-triangle over 20000 samples per surface), mean IoU of the fitted silhouettes with the
*observed* masks, mean canonical joint error, time per frame (the pipeline's stages, without this evaluation),
and the bare visual hull's surface distance for comparison. Then the mean per condition against the targets.
``--options`` passes keyword arguments to ``warpfit.fit`` (recorded in the JSON's metadata): an A/B run of one
option from the same code.

``python bench/accuracy.py [--device cuda] [--seeds 1001-1005]
[--conditions clean8,noisy8,clean4,walk8,walk4,noisy4,noisywalk4,shadow8,...] [--size 1004] [--frames N] [--fps 25]
[--json OUT] [--quick] [--options JSON] [--model NPZ]`` (quick: 2 seeds, 320 px; ``--frames N``: each seed an
N-frame sequence, tracked, its row the means over the frames with ``surface_worst_frame_mm`` and ``per_frame``;
``--model``: another body model file for the captures and the fits, an A/B run of two builds)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpfit.synth.noise import PRESETS  # after the path is set

CONDITIONS = {  # name: (cameras, noise, motion)
    "clean8": (8, "none", "static"),
    "noisy8": (8, "realistic", "static"),
    "clean4": (4, "none", "static"),
    # the first frame of a synthetic walk (a gait pose, arms swinging): the trunk and hips can trade off
    "walk8": (8, "none", "walk"),
    "walk4": (4, "none", "walk"),  # the same with 4 cameras
    "noisy4": (4, "realistic", "static"),
    "noisywalk4": (4, "realistic", "walk"),  # a walk through realistic mask noise (with --frames: tracking)
}
# one condition per harder noise preset (warpfit.synth.noise.PRESETS) and camera count: shadow8, shadow4, ...
# (sync: the first frame of a walk, one camera showing a neighbouring frame)
PRESET_CONDITIONS = {f"{kind}{cams}": (cams, kind, "walk" if kind == "sync" else "static")
                     for kind in PRESETS
                     for cams in (8, 4)}
CONDITIONS.update(PRESET_CONDITIONS)
# out-of-family bodies (warpfit.synth.bodies): the seed's in-family body deformed beyond the PCA, as real people are
OFFFAMILY_CONDITIONS = {"offfamily8": (8, "none", "static"), "offfamily4": (4, "none", "static"),
                        "offfamilynoisy8": (8, "realistic", "static")}
CONDITIONS.update(OFFFAMILY_CONDITIONS)
DEFAULT_CONDITIONS = ("clean8", "noisy8", "clean4")
# acceptance targets (mm, IoU, seconds)
TARGETS = {
    "clean8": {"surface_mean_mm": 4.0, "surface_p95_mm": 12.0, "mean_iou": 0.98},
    "noisy8": {"surface_mean_mm": 7.0},
    "clean4": {"surface_mean_mm": 8.0},
    "walk8": {"surface_mean_mm": 4.0, "surface_p95_mm": 12.0, "mean_iou": 0.98},  # as clean8
    "walk4": {"surface_mean_mm": 8.0},  # as clean4
    "noisy4": {"surface_mean_mm": 8.0},
    "noisywalk4": {"surface_mean_mm": 8.0},  # as noisy4
}
# the presets' goal (issue 31): 8 cameras <= 3 mm on every preset, 4 cameras <= 4 mm
TARGETS.update({c: {"surface_mean_mm": 3.0 if cams == 8 else 4.0} for c, (cams, _, _) in PRESET_CONDITIONS.items()})
TARGETS["offfamily8"] = {"surface_mean_mm": 3.0, "mean_iou": 0.98}  # issue 37's acceptance
FRAME_SECONDS_TARGET = 60.0  # one 8 x 1004 frame on the 2-core CPU


def evaluate(seed: int, condition: str, size: int, device=None, frames: int = 1, fps: float = 25.0,
             shape_from: str | None = None, model_path: str | None = None, **options) -> dict:
    """Fit one fresh synthetic capture of ``frames`` frames (a tracked sequence when > 1) and compare with its
    ground truth; returns one table row (means over the frames; ``per_frame`` holds each frame's figures).
    shape_from: None, "truth" (the subject's true shape held fixed: the best a known shape can do) or a
    summary.json / params.json whose shape is held fixed (``{seed}`` in the path is replaced by the seed).
    model_path: a body model file for the capture and the fit (None: the packaged one)."""
    import warpfit
    from warpfit.pipeline import final_eq5
    from warpfit.synth import make_capture

    cams, noise, motion = CONDITIONS[condition]
    body = "offfamily" if condition in OFFFAMILY_CONDITIONS else "family"
    synth_model = fit_model = None
    if model_path is not None:  # the synthetic body from its first 20 components, as with the packaged model
        from warpfit.body.model import BodyModel

        synth_model = BodyModel.load(model_path)
        fit_model = BodyModel.load(model_path, None) if options.get("shape_components") else synth_model
    cap = make_capture(seed=seed, cameras=cams, size=size, frames=frames, noise=noise, motion=motion,
                       fps=fps, device=device, body=body, model=synth_model)
    t0 = time.perf_counter()
    try:
        if shape_from == "truth":
            options["shape"] = np.asarray(cap.gt[0].params["shape"], np.float64)
        elif shape_from is not None:
            from warpfit.fileio import read_shape

            options["shape"] = read_shape(shape_from.format(seed=seed))
        res = warpfit.fit(cap, device=device, progress=False, model=fit_model, **options)
    except warpfit.WarpfitError as exc:
        return {"seed": seed, "condition": condition, "error": " ".join(str(exc).split())}
    wall = time.perf_counter() - t0
    per_frame = []
    for i, r in enumerate(res):
        g = r.metrics["ground_truth"] or {}
        clean_iou = None
        if noise != "none":  # IoU against the clean silhouettes too: how well the body is found, not the noise
            from warpfit.metrics import iou
            from warpfit.ops import rasterize_masks

            fitted = rasterize_masks(r.vertices, r.faces, cap.cameras, device=device)
            clean_iou = float(np.mean(iou(fitted, cap.clean_masks[i])))
        o = r.metrics["objective"]
        esc = o.get("escape") or {}
        per_frame.append({
            "frame": r.frame, "surface_mean_mm": g.get("surface_mean_mm"), "surface_p95_mm": g.get("surface_p95_mm"),
            "mean_iou": r.metrics["mean_iou"], "min_iou": min(r.metrics["iou"].values()), "clean_iou": clean_iou,
            # what the masks allow: the visual hull's own IoU (the quality flags' reference), mean over cameras
            "hull_iou": float(np.mean(list(r.metrics["hull_iou"].values()))) if r.metrics.get("hull_iou") else None,
            "joint_mean_mm": g.get("joint_mean_mm"), "vertex_mean_mm": g.get("vertex_mean_mm"),
            "hull_surface_mean_mm": g.get("hull_surface_mean_mm"), "hull_surface_p95_mm": g.get("hull_surface_p95_mm"),
            "eq5": final_eq5(o), "frame_s": r.metrics["total_s"], "timings_s": r.metrics["timings_s"],
            "tracking": r.metrics["tracking"], "reinitialised": (o.get("track") or {}).get("reinitialised"),
            "lost": (o.get("track") or {}).get("lost"),
            "escape": esc.get("taken") if esc.get("kept") else None, "escape_rounds": esc.get("rounds"),
            "sequence": {k: v for k, v in (o.get("sequence") or {}).items() if k in ("frames", "kept")} or None})

    def mean(k):
        vals = [f[k] for f in per_frame if f.get(k) is not None]
        return float(np.mean(vals)) if vals else None

    row = {"seed": seed, "condition": condition, "cameras": cams, "noise": noise, "body": body, "size": size,
           "pose": cap.gt[0].params.get("pose_name"), "frames": len(per_frame),
           **{k: mean(k) for k in ("surface_mean_mm", "surface_p95_mm", "mean_iou", "clean_iou", "hull_iou",
                                   "joint_mean_mm",
                                   "vertex_mean_mm", "hull_surface_mean_mm", "hull_surface_p95_mm", "eq5",
                                   "frame_s")},
           "min_iou": min(f["min_iou"] for f in per_frame), "wall_s": wall}
    if frames == 1:
        row["timings_s"], row["escape"] = per_frame[0]["timings_s"], per_frame[0]["escape"]
        row["escape_rounds"] = per_frame[0]["escape_rounds"]
    else:
        row["surface_worst_frame_mm"] = max((f["surface_mean_mm"] for f in per_frame
                                             if f["surface_mean_mm"] is not None), default=None)
        row["per_frame"] = per_frame
    return row


def _f(v, fmt):
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)


def print_rows(rows, file=sys.stdout) -> None:
    head = (f"{'cond':<7} {'seed':>5} {'pose':<12} {'surf mm':>7} {'p95 mm':>7} {'IoU':>7} {'minIoU':>7} "
            f"{'joint mm':>8} {'hull mm':>7} {'frame s':>7}")
    print(head, file=file)
    for r in rows:
        if "error" in r:
            print(f"{r['condition']:<7} {r['seed']:>5} FAILED: {r['error']}", file=file)
            continue
        print(f"{r['condition']:<7} {r['seed']:>5} {str(r['pose'])[:12]:<12} {_f(r['surface_mean_mm'], '7.2f')} "
              f"{_f(r['surface_p95_mm'], '7.2f')} {_f(r['mean_iou'], '7.4f')} {_f(r['min_iou'], '7.4f')} "
              f"{_f(r['joint_mean_mm'], '8.1f')} {_f(r['hull_surface_mean_mm'], '7.2f')} {_f(r['frame_s'], '7.1f')}",
              file=file)


def summarise(rows) -> dict:
    """Mean per condition and pass/fail against TARGETS (a failed fit fails its condition)."""
    out = {}
    for cond in dict.fromkeys(r["condition"] for r in rows):
        rs = [r for r in rows if r["condition"] == cond]
        ok = [r for r in rs if "error" not in r]
        s = {"runs": len(rs), "failed": len(rs) - len(ok)}
        for k in ("surface_mean_mm", "surface_p95_mm", "mean_iou", "joint_mean_mm", "hull_surface_mean_mm", "frame_s"):
            vals = [r[k] for r in ok if r.get(k) is not None]
            s[k] = float(np.mean(vals)) if vals else None
            s[k + "_worst"] = (float(np.min(vals)) if k == "mean_iou" else float(np.max(vals))) if vals else None
        checks = {}
        for k, target in TARGETS.get(cond, {}).items():
            v = s.get(k)
            checks[k] = bool(v is not None and (v >= target if k == "mean_iou" else v <= target) and not s["failed"])
        if cond.endswith("8") and s.get("frame_s") is not None and ok and ok[0]["size"] >= 1004:
            checks["frame_s"] = bool(s["frame_s"] <= FRAME_SECONDS_TARGET)
        s["targets"] = TARGETS.get(cond, {})
        s["pass"] = checks
        out[cond] = s
    return out


def print_summary(summary, file=sys.stdout) -> None:
    print(f"\n{'cond':<7} {'runs':>4} {'surf mm':>7} {'p95 mm':>7} {'IoU':>7} {'joint mm':>8} {'hull mm':>7} "
          f"{'frame s':>7}  targets", file=file)
    for cond, s in summary.items():
        verdict = ", ".join(f"{k} {'PASS' if v else 'FAIL'}" for k, v in s["pass"].items())
        print(f"{cond:<7} {s['runs']:>4} {_f(s['surface_mean_mm'], '7.2f')} {_f(s['surface_p95_mm'], '7.2f')} "
              f"{_f(s['mean_iou'], '7.4f')} {_f(s['joint_mean_mm'], '8.1f')} {_f(s['hull_surface_mean_mm'], '7.2f')} "
              f"{_f(s['frame_s'], '7.1f')}  {verdict}" + (f" ({s['failed']} failed)" if s["failed"] else ""),
              file=file)


def _seeds(spec: str) -> list[int]:
    out = []
    for part in spec.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench/accuracy.py", description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None)
    p.add_argument("--seeds", default="1001-1005")
    p.add_argument("--conditions", default=",".join(DEFAULT_CONDITIONS),
                   help=f"comma-separated, from {', '.join(CONDITIONS)} (default: %(default)s)")
    p.add_argument("--size", type=int, default=1004)
    p.add_argument("--frames", type=int, default=1,
                   help="frames per capture: > 1 fits each seed as a tracked sequence (walk conditions: a walk)")
    p.add_argument("--fps", type=float, default=25.0, help="frame rate of the walk conditions (default 25)")
    p.add_argument("--quick", action="store_true", help="2 seeds at 320 px (a smoke run; targets not meaningful)")
    p.add_argument("--json", default=None)
    p.add_argument("--options", default=None, metavar="JSON",
                   help='keyword arguments of warpfit.fit, e.g. \'{"fit_options": {"rest_prior": 0}}\' (an A/B run '
                        'of one option from the same code)')
    p.add_argument("--shape-from", default=None, metavar="FILE",
                   help="hold the subject's shape fixed (warpfit fit --shape-from): a summary.json / params.json "
                        "('{seed}' in the path is replaced by each seed), or 'truth' for the true shape")
    p.add_argument("--model", default=None, metavar="NPZ",
                   help="body model file for the captures and the fits (default: the packaged one), e.g. an "
                        "older build for an A/B run")
    a = p.parse_args(argv)
    try:
        options = json.loads(a.options) if a.options else {}
    except json.JSONDecodeError as exc:
        p.error(f"--options is not JSON ({exc})")
    if not isinstance(options, dict):
        p.error("--options must be a JSON object")
    for k in ("fit_options", "track_options"):  # JSON keys are strings: {"max_iter": {"1": 60}} means factor 1
        it = (options.get(k) or {}).get("max_iter") if isinstance(options.get(k), dict) else None
        if isinstance(it, dict):
            options[k]["max_iter"] = {int(f) if str(f).isdigit() else f: n for f, n in it.items()}
    seeds = _seeds(a.seeds)
    size = a.size
    if a.quick:
        seeds, size = seeds[:2], 320
    conds = [c for c in a.conditions.split(",") if c]
    for c in conds:
        if c not in CONDITIONS:
            p.error(f"unknown condition {c!r} (choose from {', '.join(CONDITIONS)})")
    rows = []
    for cond in conds:
        for seed in seeds:
            r = evaluate(seed, cond, size, a.device, frames=a.frames, fps=a.fps, shape_from=a.shape_from,
                         model_path=a.model, **options)
            rows.append(r)
            print_rows([r] if len(rows) > 1 else [r], file=sys.stderr)
            sys.stderr.flush()
    print_rows(rows)
    summary = summarise(rows)
    print_summary(summary)
    if a.json:
        from bench import _common

        doc = {"metadata": {**_common.metadata(a.device or "cpu"), "options": options, "fps": a.fps,
                            "shape_from": a.shape_from, "model": a.model}, "rows": rows,
               "summary": summary}
        with open(a.json + ".tmp", "w") as f:
            json.dump(doc, f, indent=1, default=float)
        os.replace(a.json + ".tmp", a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
