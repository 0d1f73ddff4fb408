"""Body model forward (blend shapes, joints, FK, LBS) and forward+backward at the packaged model's size.

Cases: batch 1 and 64 bodies (13 380 vertices, 22 joints, 20 shape coefficients), random shapes and poses.
Implementations in the same run:

- ``warp``: ``BodyModel.forward_warp`` on Warp arrays already on the device (the default launch sequence,
  ``warpfit.ops.skin.BODY_PATH``; outputs allocated per call, as the fitter calls it); ``warp-graph`` (CUDA
  only): the same captured in a CUDA graph. ``warp-staged`` / ``warp-fused``: the other sequence of the two
  (staged: five launches; fused: ``ops.posed_body``, two), the same way.
- ``warp`` fwd+bwd: the same under ``wp.Tape`` plus ``tape.backward`` seeded with a random vertex gradient
  (gradients w.r.t. shape, pose, translation), then ``tape.zero``; ``warp-autoadj``: the staged sequence with
  Warp's automatic adjoints instead of the hand-written ones (``warpfit.ops.skin.CUSTOM_ADJOINTS = False``).
- ``numpy-ref``: ``tests/ref_skin.lbs`` (smplx step order, float64, 4x4 transforms, dense weights).
- ``numpy-model``: ``BodyModel.forward`` (float64 NumPy, sparse top-4 weights), looped over the batch.
- ``numpy-fd`` (batch 1, not quick): the gradient without autodiff, by central differences of ``numpy-model``
  (2 * (S + 3J + 3) forwards): what the Warp adjoint replaces.

``python bench/bench_skin.py --device cuda --json out.json``
"""

from __future__ import annotations

import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if __package__ in (None, ""):  # run as a script: make ``bench`` importable
    sys.path.insert(0, os.path.dirname(HERE))

from bench import _common  # noqa: E402


def _ref_module():
    tests = os.path.join(os.path.dirname(HERE), "tests")
    if tests not in sys.path:
        sys.path.insert(0, tests)
    import ref_skin

    return ref_skin


