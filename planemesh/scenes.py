"""Synthetic benchmark scenes: rooms with furniture, their exact ground truth, a
reconstruction-like TSDF mesh and a posed-image dataset in COLMAP text format.

A scene is a room (floor, walls, ceiling) holding solids: tables (top + legs) with
objects on them, shelves, cabinets, and curved objects (cylinders, spheres).
Everything is deterministic by seed.

- **Ground truth**: every primitive's surface is tessellated finely, triangles
  hidden inside another solid are dropped and so are those no camera sees at an
  incidence under 80 degrees (the visibility culling of NeuralRecon's evaluation), so box faces stay exactly on their
  planes; ``gt_planes.json`` lists every visible planar face (room surfaces, box
  faces, cylinder tops) with member points taken from the sparse SfM-like points,
  and ``supportive`` set where objects stand on it (floor, table tops, shelf boards).
- **Reconstruction**: depth maps are ray-cast analytically against the primitives
  from cameras inside the room, corrupted like MVS / rendered-GS depth (white noise,
  2 mm, plus a smooth per-view bias, 2 mm; ``quad`` adds depth-sensor-like noise
  growing with depth squared, off by default), fused into a TSDF
  (projective distance, truncation 4 voxels) and meshed by marching cubes.
- **Posed images** (:func:`build_scene` with ``out``): RGB images with per-object colours, a
  procedural checker texture and Lambert shading; depth maps (16-bit PNG, depth in
  millimetres); normal maps (``.npy``, camera frame, OpenCV axes, facing the
  camera); ``sparse/0/{cameras,images,points3D}.txt`` with PINHOLE cameras,
  world-to-camera poses and a sparse point cloud whose points carry their tracks.

Needs scikit-image for marching cubes (``pip install "gsplane[synthetic]"``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import MissingDependencyError
from .planes import Plane, PlaneSet, spread_basis
from .synthetic import _sdf_box

__all__ = [
    "Solid",
    "Scene",
    "Camera",
    "random_room",
    "SCENE_SIZES",
    "make_cameras",
    "raycast",
    "gt_mesh",
    "tsdf_mesh",
    "BuiltScene",
    "build_scene",
    "render_view",
]

# preset sizes: (room extent range in m, TSDF voxel in m, number of views)
SCENE_SIZES = {
    "tiny": ((2.6, 3.2), 0.03, 24),
    "small": ((3.0, 4.0), 0.02, 40),
    "medium": ((4.0, 5.5), 0.012, 80),
    "large": ((5.0, 7.0), 0.008, 140),
    "xl": ((6.0, 8.0), 0.0065, 200),
}


@dataclass(frozen=True)
class Solid:
    """A primitive solid: ``kind`` is "box" (``lo``, ``hi``), "cylinder" (vertical:
    ``centre`` (x, y), ``z`` (z0, z1), ``radius``) or "sphere" (``centre``, ``radius``)."""

    kind: str
    label: str
    lo: tuple = ()
    hi: tuple = ()
    centre: tuple = ()
    z: tuple = ()
    radius: float = 0.0
    color: tuple = (180, 180, 180)
    supports: tuple = ()  # face names that objects stand on ("top")


@dataclass(frozen=True)
class Scene:
    """A room (interior box ``room_lo``..``room_hi``) and the solids in it."""

    room_lo: tuple
    room_hi: tuple
    solids: tuple
    seed: int = 0
    name: str = "room"

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "seed": self.seed,
            "room_lo": list(self.room_lo),
            "room_hi": list(self.room_hi),
            "solids": [s.__dict__ for s in self.solids],
        }


@dataclass(frozen=True)
class Camera:
    """Pinhole camera, OpenCV axes; ``R``, ``t`` map world to camera: x_c = R x_w + t."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R: np.ndarray
    t: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """(H*W, 3) unit ray directions in world space and their z-component in camera space."""
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        d = np.stack([(u.ravel() - self.cx) / self.fx, (v.ravel() - self.cy) / self.fy, np.ones(u.size)], axis=1)
        n = np.linalg.norm(d, axis=1)
        d_cam = d / n[:, None]
        return d_cam @ self.R, d_cam[:, 2]


# --------------------------------------------------------------------------------------------- scene layout
def _box(label, lo, hi, color, supports=()):
    return Solid(
        "box", label, lo=tuple(map(float, lo)), hi=tuple(map(float, hi)), color=tuple(color), supports=tuple(supports)
    )


