"""The detail layer: smooth, bounded per-vertex offsets along the rest normals, fitted after pose and shape.

The PCA cannot explain every body (broad 1-2 cm patches on the torso, a heavy belly, a bun). The layer adds

    offset_i = n_i * s_i * b * tanh(u_i / b),   u = B c,

to the rest vertices before the skinning (:meth:`warpfit.body.model.BodyModel.forward_warp` ``rest_offsets``), so
a sequence keeps one detailed body. n: the rest normals of the fitted shape; b: the bound (``bound``, 3 cm);
s: 1 minus the vertex's skinning weight on the ankles and feet (:data:`HELD_JOINTS`: a floor shadow joins the
feet in every view and the layer would follow it; the weights blend across the ankle, so s is smooth);
B (V, C): a smooth partition of unity over C control vertices about ``spacing`` apart on the rest mesh
(Wendland weights of the geodesic distance along mesh edges, radius ``RADIUS`` spacings), so the field is
smooth by construction and has only C unknowns; c (C,): metres, one per control vertex. The cost is

    f(c) = E_smooth(vertices(c)) + weight * (int u^2 dA + length^2 int |grad u|^2 dA) / (A sigma^2)

(E_smooth of :mod:`warpfit.fitting.objective`, the same Eq. 5 form as the pose and shape phases; A the rest
area, sigma = 1 cm, length = ``LENGTH``): ``weight`` is the cost of a 1 cm RMS layer; a larger weight follows
mask noise less and explains less of a body.

Mask noise (a wobbling outline, a blob, a dilated view) is independent per view; a body's shape is seen alike by
every view of its outline. So, per frame (:func:`fit_views`), from the visual hull's per-view IoU (the masks'
consistency): below ``GATE_HULL_IOU`` in some view the layer is skipped (the reason in its record); above it,
the further the masks are from exact, the stiffer the prior of the controls that no two views pull alike
(:func:`view_agreement` of each view's gradient at the start, :meth:`DetailObjective.view_gradients`); on exact
masks the whole layer is fitted (docs/DECISIONS.md). Why a control-vertex basis and not the mesh Laplacian's
eigenvectors: 100-300 eigenvectors of the 13k-vertex mesh take 0.5-3 minutes on a CPU; the control basis takes
2-3 s, once per model and process. Gradients: Warp adjoints of E_smooth and of the skinned offsets (``wp.Tape``),
chained to c on the host (sparse B^T). L-BFGS-B with ICP-style rounds (select the outline, minimise on that selection).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize
from scipy.sparse.csgraph import dijkstra

from ..errors import InputError
from ..metrics import vertex_normals
from ..runtime import warp
from ..validate import check_weight

DEFAULT_WEIGHT = 3e-4  # see docs/DECISIONS.md (the detail layer)
SPACING = 0.05  # metres between control vertices: 1-2 cm patches a few cm across, about 800 unknowns
RADIUS = 2.0  # support radius of a control vertex's weight, in spacings (neighbours overlap smoothly)
LENGTH = 0.05  # metres: the gradient term's length (a 5 cm wiggle costs as much as its amplitude)
SIGMA = 0.01  # metres: the prior's unit
BOUND = 0.03  # metres: |offset| <= BOUND along the normal
MAX_ITER, ROUNDS = 25, 2  # L-BFGS-B iterations per selection round, rounds (docs/DECISIONS.md)
COVER = 1e-3  # a vertex is covered by a control whose weight there exceeds this
HELD_JOINTS = ("left_ankle", "right_ankle", "left_foot", "right_foot")  # no detail there (s = 0)
# the masks' noise level: 1 - the visual hull's lowest per-view IoU (quality.hull_ious). Exact masks give
# 0.001-0.003 (the voxel hull's own discretisation); below NOISE_FLOOR they count as exact
NOISE_FLOOR = 0.005
AGREE = 100.0  # fit_views: prior multiplier on a control no two views agree on, per 0.01 of noise above the floor
GATE_HULL_IOU = 0.98  # the layer is skipped when the hull's IoU in some view is below this (inconsistent masks)

_CACHE: dict = {}


@dataclass
class DetailBasis:
    """basis (V, C) CSR partition of unity; gram (C, C) = B^T M B and rough (C, C) = B^T L B (M lumped vertex
    areas, L the cotangent Laplacian); area: the rest mesh's area, m^2; controls: (C,) vertex indices."""
    basis: sp.csr_matrix
    gram: sp.csr_matrix
    rough: sp.csr_matrix
    area: float
    controls: np.ndarray


