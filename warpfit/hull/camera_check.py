"""``warpfit check``: which camera of a rig disagrees with the others, and what to fix.

Per camera, from the calibration alone: the principal point (outside the image: intrinsics for another image
size), whether the person (the capture volume without masks) is in view, the pixel aspect. With masks, the
silhouette consistency of :mod:`warpfit.hull.consistency`, pooled over the frames checked:

- ``unexplained``: the share of the camera's silhouette that the hull of the other cameras does not explain
  (its leave-one-out prediction);
- ``cuts``: the share of the other cameras' silhouettes that the camera's cone cuts away (how much less of
  them the full hull explains than the hull without this camera).

Decisions are relative to the rig. Its inconsistency is the share of all silhouette pixels the full hull
leaves unexplained. The camera whose removal leaves the rest consistent, and no other removal does nearly as
well, is the candidate (when none is, and the rig has 5 cameras or more, the two best together); the rest is
measured again without it, and it is flagged when its figure (the larger of the two) passes the thresholds
and ``relative`` times the rest's own median figure (their noise floor: noisy masks raise everyone's); then
the next one is sought among the rest (greedy, while 3 cameras stay trusted). Cameras that each alone explain
the rig's inconsistency are all suspect (which one is off cannot be told); a rig inconsistent beyond
``gross`` with nobody to blame has every camera suspect. Thresholds (``THRESHOLDS``) were set on synthetic
rigs of 3-10 cameras (docs/DECISIONS.md).

What to fix comes from :mod:`warpfit.hull.camera_diagnosis`: the 2D turn, zoom and shift that best move the
flagged camera's silhouette onto what the trusted cameras' hull predicts for it (a shift: rotated or
translated; a turn about the principal point: rotated about the viewing axis; a zoom: focal length).
"""

from __future__ import annotations

import numpy as np

from ..capture.masks import clean_masks
from ..errors import InputError, WarpfitError
from ..ops.carve import ring_box
from .camera_diagnosis import describe, out_of_step, register
from .consistency import PERSON_PX, TOLERANCE_PX, measure_frame

THRESHOLDS = {
    "drop": 0.003,  # the rig's inconsistency a flagged camera must explain (share of all silhouette pixels)
    "unique": 1.5,  # ... and removing any other camera must leave this many times more unexplained
    "gap": 0.0005,  # ... and at least this much more
    "suspect": 0.003,  # a flagged camera's figure (the larger of unexplained and cuts): suspect from here ...
    "bad": 0.02,  # ... bad from here
    "relative": 3.0,  # ... and at least this many times the rig's noise floor (the others' median figure)
    "unresolved": 0.01,  # inconsistency no single camera explains: cameras tied for it suspect from here
    "gross": 0.1,  # inconsistency no camera explains at all: every camera suspect from here
}
PRINCIPAL_OUTSIDE = 0.1  # principal point beyond the image border by this fraction of its size: bad
ASPECT_RANGE = (0.9, 1.1)  # fx / fy outside: suspect
MAX_FRAMES = 3  # frames a capture is checked on by default, spread over it
STATUSES = ("ok", "suspect", "bad")


# ---------------------------------------------------------------------------------------------- geometry
def camera_geometry(cam, target) -> tuple[dict, list]:
    """The calibration's own figures of one camera and its problems [(status, problem, fix)].

    target: (3,) metres, a point that must be in view (the person's box centre, or the camera ring's)."""
    uv, z = cam.project(np.asarray(target, float)[None])
    in_view = bool(z[0] > cam.near and np.all(np.isfinite(uv))
                   and 0 <= uv[0, 0] <= cam.width - 1 and 0 <= uv[0, 1] <= cam.height - 1)
    cx, cy = float(cam.K[0, 2]), float(cam.K[1, 2])
    centre = np.array([(cam.width - 1) / 2, (cam.height - 1) / 2])
    geo = {
        "width": cam.width,
        "height": cam.height,
        "principal_point": [round(cx, 2), round(cy, 2)],
        "principal_offset_px": round(float(np.linalg.norm(cam.K[:2, 2] - centre)), 2),
        "position": [round(float(x), 4) for x in cam.center],
        "forward": [round(float(x), 4) for x in cam.forward],
        "volume_in_view": in_view,
    }
    problems = []
    mx, my = PRINCIPAL_OUTSIDE * cam.width, PRINCIPAL_OUTSIDE * cam.height
    if not (-mx <= cx <= cam.width - 1 + mx and -my <= cy <= cam.height - 1 + my):
        problem = f"principal point ({cx:.0f}, {cy:.0f}) lies outside its {cam.width} x {cam.height} image"
        fix = (f"intrinsics for another image size (pass --resized) or wrong: re-run the intrinsic calibration of "
               f"{cam.name}")
        problems.append(("bad", problem, fix))
    if not in_view:
        fix = f"its rotation is wrong (transposed or inverted?): re-run the extrinsic calibration of {cam.name}"
        problems.append(("bad", "the person (the capture volume) is not in its view", fix))
    aspect = float(cam.K[0, 0] / cam.K[1, 1])
    if not ASPECT_RANGE[0] <= aspect <= ASPECT_RANGE[1]:
        problems.append(("suspect", f"fx / fy = {aspect:.3f}: pixels are rarely that far from square",
                         f"check the intrinsic calibration of {cam.name}"))
    return geo, problems