def random_room(seed: int = 0, size: str = "small") -> Scene:
    """A furnished room: tables with objects, shelves, cabinets and curved objects."""
    if size not in SCENE_SIZES:
        raise ValueError(f"size: expected one of {', '.join(SCENE_SIZES)}, got {size!r}")
    rng = np.random.default_rng(seed)
    (lo_ext, hi_ext), _, _ = SCENE_SIZES[size]
    w, d = rng.uniform(lo_ext, hi_ext, 2)
    h = rng.uniform(2.4, 2.9)
    solids = []
    taken = []  # footprints (x0, y0, x1, y1) on the floor

    def color():
        return tuple(int(c) for c in rng.integers(60, 230, 3))

    def place(fw, fd, *, wall=False, margin=0.15):
        for _ in range(200):
            if wall:
                side = rng.integers(4)
                if side in (0, 1):
                    x0 = rng.uniform(margin, w - fw - margin)
                    y0 = 0.0 if side == 0 else d - fd
                else:
                    fw, fd = fd, fw
                    y0 = rng.uniform(margin, d - fd - margin)
                    x0 = 0.0 if side == 2 else w - fw
            else:
                x0, y0 = rng.uniform(0.5, w - fw - 0.5), rng.uniform(0.5, d - fd - 0.5)
            box = (x0, y0, x0 + fw, y0 + fd)
            if all(
                box[2] + margin < b[0] or b[2] + margin < box[0] or box[3] + margin < b[1] or b[3] + margin < box[1]
                for b in taken
            ):
                taken.append(box)
                return box
        return None

    n_tables = 1 + int(w * d > 14) + int(w * d > 30)
    for i in range(n_tables):
        fw, fd = rng.uniform(0.9, 1.6), rng.uniform(0.6, 0.9)
        fp = place(fw, fd)
        if fp is None:
            continue
        top = rng.uniform(0.7, 0.78)
        x0, y0, x1, y1 = fp
        solids.append(_box(f"table{i}", (x0, y0, top - 0.04), (x1, y1, top), color(), supports=("top",)))
        leg = 0.05
        for lx in (x0 + 0.03, x1 - 0.03 - leg):
            for ly in (y0 + 0.03, y1 - 0.03 - leg):
                solids.append(_box(f"table{i}_leg", (lx, ly, 0.0), (lx + leg, ly + leg, top - 0.04), color()))
        # objects on the table: a box, a cup (cylinder), maybe a ball
        bx, by = rng.uniform(x0 + 0.1, x1 - 0.35), rng.uniform(y0 + 0.1, y1 - 0.3)
        solids.append(
            _box(f"table{i}_box", (bx, by, top), (bx + 0.22, by + 0.16, top + rng.uniform(0.08, 0.2)), color())
        )
        cx, cy = rng.uniform(x0 + 0.12, x1 - 0.12), rng.uniform(y0 + 0.12, y1 - 0.12)
        if not (bx - 0.08 < cx < bx + 0.3 and by - 0.08 < cy < by + 0.24):
            solids.append(
                Solid("cylinder", f"table{i}_cup", centre=(cx, cy), z=(top, top + 0.11), radius=0.04, color=color())
            )
        if rng.random() < 0.6:
            sx, sy = rng.uniform(x0 + 0.1, x1 - 0.1), rng.uniform(y0 + 0.1, y1 - 0.1)
            if min(abs(sx - cx), abs(sy - cy)) > 0.1 and not (bx - 0.1 < sx < bx + 0.32 and by - 0.1 < sy < by + 0.26):
                solids.append(
                    Solid("sphere", f"table{i}_ball", centre=(sx, sy, top + 0.06), radius=0.06, color=color())
                )
    # shelves against a wall: two sides, boards
    for i in range(1 + int(w * d > 20)):
        fp = place(rng.uniform(0.8, 1.2), 0.35, wall=True)
        if fp is None:
            continue
        x0, y0, x1, y1 = fp
        hh = rng.uniform(1.4, 1.9)
        c = color()
        t = 0.03
        if x1 - x0 >= y1 - y0:
            solids.append(_box(f"shelf{i}_side", (x0, y0, 0), (x0 + t, y1, hh), c))
            solids.append(_box(f"shelf{i}_side", (x1 - t, y0, 0), (x1, y1, hh), c))
            for k, z in enumerate(np.linspace(0.05, hh - t, 4)):
                solids.append(_box(f"shelf{i}_board{k}", (x0 + t, y0, z), (x1 - t, y1, z + t), c, supports=("top",)))
        else:
            solids.append(_box(f"shelf{i}_side", (x0, y0, 0), (x1, y0 + t, hh), c))
            solids.append(_box(f"shelf{i}_side", (x0, y1 - t, 0), (x1, y1, hh), c))
            for k, z in enumerate(np.linspace(0.05, hh - t, 4)):
                solids.append(_box(f"shelf{i}_board{k}", (x0, y0 + t, z), (x1, y1 - t, z + t), c, supports=("top",)))
        # a few books on the boards
        for k, z in enumerate(np.linspace(0.05, hh - t, 4)[:-1]):
            if x1 - x0 >= y1 - y0:
                bx = rng.uniform(x0 + 0.05, x1 - 0.25)
                solids.append(
                    _box(f"shelf{i}_book{k}", (bx, y0 + 0.05, z + t), (bx + 0.18, y1 - 0.05, z + t + 0.22), color())
                )
            else:
                by = rng.uniform(y0 + 0.05, y1 - 0.25)
                solids.append(
                    _box(f"shelf{i}_book{k}", (x0 + 0.05, by, z + t), (x1 - 0.05, by + 0.18, z + t + 0.22), color())
                )
    # cabinets against a wall
    for i in range(1 + int(w * d > 12)):
        fp = place(rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.6), wall=True)
        if fp is None:
            continue
        x0, y0, x1, y1 = fp
        solids.append(_box(f"cabinet{i}", (x0, y0, 0), (x1, y1, rng.uniform(0.7, 1.1)), color(), supports=("top",)))
    # curved objects on the floor: a bin (cylinder) and a ball
    fp = place(0.4, 0.4)
    if fp is not None:
        solids.append(
            Solid(
                "cylinder",
                "bin",
                centre=((fp[0] + fp[2]) / 2, (fp[1] + fp[3]) / 2),
                z=(0.0, 0.45),
                radius=0.18,
                color=color(),
            )
        )
    fp = place(0.5, 0.5)
    if fp is not None:
        solids.append(
            Solid("sphere", "ball", centre=((fp[0] + fp[2]) / 2, (fp[1] + fp[3]) / 2, 0.25), radius=0.25, color=color())
        )
    return Scene((0.0, 0.0, 0.0), (float(w), float(d), float(h)), tuple(solids), seed=seed, name=f"{size}_{seed}")


