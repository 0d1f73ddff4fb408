"""The whole first-frame fit: IK from each skeleton, the pose alone, shape, pose + shape, coarse to fine, then
restarts out of a wrong basin (option ``escape``).

Every optimiser phase runs in ICP-style rounds (outline and correspondences frozen for up to ``RESELECT``
iterations, then reselected): a selection that changes at every evaluation makes most line searches fail.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..body.params import BodyParams
from ..capture.views import Views
from ..errors import WarpfitError
from ..fitting import escape as escape_module
from ..fitting import optimize, skeleton_ik
from ..hull.camera_check import check_cameras
from .options import FitOptions

DEFAULT_PYRAMID = (4, 2, 1)  # image downsampling factors, coarse to fine (option fit_options["pyramid"])
# optimiser phases after the pose alone -> the pipeline's stage names: the shape first with the pose held (the
# paper's Sec. 5), then both
FIRST_FRAME_FIT = {"shape": "shape", "pose_shape": "refine"}
FIRST_FRAME_ITERS = {"pose": 40, "shape": 20, "pose_shape": 70}  # L-BFGS-B iterations at the coarsest level
FINE_ITERS, RESELECT = {2: 80, 1: 100}, 25  # per finer factor (others 80); iterations per frozen selection
ESCAPE_ROUNDS, ESCAPE_GAIN = 3, 0.9  # restart rounds, each kept when it lowers the coarse Eq. 5 by 10 %
ESCAPE_RESELECT = 0  # a restart reselects at every evaluation: a limb put back at rest travels far
# a camera the others contradict pulls less: one the camera check (warpfit check) flags whose silhouette both lies
# outside the others' hull and cuts theirs by CAMERA_DISPLACED or more (a view that does not line up: out of sync,
# off its calibration) is weighted CAMERA_WEIGHT in every fit of the frame (not 0: the view still holds the body).
# A flag from one side alone (a blob, a hole, a lost part) is left to the robust terms: weighted, noisy4 seed 1001
# fell into a wrong basin (3.94 -> 16.30 mm at 500 px)
CAMERA_WEIGHT, CAMERA_DISPLACED = 0.25, 0.008


@dataclass
class FirstFrame:
    """The outcome of :meth:`FirstFrameFit.run`: the skeleton kept, its IK info, ``metrics["objective"]`` and the
    fitted parameters."""

    skeleton: object
    ik_info: dict
    objective: dict
    params: BodyParams


class FirstFrameFit:
    """One frame fitted from scratch (views: its cleaned masks and cameras; up: (3,) world up or None)."""

    def __init__(self, model, views: Views, opts: FitOptions, device=None, up=None):
        self.model, self.views, self.opts, self.device, self.up = model, views, opts, device, up
        self.known = opts.shape  # a subject's known shape: IK with that body, the pose alone at every level
        solver = dict(opts.fit_options)
        self.levels = tuple(solver.pop("pyramid", DEFAULT_PYRAMID))
        self.solver = solver
        self.coarsest = int(self.levels[0])
        self.refine_phase = "pose_shape" if self.known is None else "pose"
        self.shared = {}  # per-level objectives (distance fields, buffers) shared by every fit of this frame
        self.camera_w = None  # (K,) every fit's camera weights (:meth:`weigh_cameras`), None: 1 each

    # --- the optimiser calls ---

    def _fit(self, params, phases, phase_iters, **kw):
        kwargs = {"reselect_every": RESELECT, **self.solver, "objectives": self.shared,
                  "camera_weights": self.camera_w, **kw}
        if "max_iter" not in self.solver:
            kwargs["max_iter"] = phase_iters
        return optimize.fit_frame(self.model, self.views, init=tuple(params), phases=phases, device=self.device,
                                  **kwargs)

    def pose_fit(self, params, reselect=None):
        """The pose alone at the coarsest level (reselect: iterations per frozen selection, default RESELECT)."""
        kw = {} if reselect is None or "reselect_every" in self.solver else {"reselect_every": reselect}
        return self._fit(params, ("pose",), {("pose", self.coarsest): FIRST_FRAME_ITERS["pose"]},
                         pyramid=self.levels[:1], **kw)

    def shape_fit(self, params):
        """Shape, then pose + shape, at the coarsest level."""
        iters = {(phase, self.coarsest): FIRST_FRAME_ITERS[phase] for phase in FIRST_FRAME_FIT}
        return self._fit(params, tuple(FIRST_FRAME_FIT), iters, pyramid=self.levels[:1])

    def finish(self, coarse):
        """The refinement (pose + shape, or the pose with a known shape) at the finer levels, from a coarse fit."""
        if len(self.levels) < 2:
            return coarse
        iters = {int(lv): FINE_ITERS.get(int(lv), 80) for lv in self.levels[1:]}
        return self._fit(BodyParams.of(coarse), (self.refine_phase,), iters, pyramid=self.levels[1:],
                         step_reference=self.coarsest, report_start=False)

    def weigh_cameras(self) -> dict | None:
        """Weigh down the cameras the camera check flags as displaced (:data:`CAMERA_DISPLACED`) by
        :data:`CAMERA_WEIGHT`; returns {"weights", "flagged" (the check's flags), "unexplained", "cuts" (the
        check's shares of pixels, flagged cameras)} by camera name (None: option camera_weights off, or fewer
        than 3 cameras with a silhouette)."""
        if not self.opts.camera_weights:
            return None
        try:
            check = check_cameras(self.views.cameras, self.views.masks, device=self.device, clean=False)
        except WarpfitError:  # fewer than 3 usable views: nothing to compare a camera with
            return None
        flagged = list(check["rig"].get("flagged") or [])
        figures = {k: {n: float(check["cameras"][n].get(k) or 0.0) for n in flagged} for k in ("unexplained", "cuts")}
        names = self.views.names
        w = np.array([CAMERA_WEIGHT if n in flagged and min(figures["unexplained"][n], figures["cuts"][n])
                      >= CAMERA_DISPLACED else 1.0 for n in names])
        self.camera_w = w if np.any(w < 1.0) else None
        return {"weights": dict(zip(names, map(float, w))), "flagged": flagged, **figures}

    def ik(self, skel):
        return skeleton_ik.skeleton_ik(self.model, skel, self.views, shape=self.known,
                                       fit_shape=self.known is None, device=self.device)

    # --- hypotheses ---

    def hypotheses(self, params, ik_info) -> list:
        """The IK's best candidate and the runners-up within ``hypothesis_ratio`` of its score (at most
        ``hypotheses``): (candidate, score, params) each."""
        ranked = ik_info.get("ranked") or [(ik_info.get("candidate", 0), None, params)]
        best_score = ranked[0][1]
        return [ranked[0]] + [c for c in ranked[1:self.opts.hypotheses] if best_score is not None
                              and c[1] <= best_score * self.opts.hypothesis_ratio]

    def align(self, hypotheses) -> list:
        """The pose alone of every hypothesis: [(Eq. 5, candidate, fit)], lowest first."""
        tried = []
        for cand, _score, params in hypotheses:
            r = self.pose_fit(params)
            tried.append((float(r.eq5), cand, r))
        tried.sort(key=lambda x: x[0])
        return tried

    def shape_fits(self, tried, prune: float) -> list:
        """Shape-fit every aligned hypothesis within ``prune`` x the best Eq. 5: which start ends in the better
        minimum is only clear once the shape has moved. [(Eq. 5, candidate, pose fit, shape fit)], lowest first."""
        out = []
        for _e, cand, r in [x for x in tried if x[0] <= tried[0][0] * prune]:
            r2 = r if self.known is not None else self.shape_fit(BodyParams.of(r))
            out.append((float(r2.eq5), cand, r, r2))
        out.sort(key=lambda x: x[0])
        return out

    # --- restarts ---

    def coarse_restart(self, params):
        """A restart through the coarsest level as a hypothesis goes: (pose fit, shape fit)."""
        if self.known is not None:  # from the known shape, not the mean one
            r_pose = self.pose_fit((np.asarray(self.known, np.float64).copy(), *params[1:]), ESCAPE_RESELECT)
            return r_pose, r_pose
        r_pose = self.pose_fit(params, ESCAPE_RESELECT)
        return r_pose, self.shape_fit(BodyParams.of(r_pose))

    def _restart_ik(self, joints):
        return self.ik(_Joints(joints))[0]

    def escape(self, fit, e_coarse: float):
        """Rounds of restarts from ``fit`` (:mod:`warpfit.fitting.escape`), then the finer levels from the best.
        Returns (the refined restart or None, the record of metrics["objective"]["escape"])."""
        current, e_cur, found, rounds = BodyParams.of(fit), float(e_coarse), None, []
        for _ in range(ESCAPE_ROUNDS):
            starts = escape_module.escape_starts(self.model, current, ik=self._restart_ik, up=self.up)
            fits = [(name, *self.coarse_restart(p)) for name, p in starts]
            tried = sorted(((float(r.eq5), name, r) for name, _, r in fits), key=lambda x: x[0])
            rounds.append({"eq5_start": e_cur, "tried": {name: e for e, name, _ in tried},
                           "tried_pose": {name: float(r.eq5) for name, r, _ in fits}})
            if not tried[0][0] < ESCAPE_GAIN * e_cur:
                break
            e_cur, found = tried[0][0], tried[0][2]
            rounds[-1]["taken"] = tried[0][1]
            current = BodyParams.of(found)
        info = {"rounds": rounds, "taken": [r["taken"] for r in rounds if "taken" in r], "eq5_before": float(fit.eq5)}
        if found is None:
            return None, {**info, "eq5_after": None, "kept": False, "eq5": None}
        final = self.finish(found)
        kept = bool(final.eq5 < fit.eq5)  # "eq5": the frame's Eq. 5 after this step (the report's column)
        return final, {**info, "eq5_after": float(final.eq5), "kept": kept,
                       "eq5": float(final.eq5) if kept else None}

    def escape_gate(self) -> float:
        """The mean IoU below which option escape="auto" restarts: escape_iou, or lower where pixel quantisation
        keeps even a perfect fit of small silhouettes below it."""
        return min(self.opts.escape_iou, escape_module.quantisation_iou(self.views.masks))

    # --- the whole first frame ---

    def run(self, skeletons: list, timer) -> FirstFrame:
        """Fit from one skeleton or two (option skeleton_recarve="both": each one's hypotheses go through the
        coarsest level on their own, both best starts are refined, the lower full-size Eq. 5 is kept); timer:
        :class:`~warpfit.pipeline.timer.StageTimer`."""
        opts, known = self.opts, self.known
        t0 = time.perf_counter()  # the camera check before every fit: timed, not a stage of the progress bar
        weighed = self.weigh_cameras()
        timer.times["weights"] = time.perf_counter() - t0
        iks = timer.run("ik", lambda: [self.ik(sk) for sk in skeletons])
        tries = timer.run("pose", lambda: [self.align(self.hypotheses(*ik)) for ik in iks])
        prune = opts.hypothesis_prune
        prune = float(prune) if prune is not None else (np.inf if len(skeletons) > 1 else 1.1)
        refines = timer.run("shape", lambda: [self.shape_fits(tried, prune) for tried in tries])
        finals = timer.run("refine", lambda: [self.finish(r[0][3]) for r in refines])
        best = int(np.argmin([float(r.eq5) for r in finals]))
        skel, (_, ik_info), tried, refined, res = skeletons[best], iks[best], tries[best], refines[best], finals[best]
        if len(skeletons) > 1:  # reported with the IK assignment (metrics["objective"]["ik"]["assignment"])
            ik_info = {**ik_info, "skeleton": "recarved" if best else "hull",
                       "skeleton_eq5": {"hull": float(finals[0].eq5), "recarved": float(finals[1].eq5)}}
        _, cand, res_pose, res_coarse = refined[0]

        escape_info = None
        gate = self.escape_gate() if opts.escape is not False else None
        if opts.escape is True or (opts.escape == "auto" and float(np.mean(res.iou)) < gate):
            escaped, escape_info = timer.run_extra("escape", self.escape, res, refined[0][0])
            escape_info["gate_iou"] = gate
            if escape_info["kept"]:
                res = escaped

        objective = {"ik": {"smooth": None, "eq5": None, "level": None}}
        hist = getattr(res_pose, "history", [])
        if hist:
            objective["ik"] = {"smooth": float(hist[0].smooth_start), "eq5": float(hist[0].eq5_start),
                               "level": int(hist[0].level)}
        objective["pose"] = {**optimize.phase_objectives(getattr(res_pose, "history", []), {"pose": "pose"}).get("pose", {}),
                             "hypotheses": [{"candidate": c, "eq5": e} for e, c, _ in tried],
                             "refined": [{"candidate": c, "eq5": e} for e, c, _, _ in refined]}
        if cand != ik_info.get("candidate"):
            ik_info = {**ik_info, "candidate": cand, "joints": None}
        if known is None:
            objective.update(optimize.phase_objectives(getattr(res_coarse, "history", []), FIRST_FRAME_FIT))
        objective["ik"]["assignment"] = {k: v for k, v in ik_info.items() if k not in ("joints", "ranked")}
        if res is not res_coarse:
            objective.update(optimize.phase_objectives(getattr(res, "history", []), {self.refine_phase: "refine"}))
        if weighed is not None:
            objective["ik"]["camera_weights"] = weighed
        if escape_info is not None:  # after the stages it follows (the report's columns keep the stage order)
            objective["escape"] = escape_info
        return FirstFrame(skel, ik_info, objective, BodyParams.of(res))


@dataclass
class _Joints:
    """A skeleton of given joints (a restart's relabelled legs), as :func:`skeleton_ik` reads one."""

    joints: dict
