"""Packing of an optimiser step's host traffic: the body parameters in one array, the value, gradients and
outline counts out in one array, so one evaluation costs one copy each way (each copy is a host sync on a GPU).

Layouts: parameters, float32, ``[shape (S), pose (J x 3), translation (3)]``; result, float64 (the value is
accumulated in float64; the float32 gradients and int32 counts are exact in it), ``[E (1), dE/dshape (S),
dE/dpose (J x 3), dE/dtranslation (3), outline counts (K)]``.
"""

import warp as wp


@wp.kernel
def unpack_body_params(params: wp.array(dtype=wp.float32), num_shape: int, num_joints: int,
                       shape: wp.array(dtype=wp.float32), pose: wp.array(dtype=wp.vec3),
                       translation: wp.array(dtype=wp.vec3)):
    """One thread per entry of shape, per joint of pose, and one for the translation."""
    i = wp.tid()
    if i < num_shape:
        shape[i] = params[i]
        return
    j = i - num_shape
    base = num_shape + 3 * j
    v = wp.vec3(params[base], params[base + 1], params[base + 2])
    if j < num_joints:
        pose[j] = v
    else:
        translation[0] = v


@wp.kernel
def pack_body_result(total: wp.array(dtype=wp.float64), shape_grad: wp.array(dtype=wp.float32),
                     pose_grad: wp.array(dtype=wp.vec3), translation_grad: wp.array(dtype=wp.vec3),
                     counts: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.float64)):
    """One thread per output entry (layout in the module docstring)."""
    i = wp.tid()
    S = shape_grad.shape[0]
    J = pose_grad.shape[0]
    if i == 0:
        out[0] = total[0]
        return
    k = i - 1
    if k < S:
        out[i] = wp.float64(shape_grad[k])
        return
    k = k - S
    if k < 3 * J:
        out[i] = wp.float64(pose_grad[k // 3][k % 3])
        return
    k = k - 3 * J
    if k < 3:
        out[i] = wp.float64(translation_grad[0][k])
        return
    out[i] = wp.float64(counts[k - 3])
