"""Launchers of ``warpfit.kernels.transfer``: an evaluation's parameters in and results out in one copy each."""

from __future__ import annotations

from ..runtime import kernels, warp
from .contour import _check

ks = kernels("transfer")


def unpack_body_params(params, shape, pose, translation) -> None:
    """Scatter ``params`` (S + 3 J + 3,) float32 into shape (S,) float32, pose (J,) vec3 and translation (1,)
    vec3, all wp.arrays on one device (no host sync; not recorded on a tape)."""
    wp = warp()
    _check("shape", shape, wp.float32, 1)
    _check("pose", pose, wp.vec3, 1)
    _check("translation", translation, wp.vec3, 1, (1,))
    S, J = shape.shape[0], pose.shape[0]
    _check("params", params, wp.float32, 1, (S + 3 * J + 3,))
    wp.launch(ks.unpack_body_params, dim=S + J + 1, inputs=[params, S, J], outputs=[shape, pose, translation],
              device=params.device, record_tape=False)


def pack_body_result(total, shape_grad, pose_grad, translation_grad, counts, out) -> None:
    """Gather total (1,) float64, shape_grad (S,) float32, pose_grad (J,) vec3, translation_grad (1,) vec3 and
    counts (K,) int32 into ``out`` (1 + S + 3 J + 3 + K,) float64 (no host sync; not recorded on a tape)."""
    wp = warp()
    _check("total", total, wp.float64, 1, (1,))
    _check("shape_grad", shape_grad, wp.float32, 1)
    _check("pose_grad", pose_grad, wp.vec3, 1)
    _check("translation_grad", translation_grad, wp.vec3, 1, (1,))
    _check("counts", counts, wp.int32, 1)
    n = 1 + shape_grad.shape[0] + 3 * pose_grad.shape[0] + 3 + counts.shape[0]
    _check("out", out, wp.float64, 1, (n,))
    wp.launch(ks.pack_body_result, dim=n, inputs=[total, shape_grad, pose_grad, translation_grad, counts],
              outputs=[out], device=out.device, record_tape=False)