# ---------------------------------------------------------------------------------------------- rig statistics
def rig_figures(unexplained, pixels, trusted) -> dict:
    """Figures of one measurement (pooled counts) for the cameras ``trusted`` (K,) bool.

    Returns inconsistency (share of the trusted silhouettes the full hull leaves unexplained), without[j]
    (the same for the trusted cameras but j, with j left out of the hull), unexplained[j] (share of camera j's
    silhouette the hull of the trusted others leaves unexplained; the trusted hull for a camera not trusted),
    cuts[j] (share of the other trusted silhouettes camera j's cone cuts away; 0 for a camera not trusted)."""
    U, N = np.asarray(unexplained, float), np.asarray(pixels, float)
    K = len(N)
    T = np.asarray(trusted, bool) & (N > 0)
    total = max(N[T].sum(), 1.0)
    full = U[K]
    inconsistency = full[T].sum() / total
    without = np.full(K, np.nan)
    cuts = np.zeros(K)
    own = np.zeros(K)
    for j in range(K):
        rest = T.copy()
        rest[j] = False
        denom = max(N[rest].sum(), 1.0)
        if T[j]:
            without[j] = U[j][rest].sum() / denom
            cuts[j] = max(0.0, (full[rest].sum() - U[j][rest].sum()) / denom)
            own[j] = U[j, j] / N[j]
        elif N[j] > 0:
            own[j] = full[j] / N[j]
    return {"inconsistency": float(inconsistency), "without": without, "unexplained": own, "cuts": cuts}


def culprit(fig, trusted, thresholds=THRESHOLDS):
    """The one trusted camera whose removal leaves the rest consistent, or None: it must explain at least
    ``drop`` of the rig's inconsistency and leave ``unique`` times less unexplained than any other removal."""
    idx = np.flatnonzero(trusted)
    if len(idx) < 3:
        return None
    w = fig["without"][idx]
    order = np.argsort(w)
    best, second = w[order[0]], w[order[1]]
    if fig["inconsistency"] - best < thresholds["drop"]:
        return None
    if second - best < thresholds["gap"] or second < thresholds["unique"] * best:
        return None
    return int(idx[order[0]])


def tied_cameras(fig, trusted, thresholds=THRESHOLDS) -> list:
    """The trusted cameras whose removal each explains most of the rig's inconsistency, when it is at least
    ``unresolved`` and there are several of them (one of them is off, which cannot be told), else []."""
    idx = np.flatnonzero(trusted)
    drop = fig["inconsistency"] - fig["without"][idx]
    tied = [int(i) for i in idx[drop >= max(thresholds["drop"], 0.5 * fig["inconsistency"])]]
    return tied if len(tied) >= 2 and fig["inconsistency"] >= thresholds["unresolved"] else []


# ---------------------------------------------------------------------------------------------- the check
def _frames_of(masks) -> list:
    """masks: (K, H, W), (F, K, H, W) or a sequence of (K, H, W) -> list of (K, H, W) arrays."""
    if isinstance(masks, (list, tuple)):
        return [np.asarray(m) for m in masks]
    m = np.asarray(masks)
    if m.ndim == 4:
        return list(m)
    return [m]


def _pool(counts):
    U = sum(c.unexplained for c in counts)
    N = sum(c.pixels for c in counts)
    return U, N, sum(c.overlap for c in counts), sum(c.union for c in counts)