# --------------------------------------------------------------------------------------------- signed distance
def _sdf(solid: Solid, p: np.ndarray) -> np.ndarray:
    if solid.kind == "box":
        return _sdf_box(p, np.asarray(solid.lo, float), np.asarray(solid.hi, float))
    if solid.kind == "cylinder":
        r = np.linalg.norm(p[..., :2] - np.asarray(solid.centre), axis=-1) - solid.radius
        zc = (solid.z[0] + solid.z[1]) / 2
        hz = (solid.z[1] - solid.z[0]) / 2
        dz = np.abs(p[..., 2] - zc) - hz
        q = np.stack([r, dz], axis=-1)
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)
    if solid.kind == "sphere":
        return np.linalg.norm(p - np.asarray(solid.centre), axis=-1) - solid.radius
    raise ValueError(f"solid.kind: unknown kind {solid.kind!r}")


def _inside_any(scene: Scene, p: np.ndarray, skip: int, eps: float) -> np.ndarray:
    inside = np.zeros(len(p), dtype=bool)
    for i, s in enumerate(scene.solids):
        if i != skip:
            inside |= _sdf(s, p) < -eps
    return inside


# --------------------------------------------------------------------------------------------- planes
_FACES = [("x0", 0, -1), ("x1", 0, 1), ("y0", 1, -1), ("y1", 1, 1), ("bottom", 2, -1), ("top", 2, 1)]
_ROOM_FACES = {"x0": "wall_x0", "x1": "wall_x1", "y0": "wall_y0", "y1": "wall_y1", "bottom": "floor", "top": "ceiling"}


def _plane_table(scene: Scene) -> list[dict]:
    """Every planar face: room surfaces (normals into the room), box faces, cylinder caps."""
    out = []
    lo, hi = np.asarray(scene.room_lo), np.asarray(scene.room_hi)
    for name, axis, sgn in _FACES:
        n = np.zeros(3)
        n[axis] = -sgn  # inward
        pos = hi[axis] if sgn > 0 else lo[axis]
        out.append(
            {
                "solid": -1,
                "face": name,
                "label": _ROOM_FACES[name],
                "normal": n,
                "offset": -n[axis] * pos,
                "supportive": name == "bottom",
            }
        )
    for i, s in enumerate(scene.solids):
        if s.kind == "box":
            slo, shi = np.asarray(s.lo), np.asarray(s.hi)
            for name, axis, sgn in _FACES:
                n = np.zeros(3)
                n[axis] = sgn
                pos = shi[axis] if sgn > 0 else slo[axis]
                out.append(
                    {
                        "solid": i,
                        "face": name,
                        "label": f"{s.label}_{name}",
                        "normal": n,
                        "offset": -sgn * pos,
                        "supportive": name in s.supports,
                    }
                )
        elif s.kind == "cylinder":
            out.append(
                {
                    "solid": i,
                    "face": "top",
                    "label": f"{s.label}_top",
                    "normal": np.array([0.0, 0, 1]),
                    "offset": -s.z[1],
                    "supportive": False,
                }
            )
    return out


