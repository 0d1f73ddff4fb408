"""Acceptance measurement of the hull skeleton and the pose initialisation on synthetic captures.

For every pose (A-pose, T-pose, arms down, one arm raised, elbows bent, walking stride, slight crouch) and
``--seeds`` seeds: a synthetic capture (``warpfit.synth.make_capture``; the T-pose, which synth does not draw,
is built the same way here), its masks cleaned as the pipeline does (``warpfit.capture.masks.clean_masks``), a
128^3 visual hull (``warpfit.ops.carve``, the pipeline's K - 1 views), ``extract_skeleton`` (hull joints;
given the masks and cameras, so a coarse 4-camera hull is carved again around the body), then every
candidate's IK (``warpfit.fitting.ik.init_pose``) scored by the exact Eq. 5 silhouette cost
(``warpfit.fitting.ik.choose_assignment``) which picks one. Reported per pose and overall:

- hull err: mean (and max) distance of the chosen candidate's 16 canonical joints to the ground truth, cm;
- IK err: the same for the body model's canonical joints after IK of the chosen candidate;
- L/R ok: the chosen candidate is closer to the truth than its left/right mirror; toe ok: the embedding's
  own first guess (toes point forward) was the right one; best ok: the silhouette picked the candidate
  closest to the truth;
- times: skeleton extraction, one IK, and the silhouette choice among all candidates (seconds, this CPU).

Conditions (``--condition``): ``clean8`` (8 cameras, clean masks), ``noisy8`` (8 cameras, realistic noise),
``clean4`` (4 cameras, clean), or ``all``. OpenBLAS is limited to one thread before NumPy loads (set
``OPENBLAS_NUM_THREADS`` yourself to override): on a busy 2-core machine its spinning worker threads made
small SVDs and L-BFGS steps 10-50x slower.

``python bench/measure_skeleton.py --condition all --seeds 2 --json skeleton.json``
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

if __package__ in (None, ""):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

POSES = ("apose", "tpose", "arms_down", "arm_raised", "elbows_bent", "stride", "crouch")
CONDITIONS = {"clean8": (8, "none"), "noisy8": (8, "realistic"), "clean4": (4, "none")}


def tpose_capture(model, seed: int, cameras: int, size: int, noise: str):
    """A synthetic capture in a T-pose, drawn as ``warpfit.synth`` draws its poses (same ranges for shape,
    yaw, placement, cameras and noise). Returns (cameras, masks (K, H, W), gt canonical joints dict)."""
    from warpfit.ops import rasterize_masks
    from warpfit.body.poses import build_pose, rest_joints_of, with_yaw
    from warpfit.synth import OFFSET_M, SHAPE_CLIP, add_realistic_noise, place_cameras

    body_rng, pose_rng, cam_rng, noise_rng = (np.random.default_rng(s)
                                              for s in np.random.SeedSequence([int(seed), 7]).spawn(4))
    shape = np.clip(body_rng.standard_normal(model.num_shape), -SHAPE_CLIP, SHAPE_CLIP)
    yaw = float(pose_rng.uniform(-np.pi, np.pi))
    offset = pose_rng.uniform(-OFFSET_M, OFFSET_M, 2)
    angles = {}
    for s in ("left", "right"):
        angles[f"{s}_arm"] = (float(pose_rng.uniform(82, 98)), float(pose_rng.uniform(-8, 8)))
        angles[f"{s}_elbow"] = float(pose_rng.uniform(0, 12))
    pose = with_yaw(build_pose(model, rest_joints_of(model, shape), angles), yaw)
    out = model.forward(shape=shape, pose=pose)
    pelvis = out.canonical_joints["pelvis"]
    trans = np.array([offset[0] - pelvis[0], offset[1] - pelvis[1], -out.vertices[:, 2].min()])
    body = model.forward(shape=shape, pose=pose, translation=trans)
    cams = place_cameras(body.vertices, cameras, size, cam_rng)
    masks = np.asarray(rasterize_masks(body.vertices, model.faces, cams), dtype=np.uint8)
    if noise == "realistic":
        feet = 0.5 * (body.canonical_joints["left_ankle"] + body.canonical_joints["right_ankle"])
        masks, _ = add_realistic_noise(masks, cams, noise_rng, feet_xy=feet[:2],
                                       fp_camera=int(noise_rng.integers(cameras)))
    return cams, masks, body.canonical_joints


def capture(model, pose: str, seed: int, cameras: int, size: int, noise: str):
    if pose == "tpose":
        return tpose_capture(model, seed, cameras, size, noise)
    from warpfit.synth import make_capture

    cap = make_capture(seed=seed, cameras=cameras, size=size, noise=noise, pose=pose, model=model)
    return cap.cameras, cap.masks[0], cap.gt[0].joints


def _err(a: dict, b: dict, names) -> np.ndarray:
    return np.array([np.linalg.norm(np.asarray(a[n]) - np.asarray(b[n])) for n in names])


def measure_one(model, template, pose, seed, cameras, size, noise, resolution, score_scale, tolerance=None,
                clean=True):
    from warpfit.fitting.ik import choose_assignment
    from warpfit.ops import carve
    from warpfit.hull.skeleton import extract_skeleton
    from warpfit.capture.masks import clean_masks

    cams, masks, gt = capture(model, pose, seed, cameras, size, noise)
    if clean:  # the pipeline's mask clean-up (holes filled, specks dropped) before it carves
        masks = clean_masks(masks)
    names = list(model.canonical_names)
    t0 = time.perf_counter()
    # the pipeline's hull (warpfit.pipeline.frame's hull stage): seen by >= K-1 cameras, tolerance 0 (1 keeps every
    # region only one camera carves: far fatter hulls and ghost limbs on noisy masks)
    tol = 0 if tolerance is None else tolerance
    min_views = cameras - 1 if cameras >= 3 else cameras
    grid = carve(masks, cams, resolution=resolution, tolerance=tol, min_views=min_views)
    t_carve = time.perf_counter() - t0
    t0 = time.perf_counter()
    # masks + cameras: a coarse hull (every 4-camera carve) is carved again around the body
    sk = extract_skeleton(grid, template=template, masks=masks, cameras=cams, min_views=min_views, tolerance=tol)
    t_skel = time.perf_counter() - t0
    t0 = time.perf_counter()
    chosen, iks, scores = choose_assignment(model, sk.candidates, cams, masks, scale=score_scale)
    t_choose = time.perf_counter() - t0
    hull_err = [_err(c, gt, names) for c in sk.candidates]
    means = [float(e.mean()) for e in hull_err]
    mirror = sk.candidate_info[chosen]["mirror_of"]
    ik_err = _err(iks[chosen].joints, gt, names)
    return {
        "pose": pose, "seed": seed, "cameras": cameras, "noise": noise, "tolerance": tol,
        "hull_err_mean_m": means[chosen], "hull_err_max_m": float(hull_err[chosen].max()),
        "ik_err_mean_m": float(ik_err.mean()), "ik_err_max_m": float(ik_err.max()),
        "lr_ok": bool(means[chosen] <= means[mirror]),
        "toe_ok": bool(means[0] <= means[1]),
        "best_ok": bool(means[chosen] <= min(means) + 1e-9),
        "best_hull_err_m": float(min(means)),
        "chosen": int(chosen), "chosen_arms": sk.candidate_info[chosen]["arms"],
        "candidates": len(sk.candidates), "voxel_size_m": float(sk.diagnostics["voxel_size"]),
        "recarved": bool(sk.diagnostics.get("recarved", False)),
        "t_carve_s": t_carve, "t_skeleton_s": t_skel, "t_ik_s": float(iks[chosen].seconds),
        "t_choose_s": t_choose,
        "per_joint_hull_err_m": {n: float(e) for n, e in zip(names, hull_err[chosen])},
        "per_joint_ik_err_m": {n: float(e) for n, e in zip(names, ik_err)},
    }


def summarise(rows):
    def agg(rs):
        he = np.array([r["hull_err_mean_m"] for r in rs])
        hm = np.array([r["hull_err_max_m"] for r in rs])
        ie = np.array([r["ik_err_mean_m"] for r in rs])
        ts = np.array([r["t_skeleton_s"] for r in rs])
        ti = np.array([r["t_ik_s"] for r in rs])
        tc = np.array([r["t_choose_s"] for r in rs])
        return {
            "n": len(rs), "hull_err_cm": 100 * he.mean(), "hull_max_cm": 100 * hm.max(),
            "hull_over15": int((hm > 0.15).sum()), "ik_err_cm": 100 * ie.mean(),
            "lr_ok": float(np.mean([r["lr_ok"] for r in rs])), "toe_ok": float(np.mean([r["toe_ok"] for r in rs])),
            "best_ok": float(np.mean([r["best_ok"] for r in rs])),
            "t_skel_s": float(np.median(ts)), "t_skel_ik_s": float(np.median(ts + ti)),
            "t_skel_ik_max_s": float((ts + ti).max()), "t_choose_s": float(np.median(tc)),
        }

    out = {}
    for pose in POSES:
        rs = [r for r in rows if r["pose"] == pose]
        if rs:
            out[pose] = agg(rs)
    out["all"] = agg(rows)
    return out


def print_table(title, summary):
    print(f"\n{title}")
    head = (f"{'pose':12s} {'n':>3s} {'hull cm':>8s} {'max cm':>7s} {'>15cm':>5s} {'IK cm':>6s} {'L/R ok':>6s} "
            f"{'toe ok':>6s} {'best':>5s} {'skel s':>6s} {'+IK s':>6s} {'max s':>6s} {'choose s':>8s}")
    print(head)
    print("-" * len(head))
    for pose, s in summary.items():
        print(f"{pose:12s} {s['n']:3d} {s['hull_err_cm']:8.1f} {s['hull_max_cm']:7.1f} {s['hull_over15']:5d} "
              f"{s['ik_err_cm']:6.1f} {100 * s['lr_ok']:5.0f}% {100 * s['toe_ok']:5.0f}% {100 * s['best_ok']:4.0f}% "
              f"{s['t_skel_s']:6.2f} {s['t_skel_ik_s']:6.2f} {s['t_skel_ik_max_s']:6.2f} {s['t_choose_s']:8.2f}")


def run_condition(model, template, name, seeds, size, resolution, score_scale, poses=POSES, seed0=1000,
                  verbose=False, tolerance=None, clean=True):
    cameras, noise = CONDITIONS[name]
    rows = []
    for pose in poses:
        for k in range(seeds):
            r = measure_one(model, template, pose, seed0 + k, cameras, size, noise, resolution, score_scale,
                            tolerance, clean)
            rows.append(r)
            if verbose:
                print(f"  {name} {pose:12s} seed {seed0 + k}: hull {100 * r['hull_err_mean_m']:.1f} cm "
                      f"(max {100 * r['hull_err_max_m']:.1f}) IK {100 * r['ik_err_mean_m']:.1f} cm "
                      f"L/R {'ok' if r['lr_ok'] else 'WRONG'} chosen #{r['chosen']} ({r['chosen_arms']}) "
                      f"skel {r['t_skeleton_s']:.2f}s IK {r['t_ik_s']:.2f}s choose {r['t_choose_s']:.2f}s",
                      flush=True)
    return rows


def _meta():
    import platform

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5).stdout.strip()
    except Exception:  # noqa: BLE001 - no git: no commit in the metadata
        commit = None
    try:
        import warp

        wv = warp.__version__
    except Exception:  # noqa: BLE001
        wv = None
    return {"commit": commit, "warp": wv, "numpy": np.__version__, "python": platform.python_version(),
            "machine": platform.machine(), "cpus": os.cpu_count(),
            "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}


def run(device: str = "cpu", quick: bool = True) -> list[dict]:
    """``python -m bench`` entry: skeleton + IK time per capture (A-pose and arms down, 8 clean cameras)."""
    from warpfit.body.model import BodyModel
    from warpfit.hull.template import template_from_model

    model = BodyModel.load()
    tpl = template_from_model(model)
    rows = run_condition(model, tpl, "clean8", 1 if quick else 2, 1004, 128, 4, poses=("apose", "arms_down"))
    t = np.array([r["t_skeleton_s"] + r["t_ik_s"] for r in rows]) * 1e3
    q1, med, q3 = np.percentile(t, [25, 50, 75])
    return [{"name": "hull skeleton + IK (128^3, 8 cams)", "impl": "warpfit (numpy/scipy)", "median_ms": float(med),
             "spread_ms": float(q3 - q1), "repeats": len(t),
             "notes": f"hull err {100 * np.mean([r['hull_err_mean_m'] for r in rows]):.1f} cm"}]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--condition", default="clean8", choices=[*CONDITIONS, "all"])
    ap.add_argument("--seeds", type=int, default=2, help="captures per pose (7 poses)")
    ap.add_argument("--size", type=int, default=1004, help="image size, pixels")
    ap.add_argument("--resolution", type=int, default=128, help="hull voxels along the longest axis")
    ap.add_argument("--score-scale", type=int, default=4, help="mask downsampling for the silhouette choice")
    ap.add_argument("--poses", default=",".join(POSES))
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--tolerance", type=int, default=None,
                    help="carve tolerance (default 0, the pipeline's)")
    ap.add_argument("--no-clean-masks", dest="clean_masks", action="store_false",
                    help="carve the raw masks (default: warpfit.capture.masks.clean_masks first, as the pipeline does)")
    ap.add_argument("--json", default=None, help="write rows and summaries here")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)

    from warpfit.body.model import BodyModel
    from warpfit.hull.template import template_from_model

    model = BodyModel.load()
    tpl = template_from_model(model)
    poses = tuple(p for p in args.poses.split(",") if p)
    conds = list(CONDITIONS) if args.condition == "all" else [args.condition]
    report = {"meta": _meta(), "args": vars(args), "conditions": {}}
    for c in conds:
        rows = run_condition(model, tpl, c, args.seeds, args.size, args.resolution, args.score_scale, poses,
                             args.seed0, args.verbose, args.tolerance, args.clean_masks)
        summ = summarise(rows)
        cams, noise = CONDITIONS[c]
        print_table(f"condition {c}: {cams} cameras, noise {noise}, {args.size} px, hull {args.resolution}^3 "
                    f"(tolerance {rows[0]['tolerance']}), {len(rows)} captures", summ)
        report["conditions"][c] = {"summary": summ, "rows": rows}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(report, fh, indent=1)
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