def run(device: str, quick: bool) -> list[dict]:
    import warp as wp

    from warpfit.model import BodyModel
    from warpfit.runtime import resolve_device, warp

    warp()
    dev = resolve_device(device)
    model = BodyModel.load()
    S, J, V = model.num_shape, model.num_joints, model.num_vertices
    ref = _ref_module()
    d = model.device_arrays(dev)
    mean64 = model._mean
    comps64 = model._comps_scaled
    rows = []
    repeats = 5 if quick else 20
    import importlib

    skin_ops = importlib.import_module("warpfit.ops.skin")  # the module, not the launcher
    default_path = skin_ops.BODY_PATH
    other = "fused" if default_path == "staged" else "staged"
    paths = [(default_path, "warp"), (other, "warp-" + other)]
    for B in (1, 64):
        rng = np.random.default_rng(B)
        a = rng.normal(size=(B, S))
        p = np.stack([model.pose_preset("apose")] * B) + rng.normal(scale=0.2, size=(B, J, 3))
        t = rng.normal(scale=0.5, size=(B, 3))
        sh = wp.array(a.astype(np.float32), dtype=wp.float32, device=dev, requires_grad=True)
        po = wp.array(p.astype(np.float32), dtype=wp.vec3, device=dev, requires_grad=True)
        tr = wp.array(t.astype(np.float32), dtype=wp.vec3, device=dev, requires_grad=True)
        seed = wp.array(rng.normal(size=(B, V, 3)).astype(np.float32), dtype=wp.vec3, device=dev)
        name = f"skin fwd B={B}"
        nb = f"V={V} J={J} S={S}"

        def fwd():
            model.forward_warp(sh, po, tr, dev)

        for path, impl in paths:
            skin_ops.BODY_PATH = path
            try:
                med, iqr, n, _ = _common.time_fn(fwd, device=dev, warmup=3, repeats=repeats)
                rows.append(_common.row(name, impl, med, iqr, n, nb))
                if dev.is_cuda:
                    med, iqr, s = _common.time_cuda_graph(fwd, device=dev, repeats=repeats)
                    rows.append(_common.row(name, impl + "-graph", med, iqr, len(s), nb))
            finally:
                skin_ops.BODY_PATH = default_path

        # accuracy of the kernels vs the float64 reference, recorded in the notes
        v_ref, _ = ref.lbs(a, p, t, mean64, comps64, model._reg_idx, model._reg_w, model.parents,
                           model.skin_indices, model.skin_weights)
        v_w = model.forward_warp(sh, po, tr, dev)[0].numpy()
        rel = float(np.abs(v_w - v_ref).max() / np.abs(v_ref).max())

        def numpy_ref():
            ref.lbs(a, p, t, mean64, comps64, model._reg_idx, model._reg_w, model.parents,
                    model.skin_indices, model.skin_weights)

        med, iqr, n, _ = _common.time_fn(numpy_ref, warmup=1, repeats=max(3, repeats // 4))
        rows.append(_common.row(name, "numpy-ref", med, iqr, n, f"{nb}; warp max rel err {rel:.1e}"))

        def numpy_model():
            for b in range(B):
                model.forward(a[b], p[b], t[b])

        med, iqr, n, _ = _common.time_fn(numpy_model, warmup=1, repeats=max(3, repeats // 4))
        rows.append(_common.row(name, "numpy-model", med, iqr, n, nb))

        name = f"skin fwd+bwd B={B}"
        tape = wp.Tape()

        def fwd_bwd():
            with tape:
                verts, _, _ = model.forward_warp(sh, po, tr, dev)
            tape.backward(grads={verts: seed})
            tape.zero()
            tape.reset()

        for (path, impl), custom in [(pi, True) for pi in paths] + [(("staged", "warp-autoadj"), False)]:
            skin_ops.CUSTOM_ADJOINTS = custom
            skin_ops.BODY_PATH = path
            try:
                note = (f"{path} launch sequence, hand-written adjoints" if custom
                        else "staged, Warp's automatic adjoints (atomics per vertex)")
                med, iqr, n, _ = _common.time_fn(fwd_bwd, device=dev, warmup=3, repeats=repeats)
                rows.append(_common.row(name, impl, med, iqr, n,
                                        f"{nb}; grads w.r.t. shape, pose, translation; {note}"))
                if dev.is_cuda:
                    try:
                        med, iqr, s_ = _common.time_cuda_graph(fwd_bwd, device=dev, repeats=repeats)
                        rows.append(_common.row(name, impl + "-graph", med, iqr, len(s_), f"{nb}; {note}"))
                    except Exception as exc:  # graph capture of a tape is best effort
                        rows.append(_common.row(name, impl + "-graph", float("nan"), 0.0, 0, f"capture failed: {exc}"))
            finally:
                skin_ops.CUSTOM_ADJOINTS = True
                skin_ops.BODY_PATH = default_path
        if B == 1 and not quick:
            c = seed.numpy().astype(np.float64)[0]
            eps = 1e-6

            def numpy_fd():
                x0 = [a[0], p[0], t[0]]
                for k in range(3):
                    for idx in np.ndindex(x0[k].shape):
                        for sgn in (1.0, -1.0):
                            x = [x0[0].copy(), x0[1].copy(), x0[2].copy()]
                            x[k][idx] += sgn * eps
                            float((c * model.forward(*x).vertices).sum())

            med, iqr, n, _ = _common.time_fn(numpy_fd, warmup=0, repeats=3)
            rows.append(_common.row(name, "numpy-fd", med, iqr, n, f"{nb}; {2 * (S + 3 * J + 3)} NumPy forwards"))
    return rows


def main(argv=None) -> int:
    return _common.standalone(run, argv)


if __name__ == "__main__":
    sys.exit(main())
