"""One shape fitted to several frames of a sequence together, each frame with its own pose (pose + shape over
all of them, coarse to fine, with :func:`warpfit.fitting.optimize.fit_frame`'s phase runner)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..capture.masks import downsample_masks
from ..capture.views import Views
from ..errors import InputError
from ..validate import check_weight
from .optimize import ModelObjective, PhaseRecord, _run_phase

__all__ = ["fit_sequence", "SequenceFit", "SequenceObjective"]


class SequenceObjective:
    """E_smooth summed over N frames that share one shape, each with its own pose and translation: the
    parameters of :meth:`value_and_grad` are the shape (S,), the N poses stacked (N * J, 3) and the N
    translations stacked (3 N,), so :func:`_run_phase` optimises them as one body's (frame f's pose rows are
    f * J .. f * J + J - 1). objectives: N :class:`ModelObjective` of one pyramid level (each frame's own
    cameras and masks)."""

    def __init__(self, objectives):
        self.objectives = list(objectives)
        self.num_joints = self.objectives[0].model.num_joints

    def split(self, pose, translation):
        """(N * J, 3), (3 N,) -> [(J, 3)] * N, [(3,)] * N."""
        J, n = self.num_joints, len(self.objectives)
        p = np.asarray(pose, np.float64).reshape(n, J, 3)
        t = np.asarray(translation, np.float64).reshape(n, 3)
        return list(p), list(t)

    def value_and_grad(self, shape, pose, translation, *, frozen: bool = False):
        ps, ts = self.split(pose, translation)
        e, ga, gp, gt = 0.0, np.zeros(np.size(shape)), [], []
        for mo, p, t in zip(self.objectives, ps, ts):
            ef, (gaf, gpf, gtf) = mo.value_and_grad(shape, p, t, frozen=frozen)
            e += ef
            ga += gaf
            gp.append(gpf)
            gt.append(gtf)
        return e, (ga, np.concatenate(gp), np.concatenate(gt))


@dataclass
class SequenceFit:
    """The result of :func:`fit_sequence`: shape (S,) shared; poses (N, J, 3), translations (N, 3); eq5 (N,)
    exact Eq. 5 of each frame at the last level (eq5_start: at the start, same level); iou: N arrays (K_f,);
    history: one :class:`PhaseRecord` per level (Eq. 5 and IoU summed / pooled over the frames)."""

    shape: np.ndarray
    poses: np.ndarray
    translations: np.ndarray
    eq5: np.ndarray
    eq5_start: np.ndarray
    iou: list
    history: list = field(default_factory=list)
    seconds: float = 0.0


def fit_sequence(model, frames, *, pyramid=(4, 2, 1), max_iter=60, device=None, shape_prior: float = 1e-5,
                 pose_prior: float = 1e-4, shape_bound: float = 3.0, pose_bound: float = 0.8,
                 translation_bound: float = 0.5, robust: str = "huber", robust_scale: float = 4.0,
                 samples: int = 2, reselect_every: int = 25, eval_factor: float | None = 3.0,
                 callback=None) -> SequenceFit:
    """Fit one shape to several frames of a sequence together, each frame's pose and translation with it
    (pose + shape over all frames at once, coarse to fine).

    A single frame leaves the shape under-determined where its silhouettes cannot tell a thicker limb from one
    turned a little (4-camera rigs above all); several poses of the same body constrain it from more sides.
    frames: N >= 1 of (views (:class:`~warpfit.capture.views.Views`), start (shape (S,), pose (J, 3),
    translation (3,)), e.g. :class:`~warpfit.body.params.BodyParams`): each frame's silhouettes and start; the shared start shape is the last frame's. pyramid: factors, coarse to fine;
    max_iter: L-BFGS-B iterations per level (an int or {factor: n}); reselect_every: iterations per frozen
    selection (ICP-style rounds, as in :func:`fit_frame`, but a level ends at the first round that a fresh
    selection does not improve: the second such round never helped, walk 1001, 8 x 1004, 6 frames: 36 -> 30 s on
    the CPU, the same result); priors and bounds as in :func:`fit_frame` (bounds around each frame's start, the
    root's too; no rest prior: the frames are fitted already). callback(PhaseRecord) per level.
    Returns :class:`SequenceFit`.
    """
    t_all = time.perf_counter()
    frames = list(frames)
    if not frames:
        raise InputError("fit_sequence: expects at least one frame")
    starts = []
    for i, fr in enumerate(frames):
        try:
            views, (a, p, t) = fr
        except (TypeError, ValueError):
            raise InputError(f"fit_sequence: frame {i} expects (views, (shape, pose, translation))") from None
        if not isinstance(views, Views):
            raise InputError(f"fit_sequence: frame {i} expects a Views but got {type(views).__name__}")
        starts.append((list(views.cameras), views.masks, model._check_shape(a).copy(), model._check_pose(p).copy(),
                       model._check_translation(t).copy()))
    check_weight("shape_prior", shape_prior)
    check_weight("pose_prior", pose_prior)
    levels = [int(lv) for lv in pyramid]
    if not levels or min(levels) < 1:
        raise InputError(f"fit_sequence: argument 'pyramid' expects factors >= 1 but got {pyramid!r}")
    a = starts[-1][2].copy()
    p = np.concatenate([s[3] for s in starts])  # (N * J, 3)
    t = np.concatenate([s[4] for s in starts])  # (3 N,)
    pose0 = p.copy()
    coarsest = max(levels)
    objectives = {}

    def at(level):  # the frames' objectives at one pyramid level (built once)
        if level not in objectives:
            objectives[level] = SequenceObjective([
                ModelObjective(model, [c.scaled(level) for c in cams], downsample_masks(m, level), device=device,
                               robust=robust, robust_scale=robust_scale / level, samples=samples)
                for cams, m, *_ in starts])
        return objectives[level]

    def exact(seq, a, p, t):
        ps, ts = seq.split(p, t)
        return [mo.exact(a, pf, tf) for mo, pf, tf in zip(seq.objectives, ps, ts)]

    # the start's Eq. 5 at the finest level: what the result is compared with
    eq5_start = [float(e["eq5"]) for e in exact(at(levels[-1]), a, p, t)]
    history = []
    for level in levels:
        t0 = time.perf_counter()
        seq = at(level)
        n_iter = int(max_iter.get(level, 60) if isinstance(max_iter, dict) else max_iter)
        a, p, t, info = _run_phase(seq, "pose_shape", a, p, t, pose0, n_iter, shape_prior=shape_prior,
                                   pose_prior=pose_prior, rest_w=None, shape_bound=shape_bound,
                                   pose_bound=pose_bound, root_bound=pose_bound,
                                   translation_bound=translation_bound, step=level / coarsest,
                                   reselect_every=reselect_every, normalize=True, patience=1,
                                   max_evals=None if eval_factor is None else max(4, int(eval_factor * n_iter)))
        ends = exact(seq, a, p, t)
        rec = PhaseRecord(phase="sequence", level=level, iterations=info["nit"], evaluations=info["nfev"],
                          smooth_start=info["f0"], smooth_end=info["f"], eq5_start=float("nan"),
                          eq5_end=float(sum(e["eq5"] for e in ends)),
                          iou=np.concatenate([np.asarray(e["iou"]) for e in ends]),
                          seconds=time.perf_counter() - t0, message=info["message"])
        history.append(rec)
        if callback is not None:
            callback(rec)
        if level != levels[-1]:
            del objectives[level]  # not needed again (the finest level, built first, is kept for the result)
    ps, ts = seq.split(p, t)
    return SequenceFit(shape=np.asarray(a, np.float64), poses=np.stack(ps), translations=np.stack(ts),
                       eq5=np.array([float(e["eq5"]) for e in ends]), eq5_start=np.array(eq5_start, np.float64),
                       iou=[np.asarray(e["iou"]) for e in ends], history=history,
                       seconds=time.perf_counter() - t_all)
