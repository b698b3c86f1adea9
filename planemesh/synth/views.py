"""Views of a synthetic room: cameras, analytic ray casting, shading, visibility."""

from __future__ import annotations

import math

import numpy as np

from ..camera import Camera, PosedCamera
from .room import Scene, plane_table

__all__ = ["make_cameras", "look_at", "raycast", "render_view", "shade", "visible"]


def raycast(scene: Scene, origin: np.ndarray, dirs: np.ndarray, planes: list[dict] | None = None):
    """Analytic first hits of rays from ``origin`` (inside the room) along unit ``dirs`` (R, 3).

    Returns ``(t, normal (R,3), solid (R,) [-1 = room], plane (R,) index into the plane table or -1)``.
    """
    planes = planes if planes is not None else plane_table(scene)
    index = {(p["solid"], p["face"]): k for k, p in enumerate(planes)}
    r = len(dirs)
    safe = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
    inv = 1.0 / safe
    # the room: exit through the interior box
    lo, hi = np.asarray(scene.room_lo), np.asarray(scene.room_hi)
    t1, t2 = (lo - origin) * inv, (hi - origin) * inv
    tfar = np.maximum(t1, t2)
    axis = np.argmin(tfar, axis=1)
    t = tfar[np.arange(r), axis]
    sgn = np.sign(dirs[np.arange(r), axis])
    normal = np.zeros((r, 3))
    normal[np.arange(r), axis] = -sgn
    solid = np.full(r, -1, dtype=np.int64)
    face_names = np.array([["x0", "x1"], ["y0", "y1"], ["bottom", "top"]])
    plane = np.array([index[(-1, f)] for f in face_names.ravel()])[axis * 2 + (sgn > 0)]
    for i, s in enumerate(scene.solids):
        idx, t_hit, n_hit, names = s.ray_hits(origin, dirs, inv, t)
        if idx.size == 0:
            continue
        t[idx] = t_hit
        normal[idx] = n_hit
        solid[idx] = i
        codes = np.full(idx.size, -1, dtype=np.int64)
        for name in np.unique(names).tolist():
            if name:
                codes[names == name] = index[(i, name)]
        plane[idx] = codes
    return t, normal, solid, plane


def look_at(eye, target, up=(0, 0, 1)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(R, t)`` of a camera at ``eye`` looking at ``target`` (OpenCV axes)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, (0, 1, 0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])  # rows: camera axes in world
    return rot, -rot @ eye


def make_cameras(
    scene: Scene, n_views: int, *, width: int = 320, height: int = 240, fov_deg: float = 70.0, seed: int = 0
) -> list[PosedCamera]:
    """Cameras inside the room, around its walls at eye height, looking across the room and down."""
    rng = np.random.default_rng(seed + 1000)
    lo, hi = np.asarray(scene.room_lo), np.asarray(scene.room_hi)
    f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    cams = []
    centre = (lo + hi) / 2
    for k in range(n_views):
        ang = 2 * math.pi * (k + rng.uniform(-0.3, 0.3)) / n_views
        radius = rng.uniform(0.25, 0.42)
        eye = centre + np.array(
            [math.cos(ang) * radius * (hi[0] - lo[0]), math.sin(ang) * radius * (hi[1] - lo[1]), 0.0]
        )
        eye[2] = rng.uniform(1.2, min(1.8, hi[2] - 0.3))
        target = centre + rng.uniform(-0.35, 0.35, 3) * (hi - lo)
        target[2] = rng.uniform(0.0, 0.9 * hi[2])
        eye = np.clip(eye, lo + 0.2, hi - 0.2)
        # do not start inside a solid
        if any(s.sdf(eye[None])[0] < 0.05 for s in scene.solids):
            eye[2] = hi[2] - 0.3
        rot, t = look_at(eye, target)
        cams.append(PosedCamera(Camera(width, height, f, f, width / 2, height / 2), rot, t))
    return cams


def render_view(scene: Scene, cam: PosedCamera, planes=None):
    """Depth (H, W) along the camera z axis, world normals, solid ids and plane ids of one view."""
    dirs, zc = cam.world_rays()
    t, n, solid, plane = raycast(scene, cam.centre, dirs, planes)
    depth = (t * zc).reshape(cam.height, cam.width)
    return (
        depth,
        n.reshape(cam.height, cam.width, 3),
        solid.reshape(cam.height, cam.width),
        plane.reshape(cam.height, cam.width),
    )


def shade(scene: Scene, cam: PosedCamera, depth, normal, solid) -> np.ndarray:
    """RGB (H, W, 3) uint8 of one view: per-solid colours, a 10 cm checker texture, Lambert shading
    from a light near the ceiling."""
    dirs, zc = cam.world_rays()
    t = depth.ravel() / zc
    p = cam.centre + t[:, None] * dirs
    base = np.array([s.color for s in scene.solids] + [(200, 195, 185)], float)
    col = base[np.where(solid.ravel() >= 0, solid.ravel(), len(scene.solids))]
    room = solid.ravel() < 0
    # room surfaces get their own tints (floor darker, walls lighter)
    nz = normal.reshape(-1, 3)
    col[room & (nz[:, 2] > 0.5)] = (150, 120, 90)
    # checker texture, 10 cm cells, and Lambert shading from a light near the ceiling
    cell = np.floor(p / 0.1).astype(np.int64).sum(axis=1) % 2
    col = col * (0.85 + 0.15 * cell)[:, None]
    light = np.asarray(scene.room_hi, float) * [0.5, 0.5, 0.95]
    ldir = light - p
    ldir /= np.maximum(np.linalg.norm(ldir, axis=1), 1e-12)[:, None]
    lam = np.clip(np.einsum("ij,ij->i", nz, ldir), 0, 1)
    col = col * (0.35 + 0.65 * lam)[:, None]
    return np.clip(col, 0, 255).astype(np.uint8).reshape(cam.height, cam.width, 3)


def visible(
    points: np.ndarray,
    normals: np.ndarray,
    cams: list,
    views: list,
    *,
    tol: float = 0.01,
    min_views: int = 1,
    min_cos: float = 0.17,
) -> np.ndarray:
    """Surface points seen by at least ``min_views`` cameras: facing them (incidence under
    80 degrees), inside the image and not behind the ray-cast depth."""
    count = np.zeros(len(points), dtype=np.int64)
    unit = normals / np.maximum(np.linalg.norm(normals, axis=1), 1e-300)[:, None]
    for cam, (depth, *_) in zip(cams, views):
        idx = np.flatnonzero(count < min_views)
        if idx.size == 0:
            break
        pc = points[idx] @ cam.R.T + cam.t
        z = pc[:, 2]
        ok = z > 0.05
        u = np.where(ok, cam.fx * pc[:, 0] / np.maximum(z, 1e-9) + cam.cx, -1)
        v = np.where(ok, cam.fy * pc[:, 1] / np.maximum(z, 1e-9) + cam.cy, -1)
        ok &= (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        ui = np.clip(u.astype(np.int64), 0, cam.width - 1)
        vi = np.clip(v.astype(np.int64), 0, cam.height - 1)
        ok &= z <= depth[vi, ui] + tol + 0.005 * z
        to_cam = cam.centre - points[idx]
        to_cam /= np.maximum(np.linalg.norm(to_cam, axis=1), 1e-300)[:, None]
        ok &= np.einsum("ij,ij->i", unit[idx], to_cam) > min_cos
        count[idx[ok]] += 1
    return count >= min_views