@dataclass
class DetailFit:
    """coeffs (C,) metres; offsets (V, 3) rest offsets, metres; smooth_start / smooth_end: E_smooth; iterations,
    evaluations; seconds."""
    coeffs: np.ndarray
    offsets: np.ndarray
    smooth_start: float
    smooth_end: float
    iterations: int
    evaluations: int
    seconds: float


def _laplacian(v, f):
    """(cotangent Laplacian (V, V) CSR, lumped vertex areas (V,)) of a triangle mesh."""
    V = len(v)
    rows, cols, vals = [], [], []
    for i in range(3):
        a, b, c = f[:, i], f[:, (i + 1) % 3], f[:, (i + 2) % 3]
        e1, e2 = v[b] - v[a], v[c] - v[a]
        cot = (e1 * e2).sum(1) / np.maximum(np.linalg.norm(np.cross(e1, e2), axis=1), 1e-12)
        rows += [b, c]
        cols += [c, b]
        vals += [0.5 * cot, 0.5 * cot]
    W = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(V, V)).tocsr()
    L = sp.diags(np.asarray(W.sum(1)).ravel()) - W
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return L.tocsr(), np.bincount(f.ravel(), np.repeat(area, 3), V) / 3.0


def detail_basis(vertices, faces, spacing: float = SPACING, key=None) -> DetailBasis:
    """The control-vertex basis of a rest mesh (cached under ``key``, e.g. the model's fingerprint)."""
    if key is not None and (key, spacing) in _CACHE:
        return _CACHE[(key, spacing)]
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    V = len(v)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    graph = sp.coo_matrix((np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1), (e[:, 0], e[:, 1])), shape=(V, V))
    graph = graph.tocsr().maximum(graph.T.tocsr())
    radius = RADIUS * spacing
    # controls: the vertex nearest each occupied cell's centroid, then any vertex left uncovered
    cell = np.floor(v / spacing).astype(np.int64)
    _, inv = np.unique(cell, axis=0, return_inverse=True)
    inv = inv.ravel()
    cent = np.zeros((inv.max() + 1, 3))
    np.add.at(cent, inv, v)
    cent /= np.bincount(inv)[:, None]
    dist = np.linalg.norm(v - cent[inv], axis=1)
    order = np.lexsort((dist, inv))
    first = np.ones(len(order), bool)
    first[1:] = inv[order][1:] != inv[order][:-1]
    controls = list(order[first])
    blocks, covered = [], np.zeros(V, bool)
    pending = np.asarray(controls)
    while len(pending):
        d = np.minimum(dijkstra(graph, indices=pending, limit=radius), radius)  # beyond the radius: weight 0
        w = (1.0 - d / radius) ** 4 * (4.0 * d / radius + 1.0)
        blocks.append(sp.csr_matrix(w.T))
        covered |= w.max(0) > COVER
        pending = np.flatnonzero(~covered)[:1]  # one at a time: each covers its neighbourhood
        controls += list(pending)
    B = sp.hstack(blocks).tocsr()
    B = sp.diags(1.0 / np.asarray(B.sum(1)).ravel()) @ B
    L, M = _laplacian(v, f)
    out = DetailBasis(basis=B.tocsr(), gram=(B.T @ sp.diags(M) @ B).tocsr(), rough=(B.T @ L @ B).tocsr(),
                      area=float(M.sum()), controls=np.asarray(controls, np.int64))
    if key is not None:
        _CACHE[(key, spacing)] = out
    return out


def prior(basis: DetailBasis, coeffs, weight: float):
    """weight * (int u^2 + LENGTH^2 int |grad u|^2) / (A SIGMA^2) and its gradient (C,)."""
    c = np.asarray(coeffs, np.float64)
    q = basis.gram @ c + LENGTH ** 2 * (basis.rough @ c)
    s = weight / (basis.area * SIGMA ** 2)
    return s * float(c @ q), 2.0 * s * q


