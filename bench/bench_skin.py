"""Body model forward (blend shapes, joints, FK, LBS) and forward+backward at the packaged model's size.

Cases: batch 1 and 64 bodies (13 380 vertices, 22 joints, 20 shape coefficients), random shapes and poses.
Implementations in the same run:

- ``warp``: ``BodyModel.forward_warp`` on Warp arrays already on the device (the fused launch sequence,
  ``warpfit.ops.skin.posed_body``, which it takes for the packaged model's 20 coefficients; outputs allocated
  per call, as the fitter calls it); ``warp-graph`` (CUDA only): the same captured in a CUDA graph.
  ``warp-staged``: ``warpfit.ops.skin.staged_body`` (five launches, the sequence for models with more shape
  coefficients than the fused kernels hold) on the same model, the same way.
- ``warp`` fwd+bwd: one fitter evaluation's body-model part, as ``warpfit.fitting.optimize`` does it: the input
  gradients zeroed, a fresh ``wp.Tape`` around the forward, ``tape.backward`` seeded with a random vertex gradient
  (gradients w.r.t. shape, pose, translation); ``warp-staged`` likewise. A fresh tape per call, not one tape
  reused with ``tape.zero(); tape.reset()``: ``Tape.reset`` keeps ``tape.gradients``, so every call would add its
  gradient buffers to the tape and every later ``zero`` clear all of them (memset nodes piling up in a capture).
- ``torch`` / ``torch-graph`` (when torch is importable; a GPU peer on CUDA, on cpu a one-thread CPU peer like
  Warp's single-threaded CPU kernels): the same body model in torch float32 in ``smplx/lbs.py``'s step order
  (blend shapes, dense joint regressor, ``batch_rodrigues``, ``batch_rigid_transform`` along the chain with 4x4
  transforms, dense-weight LBS) plus the canonical joints;
  fwd under ``torch.no_grad``, fwd+bwd by autograd w.r.t. shape, pose, translation from the same vertex seed;
  ``-graph``: replays of a ``torch.cuda.CUDAGraph`` (CUDA only, best effort). Vertices and gradients are checked
  against Warp's (relative errors in the notes).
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


def _rel(x, y) -> float:
    """max |x - y| / max |y| (0 when both vanish)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    return float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-30))