# --------------------------------------------------------------------------------------------- ray casting
def raycast(scene: Scene, origin: np.ndarray, dirs: np.ndarray, planes: list[dict] | None = None):
    """Analytic first hits of rays from ``origin`` (inside the room) along unit ``dirs`` (R, 3).

    Returns ``(t, normal (R,3), solid (R,) [-1 = room], plane (R,) index into the plane table or -1)``.
    """
    planes = planes if planes is not None else _plane_table(scene)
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
        if s.kind == "box":
            slo, shi = np.asarray(s.lo), np.asarray(s.hi)
            a1, a2 = (slo - origin) * inv, (shi - origin) * inv
            tn = np.minimum(a1, a2)
            ax = np.argmax(tn, axis=1)
            tnear = tn[np.arange(r), ax]
            tf = np.maximum(a1, a2).min(axis=1)
            hit = (tnear <= tf) & (tnear > 1e-9) & (tnear < t)
            if not hit.any():
                continue
            idx = np.flatnonzero(hit)
            sg = -np.sign(dirs[idx, ax[idx]])
            t[idx] = tnear[idx]
            normal[idx] = 0
            normal[idx, ax[idx]] = sg
            solid[idx] = i
            names = face_names[ax[idx], (sg > 0).astype(int)]
            lut = {f: index[(i, f)] for f in face_names.ravel()}
            plane[idx] = _lookup(names, lut)
        elif s.kind == "cylinder":
            c = np.asarray(s.centre)
            ox, oy = origin[0] - c[0], origin[1] - c[1]
            a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
            b = 2 * (ox * dirs[:, 0] + oy * dirs[:, 1])
            cc = ox * ox + oy * oy - s.radius**2
            disc = b * b - 4 * a * cc
            ok = (disc >= 0) & (a > 1e-12)
            ts = np.where(ok, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, 1e-12)), np.inf)
            zs = origin[2] + ts * dirs[:, 2]
            side = ok & (ts > 1e-9) & (zs >= s.z[0]) & (zs <= s.z[1])
            tcap = (s.z[1] - origin[2]) / np.where(np.abs(dirs[:, 2]) < 1e-12, 1e-12, dirs[:, 2])
            pc = origin[:2] + tcap[:, None] * dirs[:, :2]
            cap = (tcap > 1e-9) & (np.linalg.norm(pc - c, axis=1) <= s.radius) & (dirs[:, 2] < 0)
            tt = np.minimum(np.where(side, ts, np.inf), np.where(cap, tcap, np.inf))
            hit = np.isfinite(tt) & (tt < t)
            if not hit.any():
                continue
            idx = np.flatnonzero(hit)
            t[idx] = tt[idx]
            is_cap = cap[idx] & (tcap[idx] <= np.where(side[idx], ts[idx], np.inf))
            p = origin + tt[idx, None] * dirs[idx]
            nrm = np.zeros((idx.size, 3))
            nrm[:, :2] = p[:, :2] - c
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)[:, None]
            nrm[is_cap] = [0, 0, 1]
            normal[idx] = nrm
            solid[idx] = i
            plane[idx] = np.where(is_cap, index[(i, "top")], -1)
        elif s.kind == "sphere":
            c = np.asarray(s.centre)
            oc = origin - c
            b = dirs @ oc
            cc = oc @ oc - s.radius**2
            disc = b * b - cc
            tt = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
            hit = (tt > 1e-9) & (tt < t)
            if not hit.any():
                continue
            idx = np.flatnonzero(hit)
            t[idx] = tt[idx]
            p = origin + tt[idx, None] * dirs[idx]
            normal[idx] = (p - c) / s.radius
            solid[idx] = i
            plane[idx] = -1
    return t, normal, solid, plane


def _lookup(names: np.ndarray, lut: dict) -> np.ndarray:
    keys = np.array(list(lut))
    vals = np.array([lut[k] for k in keys])
    order = np.argsort(keys)
    pos = np.searchsorted(keys[order], names)
    return vals[order][pos]


# --------------------------------------------------------------------------------------------- cameras
def _look_at(eye, target, up=(0, 0, 1)):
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
) -> list[Camera]:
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
        if any(_sdf(s, eye[None])[0] < 0.05 for s in scene.solids):
            eye[2] = hi[2] - 0.3
        rot, t = _look_at(eye, target)
        cams.append(Camera(width, height, f, f, width / 2, height / 2, rot, t))
    return cams


def render_view(scene: Scene, cam: Camera, planes=None):
    """Depth (H, W) along the camera z axis, world normals, solid ids and plane ids of one view."""
    dirs, zc = cam.rays()
    t, n, solid, plane = raycast(scene, cam.centre, dirs, planes)
    depth = (t * zc).reshape(cam.height, cam.width)
    return (
        depth,
        n.reshape(cam.height, cam.width, 3),
        solid.reshape(cam.height, cam.width),
        plane.reshape(cam.height, cam.width),
    )


