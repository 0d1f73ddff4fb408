"""Fitting the body model to silhouettes: L-BFGS-B (SciPy) on the smooth objective, coarse to fine.

:func:`fit_frame` runs phases over an image pyramid. A phase frees some parameter blocks:

* ``"shape"``       the 20 shape coefficients (sigma units, bounded to +-``shape_bound``), pose held (paper, Sec. 5)
* ``"pose"``        joint rotations, root rotation and translation, shape held (sequence tracking)
* ``"pose_shape"``  everything together (refinement)

Default schedule: every phase at the coarsest level, then only the last phase at each finer level (most
iterations run at the cheapest level). The cost minimised is

    f = E_smooth (warpfit.fitting.objective) + shape_prior * |shape|^2 + pose_prior * |pose - pose_init|^2
        + rest_prior * sum_{j in REST_PRIOR_JOINTS} |pose_j|^2        (at the coarsest level only)
        + shape_excess_prior * sum_i max(|shape_i| - shape_soft_bound, 0)^2

(divided by its value at the phase's start when ``normalize``: L-BFGS-B's ftol test is then relative)

with box bounds: shape within +-shape_bound sigma; each joint's axis-angle within +-pose_bound radians of its
initial value (a simple stand-in for joint limits; the root rotation gets +-root_bound); translation within
+-translation_bound metres. Gradients come from Warp adjoints through the body model (``wp.Tape``); SciPy
only does the quasi-Newton step. After each phase the exact Eq. 5 on rasterized masks and per-camera IoU are
recorded next to the smooth value.

Mask errors no body explains (a floor shadow, a part one view lost): ``robust`` per level, ``outlier_distance``
(:meth:`~warpfit.fitting.objective.Objective.gate_points` below the coarsest level), ``shape_excess_prior``;
hands and feet the segmentation loses (shadowed, dark shoes): ``extremity_scale``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from ..capture.masks import downsample_masks
from ..capture.views import Views
from ..errors import InputError
from ..validate import check_max_iter, check_weight
from .model_objective import ModelObjective, extremity_scales

__all__ = ["fit_frame", "FitResult", "PhaseRecord", "ModelObjective", "PHASES", "REST_PRIOR_JOINTS", "pose_priors",
           "rest_weights", "shape_excess"]

PHASES = {"shape": ("shape",), "pose": ("pose", "translation"), "pose_shape": ("shape", "pose", "translation")}
_OPTIMIZE_ALIASES = {"shape": ("shape",), "pose": ("pose",), "both": ("pose_shape",), "pose_shape": ("pose_shape",)}
DEFAULT_MAX_ITER = {4: 150, 2: 60, 1: 30}
SHAPE_PHASE_MAX_ITER = 50  # the shape-only phase (pose held, often still wrong) gains little beyond this
# variable scaling for L-BFGS-B: one unit of x is about this much of each block
_SCALE = {"shape": 1.0, "pose": 0.1, "translation": 0.05}
# joints pulled towards their rest rotation by ``rest_prior`` at the coarsest pyramid level, those the silhouettes
# constrain least: without it the trunk trades off against the hips there; held at every level it biases real
# bends, so the finer levels let go (docs/DECISIONS.md)
REST_PRIOR_JOINTS = ("spine1", "spine2", "spine3", "neck", "head", "left_collar", "right_collar", "left_wrist",
                     "right_wrist", "left_foot", "right_foot")


@dataclass
class PhaseRecord:
    """One phase at one pyramid level. smooth_*: E_smooth (no priors) at start/end; eq5_*: exact Eq. 5 on
    rasterized masks at that level; iou: (K,) at the end; seconds: wall time including the reports."""
    phase: str
    level: int
    iterations: int
    evaluations: int
    smooth_start: float
    smooth_end: float
    eq5_start: float
    eq5_end: float
    iou: np.ndarray
    seconds: float
    message: str = ""

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["iou"] = [float(x) for x in self.iou]
        return d


@dataclass
class FitResult:
    """shape (S,) sigma, pose (J, 3) axis-angle radians, translation (3,) metres; vertices (V, 3) of the fit;
    objective: E_smooth at the last level; eq5 / iou: exact Eq. 5 and per-camera IoU at the last level;
    history: one :class:`PhaseRecord` per phase and level; objectives: {factor: ModelObjective} (reusable for
    the same cameras and masks)."""
    shape: np.ndarray
    pose: np.ndarray
    translation: np.ndarray
    vertices: np.ndarray
    objective: float
    eq5: float
    iou: np.ndarray
    history: list = field(default_factory=list)
    seconds: float = 0.0
    objectives: dict = field(default_factory=dict, repr=False)
    start: int = 0  # which start was fitted: 0 = init, i = alternatives[i - 1] (see fit_frame)
    rest_offsets: np.ndarray | None = None  # (V, 3) metres: the detail layer (fit_frame's ``detail``), in vertices


def phase_objectives(history, names: dict) -> dict:
    """{name: {"smooth", "eq5", "level"}} at each optimiser phase's last level from a fit's ``history``
    (:class:`PhaseRecord` s), renamed by ``names`` (optimiser phase -> the caller's name; others keep theirs)."""
    out = {}
    for rec in history:
        out[names.get(rec.phase, rec.phase)] = {"smooth": float(rec.smooth_end), "eq5": float(rec.eq5_end),
                                                "level": int(rec.level)}
    return out


def _schedule(phases, pyramid):
    levels = list(pyramid)
    out = [(s, levels[0]) for s in phases]
    out += [(phases[-1], lv) for lv in levels[1:]]
    return out


def fit_frame(model, views, init=None, *, shape=None, pose=None, translation=None, phases=None,
              optimize=None, pyramid=(4, 2, 1), schedule=None, device=None, max_iter=None,
              shape_prior: float = 1e-5, pose_prior: float = 1e-4, rest_prior: float | dict = 1e-2,
              shape_bound: float = 3.0, pose_bound: float = 0.8, root_bound: float = np.pi,
              translation_bound: float = 0.5,
              robust: str | dict = "huber", robust_scale: float = 4.0, samples: int = 2, restarts: int = 3,
              outlier_distance: float | None = None, shape_soft_bound: float = 2.0,
              shape_excess_prior: float = 0.0,
              reselect_every: int = 0, normalize: bool = True, eval_factor: float | None = 3.0,
              step_reference: int | None = None, callback=None,
              report_start: bool = True, objectives: dict | None = None, alternatives=None,
              detail: float | None = None, rest_offsets=None,
              extremity_scale: float | None = None, camera_weights=None) -> FitResult:
    """Fit shape and/or pose of ``model`` to K observed silhouettes.

    model: BodyModel; views: :class:`~warpfit.capture.views.Views`, K cameras (full resolution) with their observed
    silhouettes (K, H, W) 0/1; init: :class:`~warpfit.body.params.BodyParams` (shape (S,), pose (J, 3),
    translation (3,)), or give ``shape=``, ``pose=``, ``translation=``
    (missing ones: mean shape, rest pose, zero translation).
    phases: sequence of ``"shape" | "pose" | "pose_shape"`` (default ``("shape", "pose_shape")``);
    optimize: alias for phases: ``"shape" | "pose" | "both"``. pyramid: downsampling factors, coarse to fine.
    schedule: explicit [(phase, factor), ...] overriding phases x pyramid. max_iter: L-BFGS-B iterations per
    phase, an int or {factor: n} (default {4: 150, 2: 60, 1: 30}; a shape-only phase gets at most 50 unless
    max_iter is an int). robust/robust_scale (pixels of the full-size
    image; divided by the factor at each level): see :class:`~warpfit.fitting.objective.Objective`; robust may
    be ``{factor: kind}`` (factors not named: "huber").
    outlier_distance: None, or a fraction of the model silhouette's size per view: at levels finer than the
    coarsest, observed contour points farther than that outside the model at the phase's start are left out.
    shape_excess_prior: weight of sum_i max(|shape_i| - shape_soft_bound, 0)^2 (sigma units; 0: off).
    reselect_every: L-BFGS-B iterations between re-selections of the outline and correspondences (ICP-style;
    0 = reselect at every evaluation, with ``restarts``). callback(record: PhaseRecord) after every phase.
    objectives: a dict to reuse per-level :class:`ModelObjective` s between calls on the SAME cameras and
    masks (e.g. a shape phase then a pose phase of one frame; pass ``res.objectives``); filled in place.
    max_iter as a dict may also hold ``(phase, factor)`` keys (they win over the factor's entry).
    eval_factor: a phase stops after ``eval_factor * iterations`` objective evaluations (line searches that
    keep failing on the discontinuous selection would otherwise burn the time; None: no such limit).
    normalize: divide the cost by its value at each phase's start, so L-BFGS-B's ftol test is relative.
    rest_prior: weight of the squared rotation (radians) of each joint in :data:`REST_PRIOR_JOINTS` (spine, neck,
    head, collars, wrists, feet) at the pyramid's coarsest level (``step_reference`` when given), 0 at the finer
    ones: the coarse phases find the basin with a stiff trunk, the fine ones let a bent spine bend; or
    ``{factor: weight}`` (factors not named get 0); 0 turns it off.
    step_reference: the factor whose variable unit is ``_SCALE`` (default: the coarsest factor of this call;
    give the pyramid's coarsest when a fit is split over several calls, to keep the same step sizes).
    report_start: also compute the exact Eq. 5 at each phase's start (free when the previous phase ran at
    the same factor: its end is reused).
    alternatives: further starts (shape, pose, translation), e.g. a tracked pose extrapolated from the last two
    frames: the exact Eq. 5 of every start is taken at the first phase's factor and the lowest one is fitted
    (``FitResult.start``: 0 = init, i = alternatives[i - 1]; ties keep init).
    detail: None / 0 (off) or the weight of the detail layer's prior: after the last phase, pose and shape held,
    smooth rest offsets are fitted at the last level (:func:`detail_phase`, :mod:`warpfit.fitting.detail`).
    rest_offsets: None or a fixed detail layer (V, 3) metres the pose and shape are fitted with (a tracked frame).
    extremity_scale: None (off) or pixels of the full-size image (/ factor per level): the hands' and feet's
    model-to-image term saturates (Geman-McClure of it, :func:`extremity_scales`): a lost hand does not pull.
    camera_weights: None (1 each) or (K,) multipliers > 0 of each camera's E_smooth terms (not of Eq. 5).
    Returns :class:`FitResult`.
    """
    t_all = time.perf_counter()
    if not isinstance(views, Views):
        raise InputError(f"argument 'views' expects a Views (cameras with their masks) but got {type(views).__name__}")
    cameras, m = list(views.cameras), views.masks
    if isinstance(rest_prior, dict):
        try:
            rest_prior = {int(k): v for k, v in rest_prior.items()}
        except (TypeError, ValueError):
            raise InputError("argument 'rest_prior' expects a weight or {factor: weight} but got "
                             f"{rest_prior!r}") from None
    check_weight("shape_prior", shape_prior)
    check_weight("pose_prior", pose_prior)
    if detail is not None:
        check_weight("detail", detail)
    check_weight("shape_excess_prior", shape_excess_prior)
    vertex_s = extremity_scales(model, extremity_scale)
    shape_soft_bound = check_weight("shape_soft_bound", shape_soft_bound)
    if outlier_distance is not None and not check_weight("outlier_distance", outlier_distance) > 0:
        raise InputError(f"argument 'outlier_distance' expects None or a fraction > 0 but got {outlier_distance!r}")
    robust_of = _robust_by_level(robust)
    for w in rest_prior.values() if isinstance(rest_prior, dict) else [rest_prior]:
        check_weight("rest_prior", w)
    if init is not None:
        try:
            shape, pose, translation = init
        except (TypeError, ValueError):
            raise InputError("argument 'init' expects (shape, pose, translation)") from None
    a = model._check_shape(shape).copy()
    p = model._check_pose(pose).copy()
    t = model._check_translation(translation).copy()
    starts = [(a, p, t)]
    for i, alt in enumerate(alternatives or ()):
        try:
            sa, sp, st = alt
        except (TypeError, ValueError):
            raise InputError(f"argument 'alternatives'[{i}] expects (shape, pose, translation)") from None
        starts.append((model._check_shape(sa).copy(), model._check_pose(sp).copy(),
                       model._check_translation(st).copy()))
    chosen = 0
    if phases is None:
        phases = _OPTIMIZE_ALIASES.get(optimize) if optimize is not None else ("shape", "pose_shape")
        if phases is None:
            raise InputError(f"argument 'optimize' expects 'shape', 'pose' or 'both' but got {optimize!r}")
    phases = tuple(phases)
    for s in phases:
        if s not in PHASES:
            raise InputError(f"argument 'phases' expects names from {sorted(PHASES)} but got {s!r}")
    plan = list(schedule) if schedule is not None else _schedule(phases, pyramid)
    for s, lv in plan:
        if s not in PHASES or int(lv) < 1:
            raise InputError(f"argument 'schedule' holds an invalid entry ({s!r}, {lv!r})")
    if isinstance(max_iter, dict) or max_iter is None:
        iters = dict(DEFAULT_MAX_ITER)
        iters.update(check_max_iter("max_iter", max_iter or {}, PHASES))
    else:
        iters = None
    pose0 = p.copy()
    coarsest = int(step_reference) if step_reference else max(int(lv) for _, lv in plan)
    names = list(getattr(model, "joint_names", ()))

    objectives = {} if objectives is None else objectives
    history = []
    result_obj = None
    for phase, level in plan:
        level = int(level)
        if level not in objectives:
            cams_l = [c.scaled(level) for c in cameras]
            objectives[level] = ModelObjective(model, cams_l, downsample_masks(m, level), device=device,
                                               robust=robust_of(level), robust_scale=robust_scale / level,
                                               samples=samples, rest_offsets=rest_offsets)
        mo = objectives[level]
        mo.objective.set_vertex_scales(None if vertex_s is None else vertex_s / level)
        mo.objective.set_camera_weights(camera_weights)  # objectives are shared between calls: set every phase
        if outlier_distance is not None and level < coarsest:
            mo.objective.gate_points(mo.vertices(a, p, t), outlier_distance)
        elif mo.objective.gated:
            mo.objective.gate_points(None)
        if iters is None:
            n_iter = int(max_iter)
        else:
            if (phase, level) in iters:
                n_iter = int(iters[(phase, level)])
            else:
                n_iter = iters.get(level, max(v for k, v in iters.items() if not isinstance(k, tuple)))
                if phase == "shape" and len(plan) > 1:
                    n_iter = min(n_iter, SHAPE_PHASE_MAX_ITER)
        t0 = time.perf_counter()
        if history and history[-1].level == level and result_obj is not None:
            start = result_obj[1]  # the previous phase ended here, at this factor
        elif not history and len(starts) > 1:
            scored = [mo.exact(*x) for x in starts]
            chosen = int(np.argmin([float(x["eq5"]) for x in scored]))  # first of equals: init
            a, p, t = (x.copy() for x in starts[chosen])
            pose0 = p.copy()
            start = scored[chosen]
        else:
            start = mo.exact(a, p, t) if report_start else None
        rest_w = rest_weights(names, rest_prior, level, coarsest)
        a, p, t, info = _run_phase(mo, phase, a, p, t, pose0, n_iter, shape_prior=shape_prior,
                                   pose_prior=pose_prior, rest_w=rest_w, shape_bound=shape_bound,
                                   excess=(shape_excess_prior, shape_soft_bound),
                                   pose_bound=pose_bound, root_bound=root_bound,
                                   translation_bound=translation_bound, restarts=restarts,
                                   step=level / coarsest, reselect_every=reselect_every, normalize=normalize,
                                   max_evals=None if eval_factor is None else max(4, int(eval_factor * n_iter)))
        end = mo.exact(a, p, t)
        rec = PhaseRecord(phase=phase, level=level, iterations=info["nit"], evaluations=info["nfev"],
                          smooth_start=info["f0"], smooth_end=info["f"],
                          eq5_start=float(start["eq5"]) if start else float("nan"), eq5_end=float(end["eq5"]),
                          iou=np.asarray(end["iou"]), seconds=time.perf_counter() - t0, message=info["message"])
        history.append(rec)
        result_obj = (mo, end)
        if callback is not None:
            callback(rec)
    mo, end = result_obj
    if detail:
        return detail_phase(mo, a, p, t, end, history, float(detail), callback, t_all, objectives, chosen)
    verts = mo.vertices(a, p, t).numpy().astype(np.float64)
    smooth = float(mo.value_and_grad(a, p, t)[0])
    return FitResult(shape=a, pose=p, translation=t, vertices=verts, objective=smooth, eq5=float(end["eq5"]),
                     iou=np.asarray(end["iou"]), history=history, seconds=time.perf_counter() - t_all,
                     objectives=objectives, start=chosen, rest_offsets=rest_offsets)


def detail_phase(mo, a, p, t, end, history, weight, callback, t_all, objectives, chosen) -> FitResult:
    """fit_frame's last phase: the detail layer at ``mo``'s level with the pose and shape held (``end``: the exact
    Eq. 5 there before it). Appends a ``"detail"`` :class:`PhaseRecord` and returns the :class:`FitResult`."""
    from .detail import fit_detail

    fit, do = fit_detail(mo, a, p, t, weight=weight)
    ex = do.exact(fit.coeffs)
    level = history[-1].level if history else 1
    rec = PhaseRecord(phase="detail", level=level, iterations=fit.iterations, evaluations=fit.evaluations,
                      smooth_start=fit.smooth_start, smooth_end=fit.smooth_end, eq5_start=float(end["eq5"]),
                      eq5_end=float(ex["eq5"]), iou=np.asarray(ex["iou"]), seconds=fit.seconds)
    history.append(rec)
    if callback is not None:
        callback(rec)
    verts = do.vertices(fit.coeffs).numpy().astype(np.float64)
    return FitResult(shape=a, pose=p, translation=t, vertices=verts, objective=fit.smooth_end, eq5=float(ex["eq5"]),
                     iou=np.asarray(ex["iou"]), history=history, seconds=time.perf_counter() - t_all,
                     objectives=objectives, start=chosen, rest_offsets=fit.offsets)


def _robust_by_level(robust):
    """robust: a kind for every level or {factor: kind} (others "huber") -> a function factor -> kind."""
    if isinstance(robust, dict):
        try:
            by = {int(k): v for k, v in robust.items()}
        except (TypeError, ValueError):
            raise InputError(f"argument 'robust' expects a kind or {{factor: kind}} but got {robust!r}") from None
        return lambda level: by.get(int(level), "huber")
    return lambda level: robust


def shape_excess(shape, weight: float, bound: float):
    """The soft shape bound and its gradient: weight * sum_i max(|shape_i| - bound, 0)^2 (sigma units)."""
    a = np.asarray(shape, np.float64)
    over = np.maximum(np.abs(a) - bound, 0.0)
    return weight * float(over @ over), 2.0 * weight * over * np.sign(a)


def rest_weights(joint_names, rest_prior, level: int, coarsest: int):
    """Per-joint weights (J,) of the rest prior at pyramid ``level``, or None where it is off.

    rest_prior: a weight (used at ``coarsest`` only) or {factor: weight} (factors not named: 0); joints in
    :data:`REST_PRIOR_JOINTS` get it, the others 0.
    """
    if isinstance(rest_prior, dict):
        w = float(rest_prior.get(int(level), 0.0))
    else:
        w = float(rest_prior) if int(level) == int(coarsest) else 0.0
    if w <= 0.0 or not len(joint_names):
        return None
    return w * np.array([n in REST_PRIOR_JOINTS for n in joint_names], dtype=np.float64)


def pose_priors(pose, pose0, pose_prior: float, rest_w=None):
    """The pose terms of the fitted cost and their gradient.

    pose, pose0: (J, 3) axis-angle radians (current, the call's start); rest_w: (J,) weights of |pose_j|^2
    (``rest_prior`` on :data:`REST_PRIOR_JOINTS`, 0 elsewhere) or None.
    Returns (pose_prior |pose - pose0|^2 + sum_j rest_w_j |pose_j|^2, gradient (J, 3)).
    """
    dp = pose - pose0
    f = pose_prior * float((dp * dp).sum())
    g = 2.0 * pose_prior * dp
    if rest_w is not None:
        w = np.asarray(rest_w, np.float64)[:, None]
        f += float((w * pose * pose).sum())
        g = g + 2.0 * w * pose
    return f, g


def _run_phase(mo: ModelObjective, phase, a, p, t, pose0, max_iter, *, shape_prior, pose_prior, shape_bound,
               pose_bound, rest_w=None, root_bound, translation_bound, restarts=3, step=1.0, reselect_every=10,
               normalize=True, max_evals=None, patience=2, excess=(0.0, 2.0)):
    """One L-BFGS-B run over the blocks of ``phase``; returns the new (shape, pose, translation, info).

    reselect_every: L-BFGS-B iterations per selection (ICP-style alternation); 0: reselect at every
    evaluation (with ``restarts`` restarts); the rounds stop after ``patience`` rounds in a row that did not
    lower the freshly selected objective. max_evals: stop the phase after about this many evaluations.
    step: size of one unit of the optimiser's variables relative to ``_SCALE`` (L-BFGS-B's first step after
    each (re)start has unit length, so finer levels use smaller units and waste fewer line-search evaluations).
    excess: (weight, bound) of :func:`shape_excess`.
    """
    scale = {b: v * float(step) for b, v in _SCALE.items()}
    blocks = PHASES[phase]
    S, J = a.size, p.shape[0]
    sizes = {"shape": S, "pose": 3 * J, "translation": t.size}  # (3 N,) for a SequenceObjective
    x0, bounds = [], []
    for b in blocks:
        sc = scale[b]
        if b == "shape":
            x0.append(a / sc)
            bounds += [(-shape_bound / sc, shape_bound / sc)] * S
        elif b == "pose":
            x0.append(p.ravel() / sc)
            lim = np.full((J, 3), pose_bound)
            lim[0] = root_bound
            lo, hi = (pose0 - lim).ravel() / sc, (pose0 + lim).ravel() / sc
            bounds += list(zip(lo, hi))
        else:
            x0.append(t / sc)
            bounds += list(zip((t - translation_bound) / sc, (t + translation_bound) / sc))
    x0 = np.concatenate(x0)
    # fscale: L-BFGS-B's ftol test is absolute for |f| < 1 ((f_k - f_k+1) / max(|f_k|, |f_k+1|, 1)), and E_smooth
    # is O(1e-3..1e-2): a single noisy line search (the selection changes between evaluations) then reads as
    # convergence and stalls a phase after a few iterations. Dividing by the phase's starting value makes the
    # test relative to the objective (set at the first evaluation, which is at x0).
    state = {"f0": None, "last": None, "frozen": False, "fscale": None if normalize else 1.0}

    def unpack(x):
        aa, pp, tt = a, p, t
        i = 0
        for b in blocks:
            seg = x[i: i + sizes[b]] * scale[b]
            i += sizes[b]
            if b == "shape":
                aa = seg
            elif b == "pose":
                pp = seg.reshape(J, 3)
            else:
                tt = seg
        return aa, pp, tt

    def fun(x):
        aa, pp, tt = unpack(x)
        e, (ga, gp, gt) = mo.value_and_grad(aa, pp, tt, frozen=state["frozen"])
        if state["f0"] is None:
            state["f0"] = e
        state["last"] = e
        f = e + shape_prior * float(aa @ aa)
        ga = ga + 2.0 * shape_prior * aa
        if excess[0] > 0.0:
            fe, ge = shape_excess(aa, *excess)
            f += fe
            ga = ga + ge
        fp, gpp = pose_priors(pp, pose0, pose_prior, rest_w)
        f += fp
        gp = gp + gpp
        if state["fscale"] is None:
            state["fscale"] = 1.0 / f if f > 1e-12 else 1.0
        grads = {"shape": ga, "pose": gp.ravel(), "translation": gt}
        c = state["fscale"]
        g = np.concatenate([grads[b] * (scale[b] * c) for b in blocks])
        return f * c, g

    # E_smooth is O(1e-3): compare changes relative to it (ftol), never stop on an absolute gradient.
    opts = {"ftol": 1e-7, "gtol": 1e-12, "maxls": 20, "maxcor": 30}
    x, nit, nfev, msg = x0, 0, 0, ""
    budget = int(max_evals) if max_evals else 1 << 30
    if reselect_every:
        # ICP-style alternation: select outline + correspondences at x, minimise the (smooth) objective with
        # that selection frozen for min(reselect_every, max_iter / 3) iterations, reselect; stop when a round
        # no longer lowers the freshly selected objective twice in a row (and keep the best point seen).
        f_best, x_best, rounds, stale = None, x, 0, 0
        while True:
            state["frozen"] = False
            f_now, _ = fun(x)
            nfev += 1
            if f_best is None or f_now < f_best - 1e-4 * abs(f_best):
                stale = 0
            else:
                stale += 1  # a round that did not help once reselected
            if f_best is None or f_now < f_best:
                f_best, x_best = f_now, x
            if stale >= patience or nit >= max_iter or nfev >= budget:
                break
            x = x_best
            state["frozen"] = True
            # a phase has at least 3 rounds (a single long round on a stale selection drifts)
            n_round = min(int(reselect_every), max(5, int(max_iter) // 3))
            rounds += 1
            res = minimize(fun, x, jac=True, method="L-BFGS-B", bounds=bounds,
                           options=dict(opts, maxiter=max(1, min(n_round, int(max_iter) - nit)),
                                        maxfun=max(2, budget - nfev)))
            nit += int(res.nit)
            nfev += int(res.nfev)
            msg = str(res.message)
            x = res.x
        x = x_best
        state["frozen"] = False
    else:
        # selection at every evaluation: L-BFGS-B's curvature pairs go stale as the selection changes and it
        # stops early; restart it (fresh memory) while a restart still lowers f noticeably.
        f_best = None
        for _ in range(1 + max(0, int(restarts))):
            res = minimize(fun, x, jac=True, method="L-BFGS-B", bounds=bounds,
                           options=dict(opts, maxiter=max(1, int(max_iter) - nit), maxfun=max(2, budget - nfev)))
            nit += int(res.nit)
            nfev += int(res.nfev)
            msg = str(res.message)
            improved = f_best is None or res.fun < f_best - 1e-3 * abs(f_best)
            if f_best is None or res.fun < f_best:
                x, f_best = res.x, float(res.fun)
            if nit >= max_iter or not improved or nfev >= budget:
                break

    aa, pp, tt = unpack(x)  # the chosen end point
    # the last evaluation is not always at x (line search): report E_smooth at the result
    e_end, _ = mo.value_and_grad(aa, pp, tt)
    info = {"nit": nit, "nfev": nfev, "f0": float(state["f0"]), "f": float(e_end), "message": msg}
    return np.array(aa, np.float64), np.array(pp, np.float64), np.array(tt, np.float64), info
