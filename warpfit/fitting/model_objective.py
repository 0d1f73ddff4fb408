"""The smooth silhouette objective as a function of the body model's parameters, with Warp adjoints."""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import InputError
from ..ops.rest_offsets import check_rest_offsets
from ..ops.transfer import pack_body_result, unpack_body_params
from ..runtime import resolve_device, warp
from .objective import Objective

# the joints whose skin the masks lose most often (hands, feet): fit_frame's ``extremity_scale`` applies to it
EXTREMITY_JOINTS = ("left_wrist", "right_wrist", "left_ankle", "left_foot", "right_ankle", "right_foot")


def extremity_skin(model) -> np.ndarray | None:
    """(V,) each vertex's skin weight on :data:`EXTREMITY_JOINTS` (None: the model has none of them)."""
    names = list(getattr(model, "joint_names", ()))
    ids = [names.index(j) for j in EXTREMITY_JOINTS if j in names]
    if not ids:
        return None
    return np.clip((np.isin(model.skin_indices, ids) * model.skin_weights).sum(axis=1), 0.0, 1.0)


def extremity_scales(model, scale):
    """Per-vertex saturation scales (V,) pixels of the model-to-image term: ``scale`` on the vertices mostly
    skinned to :data:`EXTREMITY_JOINTS`, 0 (the objective's ``robust``) elsewhere; None when scale is None."""
    if scale is None:
        return None
    if not float(scale) > 0.0:
        raise InputError(f"argument 'extremity_scale' expects None or pixels > 0 but got {scale!r}")
    s = extremity_skin(model)
    return None if s is None else np.where(s >= 0.5, float(scale), 0.0)


