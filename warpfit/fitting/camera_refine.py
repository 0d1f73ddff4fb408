"""Small per-camera extrinsic corrections fitted jointly with the body from the silhouettes (``--refine-cameras``).

Camera k, corrected by a rotation vector ``w_k`` and a translation ``tau_k`` in its own frame, maps a world point X
to ``exp(w_k) (R_k X + t_k) + tau_k``: ``R' = exp(w_k) R_k``, ``t' = exp(w_k) t_k + tau_k`` (the camera sees X as
the original one sees ``R_k^T (exp(w_k)(R_k X + t_k) + tau_k - t_k)``). The cost is the fit's (E_smooth, the
shape and pose priors) plus a prior on the corrections,

    sum_k  prior * [ sqrt(1 + |w_k|^2 / s_w^2) - 1  +  sqrt(1 + |tau_k|^2 / s_t^2) - 1 ],

about linear beyond s_w / s_t: it keeps a correction at 0 unless the silhouettes pay for it, and when several
cameras move together (``all``) it prefers the fewest moving (a rigid motion of the whole rig and the body leaves
the silhouettes unchanged). Bounds: ``|w| <= max_deg`` per component, ``|tau| <= max_m``.

From one frame a camera's rotation and its sideways translation move the silhouettes alike; several frames of a
moving person (:func:`refine_over_frames`: one shape, a pose and translation per frame, the corrections shared)
tell them apart by the bodies' parallax, weakly (sub-pixel at the frames' depth differences: docs/DECISIONS.md).

dE/d(corrections) comes from the pixels' adjoint of the objective (``Objective.uv.grad``) through
:func:`warpfit.ops.camera.camera_correction_gradient` (deterministic); :class:`ModelObjective` itself is not
changed: :class:`CameraObjective` extends it and writes the corrected cameras into its camera arrays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from ..body.params import BodyParams
from ..capture.cameras import Camera, camera_args
from ..capture.masks import downsample_masks
from ..capture.views import Views
from ..errors import InputError
from ..ops.camera import DEFAULT_CHUNKS, camera_correction_gradient, sum_parts
from ..runtime import warp
from .model_objective import ModelObjective
from .optimize import _SCALE, pose_priors

__all__ = [
    "MAX_DEG",
    "MAX_M",
    "CameraObjective",
    "RefineResult",
    "corrected_camera",
    "correction_figures",
    "left_jacobian",
    "refine_cameras",
    "refine_over_frames",
    "so3_exp",
]

MAX_DEG, MAX_M = 3.0, 0.10  # bounds of a correction: a calibration further off needs recalibrating
PRIOR, PRIOR_DEG, PRIOR_M = 2e-5, 0.05, 0.002  # the corrections' prior (weight, s_w in degrees, s_t in metres)
LEVELS, ITERS, RESELECT, PATIENCE = (2, 1), {2: 150, 1: 120}, 20, 2
_UNIT = {"rotation": np.radians(0.5), "translation": 0.01}  # optimiser unit of a correction at the coarsest level


def _hat(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (3,) radians (Rodrigues)."""
    w = np.asarray(w, np.float64)
    th = float(np.linalg.norm(w))
    W = _hat(w)
    if th < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + np.sin(th) / th * W + (1.0 - np.cos(th)) / th ** 2 * W @ W


def left_jacobian(w) -> np.ndarray:
    """J_l(w): ``exp(w + dw) = exp(J_l(w) dw) exp(w)`` to first order."""
    w = np.asarray(w, np.float64)
    th = float(np.linalg.norm(w))
    W = _hat(w)
    if th < 1e-6:
        return np.eye(3) + 0.5 * W + W @ W / 6.0
    return np.eye(3) + (1.0 - np.cos(th)) / th ** 2 * W + (th - np.sin(th)) / th ** 3 * W @ W


def corrected_camera(cam: Camera, w, tau) -> Camera:
    """``cam`` with its extrinsics corrected by (w, tau) in its own frame (module docstring)."""
    Q = so3_exp(w)
    R = Q @ cam.R
    u, _, vt = np.linalg.svd(R)  # orthonormal to float64 precision
    return Camera(cam.name, cam.width, cam.height, cam.K, u @ vt, Q @ cam.t + np.asarray(tau, np.float64), cam.dist,
                  cam.near)


def correction_figures(w, tau) -> dict:
    """The JSON-ready record of one correction: degrees, millimetres and the raw vectors."""
    w, tau = np.asarray(w, np.float64), np.asarray(tau, np.float64)
    return {"rotation_deg": float(np.degrees(np.linalg.norm(w))), "translation_mm": float(1e3 * np.linalg.norm(tau)),
            "rotation_vector": [float(x) for x in w], "translation_m": [float(x) for x in tau]}


