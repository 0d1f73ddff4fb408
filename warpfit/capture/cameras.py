"""Calibrated pinhole cameras (OpenCV convention, metres) and their kernel argument struct.

``x_cam = R @ x_world + t``; ``pixel = K @ distort(x_cam / z)``; pixel centres at integer coordinates.
Lens distortion is honoured by projecting *with* distortion everywhere (carving, rasterizing, fitting,
overlays): masks are used as recorded, never resampled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import CalibrationError
from ..runtime import kernels, resolve_device, warp
from ..validate import as_float_array, check_camera_name, check_rotation

geometry = kernels("geometry")

DEFAULT_NEAR = 0.05  # metres: closer points are treated as behind the camera


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    name: ``[A-Za-z0-9_-]{1,64}``; width, height: pixels; K: (3, 3) intrinsics; dist: (5,) k1 k2 p1 p2 k3;
    R: (3, 3) world-to-camera rotation; t: (3,) world-to-camera translation, metres.
    """
    name: str
    width: int
    height: int
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    near: float = DEFAULT_NEAR

    def __post_init__(self):
        where = f"camera '{self.name}'"
        check_camera_name(self.name)
        for attr, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,)), ("dist", (5,))):
            value = getattr(self, attr)
            try:
                arr = as_float_array(attr, value, shape)
            except Exception as exc:
                raise CalibrationError(f"{where}: {exc}") from None
            arr.setflags(write=False)
            object.__setattr__(self, attr, arr)
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(f"{where}: image size must be positive but got {self.width} x {self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise CalibrationError(
                f"{where}: focal lengths must be positive but got fx = {self.K[0, 0]:g}, fy = {self.K[1, 1]:g}"
            )
        if not np.allclose(self.K[2], [0.0, 0.0, 1.0]) or self.K[1, 0] != 0.0:
            raise CalibrationError(f"{where}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] but got {self.K.tolist()}")
        check_rotation(self.R, where)

    # --- geometry -------------------------------------------------------------------------------------
    @property
    def center(self) -> np.ndarray:
        """Camera centre in the world frame, (3,) metres."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        """Viewing direction (+z of the camera) in the world frame, (3,) unit."""
        return self.R[2].copy()

    def to_camera(self, points) -> np.ndarray:
        """points: (N, 3) world -> (N, 3) camera frame."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return p @ self.R.T + self.t

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """points: (N, 3) world, metres -> (uv (N, 2) pixels, z (N,) depth). Distortion included.

        Points with ``z <= near`` get NaN pixels.
        """
        xc = self.to_camera(points)
        z = xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = xc[:, 0] / z
            y = xc[:, 1] / z
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        u = self.K[0, 0] * xd + self.K[0, 1] * yd + self.K[0, 2]
        v = self.K[1, 1] * yd + self.K[1, 2]
        uv = np.stack([u, v], axis=1)
        uv[z <= self.near] = np.nan
        return uv, z

    def scaled(self, factor: int) -> "Camera":
        """The same camera for masks downsampled by an integer ``factor`` (block average of factor^2 pixels).

        New pixel i covers old pixels factor*i .. factor*i + factor - 1, so its centre is at
        factor*i + (factor - 1)/2: ``u' = (u - (factor - 1)/2) / factor``.
        """
        if factor == 1:
            return self
        s = float(factor)
        K = self.K.copy()
        K[0, :] /= s
        K[1, :] /= s
        K[0, 2] -= (s - 1) / (2 * s)
        K[1, 2] -= (s - 1) / (2 * s)
        return Camera(self.name, -(-self.width // factor), -(-self.height // factor), K, self.R, self.t, self.dist, self.near)

    # --- kernels --------------------------------------------------------------------------------------
    def arg(self):
        """This camera as a ``warpfit.kernels.geometry.CameraArg`` struct (host value)."""

        wp = warp()

        a = geometry.CameraArg()
        a.R = wp.mat33(*self.R.astype(np.float32).ravel())
        a.t = wp.vec3(*self.t.astype(np.float32))
        a.f = wp.vec2(float(self.K[0, 0]), float(self.K[1, 1]))
        a.c = wp.vec2(float(self.K[0, 2]), float(self.K[1, 2]))
        a.skew = float(self.K[0, 1])
        k1, k2, p1, p2, k3 = (float(x) for x in self.dist)
        a.k = wp.vec3(k1, k2, k3)
        a.p = wp.vec2(p1, p2)
        a.width = self.width
        a.height = self.height
        a.near = float(self.near)
        return a


def camera_args(cameras, device=None):
    """cameras: sequence of K :class:`Camera` -> ``wp.array`` of K ``geometry.CameraArg`` on ``device``."""
    wp = warp()

    return wp.array([c.arg() for c in cameras], dtype=geometry.CameraArg, device=resolve_device(device))


def look_at(name: str, eye, target, up=(0.0, 0.0, 1.0), *, width: int, height: int, focal: float,
            dist=None) -> Camera:
    """A camera at ``eye`` looking at ``target`` with world ``up`` pointing up in the image (-y)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise CalibrationError(f"camera '{name}': viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    t = -R @ eye
    K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    return Camera(name, width, height, K, R, t, np.zeros(5) if dist is None else np.asarray(dist, float))