def free_scale(model) -> np.ndarray:
    """(V,) s: 1 minus each vertex's skinning weight on :data:`HELD_JOINTS` (joints the model lacks: none held)."""
    held = [model.joint_names.index(n) for n in HELD_JOINTS if n in model.joint_names]
    w = np.where(np.isin(model.skin_indices, held), model.skin_weights, 0.0).sum(1)
    return np.clip(1.0 - w, 0.0, 1.0)


def offsets_of(basis: DetailBasis, normals, coeffs, bound: float = BOUND, scale=None):
    """(offsets (V, 3) metres, d(offset along the normal)/du (V,)): ``n * s * b tanh(B c / b)`` (s: ``scale``
    (V,), None = 1)."""
    u = basis.basis @ np.asarray(coeffs, np.float64)
    t = np.tanh(u / bound)
    s = 1.0 if scale is None else np.asarray(scale, np.float64)
    return normals * (s * bound * t)[:, None], s * (1.0 - t * t)


class DetailObjective:
    """E_smooth of the detail coefficients at one pyramid level, pose and shape held.

    mo: a :class:`~warpfit.fitting.model_objective.ModelObjective` (its Objective is reused: the same cameras,
    masks and options as the pose and shape phases)."""

    def __init__(self, mo, basis: DetailBasis, shape, pose, translation, bound: float = BOUND):
        wp = warp()
        self.mo, self.model, self.basis, self.bound = mo, mo.model, basis, float(bound)
        dev = mo.device
        self.shape = wp.array(np.asarray(shape, np.float32), dtype=wp.float32, device=dev)
        self.pose = wp.array(np.asarray(pose, np.float32).reshape(-1, 3), dtype=wp.vec3, device=dev)
        self.translation = wp.array(np.asarray(translation, np.float32).reshape(1, 3), dtype=wp.vec3, device=dev)
        self.offsets = wp.zeros(self.model.num_vertices, dtype=wp.vec3, device=dev, requires_grad=True)
        self.normals = vertex_normals(self.model.rest_vertices(shape), self.model.faces)
        self.scale = free_scale(self.model)
        self.evaluations = 0
        self.uv_grad = self.agreement = None  # view_gradients' adjoint; fit_detail's view agreement (C,)

    def vertices(self, coeffs):
        """(V,) wp.array vec3 of the posed detailed body (not recorded)."""
        self.offsets.assign(offsets_of(self.basis, self.normals, coeffs, self.bound, self.scale)[0].astype(np.float32))
        return self.model.forward_warp(self.shape, self.pose, self.translation, device=self.mo.device,
                                       rest_offsets=self.offsets)[0]

    def value_and_grad(self, coeffs, *, frozen: bool = False, views: bool = False):
        """(E_smooth, dE/dcoeffs (C,)); ``frozen`` keeps the previous evaluation's outline selection; ``views``
        keeps each view's gradient with respect to the projected vertices in ``self.uv_grad`` (K * V, 2)."""
        wp = warp()
        obj = self.mo.objective
        offs, dt = offsets_of(self.basis, self.normals, coeffs, self.bound, self.scale)
        self.offsets.assign(offs.astype(np.float32))
        self.evaluations += 1
        for _ in range(2):  # a second pass only when the outline buffers had to grow
            self.offsets.grad.zero_()
            obj.zero_grad()
            tape = wp.Tape()
            with tape:
                verts = self.model.forward_warp(self.shape, self.pose, self.translation, device=self.mo.device,
                                                rest_offsets=self.offsets)[0]
            obj.record_selecting(verts, tape, select=not frozen)
            if frozen or not obj.grow_if_needed():
                break
            tape.reset()
        tape.backward(obj.total)
        e = float(obj.total.numpy()[0])
        g = self.offsets.grad.numpy().astype(np.float64)
        if views:
            self.uv_grad = obj.uv.grad.numpy().astype(np.float64)
        tape.reset()
        gu = (g * self.normals).sum(1) * dt
        return e, self.basis.basis.T @ gu

    def exact(self, coeffs) -> dict:
        return self.mo.objective.exact(self.vertices(coeffs))

    def view_gradients(self, coeffs) -> np.ndarray:
        """(K, V) dE_k/du_v of each view k at ``coeffs`` (the outline selected there): the adjoint of the
        projections times each vertex's image motion per unit of u (central differences of the host projection);
        their sum over the views is the gradient the fit follows."""
        self.value_and_grad(coeffs, views=True)
        offs, dt = offsets_of(self.basis, self.normals, coeffs, self.bound, self.scale)
        eps = 1e-4  # metres along the rest normals
        moved = []
        for sign in (1.0, -1.0):
            self.offsets.assign((offs + sign * eps * self.normals).astype(np.float32))
            moved.append(self.model.forward_warp(self.shape, self.pose, self.translation, device=self.mo.device,
                                                 rest_offsets=self.offsets)[0].numpy().astype(np.float64))
        centre, step = 0.5 * (moved[0] + moved[1]), 0.5 * (moved[0] - moved[1])
        V = self.model.num_vertices
        out = np.zeros((len(self.mo.objective.cameras), V))
        for k, cam in enumerate(self.mo.objective.cameras):
            duv = (cam.project(centre + step)[0] - cam.project(centre - step)[0]) / (2.0 * eps)
            out[k] = np.nan_to_num((self.uv_grad[k * V:(k + 1) * V] * duv).sum(1)) * dt
        return out


