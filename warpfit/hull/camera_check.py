"""``warpfit check``: is every camera consistent with the others?

Per camera: image size, principal-point offset from the image centre, viewing direction, and whether the
capture volume (the hull's box; the camera ring's centre without masks) is in view. With masks, a
leave-one-out test: the hull carved from all the OTHER cameras is reprojected into this camera and compared
with its mask (IoU). A miscalibrated or mislabelled camera explains its own silhouette poorly, and its
leave-one-out IoU drops far below the others'.

Method: masks are block-downsampled to at most ``max_size`` pixels (the carve only needs the silhouette
outline at hull resolution); one set of integral images serves all K carves (the left-out camera is just
switched off); the common bounds come from a carve that tolerates one missing camera (so a bad camera does
not shrink the box). The reprojection splats the surface voxels of the hull, each sampled by s^3 sub-points
(s chosen so sub-points land < 0.7 px apart), into the camera: the silhouette of a closed solid is the
projection of its surface, so no interior voxel is needed.

The leave-one-out hull uses the classic voxel-centre test (``centre_only``), not the conservative footprint,
so that it is not dilated by a voxel.

Thresholds (from data, synthetic 8-camera ring, 200 px, a body-like union of boxes and a sphere): clean
cameras give leave-one-out IoUs 0.79-0.96 (median ~0.92; the lowest are the views along a limb that the
other ring cameras cannot carve), a camera rotated by 2 degrees ~0.54, by 5 degrees ~0.18. A camera is
flagged when its IoU is below ``ABS_IOU`` (0.6) or more than ``REL_DROP`` (0.2) below the median. A bad
camera also spoils the others' hulls (their IoUs fell to ~0.45 with a 5 degree error), so the test is
greedy: the worst flagged camera is left out of every hull and the others are measured again; the
reported ``hull_iou`` is the first-round value, ``hull_iou_without_flagged`` the value without the
flagged cameras.
"""

from __future__ import annotations

import math

import numpy as np

from ..capture.masks import downsample_masks
from ..errors import InputError
from ..metrics import iou, outline

ABS_IOU = 0.6
REL_DROP = 0.2
MAX_SIZE = 256
RESOLUTION = 96
POOR_FIT = "silhouette poorly explained by the other cameras' hull"


def surface_voxels(occ: np.ndarray) -> np.ndarray:
    """(nz, ny, nx) 0/1 -> bool mask of occupied voxels with an empty (or outside) 6-neighbour."""
    return outline(occ)


def reproject_grid(grid, camera, device=None, spacing_px: float = 0.7) -> np.ndarray:
    """(H, W) uint8 0/1 silhouette of the occupied voxels of ``grid`` seen by ``camera`` (sub-point splats)."""
    from ..ops.carve import splat_points

    surf = surface_voxels(grid.occupancy)
    iz, iy, ix = np.nonzero(surf)
    if len(iz) == 0:
        return np.zeros((camera.height, camera.width), np.uint8)
    centres = grid.origin + np.stack([ix, iy, iz], 1) * grid.voxel_size
    depth = camera.to_camera(centres)[:, 2]
    front = depth > camera.near
    if not front.any():
        return np.zeros((camera.height, camera.width), np.uint8)
    foot = grid.voxel_size * max(camera.K[0, 0], camera.K[1, 1]) / float(depth[front].min())
    s = int(min(8, max(1, math.ceil(foot / spacing_px))))
    o = (np.arange(s) + 0.5) / s - 0.5
    offs = np.stack(np.meshgrid(o, o, o, indexing="ij"), -1).reshape(-1, 3) * grid.voxel_size
    pts = (centres[:, None, :] + offs[None]).reshape(-1, 3)
    return splat_points(pts, camera, device=device)


def camera_geometry(cam, target) -> dict:
    """Size, principal point offset, viewing direction and whether ``target`` (3,) metres is in view."""
    uv, z = cam.project(np.asarray(target, float)[None])
    in_view = bool(z[0] > cam.near and 0 <= uv[0, 0] <= cam.width - 1 and 0 <= uv[0, 1] <= cam.height - 1)
    centre = np.array([(cam.width - 1) / 2, (cam.height - 1) / 2])
    return {
        "width": cam.width,
        "height": cam.height,
        "principal_point": [round(float(cam.K[0, 2]), 2), round(float(cam.K[1, 2]), 2)],
        "principal_offset_px": round(float(np.linalg.norm(cam.K[:2, 2] - centre)), 2),
        "position": [round(float(x), 4) for x in cam.center],
        "forward": [round(float(x), 4) for x in cam.forward],
        "volume_in_view": in_view,
    }