def check_cameras(cameras, masks=None, *, device=None, clean: bool = True, person_px: int = PERSON_PX,
                  tolerance_px: int = TOLERANCE_PX, thresholds=None, frames=None) -> dict:
    """Check every camera against the others (module docstring; FORMATS.md ``warpfit check`` JSON).

    cameras: K :class:`~warpfit.capture.cameras.Camera`; masks: None (the calibration only), (K, H, W) 0/1 of
    one frame, or several frames as (F, K, H, W) or a list of (K, H, W) (cameras of different sizes use the
    top-left width x height of each view); clean: clean the masks as the fit does
    (:func:`~warpfit.capture.masks.clean_masks`); person_px: the working scale (masks downsampled so the person
    is about this tall); frames: the frame numbers of ``masks``, for the report.
    Returns ``{"ok", "status", "cameras": {name: {"ok", "status", "figure", "unexplained", "cuts", "hull_iou",
    "problems", "fix", ...geometry}}, "rig": {...}, ...}``.
    """
    th = dict(THRESHOLDS, **(thresholds or {}))
    cameras = list(cameras)
    if not cameras:
        raise InputError("check: no cameras to check")
    names = [c.name for c in cameras]
    entries = {n: {"ok": True, "status": "ok", "figure": None, "unexplained": None, "cuts": None, "hull_iou": None,
                   "problems": [], "fix": None} for n in names}
    result = {"ok": True, "status": "ok", "cameras": entries, "rig": {}, "thresholds": th}
    found = {n: [] for n in names}  # (status, problem, fix)

    views = None if masks is None else _frames_of(masks)
    if views is not None:
        for v in views:
            if v.ndim != 3 or v.shape[0] != len(cameras):
                raise InputError(f"check: masks expect shape ({len(cameras)}, H, W) per frame but got {v.shape}")
        if clean:
            views = [clean_masks(v) for v in views]
    result["frames"] = None if views is None else (list(frames) if frames is not None else list(range(len(views))))

    contexts = [{} for _ in views or []]
    counts = []
    if views is not None:
        present = np.array([[bool(v[k, : c.height, : c.width].any()) for k, c in enumerate(cameras)] for v in views])
        usable = present.any(0)
        for k in np.flatnonzero(~usable):
            found[names[k]].append(("bad", "its mask is empty in every frame checked",
                                    f"segment the frames of {names[k]} again (or leave it out with --cameras)"))
        if usable.sum() < 3:
            raise InputError(f"check: at least 3 cameras with a non-empty mask are needed but {int(usable.sum())} "
                             "have one")
        counts = _measure(cameras, views, contexts, usable, device, person_px, tolerance_px)
        boxes = [ctx.get("bounds") for ctx in contexts]
        target = np.mean([b.mean(0) for b in boxes if b is not None], 0) if any(b is not None for b in boxes) \
            else ring_box(cameras).mean(0)
    else:
        target = ring_box(cameras).mean(0)
    for cam in cameras:
        geo, problems = camera_geometry(cam, target)
        entries[cam.name].update(geo)
        found[cam.name].extend(problems)

    if views is not None:
        _consistency(result, cameras, views, contexts, counts, usable, found, device, person_px, tolerance_px, th)
    for n in names:
        e = entries[n]
        for status, problem, fix in found[n]:
            e["problems"].append(problem)
            if e["fix"] is None or STATUSES.index(status) > STATUSES.index(e["status"]):
                e["fix"] = fix
            e["status"] = max(e["status"], status, key=STATUSES.index)
        e["ok"] = e["status"] == "ok"
    result["status"] = max((e["status"] for e in entries.values()), key=STATUSES.index)
    result["ok"] = result["status"] == "ok"
    return result


def _measure(cameras, views, contexts, carving, device, person_px, tolerance_px, keep=()):
    counts = [measure_frame(cameras, v, carving, device=device, person_px=person_px, tolerance_px=tolerance_px,
                            context=ctx, keep=keep) for v, ctx in zip(views, contexts)]
    return None if any(c is None for c in counts) else counts


def _moving(views, cameras, iou: float = 0.9) -> bool:
    """Whether the person moves between the frames checked (some camera's masks of two frames overlap less
    than ``iou``)."""
    for k, c in enumerate(cameras):
        ms = [v[k, : c.height, : c.width] != 0 for v in views]
        for a in ms[1:]:
            union = np.count_nonzero(a | ms[0])
            if union and np.count_nonzero(a & ms[0]) < iou * union:
                return True
    return False


def noise_floor(fig, trusted) -> float:
    """The rig's own disagreement: the median over the trusted cameras of their larger figure."""
    idx = np.flatnonzero(trusted)
    return float(np.median(np.maximum(fig["unexplained"][idx], fig["cuts"][idx]))) if len(idx) else 0.0