class CameraObjective(ModelObjective):
    """:class:`ModelObjective` whose cameras carry corrections (:meth:`set_corrections`) and which also returns
    dE/d(corrections) (:meth:`value_and_grad_cameras`). cameras: at this level (``Camera.scaled``)."""

    def __init__(self, model, cameras, masks, **kw):
        super().__init__(model, cameras, masks, **kw)
        wp = warp()
        self.base = list(cameras)
        self.K = len(self.base)
        self.w = np.zeros((self.K, 3))
        self.tau = np.zeros((self.K, 3))
        self.tau_wp = wp.zeros(self.K, dtype=wp.vec3, device=self.device)
        chunks = max(1, min(DEFAULT_CHUNKS, model.num_vertices))
        self.rot_parts = wp.zeros((self.K, chunks), dtype=wp.vec3d, device=self.device)
        self.trans_parts = wp.zeros((self.K, chunks), dtype=wp.vec3d, device=self.device)

    def _step(self, frozen: bool):
        tape, verts = super()._step(frozen)
        # the pixels' adjoint is zeroed with the tape after the evaluation: take the corrections' gradient now
        camera_correction_gradient(verts, self.objective.cams, self.tau_wp, self.objective.uv.grad,
                                   rot_parts=self.rot_parts, trans_parts=self.trans_parts, read=False)
        return tape, verts

    def set_corrections(self, w, tau) -> None:
        """Corrections (K, 3) radians and (K, 3) metres, camera frames, into the objective's camera arrays."""
        wp = warp()
        w, tau = np.asarray(w, np.float64).reshape(self.K, 3), np.asarray(tau, np.float64).reshape(self.K, 3)
        if np.array_equal(w, self.w) and np.array_equal(tau, self.tau):
            return
        self.w, self.tau = w.copy(), tau.copy()
        cams = [corrected_camera(c, wk, tk) for c, wk, tk in zip(self.base, w, tau)]
        arr = camera_args(cams, self.device)
        wp.copy(self.objective.cams, arr)
        wp.copy(self.objective.raster.cams, arr)
        self.tau_wp.assign(tau.astype(np.float32))

    def value_and_grad_cameras(self, shape, pose, translation, w, tau, *, frozen: bool = False):
        """E_smooth, its body gradient (as :meth:`ModelObjective.value_and_grad`) and (dE/dw (K, 3), dE/dtau
        (K, 3)) at corrections (w, tau)."""
        self.set_corrections(w, tau)
        e, g = self.value_and_grad(shape, pose, translation, frozen=frozen)
        dphi, dtau = sum_parts(self.rot_parts, self.trans_parts)
        dw = np.stack([left_jacobian(wk).T @ gk for wk, gk in zip(self.w, dphi)])
        return e, g, (dw, dtau)


def correction_prior(w, tau, weight=PRIOR, s_deg=PRIOR_DEG, s_t=PRIOR_M):
    """The corrections' prior (module docstring) and its gradients (dw (K, 3), dtau (K, 3))."""
    s_w = np.radians(s_deg)
    f, grads = 0.0, []
    for x, s in ((w, s_w), (tau, s_t)):
        q = np.sqrt(1.0 + (x * x).sum(1) / s ** 2)
        f += weight * float((q - 1.0).sum())
        grads.append(weight * x / (s ** 2 * q[:, None]))
    return f, grads[0], grads[1]


@dataclass
class RefineResult:
    """The body refitted with the corrections: shape, pose, translation (of the first frame); cameras: the K
    full-size cameras (of the first frame's views), corrected where refined; corrections: {name:
    correction_figures(...)} of the refined cameras; eq5 / iou at the finest level (first frame); history: per
    level (level, iterations, evaluations, E start, E end, seconds); frames: (pose, translation) of every frame."""
    shape: np.ndarray
    pose: np.ndarray
    translation: np.ndarray
    cameras: list
    corrections: dict
    eq5: float
    iou: np.ndarray
    history: list = field(default_factory=list)
    seconds: float = 0.0
    frames: list = field(default_factory=list)


def refine_cameras(model, views: Views, params, names, **kw) -> RefineResult:
    """Fit corrections of the cameras ``names`` (the others held) jointly with the body, from ``params`` (a
    roughly fitted body: shape, pose, translation): :func:`refine_over_frames` of one frame."""
    return refine_over_frames(model, [views], [params], names, **kw)


