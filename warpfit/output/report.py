"""What a fit leaves behind for a person: overlays, ``summary.json`` and one self-contained ``report.html``.

Overlay colours (the legend of report.html): both silhouettes = light grey, observed only = red, model only =
cyan; over the colour frame (dimmed) when the capture has ``images/``, else over black. Overlays are shrunk by
an integer block average to at most ``max_size`` pixels on the longer side.
"""

from __future__ import annotations

import datetime as _dt
import html
import os
import subprocess
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import ShapeError
from ..fileio import atomic_write, write_json

# RGB
COLOUR_BOTH = np.array([225, 225, 225], np.float32)
COLOUR_OBSERVED_ONLY = np.array([235, 30, 45], np.float32)
COLOUR_MODEL_ONLY = np.array([0, 215, 230], np.float32)
MAX_OVERLAY = 1004


def downscale(image: np.ndarray, max_size: int = MAX_OVERLAY) -> np.ndarray:
    """Shrink (H, W[, C]) by the smallest integer factor f with ceil(max(H, W) / f) <= max_size (block mean).

    Edge blocks are averaged over the pixels they hold (the image is padded by edge replication).
    """
    h, w = image.shape[:2]
    f = max(1, -(-max(h, w) // int(max_size)))
    if f == 1:
        return image
    ph, pw = -(-h // f) * f, -(-w // f) * f
    pad = [(0, ph - h), (0, pw - w)] + [(0, 0)] * (image.ndim - 2)
    a = np.pad(image.astype(np.float32), pad, mode="edge")
    a = a.reshape(ph // f, f, pw // f, f, *image.shape[2:]).mean(axis=(1, 3))
    return np.clip(np.rint(a), 0, 255).astype(np.uint8)


def overlay(observed, fitted, image=None, max_size: int = MAX_OVERLAY) -> np.ndarray:
    """Observed vs fitted silhouette of one view as an RGB picture.

    observed, fitted: (H, W) 0/1 masks; image: optional (H, W, 3) uint8 RGB colour frame (dimmed underneath).
    Returns (h, w, 3) uint8 RGB with max(h, w) <= max_size.
    """
    o = np.asarray(observed) > 0
    m = np.asarray(fitted) > 0
    if o.ndim != 2 or o.shape != m.shape:
        raise ShapeError(f"overlay: 'observed' and 'fitted' must be (H, W) of the same size but got "
                         f"{np.shape(observed)} and {np.shape(fitted)}")
    both, obs_only, mod_only = o & m, o & ~m, ~o & m
    if image is not None:
        img = np.asarray(image)
        if img.shape[:2] != o.shape:
            raise ShapeError(f"overlay: 'image' must be {o.shape[1]}x{o.shape[0]} but got {img.shape[1]}x{img.shape[0]}")
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        out = img[..., :3].astype(np.float32) * 0.55
        alpha = 0.6  # the colour frame stays visible under the silhouettes
    else:
        out = np.zeros(o.shape + (3,), np.float32)
        alpha = 1.0
    for sel, col in ((both, COLOUR_BOTH), (obs_only, COLOUR_OBSERVED_ONLY), (mod_only, COLOUR_MODEL_ONLY)):
        out[sel] = out[sel] * (1 - alpha) + col * alpha
    return downscale(np.clip(np.rint(out), 0, 255).astype(np.uint8), max_size)


def versions() -> dict:
    """Versions of warpfit and the libraries it runs on (None for one that is not installed)."""
    from importlib import metadata


    out = {"warpfit": __version__}
    for key, dist in (("warp", "warp-lang"), ("numpy", "numpy"), ("scipy", "scipy"),
                      ("opencv", None), ("trimesh", "trimesh"), ("python", None)):
        if key == "python":
            import platform

            out[key] = platform.python_version()
            continue
        if key == "opencv":
            try:
                import cv2

                out[key] = cv2.__version__
            except Exception:
                out[key] = None
            continue
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = None
    return out


def git_commit() -> str | None:
    """The commit warpfit runs from, or None outside a git checkout."""
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=os.path.dirname(os.path.abspath(__file__)),
                           capture_output=True, text=True, timeout=5)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except Exception:
        return None


def frame_entry(result) -> dict:
    """The summary.json record of one FrameResult."""
    m = result.metrics
    return {
        "frame": int(result.frame),
        "folder": f"{int(result.frame):06d}",
        "mean_iou": m.get("mean_iou"),
        "iou": m.get("iou"),
        "objective": m.get("objective"),
        "timings_s": m.get("timings_s"),
        "total_s": m.get("total_s"),
        "resumed": bool(m.get("resumed", False)),
        "tracking": m.get("tracking"),
        "fitted_by": fitted_by(m.get("objective"), m.get("tracking")),
        "ground_truth": m.get("ground_truth"),
        "warnings": list(m.get("warnings") or []),
        "hull_iou": m.get("hull_iou"),  # the visual hull's IoU with each observed mask: what the masks allow
        "quality_flags": list(m.get("quality_flags") or []),  # warpfit.pipeline.quality: why the fit is doubtful
        "shape": np.asarray(result.shape).tolist(),
        "translation": np.asarray(result.translation).tolist(),
    }


def fitted_by(objective, tracking) -> str:
    """How a frame was fitted, from its metrics["objective"] and metrics["tracking"]: ``"full"`` (the whole
    first-frame pipeline), ``"tracked"``, ``"lost"`` (the tracking was lost and its fit kept, no
    re-initialisation beat it), ``"reinitialised"`` (from the frame's own skeleton, the sequence's shape) or
    ``"reinitialised-full"`` (the whole pipeline, shape included)."""
    if not tracking:
        return "full"
    track = (objective or {}).get("track") or {}
    how = track.get("reinitialised")
    if how:
        return "reinitialised-full" if how == "full" else "reinitialised"
    return "lost" if track.get("lost") else "tracked"


def build_summary(results, *, capture: str, out: str, device: str, cameras: list, mode: str,
                  options: dict, sequence_shape=None, model: str | None = None) -> dict:
    """summary.json: per-frame metrics and timings, device, versions, shape coefficients (FORMATS.md)."""
    frames = [frame_entry(r) for r in results]
    stages: dict = {}
    for f in frames:
        for k, v in (f["timings_s"] or {}).items():
            stages.setdefault(k, []).append(v)
    fitted = [f for f in frames if not f["resumed"]]
    gts = [f["ground_truth"] for f in frames if f["ground_truth"]]
    summary = {
        "format": "warpfit-summary/1",
        "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "capture": capture,
        "out": out,
        "device": device,
        "versions": versions(),
        "commit": git_commit(),
        "mode": mode,
        "cameras": list(cameras),
        "options": options,
        "model": model,  # the body model's fingerprint (BodyModel.fingerprint)
        "shape": None if sequence_shape is None else np.asarray(sequence_shape).tolist(),
        "warnings": [w for f in frames for w in f["warnings"]],
        # the frames whose fit is doubtful, with the reasons (warpfit.pipeline.quality)
        "flagged_frames": [{"frame": f["frame"], "flags": [q["flag"] for q in f["quality_flags"]],
                            "reasons": [q["reason"] for q in f["quality_flags"]]}
                           for f in frames if f["quality_flags"]],
        "frames": frames,
        "totals": {
            "frames": len(frames),
            "fitted_now": len(fitted),
            "mean_iou": float(np.mean([f["mean_iou"] for f in frames])) if frames else None,
            "min_iou": float(np.min([min(f["iou"].values()) for f in frames])) if frames else None,
            "seconds": float(sum(f["total_s"] or 0.0 for f in fitted)),
            "seconds_per_frame": float(np.mean([f["total_s"] for f in fitted])) if fitted else None,
            "stage_mean_s": {k: float(np.mean(v)) for k, v in stages.items()},
            # frames whose tracking was lost (re-initialised or not): where a sequence needs a look
            "lost_frames": [f["frame"] for f in frames if f["fitted_by"] not in ("full", "tracked")],
        },
    }
    if gts:
        summary["totals"]["ground_truth"] = {
            k: float(np.mean([g[k] for g in gts if g.get(k) is not None]))
            for k in gts[0] if isinstance(gts[0][k], (int, float)) and all(g.get(k) is not None for g in gts)
        }
    return summary


# --- report.html -------------------------------------------------------------------------------------------

_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;background:#fafafa;color:#222}
h1{font-size:1.4em} h2{font-size:1.15em;margin-top:1.6em} table{border-collapse:collapse;margin:.5em 0}
td,th{border:1px solid #ccc;padding:.2em .55em;text-align:right} th{background:#eee}
td:first-child,th:first-child{text-align:left} .grid{display:flex;flex-wrap:wrap;gap:6px}
figure{margin:0;background:#000;color:#ddd;font-size:12px;text-align:center}
figure img{display:block;width:240px;height:auto} .key span{display:inline-block;width:1em;height:1em;
vertical-align:middle;margin:0 .3em 0 1em;border:1px solid #888} .bad{color:#b00;font-weight:bold}
"""


def _fmt(v, digits=4):
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return html.escape(str(v))


def _table(header, rows) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def _figure(rel: str, alt: str, caption: str) -> str:
    """A picture linked to itself, lazily loaded, with a caption (rel: path relative to OUT; text escaped)."""
    e = html.escape
    return (f"<figure><a href='{e(rel)}'><img src='{e(rel)}' alt='{e(alt)}' loading='lazy'></a>"
            f"<figcaption>{e(caption)}</figcaption></figure>")


def render_html(summary: dict, overlay_files: dict, body_files: dict | None = None) -> str:
    """report.html text. overlay_files: {frame folder: [(camera, path relative to OUT)]}; body_files: {frame
    folder: path of its body.png relative to OUT}."""
    frames = summary["frames"]
    stages = list(summary["totals"]["stage_mean_s"])
    e = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>warpfit report</title>"
             f"<style>{_CSS}</style></head><body>",
             "<h1>warpfit fit report</h1>",
             _table(["run", ""], [
                 ["capture", e(str(summary["capture"]))], ["device", e(str(summary["device"]))],
                 ["mode", e(summary["mode"])], ["cameras", e(", ".join(summary["cameras"]))],
                 ["frames", str(summary["totals"]["frames"])],
                 ["mean IoU", _fmt(summary["totals"]["mean_iou"])],
                 ["tracking lost at frames", e(", ".join(str(f) for f in summary["totals"].get("lost_frames") or [])
                                               or "none")],
                 ["doubtful fits at frames", e(", ".join(str(f["frame"]) for f in summary.get("flagged_frames") or [])
                                               or "none")],
                 ["seconds per frame (fitted in this run)", _fmt(summary["totals"]["seconds_per_frame"], 3)],
                 ["created (UTC)", e(summary["created_utc"])], ["commit", e(str(summary.get("commit")))],
                 ["versions", e(", ".join(f"{k} {v}" for k, v in summary["versions"].items()))],
             ])]
    if summary.get("flagged_frames"):
        parts.append("<h2>Doubtful fits</h2><ul>" + "".join(
            f"<li class='bad'>frame {int(f['frame']):06d}: {e('; '.join(f['reasons']))}</li>"
            for f in summary["flagged_frames"]) + "</ul>")
    if summary.get("warnings"):
        parts.append("<h2>Warnings</h2><ul>" + "".join(f"<li>{e(w)}</li>" for w in summary["warnings"]) + "</ul>")
    # metrics per frame
    obj_stages = []
    for f in frames:
        for s in (f["objective"] or {}):
            if s not in obj_stages:
                obj_stages.append(s)
    rows = []
    for f in frames:
        ious = list((f["iou"] or {}).values())
        cls = " class='bad'" if ious and min(ious) < 0.95 else ""
        hull = list((f.get("hull_iou") or {}).values())
        flags = ", ".join(q["flag"] for q in f.get("quality_flags") or [])
        row = [f["folder"] + (" (resumed)" if f["resumed"] else ""), _fmt(f.get("fitted_by")), _fmt(f["mean_iou"]),
               f"<span{cls}>{_fmt(min(ious) if ious else None)}</span>",
               _fmt(float(np.mean(hull)) if hull else None),
               f"<span class='bad'>{e(flags)}</span>" if flags else "–"]
        for s in obj_stages:
            o = (f["objective"] or {}).get(s) or {}
            row.append(_fmt(o.get("eq5")))
        rows.append(row)
    parts.append("<h2>Metrics per frame</h2>")
    parts.append(_table(["frame", "fitted by", "mean IoU", "min IoU", "hull mean IoU", "quality flags"]
                        + [f"Eq. 5 after {s}" for s in obj_stages],
                        rows))
    # ground truth
    if any(f["ground_truth"] for f in frames):
        keys = [("surface_mean_mm", "surface mean (mm)"), ("surface_p95_mm", "surface p95 (mm)"),
                ("joint_mean_mm", "joint mean (mm)"), ("vertex_mean_mm", "vertex mean (mm)"),
                ("hull_surface_mean_mm", "bare hull surface mean (mm)")]
        rows = [[f["folder"]] + [_fmt((f["ground_truth"] or {}).get(k), 3) for k, _ in keys] for f in frames]
        parts.append("<h2>Error against the capture's ground truth (gt/)</h2>")
        parts.append(_table(["frame"] + [h for _, h in keys], rows))
    # timings
    rows = [[f["folder"]] + [_fmt((f["timings_s"] or {}).get(s), 3) for s in stages] + [_fmt(f["total_s"], 3)]
            for f in frames]
    parts.append("<h2>Timings per stage (seconds)</h2>")
    parts.append(_table(["frame"] + stages + ["total"], rows))
    # shape
    if summary.get("shape") is not None:
        given = (summary.get("options") or {}).get("shape") is not None
        parts.append("<h2>Shape coefficients (units of sigma)" + (", given (held fixed)" if given else "") + "</h2>")
        parts.append("<p>" + ", ".join(f"{v:+.3f}" for v in summary["shape"]) + "</p>")
    # overlays
    parts.append("<h2>Overlays</h2><p class='key'>"
                 "<span style='background:rgb(225,225,225)'></span>observed and model"
                 "<span style='background:rgb(235,30,45)'></span>observed only"
                 "<span style='background:rgb(0,215,230)'></span>model only</p>")
    iou_of = {f["folder"]: f["iou"] or {} for f in frames}
    body_files = body_files or {}
    for folder in dict.fromkeys([*overlay_files, *body_files]):
        parts.append(f"<h3>frame {e(folder)}</h3><div class='grid'>")
        if folder in body_files:
            parts.append(_figure(body_files[folder], "fitted body", "fitted body, front and left side"))
        for cam, rel in overlay_files.get(folder, []):
            parts.append(_figure(rel, cam, f"{cam} IoU {_fmt(iou_of.get(folder, {}).get(cam))}"))
        parts.append("</div>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report(out, summary: dict) -> Path:
    """Write OUT/summary.json and OUT/report.html (atomically); returns the report's path.

    Overlays and body pictures are linked relatively (``<frame>/overlay/<cam>.png``, ``<frame>/body.png``), so
    the page opens from disk without a server and stays small for long sequences.
    """
    out = Path(out)
    overlay_files, body_files = {}, {}
    for f in summary["frames"]:
        d = out / f["folder"] / "overlay"
        cams = [c for c in summary["cameras"] if (d / f"{c}.png").is_file()]
        overlay_files[f["folder"]] = [(c, f"{f['folder']}/overlay/{c}.png") for c in cams]
        if (out / f["folder"] / "body.png").is_file():
            body_files[f["folder"]] = f"{f['folder']}/body.png"
    write_json(out / "summary.json", summary)
    path = out / "report.html"
    with atomic_write(path, "w") as fh:
        fh.write(render_html(summary, overlay_files, body_files))
    return path