def view_agreement(basis: DetailBasis, view_grads) -> np.ndarray:
    """(C,) in [0, 1]: how far each control's pull is shared by several views. view_grads (K, V) per-view
    gradients; per control P_k = (B^T g_k); agreement = (|sum_k P_k| - max_k |P_k|) / |sum_k P_k|: 0 where one
    view alone pulls or the views pull against each other (mask noise is independent per view), towards 1 where
    many views pull the same way (a body's shape is seen alike by every view of its outline)."""
    P = np.asarray(basis.basis.T @ np.asarray(view_grads, np.float64).T)  # (C, K)
    total = np.abs(P.sum(1))
    lone = np.abs(P).max(1)
    return np.clip((total - lone) / np.maximum(total, 1e-30), 0.0, 1.0)


def fit_detail(mo, shape, pose, translation, *, weight: float = DEFAULT_WEIGHT, spacing: float = SPACING,
               bound: float = BOUND, max_iter: int = MAX_ITER, rounds: int = ROUNDS, init=None,
               agree: float = 0.0) -> tuple:
    """Fit the detail layer with pose and shape held. mo: the ModelObjective of the level to fit at; init: None
    or (C,) coefficients to start from; agree: the prior of a control is (1 + agree (1 - a_c)) times stiffer
    where a_c (:func:`view_agreement` at the start) says its views do not agree (0: off).
    Returns (:class:`DetailFit`, :class:`DetailObjective`)."""
    t0 = time.perf_counter()
    check_weight("detail weight", weight)
    if not (np.isfinite(bound) and bound > 0):
        raise InputError(f"fit_detail: argument 'bound' expects a positive number of metres but got {bound!r}")
    model = mo.model
    basis = detail_basis(model.mean_vertices, model.faces, spacing, key=model.fingerprint)
    do = DetailObjective(mo, basis, shape, pose, translation, bound)
    C = basis.basis.shape[1]
    x = np.zeros(C) if init is None else np.asarray(init, np.float64).copy()
    if x.shape != (C,):
        raise InputError(f"fit_detail: argument 'init' expects {C} coefficients but got shape {x.shape}")
    unit = SIGMA  # one optimiser unit = 1 cm
    state = {"frozen": False, "scale": None, "e": None}
    stiff = None
    if agree:
        a = view_agreement(basis, do.view_gradients(x))
        # the extra prior on disagreeing controls: diagonal, each control's own area (gram's diagonal)
        stiff = float(agree) * (1.0 - a) * basis.gram.diagonal() * weight / (basis.area * SIGMA ** 2)
        do.agreement = a

    def fun(z):
        c = z * unit
        e, g = do.value_and_grad(c, frozen=state["frozen"])
        p, gp = prior(basis, c, weight)
        if stiff is not None:
            p, gp = p + float(stiff @ (c * c)), gp + 2.0 * stiff * c
        f = e + p
        if state["scale"] is None:
            state["scale"] = 1.0 / f if f > 1e-12 else 1.0  # relative ftol (as the pose and shape phases)
        state["e"] = e
        return f * state["scale"], (g + gp) * unit * state["scale"]

    def fresh(z):  # the cost with the outline selected at z, and its E_smooth
        state["frozen"] = False
        f = fun(z)[0]
        return f, state["e"]

    # ICP-style rounds: minimise on a frozen selection, reselect; stop when a round no longer lowers the cost
    z_best = x / unit
    f_best, e_best = fresh(z_best)
    e0, nit = e_best, 0
    for _ in range(max(1, int(rounds))):
        state["frozen"] = True
        res = minimize(fun, z_best, jac=True, method="L-BFGS-B",
                       options={"maxiter": int(max_iter), "ftol": 1e-7, "gtol": 1e-12, "maxls": 20, "maxcor": 30})
        nit += int(res.nit)
        f_new, e_new = fresh(res.x)
        improved = f_new < f_best - 1e-4 * abs(f_best)
        if f_new < f_best:
            z_best, f_best, e_best = res.x, f_new, e_new
        if not improved:
            break
    c = z_best * unit
    offs = offsets_of(basis, do.normals, c, bound, do.scale)[0]
    return DetailFit(coeffs=c, offsets=offs, smooth_start=float(e0), smooth_end=float(e_best), iterations=nit,
                     evaluations=do.evaluations, seconds=time.perf_counter() - t0), do