def refine_over_frames(model, views_list, params_list, names, *, levels=LEVELS, iters=None, device=None,
                       prior=PRIOR, shape_prior=1e-5, pose_prior=1e-4, shape_bound=3.0, fit_shape=True,
                       robust="huber", robust_scale=4.0, coarsest=4, max_deg=MAX_DEG, max_m=MAX_M,
                       start=None) -> RefineResult:
    """Corrections of the cameras ``names`` shared by several frames of one capture: ``views_list`` (each frame's
    views, uncorrected cameras; a frame may lack cameras of the first one's, not have others),
    ``params_list`` (each frame's rough body); one shape (the first frame's start), a pose and translation per
    frame, fitted together at pyramid ``levels`` (finest last). The frames' data terms and pose priors add up
    (independent observations: the corrections' prior counts less the more frames tell them). start: corrections
    to start from ({name: record}, as :attr:`RefineResult.corrections`) or None. fit_shape: also the shape."""
    t_all = time.perf_counter()
    cams = list(views_list[0].cameras)
    known = [c.name for c in cams]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise InputError(f"fit: option 'refine_cameras' names {', '.join(unknown)}, not among the cameras "
                         f"{', '.join(known)}: give names from that list, 'auto' or 'all'")
    sel = []  # per frame: its cameras' indices among the first frame's
    for v in views_list:
        extra = [n for n in v.names if n not in known]
        if extra:
            raise InputError(f"fit: camera refinement over frames: camera {extra[0]} is not among the first "
                             f"frame's cameras ({', '.join(known)})")
        sel.append([known.index(n) for n in v.names])
    idx = [known.index(n) for n in names]
    a = np.asarray(params_list[0][0], np.float64).copy()
    poses = [np.asarray(p[1], np.float64).copy() for p in params_list]
    trans = [np.asarray(p[2], np.float64).copy() for p in params_list]
    W, T = np.zeros((len(cams), 3)), np.zeros((len(cams), 3))
    for name, rec in (start or {}).items():
        if name in known:
            W[known.index(name)] = rec["rotation_vector"]
            T[known.index(name)] = rec["translation_m"]
    iters = dict(ITERS) if iters is None else {int(k): int(v) for k, v in dict(iters).items()}
    history, mos = [], None
    pose0 = [p.copy() for p in poses]
    for level in levels:
        level = int(level)
        mos = [CameraObjective(model, [c.scaled(level) for c in v.cameras], downsample_masks(v.masks, level),
                               device=device, robust=robust, robust_scale=robust_scale / level) for v in views_list]
        t0 = time.perf_counter()
        step = level / float(coarsest)
        a, poses, trans, W, T, info = _joint_phase(mos, sel, idx, a, poses, trans, W, T, pose0,
                                                   int(iters.get(level, 60)), step=step, prior=prior,
                                                   shape_prior=shape_prior, pose_prior=pose_prior,
                                                   shape_bound=shape_bound, fit_shape=fit_shape, max_deg=max_deg,
                                                   max_m=max_m)
        history.append({"level": level, **info, "seconds": time.perf_counter() - t0})
    mos[0].set_corrections(W[sel[0]], T[sel[0]])
    end = mos[0].exact(a, poses[0], trans[0])
    out_cams = [corrected_camera(c, W[k], T[k]) if k in idx else c for k, c in enumerate(cams)]
    corrections = {cams[k].name: correction_figures(W[k], T[k]) for k in idx}
    return RefineResult(a, poses[0], trans[0], out_cams, corrections, float(end["eq5"]), np.asarray(end["iou"]),
                        history, time.perf_counter() - t_all, list(zip(poses, trans)))