def check_cameras(cameras, masks=None, resolution: int = RESOLUTION, max_size: int = MAX_SIZE, device=None,
                  abs_iou: float = ABS_IOU, rel_drop: float = REL_DROP) -> dict:
    """Report per camera (FORMATS.md ``warpfit check`` JSON, with extra geometry keys per camera).

    cameras: K :class:`~warpfit.capture.cameras.Camera`; masks: (K, H, W) 0/1 of one frame, or None (geometry only).
    Returns ``{"ok": bool, "cameras": {name: {"ok", "hull_iou", "problems", ...}}, "median_iou", ...}``.
    """
    from ..ops.carve import VoxelGrid, active_cameras, auto_bounds, carve_voxels, integral_images, ring_box
    from ..runtime import resolve_device, warp

    cameras = list(cameras)
    if not cameras:
        raise InputError("no cameras to check")
    report = {name: {"ok": True, "hull_iou": None, "problems": []} for name in (c.name for c in cameras)}
    target = ring_box(cameras).mean(0)
    result = {"ok": True, "cameras": report, "median_iou": None, "thresholds": {"abs_iou": abs_iou, "rel_drop": rel_drop}}
    if masks is None:
        for cam in cameras:
            report[cam.name].update(camera_geometry(cam, target))
            if not report[cam.name]["volume_in_view"]:
                report[cam.name]["problems"].append("the camera ring's centre is not in view")
        _finish(result)
        return result

    wp = warp()
    device = resolve_device(device)
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.shape[0] != len(cameras):
        raise InputError(f"masks expect shape ({len(cameras)}, H, W) but got {masks.shape}")
    factor = max(1, math.ceil(max(masks.shape[1:]) / max_size))
    small = downsample_masks(masks, factor)
    scams = [c.scaled(factor) for c in cameras]
    from ..capture.cameras import camera_args

    sat = integral_images(small, scams, device)
    flags, empty = active_cameras(sat, scams)
    cams = camera_args(scams, device)
    active = wp.array(flags, dtype=wp.int32, device=device)
    n_active = int(flags.sum())
    if n_active < 3:
        raise InputError(f"check needs at least 3 cameras with a non-empty mask but {n_active} have one")
    bounds = auto_bounds(cams, active, sat, scams, tolerance=1)
    target = bounds.mean(0)
    for j, cam in enumerate(scams):
        entry = report[cam.name]
        entry.update(camera_geometry(cameras[j], target))
        if not entry["volume_in_view"]:
            entry["problems"].append("the capture volume (hull box centre) is not in view")
        if cam.name in empty:
            entry["problems"].append("mask is empty")

    def loo_ious(flags_now, which):
        out = {}
        for j in which:
            others = flags_now.copy()
            others[j] = 0
            grid = VoxelGrid.from_bounds(bounds[0], bounds[1], resolution)
            occ = carve_voxels(cams, wp.array(others, dtype=wp.int32, device=device), sat, grid, centre_only=True)
            grid.occupancy = occ.numpy()
            out[j] = float(iou(reproject_grid(grid, scams[j], device), small[j])[0])
        return out

    # Greedy robust pass: a bad camera also spoils the hulls of the others, so once the worst camera is
    # flagged it is left out of every hull and the rest are measured again (at most K - 3 rounds).
    usable = [j for j in range(len(scams)) if flags[j]]
    ious = loo_ious(flags, usable)
    first = dict(ious)
    bad = []
    flags_now = flags.copy()
    while True:
        rest = {j: v for j, v in ious.items() if j not in bad}
        med = float(np.median(list(rest.values())))
        worst = min(rest, key=rest.get)
        if not (rest[worst] < abs_iou or rest[worst] < med - rel_drop) or len(rest) - 1 < 3:
            break
        bad.append(worst)
        flags_now[worst] = 0
        ious.update(loo_ious(flags_now, [j for j in rest if j != worst]))
    for j in usable:
        name = scams[j].name
        report[name]["hull_iou"] = float(round(first[j], 4))
        if j not in bad and ious[j] != first[j]:
            report[name]["hull_iou_without_flagged"] = float(round(ious[j], 4))
        if j in bad:
            report[name]["problems"].append(POOR_FIT)
    rest = [ious[j] for j in usable if j not in bad]
    result["median_iou"] = round(float(np.median(rest)), 4) if rest else None
    result["downsample"] = factor
    result["bounds"] = [[round(float(x), 4) for x in row] for row in bounds]
    _finish(result)
    return result


def _finish(result):
    for entry in result["cameras"].values():
        entry["ok"] = not entry["problems"]
    result["ok"] = all(e["ok"] for e in result["cameras"].values())


def format_table(result) -> str:
    """A plain-text table of a :func:`check_cameras` result."""
    lines = [f"{'camera':<16} {'ok':<4} {'hull_iou':>8} {'size':>11} {'pp_off':>7}  problems"]
    for name, e in result["cameras"].items():
        iou_s = "-" if e.get("hull_iou") is None else f"{e['hull_iou']:.3f}"
        size = f"{e.get('width', '?')}x{e.get('height', '?')}"
        pp = e.get("principal_offset_px")
        pp_s = "-" if pp is None else f"{pp:.1f}"
        lines.append(f"{name:<16} {'yes' if e['ok'] else 'NO':<4} {iou_s:>8} {size:>11} {pp_s:>7}  "
                     + "; ".join(e["problems"]))
    med = result.get("median_iou")
    lines.append(f"median IoU {med:.3f}" if med is not None else "no masks: geometry only")
    lines.append("all cameras look consistent" if result["ok"] else "some cameras look wrong")
    return "\n".join(lines)
