"""Camera refinement (``refine_cameras``) on synthetic captures with one camera's calibration off.

Per seed: the capture's camera 1 is given rotated by ``--deg`` about a fixed oblique axis and moved by ``--cm``
in its own frame (its masks stay those of the true camera); the first frame is fitted three ways: with the true
calibration, with the perturbed one as it is, and with the perturbed one and ``refine_cameras="auto"``. Printed:
the mean surface distance to the ground truth of each, and for the refined camera its remaining error against the
true camera: rotation (deg), centre (mm) and the mean reprojection distance of the true body's vertices (px, and
as an angle at the focal length).

``python bench/camera_refine.py [--device cuda] [--cameras 8] [--size 1004] [--seeds 1001-1003] [--deg 1]
[--cm 2] [--mode auto]``
"""

from __future__ import annotations

import argparse
import dataclasses
import warnings

import numpy as np

AXIS, DIRECTION = np.array([0.3, -0.8, 0.5]), np.array([0.6, 0.3, -0.74])


def camera_error(refined, true, vertices) -> dict:
    dR = refined.R @ true.R.T
    reproj = float(np.linalg.norm(refined.project(vertices)[0] - true.project(vertices)[0], axis=1).mean())
    return {"deg": float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))),
            "centre_mm": float(1e3 * np.linalg.norm(refined.center - true.center)), "reproj_px": reproj,
            "reproj_deg": float(np.degrees(reproj / true.K[0, 0]))}


def run_seed(seed, args) -> dict:
    import warpfit
    from warpfit.fitting.camera_refine import apply_corrections, corrected_camera
    from warpfit.synth import make_capture

    cap = make_capture(seed=seed, cameras=args.cameras, size=args.size, device=args.device)
    cams = list(cap.cameras)
    cams[1] = corrected_camera(cams[1], np.radians(args.deg) * AXIS / np.linalg.norm(AXIS),
                               0.01 * args.cm * DIRECTION / np.linalg.norm(DIRECTION))
    bad = dataclasses.replace(cap, cameras=cams)
    row = {"seed": seed}
    for label, capture, mode in (("true", cap, False), ("off", bad, False), ("refined", bad, args.mode)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = warpfit.fit(capture, 0, device=args.device, progress=False, refine_cameras=mode, overlays=False,
                            body_image=False)[0]
        row[label + "_mm"] = r.metrics["ground_truth"]["surface_mean_mm"]
        info = r.metrics["objective"].get("cameras")
        if info:
            fixed = apply_corrections(cams, info["corrections"])
            row["refined_cameras"] = info["refined"]
            row["camera"] = camera_error(fixed[1], cap.cameras[1], cap.gt[0].vertices)
            row["refine_s"] = r.metrics["timings_s"].get("cameras")
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default=None)
    p.add_argument("--cameras", type=int, default=8)
    p.add_argument("--size", type=int, default=1004)
    p.add_argument("--seeds", default="1001-1003")
    p.add_argument("--deg", type=float, default=1.0)
    p.add_argument("--cm", type=float, default=2.0)
    p.add_argument("--mode", default="auto")
    args = p.parse_args(argv)
    lo, _, hi = args.seeds.partition("-")
    for seed in range(int(lo), int(hi or lo) + 1):
        row = run_seed(seed, args)
        cam = row.get("camera") or {}
        print(f"{args.cameras} cams {args.size} px seed {seed}: surface mm true {row['true_mm']:.2f} off "
              f"{row['off_mm']:.2f} refined {row['refined_mm']:.2f} ({row['refined_mm'] / row['true_mm']:.2f} x) | "
              f"refined {row.get('refined_cameras')}: camera 1 left {cam.get('deg', float('nan')):.3f} deg, "
              f"centre {cam.get('centre_mm', float('nan')):.1f} mm, reprojection {cam.get('reproj_px', float('nan')):.2f}"
              f" px = {cam.get('reproj_deg', float('nan')):.3f} deg | refine {row.get('refine_s') or 0:.1f} s",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