def _joint_phase(mos, sel, idx, a, poses, trans, W, T, pose0, max_iter, *, step, prior, shape_prior, pose_prior,
                 shape_bound, fit_shape, max_deg, max_m):
    """L-BFGS-B on body (one shape, each frame's pose and translation) + corrections in ICP-style rounds
    (selection frozen for up to RESELECT iterations, then reselected; stop after PATIENCE rounds without gain), as
    the fit's phases do. mos: one CameraObjective per frame; sel: each one's cameras among the first frame's."""
    S, J, n, F = a.size, poses[0].shape[0], len(idx), len(mos)
    sc = {"shape": _SCALE["shape"], "pose": _SCALE["pose"] * step, "translation": _SCALE["translation"] * step,
          "rotation": _UNIT["rotation"] * step, "translation_c": _UNIT["translation"] * step}
    blocks = ([("shape", S)] if fit_shape else [])
    for f in range(F):
        blocks += [(("pose", f), 3 * J), (("translation", f), 3)]
    blocks += [("rotation", 3 * n), ("translation_c", 3 * n)]
    kind = {b: b if isinstance(b, str) else b[0] for b, _ in blocks}
    start = {"shape": a, "rotation": W[idx], "translation_c": T[idx]}
    for f in range(F):
        start[("pose", f)], start[("translation", f)] = poses[f], trans[f]
    x0 = np.concatenate([np.ravel(start[b]) / sc[kind[b]] for b, _ in blocks])
    lim_w, bounds = np.radians(max_deg), []
    for b, size in blocks:
        s = sc[kind[b]]
        if b == "shape":
            bounds += [(-shape_bound / s, shape_bound / s)] * size
        elif b == "rotation":
            bounds += [(-lim_w / s, lim_w / s)] * size
        elif b == "translation_c":
            bounds += [(-max_m / s, max_m / s)] * size
        else:
            bounds += [(None, None)] * size

    def unpack(x):
        out, i = {}, 0
        for b, size in blocks:
            out[b] = x[i:i + size] * sc[kind[b]]
            i += size
        WW, TT = W.copy(), T.copy()
        WW[idx] = out["rotation"].reshape(n, 3)
        TT[idx] = out["translation_c"].reshape(n, 3)
        return (out.get("shape", a), [out[("pose", f)].reshape(J, 3) for f in range(F)],
                [out[("translation", f)] for f in range(F)], WW, TT)

    state = {"frozen": False, "fscale": None, "f0": None}

    def fun(x):
        aa, pp, tt, WW, TT = unpack(x)
        e, fp, ga, g = 0.0, 0.0, np.zeros(S), {}
        gw, gtau = np.zeros_like(WW), np.zeros_like(TT)
        for f, mo in enumerate(mos):
            s = sel[f]
            ef, (gaf, gpf, gtf), (gwf, gtf_c) = mo.value_and_grad_cameras(aa, pp[f], tt[f], WW[s], TT[s],
                                                                          frozen=state["frozen"])
            fpf, gpp = pose_priors(pp[f], pose0[f], pose_prior)
            e, fp = e + ef, fp + fpf
            ga = ga + gaf
            g[("pose", f)], g[("translation", f)] = (gpf + gpp).ravel(), gtf
            gw[s] += gwf
            gtau[s] += gtf_c
        if state["f0"] is None:
            state["f0"] = e
        fc, cw, ct = correction_prior(WW[idx], TT[idx], prior)
        f = e + shape_prior * float(aa @ aa) + fp + fc
        if state["fscale"] is None:
            state["fscale"] = 1.0 / f if f > 1e-12 else 1.0
        c = state["fscale"]
        g.update({"shape": ga + 2.0 * shape_prior * aa, "rotation": (gw[idx] + cw).ravel(),
                  "translation_c": (gtau[idx] + ct).ravel()})
        return f * c, np.concatenate([g[b] * (sc[kind[b]] * c) for b, _ in blocks])

    opts = {"ftol": 1e-7, "gtol": 1e-12, "maxls": 20, "maxcor": 30}
    x, nit, nfev, f_best, x_best, stale = x0, 0, 0, None, x0, 0
    while True:
        state["frozen"] = False
        f_now, _ = fun(x)
        nfev += 1
        stale = 0 if f_best is None or f_now < f_best - 1e-4 * abs(f_best) else stale + 1
        if f_best is None or f_now < f_best:
            f_best, x_best = f_now, x
        if stale >= PATIENCE or nit >= max_iter:
            break
        state["frozen"] = True
        res = minimize(fun, x_best, jac=True, method="L-BFGS-B", bounds=bounds,
                       options=dict(opts, maxiter=max(1, min(RESELECT, max_iter - nit)), maxfun=4 * RESELECT))
        nit += int(res.nit)
        nfev += int(res.nfev)
        x = res.x
    aa, pp, tt, WW, TT = unpack(x_best)
    return aa, pp, tt, WW, TT, {"iterations": nit, "evaluations": nfev, "smooth_start": float(state["f0"])}


def apply_corrections(cameras, corrections: dict) -> list:
    """``cameras`` (any resolution) with the corrections of :attr:`RefineResult.corrections` applied by name
    (extrinsics only, so the same corrections hold at every image scale)."""
    out = []
    for c in cameras:
        rec = corrections.get(c.name)
        out.append(c if rec is None else corrected_camera(c, rec["rotation_vector"], rec["translation_m"]))
    return out


def refine_frame(model, views: Views, params, names, device=None, *, fit_shape: bool = True):
    """The pipeline's step after a first frame's fit: :func:`refine_cameras` of ``names`` (those of the frame's
    views; cameras left out this frame are skipped). Returns (params as (shape, pose, translation), the views
    with the corrected cameras, the record of metrics["objective"]["cameras"])."""
    names = [n for n in names if n in views.names]
    if not names:
        return params, views, {"refined": [], "corrections": {}}
    r = refine_cameras(model, views, params, names, device=device, fit_shape=fit_shape)
    record = {"refined": names, "corrections": r.corrections, "eq5": r.eq5, "level": int(LEVELS[-1]),
              "seconds": r.seconds, "history": r.history}
    return BodyParams(r.shape, r.pose, r.translation), Views(tuple(r.cameras), views.masks), record