# --- torch peer ------------------------------------------------------------------------------------------
class TorchBody:
    """The packaged body model in torch float32, in the step order of ``smplx/lbs.py`` (no pose blend shapes:
    the model has none). Built from ``BodyModel``'s arrays; ``forward(betas (B, S), pose (B, J, 3),
    transl (B, 3)) -> (vertices (B, V, 3), joints (B, J, 3), canonical (B, 16, 3))``, metres."""

    def __init__(self, torch, model, device):
        f = torch.float32
        self.torch = torch
        V, J = model.num_vertices, model.num_joints
        self.V = V
        self.mean = torch.tensor(model._mean, dtype=f, device=device)  # (N, 3), N >= V (hidden joint cubes)
        self.comps = torch.tensor(model._comps_scaled, dtype=f, device=device)  # (S, N, 3) metres per sigma
        N = model._mean.shape[0]
        R = np.zeros((J, N))  # smplx's dense (J, N) joint regressor (the model stores K entries per joint)
        np.add.at(R, (np.repeat(np.arange(J), model._reg_idx.shape[1]), model._reg_idx.reshape(-1)),
                  model._reg_w.reshape(-1))
        self.J_regressor = torch.tensor(R, dtype=f, device=device)
        self.parents = [int(x) for x in model.parents]
        self.par_idx = torch.tensor(self.parents[1:], dtype=torch.long, device=device)
        W = np.zeros((V, J))  # smplx's dense (V, J) skinning weights
        idx = model.skin_indices
        np.add.at(W, (np.repeat(np.arange(V), idx.shape[1]), idx.reshape(-1)), model.skin_weights.reshape(-1))
        self.W = torch.tensor(W, dtype=f, device=device)
        C = model._can_idx.shape[0]
        Cm = np.zeros((C, J))  # the canonical joints as a dense (C, J) regressor of the posed joints
        np.add.at(Cm, (np.repeat(np.arange(C), model._can_idx.shape[1]), model._can_idx.reshape(-1)),
                  model._can_w.reshape(-1))
        self.can_regressor = torch.tensor(Cm, dtype=f, device=device)

    def batch_rodrigues(self, rot_vecs):
        """smplx.lbs.batch_rodrigues: (N, 3) axis-angle -> (N, 3, 3)."""
        torch = self.torch
        n = rot_vecs.shape[0]
        angle = torch.norm(rot_vecs + 1e-8, dim=1, keepdim=True)
        rot_dir = rot_vecs / angle
        cos = torch.unsqueeze(torch.cos(angle), dim=1)
        sin = torch.unsqueeze(torch.sin(angle), dim=1)
        rx, ry, rz = torch.split(rot_dir, 1, dim=1)
        zeros = torch.zeros((n, 1), dtype=rot_vecs.dtype, device=rot_vecs.device)
        K = torch.cat([zeros, -rz, ry, rz, zeros, -rx, -ry, rx, zeros], dim=1).view((n, 3, 3))
        ident = torch.eye(3, dtype=rot_vecs.dtype, device=rot_vecs.device).unsqueeze(dim=0)
        return ident + sin * K + (1 - cos) * torch.bmm(K, K)

    def batch_rigid_transform(self, rot_mats, joints):
        """smplx.lbs.batch_rigid_transform: (B, J, 3, 3), (B, J, 3) -> posed joints (B, J, 3), (B, J, 4, 4)
        transforms taking rest points to posed points."""
        torch = self.torch
        F = torch.nn.functional
        B, J = joints.shape[:2]
        joints = torch.unsqueeze(joints, dim=-1)
        rel_joints = joints.clone()
        rel_joints[:, 1:] -= joints.index_select(1, self.par_idx)  # index_select: no sort in its backward
        R = rot_mats.reshape(-1, 3, 3)
        t = rel_joints.reshape(-1, 3, 1)
        transforms_mat = torch.cat([F.pad(R, [0, 0, 0, 1]), F.pad(t, [0, 0, 0, 1], value=1)], dim=2)
        transforms_mat = transforms_mat.reshape(B, J, 4, 4)
        chain = [transforms_mat[:, 0]]
        for i in range(1, J):
            chain.append(torch.matmul(chain[self.parents[i]], transforms_mat[:, i]))
        transforms = torch.stack(chain, dim=1)
        posed_joints = transforms[:, :, :3, 3]
        joints_homogen = F.pad(joints, [0, 0, 0, 1])
        rel_transforms = transforms - F.pad(torch.matmul(transforms, joints_homogen), [3, 0, 0, 0, 0, 0, 0, 0])
        return posed_joints, rel_transforms

    def forward(self, betas, pose, transl):
        torch = self.torch
        B = betas.shape[0]
        J = pose.shape[1]
        v_shaped = self.mean + torch.einsum("bs,snc->bnc", betas, self.comps)  # 1. blend shapes
        joints = torch.einsum("bik,ji->bjk", v_shaped, self.J_regressor)  # 2. joints (smplx vertices2joints)
        rot_mats = self.batch_rodrigues(pose.reshape(-1, 3)).reshape(B, J, 3, 3)
        posed_joints, A = self.batch_rigid_transform(rot_mats, joints)  # 3. rigid transforms
        T = torch.matmul(self.W, A.reshape(B, J, 16)).reshape(B, self.V, 4, 4)  # 4. skinning
        vh = torch.nn.functional.pad(v_shaped[:, : self.V], [0, 1], value=1.0)
        verts = torch.matmul(T, torch.unsqueeze(vh, dim=-1))[:, :, :3, 0] + transl[:, None]
        joints_out = posed_joints + transl[:, None]
        canonical = torch.einsum("bjx,cj->bcx", joints_out, self.can_regressor)
        return verts, joints_out, canonical


