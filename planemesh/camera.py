"""The one pinhole camera model of both packages (OpenCV axes: x right, y down, z forward).

:class:`Camera` holds the intrinsics of one image size.  A posed camera adds a world-to-camera
pose ``x_cam = R @ x_world + t``, as COLMAP stores it: :class:`PosedCamera` here (the synthetic
scenes' cameras), and ``gsplane_train.data.View`` (a dataset's image, with its files), both through
:class:`Posed`.  Quaternions are COLMAP's ``(w, x, y, z)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Camera", "Posed", "PosedCamera", "rotation_from_quaternion", "quaternion_from_rotation"]


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of one image size (pixel centres at integer + 0.5)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def scaled(self, width: int, height: int) -> Camera:
        """The same camera for an image resized to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        return Camera(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)

    def pixel_rays(self) -> np.ndarray:
        """Camera-frame ray directions ``(H, W, 3)`` with z = 1, through the pixel centres."""
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)


class Posed:
    """Pose arithmetic of anything with ``camera`` (:class:`Camera`), ``R`` (3, 3) and ``t`` (3,)."""

    camera: Camera
    R: np.ndarray
    t: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return -self.R.T @ self.t

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points ``(N, 3)`` in this camera's frame."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Camera-frame points ``(N, 3)`` in world coordinates (the inverse of :meth:`to_camera`)."""
        return (np.asarray(points, dtype=np.float64) - self.t) @ self.R

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates ``(N, 2)`` (x right, y down; pixel centres at integers + 0.5) and depths ``(N,)``."""
        pc = self.to_camera(points)
        z = pc[:, 2]
        zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
        c = self.camera
        uv = np.stack([c.fx * pc[:, 0] / zs + c.cx, c.fy * pc[:, 1] / zs + c.cy], axis=1)
        return uv, z

    def project_in_image(self, points: np.ndarray, *, min_depth: float = 0.0):
        """:meth:`project`, plus ``(N,)`` bool: in front of the camera (depth over ``min_depth``) and
        inside the image."""
        uv, z = self.project(points)
        c = self.camera
        inside = (z > min_depth) & (uv[:, 0] >= 0) & (uv[:, 0] < c.width) & (uv[:, 1] >= 0) & (uv[:, 1] < c.height)
        return uv, z, inside

    def rays(self) -> np.ndarray:
        """Camera-frame ray directions ``(H, W, 3)`` with z = 1, through the pixel centres."""
        return self.camera.pixel_rays()

    def world_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit ray directions ``(H*W, 3)`` in world space, row by row, and their camera-frame z."""
        d = self.camera.pixel_rays().reshape(-1, 3)
        d_cam = d / np.linalg.norm(d, axis=1)[:, None]
        return d_cam @ self.R, d_cam[:, 2]


@dataclass(frozen=True, eq=False)
class PosedCamera(Posed):
    """A camera and its world-to-camera pose."""

    camera: Camera
    R: np.ndarray
    t: np.ndarray

    @property
    def width(self) -> int:
        return self.camera.width

    @property
    def height(self) -> int:
        return self.camera.height

    @property
    def fx(self) -> float:
        return self.camera.fx

    @property
    def fy(self) -> float:
        return self.camera.fy

    @property
    def cx(self) -> float:
        return self.camera.cx

    @property
    def cy(self) -> float:
        return self.camera.cy


def rotation_from_quaternion(q) -> np.ndarray:
    """(3, 3) rotation of a quaternion ``(w, x, y, z)`` (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / max(np.linalg.norm(q), 1e-300)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_from_rotation(r: np.ndarray) -> np.ndarray:
    """Quaternion ``(w, x, y, z)`` with ``w >= 0`` of a (3, 3) rotation matrix."""
    tr = np.trace(r)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q)
    return q if q[0] >= 0 else -q