def _consistency(result, cameras, views, contexts, counts, usable, found, device, person_px, tolerance_px, th):
    """The silhouette part of :func:`check_cameras`: the greedy search for cameras the rest does not agree with."""
    names = [c.name for c in cameras]
    entries = result["cameras"]
    if counts is None:
        for n in names:
            found[n].append(("suspect", "the silhouettes carve to an empty volume",
                             "the calibration is wrong for several cameras, or the masks are not of one moment"))
        result["rig"] = {"inconsistency": None}
        return
    factor = counts[0].factor
    moving = _moving(views, cameras)
    trusted = usable.copy()
    U, N, overlap, union = _pool(counts)
    fig = first = rig_figures(U, N, trusted)
    flagged = []  # (camera index, status, unexplained, cuts, (what it shows, fix))

    def leave_out(group):
        """Measure the rig without the cameras ``group``; their entries when each disagrees beyond the rest's
        noise, else None."""
        rest = trusted.copy()
        rest[list(group)] = False
        again = _measure(cameras, views, contexts, rest, device, person_px, tolerance_px, keep=tuple(group))
        if again is None:
            return None
        U2, N2, overlap2, union2 = _pool(again)
        fig2 = rig_figures(U2, N2, rest)
        floor = th["relative"] * noise_floor(fig2, rest)
        found_now = []
        for b in group:
            unexplained, cuts = float(fig2["unexplained"][b]), float(fig["cuts"][b])
            figure = max(unexplained, cuts)
            status = ("bad" if figure >= max(th["bad"], floor) else
                      "suspect" if figure >= max(th["suspect"], floor) else None)
            if status is None:  # its disagreement is no larger than the rig's own
                return None
            # the 2D transform moving its silhouette onto the prediction in each frame (at most MAX_FRAMES): the
            # frame where it has most pixels names it; shifts that differ from frame to frame, a sync error
            shown = [c.views[b] for c in again if b in c.views]
            shown = sorted(shown, key=lambda v: -v[0].sum())[:MAX_FRAMES]
            regs = [register(*shown[0][:3])]
            regs += [register(mask, predicted, centre, fixed=(regs[0]["angle_deg"], regs[0]["scale"]))
                     for mask, predicted, centre, _ in shown[1:]]
            mask, _, centre, focal = shown[0]
            factor = again[0].factor
            said = out_of_step(names[b], [r["shift_px"] for r in regs], factor) or \
                describe(names[b], regs[0], mask, centre, focal, factor, unexplained, cuts)
            if moving and said[1].startswith("rotated or translated"):  # a steady walk shifts a lagging view alike
                said = (said[0], said[1] + " (or, as the person moves, its frames are out of step with the others')")
            found_now.append((b, status, unexplained, cuts, said))
        return found_now, rest, fig2, overlap2, union2

    tied = []
    while trusted.sum() >= 3:
        b = culprit(fig, trusted, th)
        group = [b] if b is not None else []
        if b is None and trusted.sum() >= 5 and fig["inconsistency"] >= th["unresolved"]:
            # two cameras off: removing either leaves the other; try the two best together
            idx = np.flatnonzero(trusted)
            best2 = [int(i) for i in idx[np.argsort(fig["without"][idx])[:2]]]
            if fig["inconsistency"] - fig["without"][best2[0]] >= th["drop"]:
                group = best2
        if not group:
            tied = tied_cameras(fig, trusted, th)
            break
        outcome = leave_out(group)
        if outcome is None:
            break
        found_now, trusted, fig, overlap, union = outcome
        flagged.extend(found_now)
    for k, n in enumerate(names):
        if usable[k]:
            e = entries[n]
            e["unexplained"] = round(float(fig["unexplained"][k]), 5)
            e["cuts"] = round(float(fig["cuts"][k]), 5)
            e["hull_iou"] = round(float(overlap[k] / union[k]), 4) if union[k] > 0 else None
    for b, status, unexplained, cuts, (shows, fix) in flagged:
        e = entries[names[b]]
        e["unexplained"], e["cuts"] = round(unexplained, 5), round(cuts, 5)
        problem = (f"{100 * unexplained:.1f} % of its silhouette is outside the other cameras' hull and it cuts "
                   f"{100 * cuts:.1f} % off theirs; {shows}")
        found[names[b]].append((status, problem, fix))
    if tied:
        which = ", ".join(names[k] for k in tied)
        for k in tied:
            problem = (f"one of {which} disagrees with the others: the rig without any one of them agrees, so "
                       "which cannot be told")
            fix = f"add a camera, or re-run the calibration of {which} one by one"
            found[names[k]].append(("suspect", problem, fix))
    elif not flagged and fig["inconsistency"] >= th["gross"]:
        for k in np.flatnonzero(trusted):
            problem = (f"the cameras disagree ({100 * fig['inconsistency']:.1f} % of their silhouette pixels "
                       "unexplained) and no camera explains it")
            found[names[k]].append(("suspect", problem,
                                    "several cameras are off, or the masks are poor: check them one by one"))
    for n in names:
        e = entries[n]
        if e["unexplained"] is not None:
            e["figure"] = round(max(e["unexplained"], e["cuts"]), 5)
    result["rig"] = {"inconsistency": round(first["inconsistency"], 5),
                     "inconsistency_without_flagged": round(fig["inconsistency"], 5),
                     "noise_floor": round(noise_floor(fig, trusted), 5),
                     "flagged": [names[b] for b, *_ in flagged], "trusted": [names[k] for k in np.flatnonzero(trusted)]}
    result["downsample"] = factor