class ModelObjective:
    """E_smooth of the body model's parameters at one pyramid level, with Warp adjoints.

    model: :class:`~warpfit.body.model.BodyModel`; cameras/masks at this level (see
    :class:`~warpfit.fitting.objective.Objective`).
    ``value_and_grad(shape (S,), pose (J, 3), translation (3,)) -> (E, (dshape (S,), dpose (J, 3), dtrans (3,)))``.
    use_graph: replay one evaluation (model + selection + terms + adjoints) as a captured graph (CUDA graph;
    Warp >= 1.19 also captures on CPU, where it saves little); None = on CUDA devices only. The graph is checked
    against a plain evaluation once and dropped (with a warning) if capture fails or the values differ.
    rest_offsets: None or (V, 3) metres, a fixed detail layer added to the rest body (a tracked frame of a
    sequence with one: :mod:`warpfit.fitting.detail`).
    """

    def __init__(self, model, cameras, masks, *, device=None, use_graph=None, rest_offsets=None,
                 **objective_options):
        wp = warp()
        self.model = model
        self.device = resolve_device(device)
        self.objective = Objective(cameras, masks, model.faces, model.num_vertices, device=self.device,
                                   **objective_options)
        dev = self.device
        self.shape = wp.zeros(model.num_shape, dtype=wp.float32, device=dev, requires_grad=True)
        self.pose = wp.zeros(model.num_joints, dtype=wp.vec3, device=dev, requires_grad=True)
        self.translation = wp.zeros(1, dtype=wp.vec3, device=dev, requires_grad=True)
        self.evaluations = 0
        self.rest_offsets = None if rest_offsets is None else wp.array(
            check_rest_offsets(rest_offsets, model.num_vertices).astype(np.float32), dtype=wp.vec3, device=dev)
        self.use_graph = bool(self.device.is_cuda if use_graph is None else use_graph)
        self._graph = self._graph_keep = None  # selecting evaluation
        # one copy each way per evaluation (warpfit.kernels.transfer): a copy is a host sync on a GPU, and
        # seven of them cost more than the evaluation's kernels; host buffers pageable, so a copy is complete
        # (and its buffer free again) when it returns
        S, J, K = model.num_shape, model.num_joints, self.objective.counts.shape[0]
        self._params = wp.zeros(S + 3 * J + 3, dtype=wp.float32, device=dev)
        self._params_host = wp.zeros(S + 3 * J + 3, dtype=wp.float32, device="cpu")
        self._result = wp.zeros(1 + S + 3 * J + 3 + K, dtype=wp.float64, device=dev)
        self._result_host = wp.zeros(1 + S + 3 * J + 3 + K, dtype=wp.float64, device="cpu")
        self._graph_frozen = self._graph_frozen_keep = None  # evaluation on the frozen selection

    def _set(self, shape, pose, translation):
        wp = warp()
        S, J = self.model.num_shape, self.model.num_joints
        host = self._params_host.numpy()  # a view of the CPU array
        host[:S] = np.asarray(shape, np.float32).reshape(S)
        host[S: S + 3 * J] = np.asarray(pose, np.float32).reshape(3 * J)
        host[S + 3 * J:] = np.asarray(translation, np.float32).reshape(3)
        wp.copy(self._params, self._params_host)
        unpack_body_params(self._params, self.shape, self.pose, self.translation)

    def vertices(self, shape, pose, translation):
        """(V,) wp.array vec3 of the posed model (not recorded)."""
        self._set(shape, pose, translation)
        verts, _, _ = self.model.forward_warp(self.shape, self.pose, self.translation, device=self.device,
                                              rest_offsets=self.rest_offsets)
        return verts

    def _step(self, frozen: bool):
        """Launch one evaluation (no host sync). Returns (tape, vertices)."""
        wp = warp()
        for a in (self.shape, self.pose, self.translation):
            a.grad.zero_()
        self.objective.zero_grad()
        tape = wp.Tape()
        with tape:
            verts, _, _ = self.model.forward_warp(self.shape, self.pose, self.translation, device=self.device,
                                                  rest_offsets=self.rest_offsets)
        # one projection for the selection (not recorded) and the terms (recorded)
        self.objective.record_selecting(verts, tape, select=not frozen)
        tape.backward(self.objective.total)
        pack_body_result(self.objective.total, self.shape.grad, self.pose.grad, self.translation.grad,
                         self.objective.counts, self._result)
        return tape, verts

    def _read(self):
        """The packed result of the last evaluation: ((E, (dshape, dpose, dtrans))), the largest outline count)."""
        wp = warp()
        wp.copy(self._result_host, self._result)
        if self.device.is_cuda:
            wp.synchronize_stream(wp.get_stream(self.device))
        r = self._result_host.numpy().copy()
        S, J = self.model.num_shape, self.model.num_joints
        g = (r[1: 1 + S], r[1 + S: 1 + S + 3 * J].reshape(J, 3), r[1 + S + 3 * J: 4 + S + 3 * J])
        return (float(r[0]), g), int(r[4 + S + 3 * J:].max(initial=0))

    def _capture(self, e_ref, frozen: bool = False):
        """Capture an evaluation (selecting, or on the frozen selection) as a CUDA graph; keep it only if its
        replay reproduces ``e_ref``."""
        wp = warp()
        try:
            with wp.ScopedCapture(device=self.device) as cap:
                keep = self._step(frozen=frozen)
            # arrays made in the capture live with the graph
            if frozen:
                self._graph_frozen, self._graph_frozen_keep = cap.graph, keep
            else:
                self._graph, self._graph_keep = cap.graph, keep
            wp.capture_launch(cap.graph)
            e = float(self.objective.total.numpy()[0])
            if not abs(e - e_ref) <= 1e-4 * abs(e_ref) + 1e-12:
                raise RuntimeError(f"graph replay gave {e} but plain launches {e_ref}")
        except Exception as exc:  # capture unsupported here: plain launches from now on
            warnings.warn(f"ModelObjective: CUDA graph disabled ({exc})", RuntimeWarning, stacklevel=3)
            self._drop_graphs()
            self.use_graph = False

    def _drop_graphs(self):
        self._graph = self._graph_keep = self._graph_frozen = self._graph_frozen_keep = None

    def value_and_grad(self, shape, pose, translation, *, frozen: bool = False):
        """E_smooth and its gradient; ``frozen`` keeps the previous evaluation's selection (ICP-style rounds,
        checks). With ``use_graph`` both kinds of evaluation replay their own captured graph."""
        wp = warp()
        self._set(shape, pose, translation)
        self.evaluations += 1
        graph = self._graph_frozen if frozen else self._graph
        if graph is not None:
            wp.capture_launch(graph)
            out, need = self._read()
            if frozen or not self.objective.grow_if_needed(need):
                return out
            self._drop_graphs()  # buffers were reallocated: capture again below
        tape, verts = self._step(frozen=frozen)
        out, need = self._read()
        if not frozen and self.objective.grow_if_needed(need):  # outline overflowed: redo with larger buffers
            tape.reset()
            self._drop_graphs()
            tape, verts = self._step(frozen=False)
            out, _ = self._read()
        tape.reset()
        if self.use_graph and (self._graph_frozen if frozen else self._graph) is None:
            self._capture(out[0], frozen=frozen)
        return out

    def exact(self, shape, pose, translation) -> dict:
        """Exact Eq. 5 and IoU at this level (see :meth:`Objective.exact`)."""
        return self.objective.exact(self.vertices(shape, pose, translation))
