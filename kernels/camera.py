"""The gradient of the projected vertices w.r.t. small per-camera extrinsic corrections (camera refinement).

A corrected camera k maps a world point X to ``P = exp(w_k) (R_k X + t_k) + tau_k`` (``CameraArg`` holds the
corrected ``R' = exp(w_k) R_k``, ``t' = exp(w_k) t_k + tau_k``). For an adjoint ``g = dE/duv`` of the pixels and
``gc = (du/dP)^T g``:

    dE/dtau_k = sum_v gc_kv,        dE/dphi_k = sum_v (P_kv - tau_k) x gc_kv,

where phi is a rotation applied on the left of exp(w_k) (the host multiplies by the left Jacobian of SO(3) for
dE/dw_k). ``camera_correction_partials`` sums each camera's vertices in ``chunks`` strided parts, in float64 and
in a fixed order (no atomics: the same sums on every run); the host adds the parts.
"""

import warp as wp

from warpfit.kernels.geometry import CameraArg, world_to_camera


@wp.func
def pixel_adjoint_to_camera(cam: CameraArg, xc: wp.vec3, g: wp.vec2):
    """(du/dxc)^T g for a camera-frame point in front of the near plane: the Jacobian of ``camera_to_pixel``
    (normalisation, OpenCV distortion, intrinsics)."""
    inv_z = 1.0 / xc[2]
    xn = xc[0] * inv_z
    yn = xc[1] * inv_z
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (cam.k[0] + r2 * (cam.k[1] + r2 * cam.k[2]))
    dradial = cam.k[0] + r2 * (2.0 * cam.k[1] + 3.0 * r2 * cam.k[2])
    dxd_dx = radial + 2.0 * xn * xn * dradial + 2.0 * cam.p[0] * yn + 6.0 * cam.p[1] * xn
    dxd_dy = 2.0 * xn * yn * dradial + 2.0 * cam.p[0] * xn + 2.0 * cam.p[1] * yn
    dyd_dx = dxd_dy
    dyd_dy = radial + 2.0 * yn * yn * dradial + 6.0 * cam.p[0] * yn + 2.0 * cam.p[1] * xn
    gxd = cam.f[0] * g[0]
    gyd = cam.skew * g[0] + cam.f[1] * g[1]
    gxn = gxd * dxd_dx + gyd * dyd_dx
    gyn = gxd * dxd_dy + gyd * dyd_dy
    return wp.vec3(gxn * inv_z, gyn * inv_z, -(gxn * xn + gyn * yn) * inv_z)


@wp.kernel(enable_backward=False)
def camera_correction_partials(
    vertices: wp.array(dtype=wp.vec3),
    cameras: wp.array(dtype=CameraArg),
    tau: wp.array(dtype=wp.vec3),
    adj_uv: wp.array(dtype=wp.vec2),
    chunks: int,
    rot_parts: wp.array2d(dtype=wp.vec3d),
    trans_parts: wp.array2d(dtype=wp.vec3d),
):
    """rot_parts[k, c], trans_parts[k, c]: the sums above over vertices v = c, c + chunks, ... of camera k
    (uv index ``k * V + v``; points on or behind the near plane have constant pixels and add nothing).
    dim = (K, chunks)."""
    k, c = wp.tid()
    nv = vertices.shape[0]
    cam = cameras[k]
    tk = wp.vec3d(wp.float64(tau[k][0]), wp.float64(tau[k][1]), wp.float64(tau[k][2]))
    acc_r = wp.vec3d()
    acc_t = wp.vec3d()
    v = c
    while v < nv:
        xc = world_to_camera(cam, vertices[v])
        if xc[2] > cam.near:
            gc = pixel_adjoint_to_camera(cam, xc, adj_uv[k * nv + v])
            g = wp.vec3d(wp.float64(gc[0]), wp.float64(gc[1]), wp.float64(gc[2]))
            p = wp.vec3d(wp.float64(xc[0]), wp.float64(xc[1]), wp.float64(xc[2])) - tk
            acc_t = acc_t + g
            acc_r = acc_r + wp.cross(p, g)
        v += chunks
    rot_parts[k, c] = acc_r
    trans_parts[k, c] = acc_t