def _torch_cuda_graph(torch, fn, repeats, warmup=3, inner=10):
    """Capture ``fn`` in a ``torch.cuda.CUDAGraph`` (after warm-up on a side stream, as torch requires) and
    time ``inner`` replays per sample with CUDA events. Returns (median_ms, iqr_ms, samples)."""
    s = torch.cuda.Stream()
    s.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(s):
        for _ in range(3):
            fn()
    torch.cuda.current_stream().wait_stream(s)
    g = torch.cuda.CUDAGraph()
    with torch.cuda.graph(g):
        fn()
    for _ in range(warmup):
        g.replay()
    torch.cuda.synchronize()
    samples = []
    for _ in range(repeats):
        e0 = torch.cuda.Event(enable_timing=True)
        e1 = torch.cuda.Event(enable_timing=True)
        e0.record()
        for _ in range(inner):
            g.replay()
        e1.record()
        e1.synchronize()
        samples.append(e0.elapsed_time(e1) / inner)
    q1, med, q3 = np.percentile(np.asarray(samples), [25, 50, 75])
    return float(med), float(q3 - q1), samples, g


def _torch_rows(model, dev, B, a, p, t, seed_np, repeats, warp_vals):
    """The torch peer's rows for batch ``B`` (fwd and fwd+bwd, plain and CUDA graph), checked against Warp's
    vertices and gradients ``warp_vals = (verts, grad_shape, grad_pose, grad_translation)``. Returns
    (fwd_rows, fwd_bwd_rows, note) or raises ImportError / RuntimeError when torch cannot be the peer here."""
    import torch  # lazy: torch is a peer, not a warpfit dependency

    if dev.is_cuda:
        if not torch.cuda.is_available():
            raise RuntimeError(f"torch {torch.__version__} has no CUDA here")
        tdev = torch.device(f"cuda:{dev.ordinal}")
        torch.cuda.set_device(tdev)

        def sync():
            torch.cuda.synchronize(tdev)
    else:
        tdev = torch.device("cpu")

        def sync():
            pass

    threads = torch.get_num_threads()
    if not dev.is_cuda:  # one thread, as Warp's CPU kernels: on a loaded host torch's OpenMP barriers starve
        torch.set_num_threads(1)
    try:
        return _torch_rows_on(torch, tdev, sync, model, dev, B, a, p, t, seed_np, repeats, warp_vals)
    finally:
        torch.set_num_threads(threads)