# ---------------------------------------------------------------------------------------------- reports
def format_table(result) -> str:
    """A plain-text report of a :func:`check_cameras` result: one line per camera, then what to fix."""
    lines = [f"{'camera':<16} {'status':<8} {'unexpl %':>8} {'cuts %':>7} {'size':>11} {'pp_off':>7}  problems"]
    for name, e in result["cameras"].items():
        un = "-" if e.get("unexplained") is None else f"{100 * e['unexplained']:.2f}"
        cu = "-" if e.get("cuts") is None else f"{100 * e['cuts']:.2f}"
        size = f"{e.get('width', '?')}x{e.get('height', '?')}"
        pp = e.get("principal_offset_px")
        pp_s = "-" if pp is None else f"{pp:.1f}"
        lines.append(f"{name:<16} {e['status']:<8} {un:>8} {cu:>7} {size:>11} {pp_s:>7}  " + "; ".join(e["problems"]))
    rig = result.get("rig") or {}
    if result.get("frames") is None:
        lines.append("no masks: calibration only")
    elif rig.get("inconsistency") is not None:
        lines.append(f"rig: {100 * rig['inconsistency']:.2f} % of the silhouette pixels unexplained"
                     + (f", {100 * rig['inconsistency_without_flagged']:.2f} % without "
                        f"{', '.join(rig['flagged'])}" if rig.get("flagged") else "")
                     + f" (frames {', '.join(str(f) for f in result['frames'])})")
    fixes = [f"{name}: {e['fix']}" for name, e in result["cameras"].items() if e.get("fix")]
    lines.extend(["to fix:"] + [f"  {f}" for f in fixes] if fixes else ["all cameras look consistent"])
    return "\n".join(lines)


def precheck(capture_or_views, frame=None, *, device=None, person_px: int = PERSON_PX) -> list[str]:
    """The check's cheap part, for the fit to warn before it starts: the calibration figures of every camera and
    the silhouette consistency of one frame. Returns one warning string per camera that is not ok ([] when all
    are).

    capture_or_views: a :class:`~warpfit.capture.views.Views` (one frame's cameras and masks, used as they are)
    or a capture (an opened folder, or an in-memory synthetic capture: its masks are cleaned as the fit cleans
    them); frame: the frame of a capture (default: its first). On a CPU, 8 views of 1004 x 1004 take about
    1 s, 2 s with a camera flagged (its second measurement and diagnosis).
    """
    if hasattr(capture_or_views, "masks") and not hasattr(capture_or_views, "frames"):  # Views
        cameras, masks, clean, label = list(capture_or_views.cameras), capture_or_views.masks, False, None
    else:
        cap = capture_or_views
        frame = cap.frames[0] if frame is None else frame
        cameras = list(cap.cameras)
        masks = cap.masks(frame) if callable(cap.masks) else cap.masks[list(cap.frames).index(frame)]
        clean, label = True, frame
    try:
        result = check_cameras(cameras, masks, device=device, clean=clean, person_px=person_px,
                               frames=None if label is None else [label])
    except WarpfitError as exc:
        return [f"camera check skipped: {' '.join(str(exc).split())}"]
    out = []
    for name, e in result["cameras"].items():
        if not e["ok"]:
            fix = e["fix"] or ""
            if "extrinsic" in fix:  # a small turn or move: the fit can correct it from the silhouettes
                fix += ", or fit with --refine-cameras"
            out.append(f"camera '{name}' looks {e['status']}: {'; '.join(e['problems'])}: {fix} "
                       "(warpfit check CAPTURE for the full report)")
    return out