# --------------------------------------------------------------------------------------------- GT mesh
def _grid_faces(nu, nv, offset):
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1) + offset
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _rect(origin, eu, ev, res):
    lu, lv = np.linalg.norm(eu), np.linalg.norm(ev)
    nu, nv = max(1, int(math.ceil(lu / res))), max(1, int(math.ceil(lv / res)))
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    v = origin + s.reshape(-1, 1) * eu + t.reshape(-1, 1) * ev
    return v, nu, nv


def gt_mesh(scene: Scene, *, res: float = 0.02, planes=None):
    """Exact GT surface: tessellated primitive surfaces, hidden triangles removed.

    Returns ``(vertices, faces, face_plane)`` with ``face_plane`` indexing the plane table (-1 curved).
    """
    planes = planes if planes is not None else _plane_table(scene)
    index = {(p["solid"], p["face"]): k for k, p in enumerate(planes)}
    verts, faces, fplane = [], [], []
    count = 0

    def add(v, f, plane_id, solid_idx, normal_out):
        nonlocal count
        tri = v[f - count]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        flip = np.einsum("ij,ij->i", fn, normal_out(tri.mean(axis=1))) < 0
        f = f.copy()
        f[flip] = f[flip][:, ::-1]
        cent = tri.mean(axis=1)
        # hidden: inside or touching another solid (contact areas), or flush with the room's boundary
        keep = ~_inside_any(scene, cent, solid_idx, -1e-6)
        if solid_idx >= 0:
            keep &= np.all(
                (cent > np.asarray(scene.room_lo) + 1e-6) & (cent < np.asarray(scene.room_hi) - 1e-6), axis=1
            )
        verts.append(v)
        faces.append(f[keep])
        fplane.append(np.full(int(keep.sum()), plane_id, dtype=np.int64))
        count += len(v)

    def box_faces(lo, hi, solid_idx, inward):
        for name, axis, sgn in _FACES:
            u_ax, v_ax = [a for a in range(3) if a != axis]
            origin = np.array(lo, float)
            origin[axis] = hi[axis] if sgn > 0 else lo[axis]
            eu = np.zeros(3)
            eu[u_ax] = hi[u_ax] - lo[u_ax]
            ev = np.zeros(3)
            ev[v_ax] = hi[v_ax] - lo[v_ax]
            v, nu, nv = _rect(origin, eu, ev, res)
            n = np.zeros(3)
            n[axis] = -sgn if inward else sgn
            add(
                v,
                _grid_faces(nu, nv, count),
                index[(solid_idx, name)],
                solid_idx,
                lambda c, n=n: np.broadcast_to(n, c.shape),
            )

    box_faces(np.asarray(scene.room_lo, float), np.asarray(scene.room_hi, float), -1, True)
    for i, s in enumerate(scene.solids):
        if s.kind == "box":
            box_faces(np.asarray(s.lo, float), np.asarray(s.hi, float), i, False)
        elif s.kind == "cylinder":
            c = np.asarray(s.centre)
            na = max(12, int(math.ceil(2 * math.pi * s.radius / res)))
            nz = max(1, int(math.ceil((s.z[1] - s.z[0]) / res)))
            th = np.linspace(0, 2 * math.pi, na + 1)
            tt, zz = np.meshgrid(th, np.linspace(s.z[0], s.z[1], nz + 1), indexing="ij")
            v = np.stack([c[0] + s.radius * np.cos(tt).ravel(), c[1] + s.radius * np.sin(tt).ravel(), zz.ravel()], 1)
            add(v, _grid_faces(na, nz, count), -1, i, lambda q, c=c: np.c_[q[:, :2] - c, np.zeros(len(q))])
            # top cap: fan over rings
            nr = max(1, int(math.ceil(s.radius / res)))
            rr, tt = np.meshgrid(np.linspace(0, s.radius, nr + 1), th, indexing="ij")
            v = np.stack(
                [c[0] + (rr * np.cos(tt)).ravel(), c[1] + (rr * np.sin(tt)).ravel(), np.full(rr.size, s.z[1])], 1
            )
            f = _grid_faces(nr, na, count)
            tri = v[f - count]
            ok = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 1e-14
            add(v, f[ok], index[(i, "top")], i, lambda q: np.broadcast_to([0.0, 0, 1], q.shape))
        elif s.kind == "sphere":
            c = np.asarray(s.centre)
            nth = max(8, int(math.ceil(math.pi * s.radius / res)))
            nph = 2 * nth
            th, ph = np.meshgrid(np.linspace(0, math.pi, nth + 1), np.linspace(0, 2 * math.pi, nph + 1), indexing="ij")
            v = c + s.radius * np.stack(
                [(np.sin(th) * np.cos(ph)).ravel(), (np.sin(th) * np.sin(ph)).ravel(), np.cos(th).ravel()], 1
            )
            f = _grid_faces(nth, nph, count)
            tri = v[f - count]
            ok = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 1e-14
            add(v, f[ok], -1, i, lambda q, c=c: q - c)
    v = np.vstack(verts)
    f = np.vstack(faces)
    fp = np.concatenate(fplane)
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return v[used], remap[f], fp


