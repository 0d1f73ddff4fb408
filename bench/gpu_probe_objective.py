"""Determinism probe of one objective evaluation (run on CUDA by the lead): is the value the same run to run,
and does a CUDA-graph replay give the plain launches' value?

Per scene (a small 2-camera one as in tests/test_optimize.py, and the 8 x 1004 scene of bench_fit_iter):
plain evaluations repeated at the same parameters (selection redone each time), frozen evaluations (selection
kept: only the differentiable part), then a captured graph replayed; prints the spread of E, of the gradient,
and of the selection (outline counts, outline edge sets, matches), and writes JSON to $OUT/objective_probe.json.

``python3 bench/gpu_probe_objective.py --device cuda:0``
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _selection(mo):
    obj = mo.objective
    counts = obj.counts.numpy().copy()
    outline = obj.outline.numpy()
    sets = [np.sort(outline[k, : min(c, outline.shape[1])]) for k, c in enumerate(counts)]
    return counts, sets, obj.match.numpy().copy()


def probe(name, model, cams, masks, params, device, repeats=5):
    from warpfit.fitting.model_objective import ModelObjective
    from warpfit.runtime import warp

    wp = warp()
    shape, pose, trans = params
    mo = ModelObjective(model, cams, masks, device=device, use_graph=False)
    plain, grads, sels = [], [], []
    for _ in range(repeats):
        e, g = mo.value_and_grad(shape, pose, trans)
        plain.append(e)
        grads.append(np.concatenate([x.ravel() for x in g]))
        sels.append(_selection(mo))
    frozen = [mo.value_and_grad(shape, pose, trans, frozen=True)[0] for _ in range(repeats)]
    c0, s0, m0 = sels[0]
    same_counts = all(np.array_equal(c0, c) for c, _, _ in sels)
    same_sets = all(all(np.array_equal(a, b) for a, b in zip(s0, s)) for _, s, _ in sels)
    same_match = all(np.array_equal(m0, m) for _, _, m in sels)
    # graph: capture one selecting evaluation by hand, replay it
    replay, err = [], None
    try:
        mo._set(shape, pose, trans)
        with wp.ScopedCapture(device=mo.device) as cap:
            keep = mo._step(frozen=False)
        for _ in range(repeats):
            mo._set(shape, pose, trans)
            wp.capture_launch(cap.graph)
            replay.append(float(mo.objective.total.numpy()[0]))
        del keep
    except Exception as exc:  # noqa: BLE001 - report, do not stop
        err = repr(exc)
    g = np.stack(grads)
    row = {
        "scene": name,
        "plain": plain, "frozen": frozen, "replay": replay, "graph_error": err,
        "plain_rel_spread": float(np.ptp(plain) / abs(np.mean(plain))),
        "frozen_rel_spread": float(np.ptp(frozen) / abs(np.mean(frozen))),
        "replay_vs_plain_rel": (float(np.max(np.abs(np.array(replay) - plain[0])) / abs(plain[0]))
                                if replay else None),
        "grad_rel_spread": float(np.max(np.ptp(g, axis=0)) / max(np.abs(g).max(), 1e-30)),
        "same_outline_counts": same_counts, "same_outline_sets": same_sets, "same_matches": same_match,
        "outline_counts": [int(c) for c in c0], "outline_capacity": int(mo.objective.outline.shape[1]),
    }
    print(json.dumps({k: v for k, v in row.items() if k not in ("plain", "frozen", "replay")}))
    print("  plain ", plain, "\n  frozen", frozen, "\n  replay", replay)
    return row


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--device", default="cuda:0")
    args = p.parse_args(argv)
    from bench.bench_fit_iter import _scene
    from warpfit.capture.cameras import look_at
    from warpfit.body.model import BodyModel
    from warpfit.ops import rasterize_masks

    model = BodyModel.load()
    rows = []
    # the small scene of tests/test_optimize.py::test_graph_replay_matches_plain_launches
    cams = [look_at(f"c{i}", [2.5 * np.cos(a), 2.5 * np.sin(a), 1.0], [0, 0, 0.9], width=64, height=64, focal=70.0)
            for i, a in enumerate(np.linspace(0, np.pi, 2, endpoint=False))]
    shape = np.zeros(model.num_shape)
    shape[:3] = [1.0, -0.5, 0.3]
    pose = model.pose_preset("apose")
    trans = np.array([0.02, -0.01, 0.0])
    masks = rasterize_masks(model.forward(shape, pose, trans).vertices, model.faces, cams, device=args.device)
    rows.append(probe("2 cams x 64", model, cams, masks, (0.3 * shape, pose, trans), args.device))
    model, cams, masks, shape, pose, trans = _scene(1004)
    rows.append(probe("8 cams x 1004", model, cams, masks, (shape, pose, trans), args.device))
    out = os.environ.get("OUT", ".")
    with open(os.path.join(out, "objective_probe.json"), "w") as f:
        json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