def fit_views(model, views, params, *, weight: float = DEFAULT_WEIGHT, device=None, robust: str = "huber",
              robust_scale: float = 4.0, samples: int = 2, hull_iou: dict | None = None,
              gate: float = GATE_HULL_IOU, agree: float = AGREE) -> tuple:
    """The detail layer of one frame at full size (the pipeline's ``detail`` stage after a first frame).

    views: :class:`~warpfit.capture.views.Views`; params: (shape, pose, translation) held; robust, robust_scale,
    samples: the objective's (fit_frame's defaults); hull_iou: None or {camera: the visual hull's IoU}
    (:func:`warpfit.pipeline.quality.hull_ious`): below ``gate`` in some view the masks disagree with each
    other by more than a body explains and the layer is skipped; above it, the noise level n = 1 - the lowest
    of them sets :func:`fit_detail`'s ``agree`` to agree * max(n - NOISE_FLOOR, 0) / 0.01 (exact masks: 0, the
    whole layer; noisier ones: only what several views agree on). Returns (offsets
    (V, 3) metres, or None when skipped; the stage's record for ``metrics["objective"]["detail"]``: smooth, eq5
    and level as the other stages, eq5_before, kept, weight, iterations, max_offset_m; skipped: the reason)."""
    from .model_objective import ModelObjective

    low = {c: float(v) for c, v in (hull_iou or {}).items() if float(v) < gate}
    if low:
        worst = min(low, key=low.get)
        return None, {"kept": False, "weight": float(weight),
                      "skipped": f"inconsistent masks: the visual hull's IoU {low[worst]:.3f} in {worst} is "
                                 f"below {gate:g}"}
    noise = 1.0 - min(float(v) for v in hull_iou.values()) if hull_iou else 0.0
    agree_now = float(agree) * max(noise - NOISE_FLOOR, 0.0) / 0.01
    mo = ModelObjective(model, list(views.cameras), views.masks, device=device, robust=robust,
                        robust_scale=robust_scale, samples=samples)
    before = mo.exact(*params)
    fit, do = fit_detail(mo, *params, weight=weight, agree=agree_now)
    end, smooth = do.exact(fit.coeffs), fit.smooth_end
    kept = bool(float(end["eq5"]) < float(before["eq5"]))  # kept only when the exact Eq. 5 agrees
    if not kept:
        fit.offsets, end, smooth = np.zeros_like(fit.offsets), before, fit.smooth_start
    info = {"smooth": float(smooth), "eq5": float(end["eq5"]), "level": 1, "eq5_before": float(before["eq5"]),
            "kept": kept, "weight": float(weight), "noise": float(noise), "agree": agree_now,
            "iterations": int(fit.iterations),
            "max_offset_m": float(np.linalg.norm(fit.offsets, axis=1).max())}
    return fit.offsets, info