# --------------------------------------------------------------------------------------------- reconstruction
def _noisy_depth(depth, cam, rng, white, quad, bias):
    z = depth.copy()
    sigma = white + quad * z * z
    z = z + rng.normal(0, 1, z.shape) * sigma
    if bias > 0:
        u, v = np.meshgrid(np.linspace(0, 1, cam.width), np.linspace(0, 1, cam.height))
        field_ = np.zeros_like(z)
        for _ in range(3):
            fu, fv = rng.uniform(0.5, 2.0, 2)
            field_ += np.sin(2 * np.pi * (fu * u + fv * v) + rng.uniform(0, 2 * np.pi))
        z = z + bias * field_ / math.sqrt(3 / 2)
    return z


def tsdf_mesh(
    scene: Scene,
    cameras: list[Camera],
    *,
    voxel: float,
    white: float = 0.002,
    quad: float = 0.0,
    bias: float = 0.002,
    trunc_voxels: float = 4.0,
    seed: int = 0,
    depths: list | None = None,
):
    """TSDF fusion of noisy ray-cast depth (projective distance) and marching cubes.

    Returns ``(vertices, faces)``; faces look into free space.
    """
    try:
        from skimage.measure import marching_cubes
    except ImportError:
        raise MissingDependencyError(
            "planemesh.scenes.tsdf_mesh needs scikit-image: pip install 'gsplane[synthetic]'"
        ) from None
    rng = np.random.default_rng(seed + 7)
    pad = (trunc_voxels + 2) * voxel  # the truncation band behind the walls fits in the grid
    lo = np.asarray(scene.room_lo, float) - pad
    hi = np.asarray(scene.room_hi, float) + pad
    shape = tuple(int(x) for x in np.ceil((hi - lo) / voxel) + 1)
    n_vox = int(np.prod(shape))
    tsdf_sum = np.zeros(n_vox, dtype=np.float32)
    w_sum = np.zeros(n_vox, dtype=np.float32)
    pending_idx: list = []
    pending_val: list = []
    n_pending = 0

    def flush():
        # one pass over the volume for many views' updates (bincount's cost grows with the volume)
        nonlocal n_pending
        if not pending_idx:
            return
        idx = np.concatenate(pending_idx)
        tsdf_sum[:] += np.bincount(idx, weights=np.concatenate(pending_val), minlength=n_vox).astype(np.float32)
        w_sum[:] += np.bincount(idx, minlength=n_vox).astype(np.float32)
        pending_idx.clear()
        pending_val.clear()
        n_pending = 0

    trunc = trunc_voxels * voxel
    steps = np.arange(-int(math.ceil(trunc / voxel)), int(math.ceil(trunc / voxel)) + 1) * voxel
    planes = _plane_table(scene)
    for k, cam in enumerate(cameras):
        if depths is not None:
            depth = depths[k]
        else:
            depth = render_view(scene, cam, planes)[0]
        z = _noisy_depth(depth, cam, rng, white, quad, bias).ravel()
        dirs, zc = cam.rays()
        rng_ray = z / zc  # range along the ray
        ok = np.isfinite(rng_ray) & (rng_ray > 0.1)
        dirs, rng_ray = dirs[ok], rng_ray[ok]
        o = cam.centre
        for s in steps:
            p = o + (rng_ray + s)[:, None] * dirs
            ijk = np.round((p - lo) / voxel).astype(np.int64)
            inb = np.all((ijk >= 0) & (ijk < shape), axis=1)
            ijk, rr, dd = ijk[inb], rng_ray[inb], dirs[inb]
            centre = lo + ijk * voxel
            sdf = rr - np.einsum("ij,ij->i", centre - o, dd)  # projective distance along the ray
            keep = sdf > -trunc
            pending_idx.append(np.ravel_multi_index(ijk[keep].T, shape))
            pending_val.append((np.clip(sdf[keep], -trunc, trunc) / trunc).astype(np.float32))
            n_pending += int(keep.sum())
        if n_pending > 20_000_000 or k == len(cameras) - 1:
            flush()
    seen = w_sum > 0
    tsdf = np.ones(n_vox, dtype=np.float32)
    tsdf[seen] = tsdf_sum[seen] / w_sum[seen]
    vol = tsdf.reshape(shape)
    seen3 = seen.reshape(shape)
    # march only cubes whose 8 corners were all observed: the edge of the observed band
    # (behind a surface, or at the rim of what the cameras saw) must not make a surface
    mask = seen3.copy()
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                if dx or dy or dz:
                    shifted = np.zeros_like(seen3)
                    shifted[: shape[0] - dx, : shape[1] - dy, : shape[2] - dz] = seen3[dx:, dy:, dz:]
                    mask &= shifted
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(voxel,) * 3, mask=mask, allow_degenerate=False)
    verts = verts + lo
    faces = faces.astype(np.int64)
    # keep the surface inside the room (a voxel of slack for noise)
    inside = np.all(
        (verts > np.asarray(scene.room_lo) - 1.5 * voxel) & (verts < np.asarray(scene.room_hi) + 1.5 * voxel), axis=1
    )
    faces = faces[inside[faces].all(axis=1)]
    used = np.unique(faces)
    remap = np.full(len(verts), -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    verts, faces = verts[used], remap[faces]
    # orient into free space (tsdf > 0)
    tri = verts[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1), 1e-300)[:, None]
    probe = np.round((tri.mean(axis=1) + 0.75 * voxel * fn - lo) / voxel).astype(np.int64)
    probe = np.clip(probe, 0, np.array(shape) - 1)
    front = vol[probe[:, 0], probe[:, 1], probe[:, 2]]
    if np.median(front) < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces


