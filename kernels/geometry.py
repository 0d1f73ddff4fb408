"""Shared device functions: the camera argument struct and OpenCV-convention projection with distortion.

Convention (``FORMATS.md``): ``x_cam = R @ x_world + t``; normalised ``(x/z, y/z)`` are distorted with
OpenCV's (k1, k2, p1, p2, k3) model, then ``u = fx * x' + skew * y' + cx``, ``v = fy * y' + cy``; pixel
centres at integer coordinates, +z forward, +y down.
"""

import warp as wp


@wp.struct
class CameraArg:
    """One camera as kernels see it (made by ``warpfit.capture.cameras.Camera.arg``)."""

    R: wp.mat33  # world -> camera rotation
    t: wp.vec3  # world -> camera translation, metres
    f: wp.vec2  # fx, fy in pixels
    c: wp.vec2  # cx, cy in pixels
    skew: float
    k: wp.vec3  # radial k1, k2, k3
    p: wp.vec2  # tangential p1, p2
    width: int
    height: int
    near: float  # near plane (metres): points closer than this are not projected


@wp.func
def world_to_camera(cam: CameraArg, x: wp.vec3):
    return cam.R * x + cam.t


@wp.func
def distort_normalized(cam: CameraArg, xn: wp.vec2):
    """OpenCV's radial + tangential distortion of normalised image coordinates."""
    x = xn[0]
    y = xn[1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (cam.k[0] + r2 * (cam.k[1] + r2 * cam.k[2]))
    xd = x * radial + 2.0 * cam.p[0] * x * y + cam.p[1] * (r2 + 2.0 * x * x)
    yd = y * radial + cam.p[0] * (r2 + 2.0 * y * y) + 2.0 * cam.p[1] * x * y
    return wp.vec2(xd, yd)


@wp.func
def camera_to_pixel(cam: CameraArg, xc: wp.vec3):
    """Camera-frame point -> pixel (u, v); the caller checks ``xc[2] > cam.near`` first."""
    inv_z = 1.0 / xc[2]
    xd = distort_normalized(cam, wp.vec2(xc[0] * inv_z, xc[1] * inv_z))
    return wp.vec2(cam.f[0] * xd[0] + cam.skew * xd[1] + cam.c[0], cam.f[1] * xd[1] + cam.c[1])


@wp.func
def project_point(cam: CameraArg, x: wp.vec3):
    """World point -> (u, v, z_cam). ``z_cam <= cam.near`` means the point is not in front of the camera."""
    xc = world_to_camera(cam, x)
    if xc[2] <= cam.near:
        return wp.vec3(0.0, 0.0, xc[2])
    uv = camera_to_pixel(cam, xc)
    return wp.vec3(uv[0], uv[1], xc[2])
