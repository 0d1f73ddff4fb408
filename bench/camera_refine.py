"""Camera refinement (``refine_cameras``) on synthetic captures with one camera's calibration off.

Per seed: the capture's camera 1 is given rotated by ``--deg`` about a fixed oblique axis and moved by ``--cm``
in its own frame (its masks stay those of the true camera); the first frame is fitted with the true calibration,
with the perturbed one as it is, and with the perturbed one and ``refine_cameras=--mode``, once per value of
``--refine-frames`` (the frames the corrections are refitted over, spread over the capture's ``--frames``
frames; 1: the first frame alone). ``--motion walk`` (1.2 m/s at ``--fps``) moves the person through the rig.
Printed: the mean surface distance to the ground truth of the first frame's fit, and for the refined camera its
remaining error against the true camera: rotation (deg), centre (mm; and its part along the optical axis) and the
mean reprojection distance of the true body's vertices (px, and as an angle at the focal length), and the
refinement stage's seconds.

``python bench/camera_refine.py [--device cuda] [--cameras 8] [--size 1004] [--seeds 1001-1003] [--deg 1]
[--cm 2] [--mode auto] [--frames 5 --motion walk --fps 5] [--refine-frames 1,5]``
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
    along = float(1e3 * abs(true.R[2] @ (refined.center - true.center)))  # along the optical axis
    return {"deg": float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))),
            "centre_mm": float(1e3 * np.linalg.norm(refined.center - true.center)), "axis_mm": along,
            "reproj_px": reproj,
            "reproj_deg": float(np.degrees(reproj / true.K[0, 0]))}


def first_frame(capture, frames, args, **options):
    """The first frame's result of a run over ``frames`` (one shape window frame: the first frame's own fit)."""
    import warpfit

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = warpfit.fit_iter(capture, frames, device=args.device, progress=False, overlays=False,
                               body_image=False, shape_frames=1, **options)
        try:
            return next(run)
        finally:
            run.close()


def run_seed(seed, args) -> dict:
    from warpfit.fitting.camera_refine import apply_corrections, corrected_camera
    from warpfit.synth import make_capture

    cap = make_capture(seed=seed, cameras=args.cameras, size=args.size, frames=args.frames, motion=args.motion,
                       fps=args.fps, device=args.device)
    cams = list(cap.cameras)
    cams[1] = corrected_camera(cams[1], np.radians(args.deg) * AXIS / np.linalg.norm(AXIS),
                               0.01 * args.cm * DIRECTION / np.linalg.norm(DIRECTION))
    bad = dataclasses.replace(cap, cameras=cams)
    row = {"seed": seed, "true_mm": first_frame(cap, 0, args).metrics["ground_truth"]["surface_mean_mm"],
           "off_mm": first_frame(bad, 0, args).metrics["ground_truth"]["surface_mean_mm"], "refined": {}}
    for n in args.refine_frames:
        r = first_frame(bad, f"0:{args.frames}", args, refine_cameras=args.mode, refine_frames=n)
        info = r.metrics["objective"].get("cameras") or {}
        out = {"mm": r.metrics["ground_truth"]["surface_mean_mm"], "cameras": info.get("refined"),
               "frames": info.get("frames", [0]), "s": r.metrics["timings_s"].get("cameras")}
        if info:
            fixed = apply_corrections(cams, info["corrections"])
            out["camera"] = camera_error(fixed[1], cap.cameras[1], cap.gt[0].vertices)
        row["refined"][n] = out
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
    p.add_argument("--frames", type=int, default=1)
    p.add_argument("--motion", default="static")
    p.add_argument("--fps", type=float, default=25.0)
    p.add_argument("--refine-frames", default="1", help="comma-separated values of option refine_frames")
    args = p.parse_args(argv)
    args.refine_frames = [int(x) for x in args.refine_frames.split(",")]
    lo, _, hi = args.seeds.partition("-")
    for seed in range(int(lo), int(hi or lo) + 1):
        row = run_seed(seed, args)
        for n, r in row["refined"].items():
            cam = r.get("camera") or {}
            print(f"{args.cameras} cams {args.size} px {args.motion} seed {seed} refine_frames {n} {r['frames']}: "
                  f"surface mm true {row['true_mm']:.2f} off {row['off_mm']:.2f} refined {r['mm']:.2f} "
                  f"({r['mm'] / row['true_mm']:.2f} x) | refined {r['cameras']}: camera 1 left "
                  f"{cam.get('deg', float('nan')):.3f} deg, centre {cam.get('centre_mm', float('nan')):.1f} mm "
                  f"({cam.get('axis_mm', float('nan')):.1f} along the axis), "
                  f"reprojection {cam.get('reproj_px', float('nan')):.2f} px = "
                  f"{cam.get('reproj_deg', float('nan')):.3f} deg | refine {r['s'] or 0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
