"""Generated test meshes with known planes: a flat sheet, and marching-cubes scenes of boxes.

- :func:`grid_plane`: a regular triangulated sheet (numpy only).
- :func:`sdf_scene`: a reconstruction-like mesh of a scene made of boxes and cylinders (a room seen
  from inside, tables, pillars, blocks), extracted by marching cubes from the exact signed distance
  of the solid, so objects are welded to the surfaces they stand on and edges come out rounded, as
  in a TSDF mesh.  Noise (white + smooth low-frequency bias) is applied along the vertex normals.
  Needs scikit-image (``pip install "gsplane[synthetic]"``).
- :func:`room_scene`: the named scenes of the tests and the shipped sample.

Every scene returns its ground-truth planes; :func:`scene_planes` builds a PlaneSet with sparse,
noisy member points sampled on the visible part of each plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import MissingDependencyError
from ..planes import Plane, PlaneSet
from ..topology import compact_vertices, vertex_normals
from .solids import Box, Cylinder, sdf_box

__all__ = ["grid_plane", "SceneSpec", "SyntheticScene", "sdf_scene", "scene_planes", "room_scene"]


def grid_plane(nx: int, ny: int, *, spacing: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat (nx x ny)-cell sheet in z = 0, two triangles per cell, normals +z."""
    xs, ys = np.meshgrid(np.arange(nx + 1) * spacing, np.arange(ny + 1) * spacing, indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f.astype(np.int64)


@dataclass(frozen=True)
class SceneSpec:
    """A scene: the inside of a room (walls, floor, ceiling) plus solid boxes.

    ``room`` is the interior box, ``boxes`` and ``cylinders`` the solids in it; ``open_ceiling`` cuts the ceiling away, leaving an
    open boundary like a real scan.  ``planes`` lists ground-truth planes as
    ``(label, normal, offset, supportive)``.
    """

    room: Box
    boxes: tuple = ()
    planes: tuple = ()
    open_ceiling: bool = True
    cylinders: tuple = ()


@dataclass(frozen=True, eq=False)
class SyntheticScene:
    """A generated mesh with its ground truth.

    Attributes
    ----------
    vertices : (N, 3) float64   noisy reconstruction-like vertices
    faces : (M, 3) int64
    clean_vertices : (N, 3) float64   the same vertices before noise
    planes : list of (label, normal (3,), offset, supportive)
    vertex_gt_plane : (N,) int64   index of the GT plane a clean vertex lies on, -1 none
    noise : float   standard deviation of the white noise
    voxel_size : float
    """

    vertices: np.ndarray
    faces: np.ndarray
    clean_vertices: np.ndarray
    planes: list
    vertex_gt_plane: np.ndarray
    noise: float
    voxel_size: float
    extra: dict = field(default_factory=dict)

    @property
    def extent(self) -> float:
        return float(np.ptp(self.clean_vertices, axis=0).max())


def sdf_scene(
    spec: SceneSpec, *, voxel: float = 0.02, noise: float = 0.002, bias: float = 0.002, seed: int = 0
) -> SyntheticScene:
    """Marching-cubes mesh of ``spec`` with white noise ``noise`` and smooth bias ``bias`` (std, metres)."""
    try:
        from skimage.measure import marching_cubes
    except ImportError:
        raise MissingDependencyError(
            "planemesh.synth.sdf_scene needs scikit-image: pip install 'gsplane[synthetic]'"
        ) from None
    rng = np.random.default_rng(seed)
    rlo, rhi = np.asarray(spec.room.lo, float), np.asarray(spec.room.hi, float)
    pad = 2 * voxel
    # sample at voxel centres offset by a third of a voxel, so no plane falls on grid nodes
    axes = [np.arange(rlo[i] - pad + voxel / 3, rhi[i] + pad, voxel) for i in range(3)]
    gx, gy, gz = np.meshgrid(*axes, indexing="ij")
    p = np.stack([gx, gy, gz], axis=-1)
    solid = -sdf_box(p, rlo, rhi)  # outside the room interior is solid
    for s in (*spec.boxes, *spec.cylinders):
        solid = np.minimum(solid, s.sdf(p))
    # marching cubes on -sdf gives normals pointing out of the solid (into the room)
    verts, faces, _, _ = marching_cubes(-solid, level=0.0, spacing=(voxel, voxel, voxel), allow_degenerate=False)
    verts = verts + np.array([a[0] for a in axes])
    faces = faces.astype(np.int64)
    # keep the surface inside the room box (marching cubes also closes the outer shell)
    inside = np.all((verts > rlo - voxel / 2) & (verts < rhi + voxel / 2), axis=1)
    keep_f = inside[faces].all(axis=1)
    if spec.open_ceiling:
        keep_f &= ~(verts[faces][:, :, 2] > rhi[2] - voxel * 0.75).all(axis=1)
    verts, faces, _ = compact_vertices(verts, faces[keep_f])
    # orientation: marching_cubes may emit either winding; make normals point into the room (free space)

    vn = vertex_normals(verts, faces)
    probe = verts + vn * voxel * 0.5
    free = -sdf_box(probe, rlo, rhi)
    for s in (*spec.boxes, *spec.cylinders):
        free = np.minimum(free, s.sdf(probe))
    if np.median(free) < 0:
        faces = faces[:, ::-1].copy()
        vn = -vn
    gt = np.full(len(verts), -1, dtype=np.int64)
    for k, (_, n, d, _) in enumerate(spec.planes):
        on = np.abs(verts @ np.asarray(n, float) + d) < 1e-6 * max(1.0, float(np.ptp(rhi - rlo)))
        on &= (vn @ np.asarray(n, float)) > 0.9
        gt[on & (gt < 0)] = k
    clean = verts.copy()
    disp = rng.normal(0.0, noise, len(verts)) if noise > 0 else np.zeros(len(verts))
    if bias > 0:
        # smooth bias: a few random low-frequency sinusoids over space
        freq = rng.normal(0, 1.0, (4, 3))
        phase = rng.uniform(0, 2 * np.pi, 4)
        field_ = np.sin(clean @ freq.T + phase).sum(axis=1) / 2.0
        disp = disp + bias * field_
    noisy = clean + vn * disp[:, None]
    return SyntheticScene(
        noisy,
        faces,
        clean,
        [(lab, np.asarray(n, float), float(d), s) for lab, n, d, s in spec.planes],
        gt,
        float(noise),
        float(voxel),
    )


def scene_planes(
    scene: SyntheticScene,
    *,
    point_fraction: float = 0.05,
    point_noise: float = 0.001,
    seed: int = 0,
    with_points: bool = True,
    which: list | None = None,
) -> PlaneSet:
    """PlaneSet of the scene's GT planes, with sparse noisy member points (SfM-like).

    Member points are a random ``point_fraction`` of the clean vertices on each plane,
    jittered by ``point_noise``.  ``which`` selects plane indices (default: all).
    """
    rng = np.random.default_rng(seed)
    planes = []
    idx = range(len(scene.planes)) if which is None else which
    for k in idx:
        label, n, d, supportive = scene.planes[k]
        pts = None
        if with_points:
            on = np.flatnonzero(scene.vertex_gt_plane == k)
            take = on[rng.random(on.size) < point_fraction]
            pts = scene.clean_vertices[take] + rng.normal(0, point_noise, (take.size, 3))
        planes.append(Plane(id=int(k), normal=n, offset=d, points=pts, label=label, supportive=supportive))
    return PlaneSet(planes, voxel_size=scene.voxel_size)


def _room_planes(lo, hi, extra=()):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    planes = [
        ("floor", (0, 0, 1), -lo[2], True),
        ("wall_x0", (1, 0, 0), -lo[0], False),
        ("wall_x1", (-1, 0, 0), hi[0], False),
        ("wall_y0", (0, 1, 0), -lo[1], False),
        ("wall_y1", (0, -1, 0), hi[1], False),
    ]
    return tuple(planes) + tuple(extra)


def _table_boxes(t_lo, t_hi, top, *, leg: float = 0.06, thickness: float = 0.05) -> list:
    """A table: a top ``t_lo..t_hi`` (x, y) at height ``top`` on four square legs."""
    boxes = [Box("table", lo=(t_lo[0], t_lo[1], top - thickness), hi=(t_hi[0], t_hi[1], top))]
    for x in (t_lo[0], t_hi[0] - leg):
        for y in (t_lo[1], t_hi[1] - leg):
            boxes.append(Box("leg", lo=(x, y, -0.1), hi=(x + leg, y + leg, top - thickness + 0.01)))
    return boxes


def room_scene(kind: str = "room", *, voxel: float = 0.03, noise: float | None = None, seed: int = 0) -> SyntheticScene:
    """Named test scenes.

    ``room``: a 3 x 2.4 x 1.5 m room with a table (top at 0.72 m) carrying a box, a
    cabinet against a wall and a pillar.  ``l_shape``: a floor made L-shaped by a
    big block in one corner.  ``pillar``: a floor with a pillar in the middle (a
    hole).  ``two_tables``: two separate tables with tops at the same height.
    ``table``: a room with a table (top 1.1 x 0.8 m at 0.72 m) carrying a box, a
    cylindrical cup and a box overhanging its edge, and a cabinet standing free on
    the floor (for Supportive Plane Correction); ``extra["table_top"]`` holds the
    top's GT rectangle ``(x0, y0, x1, y1, z)``.
    """
    noise = voxel * 0.1 if noise is None else noise
    bias = voxel * 0.05
    if kind == "room":
        lo, hi = (0, 0, 0), (3.0, 2.4, 1.5)
        t_lo, t_hi, top = np.array([0.8, 0.7]), np.array([1.9, 1.5]), 0.72
        boxes = _table_boxes(t_lo, t_hi, top)
        boxes.append(Box("box_on_table", lo=(1.1, 0.9, top - 0.01), hi=(1.4, 1.15, top + 0.2)))
        boxes.append(Box("cabinet", lo=(2.4, -0.1, -0.1), hi=(3.1, 0.5, 0.9)))
        boxes.append(Box("pillar", lo=(0.3, 1.8, -0.1), hi=(0.55, 2.05, 1.6)))
        planes = _room_planes(lo, hi, [("table", (0, 0, 1), -top, True), ("cabinet_top", (0, 0, 1), -0.9, True)])
    elif kind == "l_shape":
        lo, hi = (0, 0, 0), (2.0, 2.0, 0.6)
        boxes = [Box("block", lo=(1.0, 1.0, -0.1), hi=(2.1, 2.1, 0.4))]
        planes = _room_planes(lo, hi, [("block_top", (0, 0, 1), -0.4, True)])
    elif kind == "pillar":
        lo, hi = (0, 0, 0), (2.0, 2.0, 0.6)
        boxes = [Box("pillar", lo=(0.8, 0.8, -0.1), hi=(1.2, 1.2, 0.7))]
        planes = _room_planes(lo, hi)
    elif kind == "two_tables":
        lo, hi = (0, 0, 0), (3.0, 1.6, 1.0)
        boxes = []
        top = 0.6
        for x0 in (0.3, 1.8):
            boxes.append(Box("table", lo=(x0, 0.4, top - 0.05), hi=(x0 + 0.9, 1.2, top)))
            boxes.append(Box("stand", lo=(x0 + 0.35, 0.7, -0.1), hi=(x0 + 0.55, 0.9, top - 0.04)))
        planes = _room_planes(lo, hi, [("tables", (0, 0, 1), -top, True)])
    elif kind == "table":
        lo, hi = (0, 0, 0), (3.0, 2.4, 1.2)
        t_lo, t_hi, top = np.array([0.8, 0.7]), np.array([1.9, 1.5]), 0.72
        boxes = _table_boxes(t_lo, t_hi, top)
        boxes.append(Box("box_on_table", lo=(1.0, 0.85, top - 0.01), hi=(1.25, 1.05, top + 0.15)))
        boxes.append(Box("box_at_edge", lo=(1.74, 0.8, top - 0.01), hi=(1.94, 0.98, top + 0.1)))
        boxes.append(Box("cabinet", lo=(2.3, 1.7, -0.1), hi=(2.65, 2.0, 0.6)))
        cylinders = (Cylinder("cup", centre=(1.5, 1.25), z=(top - 0.01, top + 0.12), radius=0.05),)
        planes = _room_planes(lo, hi, [("table", (0, 0, 1), -top, True), ("cabinet_top", (0, 0, 1), -0.6, False)])
        spec = SceneSpec(Box("room", lo=lo, hi=hi), tuple(boxes), planes, cylinders=cylinders)
        scene = sdf_scene(spec, voxel=voxel, noise=noise, bias=bias, seed=seed)
        scene.extra["table_top"] = (*t_lo, *t_hi, top)
        return scene
    else:
        raise ValueError(f"kind: expected one of 'room', 'l_shape', 'pillar', 'two_tables', 'table', got {kind!r}")
    spec = SceneSpec(Box("room", lo=lo, hi=hi), tuple(boxes), planes)
    return sdf_scene(spec, voxel=voxel, noise=noise, bias=bias, seed=seed)