def _torch_rows_on(torch, tdev, sync, model, dev, B, a, p, t, seed_np, repeats, warp_vals):
    body = TorchBody(torch, model, tdev)
    f = torch.float32
    betas = torch.tensor(a, dtype=f, device=tdev, requires_grad=True)
    pose = torch.tensor(p, dtype=f, device=tdev, requires_grad=True)
    transl = torch.tensor(t, dtype=f, device=tdev, requires_grad=True)
    seed = torch.tensor(seed_np, dtype=f, device=tdev)
    where = (f"torch {torch.__version__} on {tdev}" +
             ("" if dev.is_cuda else f", {torch.get_num_threads()} thread(s)") + ", float32, smplx lbs order")

    def fwd():
        with torch.no_grad():
            body.forward(betas, pose, transl)

    def fwd_bwd():
        for x in (betas, pose, transl):
            x.grad = None
        verts, _, _ = body.forward(betas, pose, transl)
        verts.backward(seed)

    def timed(fn):
        def run():
            fn()
            sync()
        return run

    # accuracy: vertices and gradients vs Warp's (same float32 inputs, same seed)
    fwd_bwd()
    sync()
    with torch.no_grad():
        v_t = body.forward(betas, pose, transl)[0].cpu().numpy()
    g_t = [x.grad.detach().cpu().numpy().reshape(w.shape) for x, w in zip((betas, pose, transl), warp_vals[1:])]
    rel_v = _rel(v_t, warp_vals[0])
    rel_g = [_rel(x, y) for x, y in zip(g_t, warp_vals[1:])]
    acc = (f"vs warp: vertices rel err {rel_v:.1e}, grads shape/pose/translation "
           f"{rel_g[0]:.1e}/{rel_g[1]:.1e}/{rel_g[2]:.1e}")

    nb = f"V={model.num_vertices} J={model.num_joints} S={model.num_shape}; {where}"
    fwd_rows, bwd_rows = [], []
    med, iqr, n, _ = _common.time_fn(timed(fwd), warmup=3, repeats=repeats)
    fwd_rows.append(_common.row(f"skin fwd B={B}", "torch", med, iqr, n, f"{nb}; {acc}"))
    med, iqr, n, _ = _common.time_fn(timed(fwd_bwd), warmup=3, repeats=repeats)
    bwd_rows.append(_common.row(f"skin fwd+bwd B={B}", "torch", med, iqr, n,
                                f"{nb}; autograd w.r.t. shape, pose, translation; {acc}"))
    if dev.is_cuda:  # CUDA graphs, best effort
        for rows, name, fn in ((fwd_rows, f"skin fwd B={B}", fwd), (bwd_rows, f"skin fwd+bwd B={B}", fwd_bwd)):
            try:
                med, iqr, s_, _g = _torch_cuda_graph(torch, fn, repeats)
                note = "torch.cuda.CUDAGraph replays"
                if fn is fwd_bwd:  # the replayed gradients must be the plain ones
                    sync()
                    rel_rg = max(_rel(x.grad.detach().cpu().numpy().reshape(y.shape), y)
                                 for x, y in zip((betas, pose, transl), g_t))
                    note += f"; replayed grads vs plain rel diff {rel_rg:.1e}"
                rows.append(_common.row(name, "torch-graph", med, iqr, len(s_), f"{nb}; {note}"))
            except Exception as exc:
                print(f"bench_skin: torch CUDA graph for '{name}' skipped ({type(exc).__name__}: {exc})",
                      file=sys.stderr)
    return fwd_rows, bwd_rows, acc