# --------------------------------------------------------------------------------------------- dataset
def _quat_from_rot(r: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix."""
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


def _shade(scene, cam, depth, normal, solid, planes):
    dirs, zc = cam.rays()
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


def _visible(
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


@dataclass
class BuiltScene:
    """Everything :func:`build_scene` made (also written to disk when ``out`` is given)."""

    scene: Scene
    cameras: list
    gt_vertices: np.ndarray
    gt_faces: np.ndarray
    gt_face_plane: np.ndarray
    gt_planes: PlaneSet
    recon_vertices: np.ndarray
    recon_faces: np.ndarray
    points: np.ndarray
    point_plane: np.ndarray
    meta: dict = field(default_factory=dict)


def build_scene(
    scene: Scene,
    *,
    voxel: float,
    n_views: int,
    out: str | Path | None = None,
    width: int = 320,
    height: int = 240,
    gt_res: float | None = None,
    points_per_view: int = 400,
    images: bool = True,
    seed: int = 0,
    noise: dict | None = None,
) -> BuiltScene:
    """Make the GT mesh and planes, the TSDF reconstruction and (with ``out``) the posed-image dataset."""
    from .io import save_mesh
    from .planes import write_planes
    from .render import write_png

    rng = np.random.default_rng(seed + 99)
    planes = _plane_table(scene)
    cams = make_cameras(scene, n_views, width=width, height=height, seed=seed)
    views = [render_view(scene, c, planes) for c in cams]
    noise = {"white": 0.002, "quad": 0.0, "bias": 0.002} | (noise or {})
    rv, rf = tsdf_mesh(scene, cams, voxel=voxel, seed=seed, depths=[v[0] for v in views], **noise)
    gv, gf, gfp = gt_mesh(scene, res=gt_res or max(voxel, 0.01), planes=planes)
    # visibility culling (as NeuralRecon's evaluation): keep GT faces some camera saw
    tri = gv[gf]
    seen = _visible(tri.mean(axis=1), np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), cams, views)
    gf, gfp = gf[seen], gfp[seen]
    used = np.unique(gf)
    remap_v = np.full(len(gv), -1, dtype=np.int64)
    remap_v[used] = np.arange(used.size)
    gv, gf = gv[used], remap_v[gf]

    # sparse SfM-like points: random pixels per view, seen again in other views (depth test)
    pts, pplane = [], []
    for cam, (depth, _n, _s, plane) in zip(cams, views):
        pix = rng.choice(depth.size, points_per_view, replace=False)
        dirs, zc = cam.rays()
        p = cam.centre + (depth.ravel()[pix] / zc[pix])[:, None] * dirs[pix]
        p = p + rng.normal(0, 0.002, p.shape)
        pts.append(p)
        pplane.append(plane.ravel()[pix])
    pts = np.vstack(pts)
    pplane = np.concatenate(pplane)
    seen_by = np.zeros((len(pts), len(cams)), dtype=bool)
    uv_all = np.zeros((len(pts), len(cams), 2))
    for k, (cam, (depth, *_)) in enumerate(zip(cams, views)):
        pc = pts @ cam.R.T + cam.t
        zc = pc[:, 2]
        u = cam.fx * pc[:, 0] / np.maximum(zc, 1e-9) + cam.cx
        v = cam.fy * pc[:, 1] / np.maximum(zc, 1e-9) + cam.cy
        inside = (zc > 0.1) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        ui = np.clip(u.astype(np.int64), 0, cam.width - 1)
        vi = np.clip(v.astype(np.int64), 0, cam.height - 1)
        visible = inside & (np.abs(depth[vi, ui] - zc) < 0.01 + 0.01 * zc)
        seen_by[:, k] = visible
        uv_all[:, k] = np.stack([u, v], axis=1)
    keep = seen_by.sum(axis=1) >= 2
    pts, pplane, seen_by, uv_all = pts[keep], pplane[keep], seen_by[keep], uv_all[keep]

    # GT planes: planar faces present in the GT mesh, member points = sparse points on them
    present = np.unique(gfp[gfp >= 0])
    plane_list, id_of = [], {}
    for new_id, k in enumerate(present):
        p = planes[k]
        member = pts[pplane == k]
        basis = spread_basis(gv[gf[gfp == k][:, 0]])
        plane_list.append(
            Plane(
                id=new_id,
                normal=p["normal"],
                offset=float(p["offset"]),
                basis=basis,
                points=member if len(member) else None,
                label=p["label"],
                supportive=bool(p["supportive"]),
            )
        )
        id_of[k] = new_id
    gt_planes = PlaneSet(plane_list, voxel_size=voxel)
    remap = np.full(len(planes), -1, dtype=np.int64)
    for k, i in id_of.items():
        remap[k] = i
    gfp = np.where(gfp >= 0, remap[np.maximum(gfp, 0)], -1)
    point_plane = np.where(pplane >= 0, remap[np.maximum(pplane, 0)], -1)
    meta = {
        "scene": scene.to_dict(),
        "voxel": voxel,
        "n_views": n_views,
        "width": width,
        "height": height,
        "noise": noise,
        "gt_vertices": int(len(gv)),
        "recon_vertices": int(len(rv)),
        "points": int(len(pts)),
        "depth_png_scale": 1000.0,
        "normals": "float16 .npy, camera frame, OpenCV axes (x right, y down, z forward), unit, facing the camera",
    }
    built = BuiltScene(scene, cams, gv, gf, gfp, gt_planes, rv, rf, pts, point_plane, meta)
    if out is None:
        return built
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_mesh(out / "gt_mesh.ply", gv, gf)
    save_mesh(out / "recon_mesh.ply", rv, rf)
    write_planes(gt_planes, out / "gt_planes.json")
    np.save(out / "gt_face_plane.npy", gfp.astype(np.int32))
    sparse = out / "sparse" / "0"
    sparse.mkdir(parents=True, exist_ok=True)
    cam_lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    cam0 = cams[0]
    cam_lines.append(
        f"1 PINHOLE {cam0.width} {cam0.height} {cam0.fx:.10g} {cam0.fy:.10g} {cam0.cx:.10g} {cam0.cy:.10g}"
    )
    (sparse / "cameras.txt").write_text("\n".join(cam_lines) + "\n")
    # 2D observations per image, indexed for the tracks
    obs_index = {}
    img_lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    for k, cam in enumerate(cams):
        q = _quat_from_rot(cam.R)
        name = f"{k:04d}.png"
        img_lines.append(
            f"{k + 1} {q[0]:.12g} {q[1]:.12g} {q[2]:.12g} {q[3]:.12g} {cam.t[0]:.12g} {cam.t[1]:.12g} "
            f"{cam.t[2]:.12g} 1 {name}"
        )
        ids = np.flatnonzero(seen_by[:, k])
        obs_index.update({(int(i), k): j for j, i in enumerate(ids)})
        img_lines.append(" ".join(f"{uv_all[i, k, 0]:.3f} {uv_all[i, k, 1]:.3f} {i + 1}" for i in ids))
    (sparse / "images.txt").write_text("\n".join(img_lines) + "\n")
    colors = np.full((len(pts), 3), 128, dtype=np.int64)
    pt_lines = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
    ]
    if images:
        for k, (cam, (depth, normal, solid, _plane)) in enumerate(zip(cams, views)):
            rgb = _shade(scene, cam, depth, normal, solid, planes)
            write_png(out / "images" / f"{k:04d}.png", rgb)
            write_png(out / "depths" / f"{k:04d}.png", np.clip(np.round(depth * 1000), 0, 65535).astype(np.uint16))
            n_cam = normal.reshape(-1, 3) @ cam.R.T
            (out / "normals").mkdir(exist_ok=True)
            np.save(out / "normals" / f"{k:04d}.npy", n_cam.reshape(cam.height, cam.width, 3).astype(np.float16))
            ids = np.flatnonzero(seen_by[:, k])
            ui = np.clip(uv_all[ids, k, 0].astype(np.int64), 0, cam.width - 1)
            vi = np.clip(uv_all[ids, k, 1].astype(np.int64), 0, cam.height - 1)
            colors[ids] = rgb[vi, ui]
    for i, p in enumerate(pts):
        track = " ".join(f"{k + 1} {obs_index[(i, k)]}" for k in np.flatnonzero(seen_by[i]))
        pt_lines.append(
            f"{i + 1} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {colors[i, 0]} {colors[i, 1]} {colors[i, 2]} 0.5 {track}"
        )
    (sparse / "points3D.txt").write_text("\n".join(pt_lines) + "\n")
    np.save(out / "points_plane.npy", point_plane.astype(np.int32))
    (out / "scene.json").write_text(json.dumps(meta, indent=1) + "\n")
    return built
