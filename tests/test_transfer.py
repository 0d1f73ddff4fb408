"""The packed host traffic of an evaluation (warpfit.kernels.transfer) against NumPy, and ModelObjective's packed
read against reading each array on its own."""

import numpy as np
import pytest
import warp as wp
from warpfit.errors import ShapeError
from warpfit.ops.transfer import pack_body_result, unpack_body_params


def _ref_unpack(params, S, J):
    return params[:S], params[S: S + 3 * J].reshape(J, 3), params[S + 3 * J:].reshape(1, 3)


def _ref_pack(total, shape_grad, pose_grad, trans_grad, counts):
    return np.concatenate([total, shape_grad, pose_grad.ravel(), trans_grad.ravel(), counts]).astype(np.float64)


@pytest.mark.parametrize("S,J", [(20, 16), (0, 1), (1, 0)])
def test_unpack_body_params_against_numpy(device, rng, S, J):
    params = rng.normal(size=S + 3 * J + 3).astype(np.float32)
    shape = wp.zeros(S, dtype=wp.float32, device=device)
    pose = wp.zeros(J, dtype=wp.vec3, device=device)
    trans = wp.zeros(1, dtype=wp.vec3, device=device)
    unpack_body_params(wp.array(params, dtype=wp.float32, device=device), shape, pose, trans)
    a, p, t = _ref_unpack(params, S, J)
    np.testing.assert_array_equal(shape.numpy(), a)
    np.testing.assert_array_equal(pose.numpy().reshape(J, 3), p)
    np.testing.assert_array_equal(trans.numpy(), t)


@pytest.mark.parametrize("S,J,K", [(20, 16, 8), (0, 1, 1), (3, 0, 0)])
def test_pack_body_result_against_numpy(device, rng, S, J, K):
    total = rng.normal(size=1)  # float64, as the objective's
    sg = rng.normal(size=S).astype(np.float32)
    pg = rng.normal(size=(J, 3)).astype(np.float32)
    tg = rng.normal(size=(1, 3)).astype(np.float32)
    counts = rng.integers(0, 1 << 20, size=K).astype(np.int32)
    out = wp.full(1 + S + 3 * J + 3 + K, np.nan, dtype=wp.float64, device=device)
    pack_body_result(wp.array(total, dtype=wp.float64, device=device), wp.array(sg, dtype=wp.float32, device=device),
                     wp.array(pg, dtype=wp.vec3, device=device), wp.array(tg, dtype=wp.vec3, device=device),
                     wp.array(counts, dtype=wp.int32, device=device), out)
    np.testing.assert_array_equal(out.numpy(), _ref_pack(total, sg, pg, tg, counts))


def test_transfer_rejects_wrong_sizes(device):
    shape = wp.zeros(4, dtype=wp.float32, device=device)
    pose = wp.zeros(2, dtype=wp.vec3, device=device)
    trans = wp.zeros(1, dtype=wp.vec3, device=device)
    with pytest.raises(ShapeError, match="params"):
        unpack_body_params(wp.zeros(4 + 6 + 2, dtype=wp.float32, device=device), shape, pose, trans)
    with pytest.raises(ShapeError, match="out"):
        pack_body_result(wp.zeros(1, dtype=wp.float64, device=device), shape, pose, trans,
                         wp.zeros(3, dtype=wp.int32, device=device), wp.zeros(5, dtype=wp.float64, device=device))


def test_model_objective_packed_read_matches_the_arrays(device):
    """The packed value, gradients and outline count are the objective's own arrays (a swapped or shifted slot
    would fail here), and a second evaluation at other parameters reads the new ones."""
    from warpfit.body.model import BodyModel
    from warpfit.capture.cameras import look_at
    from warpfit.fitting.model_objective import ModelObjective
    from warpfit.ops import rasterize_masks

    model = BodyModel.load()
    cams = [look_at(f"c{i}", [3.5 * np.cos(a), 3.5 * np.sin(a), 1.3], [0, 0, 0.9], width=48, height=48,
                    focal=53.0) for i, a in enumerate((0.3, 2.0))]
    rng = np.random.default_rng(0)
    shape0, pose0, trans0 = np.zeros(model.num_shape), np.zeros((model.num_joints, 3)), np.array([0.0, 0.0, 0.95])
    masks = rasterize_masks(model.forward(shape0, pose0, trans0).vertices, model.faces, cams)
    mo = ModelObjective(model, cams, masks, device=device, use_graph=False)
    for scale in (0.02, 0.1):
        shape = shape0 + scale * rng.normal(size=model.num_shape)
        pose = pose0 + scale * rng.normal(size=(model.num_joints, 3))
        trans = trans0 + scale * rng.normal(size=3)
        e, (ga, gp, gt) = mo.value_and_grad(shape, pose, trans)
        # the arrays themselves, read one by one before the tape is reset (as the unpacked read did)
        mo._set(shape, pose, trans)
        tape, _ = mo._step(frozen=False)
        (e1, (ga1, gp1, gt1)), need = mo._read()
        np.testing.assert_array_equal(mo.shape.numpy(), shape.astype(np.float32))
        np.testing.assert_array_equal(mo.pose.numpy(), pose.astype(np.float32))
        np.testing.assert_array_equal(mo.translation.numpy().reshape(3), trans.astype(np.float32))
        assert e == e1 == float(mo.objective.total.numpy()[0]) and e > 0
        for packed, again, arr in ((ga, ga1, mo.shape.grad), (gp, gp1, mo.pose.grad), (gt, gt1, mo.translation.grad)):
            np.testing.assert_array_equal(again, packed)
            np.testing.assert_array_equal(packed, arr.numpy().reshape(packed.shape))
        assert np.abs(gp).sum() > 0 and np.abs(ga).sum() > 0
        assert need == int(mo.objective.counts.numpy().max()) > 0
        tape.reset()