def run(device: str, quick: bool) -> list[dict]:
    import warp as wp

    from warpfit.body.model import BodyModel
    from warpfit.runtime import resolve_device, warp

    warp()
    dev = resolve_device(device)
    model = BodyModel.load()
    S, J, V = model.num_shape, model.num_joints, model.num_vertices
    ref = _ref_module()
    mean64 = model._mean
    comps64 = model._comps_scaled
    rows = []
    repeats = 5 if quick else 20
    import importlib

    skin_ops = importlib.import_module("warpfit.ops.skin")  # the module, not the launcher
    d = model.device_arrays(dev)

    def staged(sh, po, tr):
        return skin_ops.staged_body(sh, po, tr, d["mean"], d["components"], d["joint_indices"], d["joint_weights"],
                                    d["parents"], d["skin_indices"], d["skin_weights"], d["canonical_indices"],
                                    d["canonical_weights"], device=dev)

    def fused(sh, po, tr):  # BodyModel.forward_warp: the fused path for this model
        return model.forward_warp(sh, po, tr, dev)

    paths = [(fused, "warp", "fused (posed_body)"), (staged, "warp-staged", "staged (staged_body)")]
    torch_jobs = []  # the torch peer runs after every Warp row (a failed torch capture cannot spoil them)
    for B in (1, 64):
        rng = np.random.default_rng(B)
        a = rng.normal(size=(B, S))
        p = np.stack([model.pose_preset("apose")] * B) + rng.normal(scale=0.2, size=(B, J, 3))
        t = rng.normal(scale=0.5, size=(B, 3))
        seed_np = rng.normal(size=(B, V, 3)).astype(np.float32)
        sh = wp.array(a.astype(np.float32), dtype=wp.float32, device=dev, requires_grad=True)
        po = wp.array(p.astype(np.float32), dtype=wp.vec3, device=dev, requires_grad=True)
        tr = wp.array(t.astype(np.float32), dtype=wp.vec3, device=dev, requires_grad=True)
        seed = wp.array(seed_np, dtype=wp.vec3, device=dev)
        name = f"skin fwd B={B}"
        nb = f"V={V} J={J} S={S}"

        for forward, impl, _ in paths:
            def fwd():
                forward(sh, po, tr)

            med, iqr, n, _ = _common.time_fn(fwd, device=dev, warmup=3, repeats=repeats)
            rows.append(_common.row(name, impl, med, iqr, n, nb))
            if dev.is_cuda:
                med, iqr, s = _common.time_cuda_graph(fwd, device=dev, repeats=repeats)
                rows.append(_common.row(name, impl + "-graph", med, iqr, len(s), nb))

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
        keep = {}

        def fwd_bwd(forward=fused):
            # one fitter evaluation's body part (warpfit.fitting.optimize): zero the input gradients, fresh tape
            for x in (sh, po, tr):
                x.grad.zero_()
            tape = wp.Tape()
            with tape:
                verts, _, _ = forward(sh, po, tr)
            tape.backward(grads={verts: seed})
            keep["tape"] = tape  # the last call's buffers stay alive (those of a capture live with its graph)

        # the default path's gradients, for the torch peer's check
        fwd_bwd()
        warp_vals = (v_w, sh.grad.numpy().copy(), po.grad.numpy().copy(), tr.grad.numpy().copy())
        for forward, impl, label in paths:
            def step():
                fwd_bwd(forward)

            step()
            tp = keep["tape"]
            rec = (f"tape: {sum(not callable(x) for x in tp.launches)} kernels + "
                   f"{sum(callable(x) for x in tp.launches)} adjoint functions")
            note = f"{label} launch sequence, hand-written adjoints"
            med, iqr, n, _ = _common.time_fn(step, device=dev, warmup=3, repeats=repeats)
            rows.append(_common.row(name, impl, med, iqr, n,
                                    f"{nb}; grads w.r.t. shape, pose, translation; {note}; {rec}"))
            if dev.is_cuda:
                try:
                    med, iqr, s_ = _common.time_cuda_graph(step, device=dev, repeats=repeats)
                    rows.append(_common.row(name, impl + "-graph", med, iqr, len(s_), f"{nb}; {note}"))
                except Exception as exc:  # graph capture of a tape is best effort
                    rows.append(_common.row(name, impl + "-graph", float("nan"), 0.0, 0, f"capture failed: {exc}"))
        keep.clear()

        torch_jobs.append((B, a.astype(np.float32), p.astype(np.float32), t.astype(np.float32), seed_np, warp_vals))

        if B == 1 and not quick:
            c = seed_np.astype(np.float64)[0]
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

    for B, a32, p32, t32, seed_np, warp_vals in torch_jobs:
        try:
            t_fwd, t_bwd, _acc = _torch_rows(model, dev, B, a32, p32, t32, seed_np, repeats, warp_vals)
        except Exception as exc:  # torch absent or without CUDA: the other rows still stand
            msg = f"torch peer skipped ({type(exc).__name__}: {exc})"
            print(f"bench_skin: B={B}: {msg}", file=sys.stderr)
            for r in rows:
                if r["name"] in (f"skin fwd B={B}", f"skin fwd+bwd B={B}") and r["impl"] == "warp":
                    r["notes"] += f"; {msg}"
            continue
        for r in t_fwd + t_bwd:  # next to the Warp rows of the same case
            k = max(i for i, x in enumerate(rows) if x["name"] == r["name"] and x["impl"].startswith(("warp", "torch")))
            rows.insert(k + 1, r)
    return rows


def main(argv=None) -> int:
    return _common.standalone(run, argv)


if __name__ == "__main__":
    sys.exit(main())
