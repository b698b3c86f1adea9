"""Supportive Plane Correction (GSPlane Sec. 3.4 and 4.5).

Tables, shelves and floors come out of reconstruction with voids where objects
stand, ragged edges where they were occluded, and the objects welded to them.
:func:`support_correct` runs the mesh layout refinement, then, for each chosen
supportive plane:

1. **Objects.** Faces off the plane that rise above it (all vertices no lower
   than ``contact_tolerance`` below the plane, and the face either above it or
   lying flat) are grouped into edge-connected components; a component touching
   the plane's patch boundary is an *object standing on the plane* when it
   touches at most ``max_outer_fraction`` of the patch's outer loop (walls rising
   from a floor touch all of it), keeps ``min_inside_fraction`` of its vertices
   over the plane's footprint (the room above a table does not), and is higher
   than ``min_object_height``.
2. **Completion.** The plane is re-triangulated on a new polygon: holes whose
   boundary touches only objects or nothing (occlusion voids) are filled, the
   hole boundary vertices are excluded from the triangulation (the paper's rule),
   and the outer extent grows to the patch's convex hull or minimum enclosing
   rectangle across open edges and object contacts only.  Edges the patch shares
   with the rest of the scene (table sides, walls, a pillar through the floor)
   stay constraint edges with their vertex ids, so nothing kept is cracked.
3. **Detachment.** Each object gets its own copies of the vertices it shared
   with anything else, and each open contact loop lying on the plane is sealed
   with a planar cap (constrained Delaunay of the loop projected on the plane),
   oriented against the object's faces, so a closed object stays closed.

Planes are processed from the highest down, so a table is detached from the
floor with its own objects already detached from it.  The result can remove or
move objects along their plane (:meth:`SupportResult.remove_object`,
:meth:`SupportResult.move_object`); the plane under them is whole.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .config import RefineConfig
from .errors import PlaneMeshError, PlanesSchemaError
from .io import as_mesh_arrays, save_mesh
from .pipeline import refine
from .planes import PlaneSet
from .regions import (
    PatchProblem,
    _cycles,
    _orientation_conflicts,
    patch_topology,
    planar_face_labels,
    shrink_patch,
    split_patches,
)
from .retriangulate import _signed_area, triangulate_polygon
from .topology import build_topology, face_adjacency_pairs, face_normals, half_edges

__all__ = ["SupportConfig", "SupportObject", "SupportResult", "NoSupportivePlaneError", "support_correct"]

log = logging.getLogger(__name__)

EXTENTS = ("region", "hull", "rectangle")


class NoSupportivePlaneError(PlaneMeshError):
    """Auto mode found no plane with objects standing on it."""


@dataclass(frozen=True)
class SupportConfig:
    """Options of :func:`support_correct`.

    Attributes
    ----------
    extent : {"region", "hull", "rectangle"}
        Outer extent of a completed plane: the patch's outer loop (with the
        footprints of the objects detached from it), its convex hull, or its minimum
        enclosing rectangle (tables whose edges were occluded).  The extent only
        grows across open edges and object contacts.
    refine : RefineConfig or None
        Options of the layout refinement run first (its grid options also drive the
        completed planes' grids).
    contact_tolerance_factor : float
        Object faces may reach this many δ below the plane (noise at the contact).
    min_object_height_factor, min_object_height_fraction : float
        Components lower than this many δ, than 6 sigma of the plane's noise, or than this
        fraction of the square root of the patch's area are noise bumps, not objects.
    max_outer_fraction : float
        Largest fraction of the outer loop's vertices an object may touch.
    min_inside_fraction : float
        Smallest fraction of an object's vertices over the plane's (buffered) extent.
    min_patch_fraction : float
        Patches of the plane smaller than this fraction of its largest are left alone.
    horizontal_deg : float
        Auto mode: largest angle between a supportive plane's normal and up.
    up : (3,) float or None
        Auto mode: gravity up; None = the area-weighted direction shared by the
        planes with objects on them.
    """

    extent: str = "hull"
    refine: RefineConfig | None = None
    contact_tolerance_factor: float = 0.5
    min_object_height_factor: float = 3.0
    min_object_height_fraction: float = 0.03
    max_outer_fraction: float = 0.5
    min_inside_fraction: float = 0.95
    min_patch_fraction: float = 0.02
    horizontal_deg: float = 20.0
    up: tuple | None = None

    def __post_init__(self) -> None:
        if self.extent not in EXTENTS:
            raise ValueError(f"extent: expected one of {', '.join(EXTENTS)}, got {self.extent!r}")


@dataclass(frozen=True, eq=False)
class SupportObject:
    """An object detached from a supportive plane.

    Attributes
    ----------
    index : int
    plane_id : int
        Id of the plane it stood on.
    up : (3,) float64
        Unit normal of that plane on the object's side.
    offset : float
        Plane offset along ``up`` (``up . x + offset = 0``).
    footprint_area : float
        Area of its sealed contact caps.
    n_caps : int
        Contact loops sealed.
    unsealed : list of str
        Why a contact loop could not be sealed (empty when all were).
    closed : bool
        No open edge and every edge used by exactly two faces, after sealing.
    removed : bool
    """

    index: int
    plane_id: int
    up: np.ndarray
    offset: float
    footprint_area: float
    n_caps: int
    unsealed: list
    closed: bool
    removed: bool = False

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "name": f"object_{self.index}",
            "plane_id": self.plane_id,
            "footprint_area": self.footprint_area,
            "caps": self.n_caps,
            "unsealed": list(self.unsealed),
            "closed": self.closed,
            "removed": self.removed,
        }


@dataclass(frozen=True, eq=False)
class SupportResult:
    """The corrected scene.

    Attributes
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    face_object : (M,) int64
        Object index of each face, -1 for the scene.
    vertex_plane : (N,) int64
        Plane index (into ``planes``) of vertices on refined or completed planes, -1 else.
    planes : PlaneSet
    objects : list of SupportObject
    plane_reports : list of dict
        Per corrected plane: id, extent, area before/after, holes filled/kept, objects.
    refine_summary : dict
        Summary of the layout refinement run first.
    voxel_size : float
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_object: np.ndarray
    vertex_plane: np.ndarray
    planes: PlaneSet
    objects: list
    plane_reports: list
    refine_summary: dict = field(default_factory=dict)
    voxel_size: float = 0.0

    # -- queries -------------------------------------------------------------------------------------------------
    @property
    def face_plane(self) -> np.ndarray:
        """(M,) plane index of faces on a plane (three vertices on it), -1 else."""
        return planar_face_labels(self.faces, self.vertex_plane)

    def object_mesh(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices, faces)`` of one object, compacted."""
        self._check_index(index)
        return _compact(self.vertices, self.faces[self.face_object == index])

    def scene_parts(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """``(name, vertices, faces)`` per part: each plane's faces, each object, the rest."""
        parts = []
        fp = self.face_plane
        free = self.face_object < 0
        for k, plane in enumerate(self.planes):
            sel = free & (fp == k)
            if sel.any():
                label = f"_{plane.label}" if plane.label else ""
                parts.append((f"plane_{plane.id}{label}", *_compact(self.vertices, self.faces[sel])))
        for obj in self.objects:
            sel = self.face_object == obj.index
            if sel.any():
                parts.append((f"object_{obj.index}", *_compact(self.vertices, self.faces[sel])))
        sel = free & (fp < 0)
        if sel.any():
            parts.append(("rest", *_compact(self.vertices, self.faces[sel])))
        return parts

    def report(self) -> dict:
        return {
            "planes": self.plane_reports,
            "objects": [o.to_dict() for o in self.objects],
            "refine": self.refine_summary,
            "vertices": int(len(self.vertices)),
            "faces": int(len(self.faces)),
            "voxel_size": self.voxel_size,
        }

    # -- editing -------------------------------------------------------------------------------------------------
    def remove_object(self, index: int) -> SupportResult:
        """A new scene without object ``index`` (the plane under it is already whole)."""
        self._check_index(index)
        keep = self.face_object != index
        objects = [replace(o, removed=True) if o.index == index else o for o in self.objects]
        v, f, used = _compact(self.vertices, self.faces[keep], return_used=True)
        return replace(
            self,
            vertices=v,
            faces=f,
            face_object=self.face_object[keep],
            vertex_plane=self.vertex_plane[used],
            objects=objects,
        )

    def move_object(self, index: int, offset) -> SupportResult:
        """A new scene with object ``index`` translated along its plane.

        ``offset`` (3,) is projected onto the plane, so the object's cap stays on it.
        """
        self._check_index(index)
        obj = self.objects[index]
        offset = np.asarray(offset, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(offset)):
            raise ValueError(f"offset: expected 3 finite numbers, got {offset.tolist()}")
        along = offset - (offset @ obj.up) * obj.up
        ids = np.unique(self.faces[self.face_object == index])
        v = self.vertices.copy()
        v[ids] += along
        return replace(self, vertices=v)

    def _check_index(self, index: int) -> None:
        if not 0 <= int(index) < len(self.objects) or self.objects[int(index)].removed:
            raise IndexError(f"object {index}: no such object (the scene has {len(self.objects)})")

    # -- output --------------------------------------------------------------------------------------------------
    def write(self, outdir: str | os.PathLike, *, vertex_colors=None) -> list[Path]:
        """Write ``scene.glb``, ``scene.ply``, ``objects/object_K.ply`` and ``report.json`` into ``outdir``.

        Everything is first written into a temporary folder beside ``outdir`` and
        moved into place file by file, so a failure leaves no partial file.
        """
        import trimesh

        outdir = Path(outdir)
        outdir.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.", dir=outdir.parent))
        written = []
        try:
            (tmp / "objects").mkdir()
            save_mesh(tmp / "scene.ply", self.vertices, self.faces, vertex_colors=vertex_colors)
            scene = trimesh.Scene()
            for name, v, f in self.scene_parts():
                scene.add_geometry(trimesh.Trimesh(v, f, process=False), node_name=name, geom_name=name)
            (tmp / "scene.glb").write_bytes(scene.export(file_type="glb"))
            for obj in self.objects:
                if obj.removed:
                    continue
                v, f = self.object_mesh(obj.index)
                save_mesh(tmp / "objects" / f"object_{obj.index}.ply", v, f)
            (tmp / "report.json").write_text(json.dumps(self.report(), indent=1))
            outdir.mkdir(exist_ok=True)
            (outdir / "objects").mkdir(exist_ok=True)
            for src in sorted(tmp.rglob("*")):
                if src.is_file():
                    dst = outdir / src.relative_to(tmp)
                    os.replace(src, dst)
                    written.append(dst)
            for stale in (outdir / "objects").glob("object_*.ply"):
                if stale not in written:  # left by an earlier run with more objects
                    stale.unlink()
        finally:
            for p in sorted(tmp.rglob("*"), reverse=True):
                p.unlink() if p.is_file() else p.rmdir()
            tmp.rmdir()
        return written


def _boundary_half_edges(faces: np.ndarray) -> np.ndarray:
    """(B, 2) half-edges of ``faces`` whose edge no other face of the set uses."""
    if len(faces) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    t = build_topology(int(faces.max()) + 1, faces)
    return half_edges(faces)[t.edge_face_count[t.face_edges.ravel()] == 1]


def _up_frame(plane, up: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(origin, u, v)`` on the plane with ``u x v = up``: counter-clockwise faces look up."""
    _, u, v = plane.frame()
    if float(np.cross(u, v) @ up) < 0:
        u, v = v, u
    return -offset * up, u, v


def _auto_spacing(rconf: RefineConfig, delta: float, area: float) -> float:
    """The refinement's grid spacing for a polygon of ``area``: ``max(factor * δ, sqrt(area) / cells)``."""
    if rconf.grid_spacing is not None:
        return rconf.grid_spacing
    return max(rconf.grid_spacing_factor * delta, math.sqrt(area) / max(rconf.grid_cells, 1e-9))


def _open_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Open boundary loops of a face set, in the direction of its half-edges ([] when pinched)."""
    bnd = _boundary_half_edges(faces)
    if len(bnd) == 0 or np.unique(bnd[:, 0]).size != len(bnd):
        return []
    return _cycles(bnd[:, 0], bnd[:, 1]) or []


def _triangulate_clear_of(xy, seg, poly, ids, avoid, *, spacing, margin, rounds: int = 6):
    """:func:`triangulate_polygon`, with no chord between two known vertices that is an edge in ``avoid``.

    ``ids`` maps the local ring vertices to mesh vertex ids (-1 new); ``avoid`` is a set of
    sorted id pairs already used by faces that stay.  A chord that would duplicate one of
    them (a non-manifold edge) is split by inserting its midpoint, and the triangulation redone.
    """
    extra = np.zeros((0, 2))
    nb = len(xy)
    ring = set((seg[:, 0] * nb + seg[:, 1]).tolist()) | set((seg[:, 1] * nb + seg[:, 0]).tolist())
    for _ in range(rounds):
        out = triangulate_polygon(xy, seg, poly, spacing=spacing, margin=margin, extra=extra)
        if isinstance(out, PatchProblem):
            return out
        grid, tris = out
        e = tris[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        e = e[(e[:, 0] < nb) & (e[:, 1] < nb)]
        e = e[[int(x) not in ring for x in e[:, 0] * nb + e[:, 1]]]  # chords only: the loops are meant to be shared
        a, b = ids[e[:, 0]], ids[e[:, 1]]
        ok = (a >= 0) & (b >= 0)
        clash = [i for i in np.flatnonzero(ok) if (min(a[i], b[i]), max(a[i], b[i])) in avoid]
        if not clash:
            return grid, tris
        mids = 0.5 * (xy[e[clash, 0]] + xy[e[clash, 1]])
        extra = np.unique(np.vstack([extra, mids]), axis=0)
    return PatchProblem("triangulation keeps duplicating an existing edge", np.zeros(0, dtype=np.int64))


def _edge_set(faces: np.ndarray) -> set:
    e = half_edges(faces)
    return set(map(tuple, np.unique(np.sort(e, axis=1), axis=0).tolist()))


def _compact(vertices, faces, *, return_used: bool = False):
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    out = (vertices[used], remap[faces].reshape(-1, 3))
    return (*out, used) if return_used else out


# ---------------------------------------------------------------------------------------------------------------------
# the correction
# ---------------------------------------------------------------------------------------------------------------------


@dataclass
class _State:
    vertices: np.ndarray
    faces: np.ndarray
    vertex_plane: np.ndarray
    face_object: np.ndarray
    objects: list
    reports: list
    input_residuals: dict = field(default_factory=dict)


def _plane_up(state: _State, k: int, plane) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Up normal (towards the faces' outside), offset along it, and the plane's faces."""
    fl = planar_face_labels(state.faces, state.vertex_plane)
    pf = np.flatnonzero((fl == k) & (state.face_object < 0))
    if pf.size == 0:
        return None
    s = float(face_normals(state.vertices, state.faces[pf]).sum(axis=0) @ plane.normal)
    sign = 1.0 if s >= 0 else -1.0
    return sign * plane.normal, sign * plane.offset, pf


def support_correct(
    mesh,
    planes: PlaneSet,
    *,
    plane_ids=None,
    config: SupportConfig | None = None,
) -> SupportResult:
    """Supportive Plane Correction of a mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh, MeshData or (vertices, faces)
    planes : PlaneSet
    plane_ids : list of int, "auto" or None
        Planes to correct.  None or "auto": the planes marked ``supportive``, or, when
        none is marked, every plane; in auto mode only roughly horizontal planes
        facing up with objects standing on them are kept.
    config : SupportConfig, optional

    Raises
    ------
    PlanesSchemaError
        A plane id that is not in ``planes``.
    NoSupportivePlaneError
        Auto mode found no supportive plane with objects on it.
    """
    config = config or SupportConfig()
    rconf = config.refine or RefineConfig()
    if not isinstance(planes, PlaneSet):
        raise PlanesSchemaError(f"planes: expected a PlaneSet, got {type(planes).__name__}")
    auto = plane_ids is None or (isinstance(plane_ids, str) and plane_ids == "auto")
    ids = planes.ids
    if auto:
        marked = [k for k, p in enumerate(planes) if p.supportive]
        chosen = marked or list(range(len(planes)))
    else:
        chosen = []
        for pid in plane_ids:
            hit = np.flatnonzero(ids == int(pid))
            if hit.size == 0:
                raise PlanesSchemaError(f"plane id {pid}: not in planes (ids: {', '.join(map(str, ids.tolist()))})")
            chosen.append(int(hit[0]))
    vertices, faces = as_mesh_arrays(mesh)
    rr = refine((vertices, faces), planes, config=rconf)
    delta = rr.voxel_size
    lab = rr.vertex_plane.copy()
    # vertices of patches refine left alone keep their assignment
    src = rr.vertex_source
    left = (lab < 0) & (src >= 0)
    lab[left] = rr.input_vertex_plane[src[left]]
    state = _State(rr.vertices.copy(), rr.faces.copy(), lab, np.full(len(rr.faces), -1, dtype=np.int64), [], [])
    for k in chosen:
        on = rr.input_vertex_plane == k
        state.input_residuals[k] = planes[k].signed_distance(vertices[on]) if on.any() else np.zeros(0)

    ups = {}
    for k in chosen:
        got = _plane_up(state, k, planes[k])
        if got is None:
            if not auto:
                raise NoSupportivePlaneError(f"plane id {int(ids[k])}: no mesh faces were assigned to it")
            continue
        ups[k] = got
    if not ups:
        raise NoSupportivePlaneError("no supportive plane found: no chosen plane has faces in the mesh")
    # highest first, along the mean up direction
    mean_up = np.sum([ups[k][0] * _area(state, ups[k][2]) for k in ups], axis=0)
    mean_up = mean_up / (np.linalg.norm(mean_up) or 1.0)
    order = sorted(ups, key=lambda k: float(ups[k][1]) * float(np.sign(ups[k][0] @ mean_up) or 1.0))
    for k in order:
        got = _plane_up(state, k, planes[k])
        if got is None:
            continue
        _correct_plane(state, k, planes[k], got[0], got[1], got[2], config, rconf, delta)

    if auto:
        with_objects = [r for r in state.reports if r["objects"]]
        if not with_objects:
            raise NoSupportivePlaneError("no supportive plane found: no plane has objects standing on it")
        up = None if config.up is None else np.asarray(config.up, float) / np.linalg.norm(config.up)
        if up is None:
            votes = np.sum([np.asarray(r["up"]) * r["area_before"] for r in with_objects], axis=0)
            up = votes / np.linalg.norm(votes)
        cos_h = math.cos(math.radians(config.horizontal_deg))
        bad = [r for r in state.reports if r["objects"] and np.asarray(r["up"]) @ up < cos_h]
        if len(bad) == len(with_objects):
            raise NoSupportivePlaneError("no supportive plane found: no horizontal plane facing up has objects on it")
        if bad:
            # not supportive (a wall with a picture on it): undo by re-running without them
            keep_ids = [r["plane_id"] for r in with_objects if r not in bad]
            return support_correct(
                mesh, planes, plane_ids=keep_ids, config=replace(config, refine=replace(rconf, progress=False))
            )
        state.reports = [r for r in state.reports if r["objects"]]

    vertices, faces, used = _compact(state.vertices, state.faces, return_used=True)
    return SupportResult(
        vertices=vertices,
        faces=faces,
        face_object=state.face_object,
        vertex_plane=state.vertex_plane[used],
        planes=planes,
        objects=state.objects,
        plane_reports=state.reports,
        refine_summary=rr.summary(),
        voxel_size=delta,
    )


def _input_sigma(state: _State, k: int) -> float:
    """Robust noise of the plane's input vertices (kept on the state by :func:`support_correct`)."""
    res = state.input_residuals.get(k)
    return 0.0 if res is None or res.size == 0 else 1.4826 * float(np.median(np.abs(res - np.median(res))))


def _area(state: _State, face_ids) -> float:
    return 0.5 * float(np.linalg.norm(face_normals(state.vertices, state.faces[face_ids]), axis=1).sum())


def _edge_ids(topo, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = np.int64(max(topo.n_vertices, 1))
    keys = topo.edges[:, 0] * n + topo.edges[:, 1]
    q = np.minimum(a, b) * n + np.maximum(a, b)
    return np.searchsorted(keys, q)


def _object_components(state, topo, k, up, offset, delta, config):
    """Edge-connected components of the faces that rise from plane ``k`` (candidate objects)."""
    v, f = state.vertices, state.faces
    h = v @ up + offset
    hv = h[f]
    fn = face_normals(v, f)
    norm = np.linalg.norm(fn, axis=1)
    level = np.abs(fn @ up) > math.cos(math.radians(45.0)) * np.maximum(norm, 1e-300)
    fl = planar_face_labels(f, state.vertex_plane)
    eps = config.contact_tolerance_factor * delta
    lo, hi = hv.min(axis=1), hv.max(axis=1)
    # rises from the plane (more above it than below), or lies flat on it (an overhanging bottom)
    cand = (fl != k) & (state.face_object < 0) & (lo >= -eps) & ((hi > -lo) | level)
    cid = np.flatnonzero(cand)
    comp = np.full(len(f), -1, dtype=np.int64)
    if cid.size == 0:
        return comp, h
    a, b = face_adjacency_pairs(topo.face_edges[cid])
    g = sp.coo_matrix((np.ones(a.size, dtype=bool), (a, b)), shape=(cid.size, cid.size))
    _, lab = connected_components(g, directed=False)
    comp[cid] = lab
    return comp, h


def _correct_plane(state, k, plane, up, offset, pf, config, rconf, delta) -> None:
    v, f = state.vertices, state.faces
    topo = build_topology(len(v), f)
    comp, h = _object_components(state, topo, k, up, offset, delta, config)
    patches = split_patches(topo, pf)
    areas = np.array([_area(state, p) for p in patches])
    origin, u0, v0 = _up_frame(plane, up, offset)
    report = {
        "plane_id": int(plane.id),
        "label": plane.label,
        "up": up.tolist(),
        "extent": config.extent,
        "area_before": float(areas.sum()),
        "area_after": 0.0,
        "patches": [],
        "objects": [],
    }
    face_in_patch = np.zeros(len(f), dtype=bool)
    new_faces, drop_faces, new_points = [], [], []
    next_id = len(v)
    object_faces: list[np.ndarray] = []
    for p_idx, patch_faces in enumerate(patches):
        entry = {"faces_before": int(patch_faces.size), "area_before": float(areas[p_idx])}
        report["patches"].append(entry)
        if areas[p_idx] < config.min_patch_fraction * areas.max():
            entry["status"] = "skipped: small fragment"
            report["area_after"] += float(areas[p_idx])
            continue
        pt = patch_topology(topo, k, patch_faces, facing=face_normals(v, f[patch_faces]) @ up)
        for _ in range(rconf.repair_iterations):
            # pinches and the like on a real scan: give up the faces around them (they stay as they are)
            if not isinstance(pt, PatchProblem) or pt.bad_vertex_ids.size == 0:
                break
            comps = split_patches(topo, shrink_patch(topo, patch_faces, pt.bad_vertex_ids, rings=1))
            if not comps:
                break
            patch_faces = comps[0]
            pt = patch_topology(topo, k, patch_faces, facing=face_normals(v, f[patch_faces]) @ up)
        if isinstance(pt, PatchProblem):
            entry["status"] = f"skipped: {pt.reason}"
            report["area_after"] += float(areas[p_idx])
            continue
        face_in_patch[:] = False
        face_in_patch[patch_faces] = True
        out = _complete_patch(
            state, topo, pt, comp, h, up, origin, u0, v0, face_in_patch, config, rconf, delta, next_id, plane
        )
        if isinstance(out, str):
            log.warning("plane %d: a patch of %d faces was left as it was: %s", plane.id, patch_faces.size, out)
            entry["status"] = f"skipped: {out}"
            report["area_after"] += float(areas[p_idx])
            continue
        tris, pts, n_new, accepted, info = out
        entry.update(info)
        entry["status"] = "completed"
        report["area_after"] += info["area_after"]
        new_faces.append(tris)
        new_points.append(pts)
        next_id += n_new
        drop_faces.append(patch_faces)
        object_faces.extend(accepted)
    if not new_faces:
        state.reports.append(report)
        return
    # apply: drop the old patch faces, add the new ones (and their new vertices on the plane)
    pts_all = np.vstack(new_points) if new_points else np.zeros((0, 3))
    v = np.vstack([v, pts_all])
    lab = np.r_[state.vertex_plane, np.full(len(pts_all), k, dtype=np.int64)]
    keep = np.ones(len(f), dtype=bool)
    keep[np.concatenate(drop_faces)] = False
    obj_of_face = np.full(len(f), -1, dtype=np.int64)
    first = len(state.objects)
    unique_objects = []
    for fids in object_faces:
        if np.all(obj_of_face[fids] < 0):  # a component touching two patches of the plane is one object
            obj_of_face[fids] = first + len(unique_objects)
            unique_objects.append(fids)
    object_faces = unique_objects
    tris = np.vstack(new_faces)
    f_new = np.vstack([f[keep], tris])
    fo = np.r_[state.face_object[keep], np.full(len(tris), -1, dtype=np.int64)]
    oo = np.r_[obj_of_face[keep], np.full(len(tris), -1, dtype=np.int64)]
    # the new patch vertices (reused ids included) lie on the plane
    on = np.unique(tris)
    v[on] -= np.outer(v[on] @ up + offset, up)
    lab[on] = k
    state.vertices, state.faces, state.vertex_plane = v, f_new, lab
    state.face_object = np.where(oo >= 0, oo, fo)
    for i in range(len(object_faces)):
        obj = _detach_and_seal(state, first + i, k, plane, up, offset, delta, rconf)
        state.objects.append(obj)
        report["objects"].append(obj.index)
    state.reports.append(report)


def _complete_patch(state, topo, pt, comp, h, up, origin, u0, v0, face_in_patch, config, rconf, delta, next_id, plane):
    """New triangulation of one patch of a supportive plane; returns a reason string on failure."""
    import shapely

    v, f = state.vertices, state.faces
    loops = pt.loops
    loop_ids = pt.boundary_vertex_ids
    rel = v[loop_ids] - origin
    xy_all = np.stack([rel @ u0, rel @ v0], axis=1)
    sizes = np.array([len(lp) for lp in loops])
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    loop_xy = [xy_all[s : s + n] for s, n in zip(starts, sizes)]
    signed = np.array([_signed_area(xy) for xy in loop_xy])
    outer = int(np.argmax(signed))
    if signed[outer] <= 0:
        return "no counter-clockwise outer loop"
    scale = float(np.ptp(xy_all, axis=0).max()) or 1.0
    on_loop = np.zeros(len(v), dtype=bool)
    on_loop[loop_ids] = True
    on_outer = np.zeros(len(v), dtype=bool)
    on_outer[loops[outer]] = True
    n_outer = max(len(loops[outer]), 1)
    outer_poly = shapely.Polygon(loop_xy[outer])
    if not outer_poly.is_valid:
        return f"outer loop is not a simple polygon on the plane ({shapely.is_valid_reason(outer_poly)})"

    # -- objects standing on this patch
    touching = np.unique(comp[on_loop[f].any(axis=1)])
    touching = touching[touching >= 0]
    buffered = outer_poly.convex_hull.buffer(0.1 * math.sqrt(outer_poly.area) + 2 * delta)
    accepted = []
    # noise bumps are not objects: an object rises above the plane's noise (6 sigma of its residuals)
    near = np.abs(h[pt.boundary_vertex_ids]) <= 4 * delta
    pv = np.unique(f[face_in_patch])
    res = np.r_[h[pv], h[pt.boundary_vertex_ids[near]]]
    sigma = 1.4826 * float(np.median(np.abs(res - np.median(res)))) if res.size else 0.0
    sigma = max(sigma, _input_sigma(state, pt.plane_index))
    min_h = max(
        config.min_object_height_factor * delta,
        6.0 * sigma,
        config.min_object_height_fraction * math.sqrt(outer_poly.area),
    )
    for c in touching:
        fids = np.flatnonzero(comp == c)
        vids = np.unique(f[fids])
        if h[vids].max() < min_h:
            continue
        if on_outer[vids].sum() > config.max_outer_fraction * n_outer:
            continue
        r = v[vids] - origin
        inside = shapely.contains_xy(buffered, r @ u0, r @ v0)
        if inside.mean() < config.min_inside_fraction:
            continue
        accepted.append(fids)
    obj_face = np.zeros(len(f), dtype=bool)
    for fids in accepted:
        obj_face[fids] = True
    kept_face = ~face_in_patch & ~obj_face
    edge_kept = np.zeros(len(topo.edges), dtype=bool)
    edge_kept[topo.face_edges[kept_face].ravel()] = True

    def fixed_edges(loop):
        a, b = loop, np.roll(loop, -1)
        return edge_kept[_edge_ids(topo, a, b)]

    kept_holes = []
    filled = 0
    for i, lp in enumerate(loops):
        if i == outer:
            continue
        if fixed_edges(lp).any():
            kept_holes.append(i)
        else:
            filled += 1

    # -- footprints of the objects: their contact loops on the plane.  Where an object was welded to
    # kept geometry along the plane (a box flush with the table's side), the footprint's edges shared
    # with kept faces ("rim" edges) become part of the completed plane's boundary, so the side is
    # stitched to the completed top instead of being left open
    eps = config.contact_tolerance_factor * delta
    flat = np.abs(h) <= eps
    footprints, rim_edges = [], []
    for fids in accepted:
        for lp in _open_loops(f[fids]):
            if flat[lp].all() and len(lp) >= 3:
                r = v[lp] - origin
                fp = shapely.Polygon(np.stack([r @ u0, r @ v0], axis=1))
                if fp.is_valid and fp.area > 0:
                    footprints.append(fp)
                    nb = np.roll(lp, -1)
                    rim = edge_kept[_edge_ids(topo, lp, nb)]
                    rim_edges.extend(zip(lp[rim].tolist(), nb[rim].tolist()))
    rim_ids = np.unique(np.asarray(rim_edges, dtype=np.int64).reshape(-1, 2)) if rim_edges else np.zeros(0, np.int64)
    base = outer_poly
    if footprints:
        union = shapely.unary_union([outer_poly, *footprints])
        if isinstance(union, shapely.Polygon) and union.is_valid:
            base = shapely.Polygon(union.exterior)
        else:
            rim_edges, rim_ids = [], np.zeros(0, np.int64)

    # -- outer extent: grow across free (open or object) edges only
    fixed_outer = fixed_edges(loops[outer])
    lo_ = loop_xy[outer]
    mids = [0.5 * (lo_ + np.roll(lo_, -1, axis=0))[fixed_outer]]
    if rim_edges:
        re_ = np.asarray(rim_edges)
        r0, r1 = v[re_[:, 0]] - origin, v[re_[:, 1]] - origin
        mids.append(0.5 * np.stack([(r0 + r1) @ u0, (r0 + r1) @ v0], axis=1))
    mid = np.vstack(mids)
    new_outer = base
    if config.extent != "region":
        ext = base.convex_hull if config.extent == "hull" else shapely.minimum_rotated_rectangle(base)
        pieces = ext.difference(base)
        parts = list(getattr(pieces, "geoms", [pieces])) if not pieces.is_empty else []
        good = []
        for piece in parts:
            if not isinstance(piece, shapely.Polygon) or piece.area <= 1e-12 * scale * scale:
                continue
            if mid.size and np.any(shapely.distance(piece, shapely.points(mid)) <= 1e-9 * scale):
                continue
            good.append(piece)
        if good:
            union = shapely.unary_union([base, *good])
            if isinstance(union, shapely.Polygon) and union.is_valid:
                new_outer = shapely.Polygon(union.exterior)

    known_ids = np.r_[loop_ids, rim_ids]
    is_known = np.zeros(len(v), dtype=bool)
    is_known[known_ids] = True
    avoid = _edge_set(f[kept_face & is_known[f].any(axis=1)])  # kept edges a chord could duplicate
    rel_k = v[known_ids] - origin
    tree = cKDTree(np.stack([rel_k @ u0, rel_k @ v0], axis=1))
    need = set()
    for i in [outer, *kept_holes]:
        lp = loops[i]
        fx = fixed_edges(lp)
        need.update((min(a_, b_), max(a_, b_)) for a_, b_ in zip(lp[fx].tolist(), np.roll(lp, -1)[fx].tolist()))
    need_rim = {(min(a_, b_), max(a_, b_)) for a_, b_ in rim_edges}
    result = None
    for attempt, required in ((new_outer, need | need_rim), (base, need | need_rim), (outer_poly, need)):
        poly = shapely.geometry.polygon.orient(shapely.Polygon(attempt.exterior, [loop_xy[i] for i in kept_holes]))
        if not poly.is_valid:
            continue
        rings = [np.asarray(poly.exterior.coords)[:-1]] + [np.asarray(r.coords)[:-1] for r in poly.interiors]
        xy = np.vstack(rings)
        d, near = tree.query(xy)
        ids = np.where(d <= 1e-9 * scale, known_ids[near], -1)
        known = ids[ids >= 0]
        if np.unique(known).size != known.size:
            continue
        rs = np.array([len(r) for r in rings])
        rst = np.r_[0, np.cumsum(rs)[:-1]]
        local = np.arange(len(xy))
        nxt = local + 1
        nxt[rst + rs - 1] = rst
        seg = np.stack([local, nxt], axis=1)
        # every edge the patch shares with kept geometry must stay a boundary segment
        have = {(min(ids[a_], ids[b_]), max(ids[a_], ids[b_])) for a_, b_ in seg if ids[a_] >= 0 and ids[b_] >= 0}
        if not required <= have:
            continue
        spacing = _auto_spacing(rconf, delta, poly.area)
        filled_tri = _triangulate_clear_of(xy, seg, poly, ids, avoid, spacing=spacing, margin=rconf.grid_margin)
        if isinstance(filled_tri, PatchProblem):
            continue
        result = (poly, xy, ids, filled_tri, spacing, attempt is not outer_poly)
        break
    if result is None:
        return "the completed polygon could not be triangulated"
    poly, xy, ids, (grid, tris), spacing, grown = result
    new_xy = np.vstack([xy[ids < 0], grid])
    gid = ids.copy()
    gid[ids < 0] = next_id + np.arange(int((ids < 0).sum()))
    all_ids = np.r_[gid, next_id + int((ids < 0).sum()) + np.arange(len(grid))]
    pts3 = origin + new_xy[:, :1] * u0 + new_xy[:, 1:2] * v0
    info = {
        "area_after": float(poly.area),
        "holes_filled": int(filled),
        "holes_kept": len(kept_holes),
        "extent_grown": bool(grown and config.extent != "region"),
        "grid_spacing": float(spacing),
        "faces_after": int(len(tris)),
    }
    return all_ids[tris], pts3, len(new_xy), accepted, info


def _detach_and_seal(state, index, plane_index, plane, up, offset, delta, rconf) -> SupportObject:
    """Give object ``index`` its own vertices and cap its contact loops on the plane."""
    import shapely

    v, f, fo = state.vertices, state.faces, state.face_object
    mine = fo == index
    other_used = np.zeros(len(v), dtype=bool)
    other_used[f[~mine].ravel()] = True
    ov = np.unique(f[mine])
    shared = ov[other_used[ov]]
    if shared.size:
        remap = np.arange(len(v), dtype=np.int64)
        remap[shared] = len(v) + np.arange(shared.size)
        v = np.vstack([v, v[shared]])
        state.vertex_plane = np.r_[state.vertex_plane, np.full(shared.size, -1, dtype=np.int64)]
        f = f.copy()
        f[mine] = remap[f[mine]]
    mv = np.unique(f[mine])
    state.vertex_plane[mv[state.vertex_plane[mv] == plane_index]] = -1  # contact vertices belong to the object
    obj_faces = f[mine]
    bnd = _boundary_half_edges(obj_faces)
    caps, unsealed, footprint = [], [], 0.0
    eps = max(delta, 1e-12)
    origin, u0, v0 = _up_frame(plane, up, offset)
    loops, avoid = [], None
    if len(bnd):
        starts = bnd[:, 0]
        if np.unique(starts).size != starts.size:
            unsealed.append("pinched open boundary")
        else:
            loops = _cycles(starts, bnd[:, 1]) or []
            if not loops:
                unsealed.append("open boundary does not close into loops")
    for lp in loops:
        hl = v[lp] @ up + offset
        if np.abs(hl).max() > eps:
            continue  # an open boundary away from the plane (unseen side of the object): left open
        p = v[lp] - np.outer(hl, up)
        r = p - origin
        xy = np.stack([r @ u0, r @ v0], axis=1)
        area = _signed_area(xy)
        ring = np.arange(len(lp)) if area > 0 else np.arange(len(lp))[::-1]
        poly = shapely.Polygon(xy[ring])
        if len(lp) < 3 or not poly.is_valid or poly.area <= 0:
            unsealed.append(f"contact loop of {len(lp)} vertices is not a simple polygon on the plane")
            continue
        seg = np.stack([np.arange(len(lp)), np.roll(np.arange(len(lp)), -1)], axis=1)
        spacing = _auto_spacing(rconf, delta, poly.area)
        if avoid is None:
            on_open = np.zeros(len(v), dtype=bool)
            on_open[bnd.ravel()] = True
            avoid = _edge_set(obj_faces[on_open[obj_faces].any(axis=1)])
        tri = _triangulate_clear_of(xy[ring], seg, poly, lp[ring], avoid, spacing=spacing, margin=rconf.grid_margin)
        if isinstance(tri, PatchProblem):
            unsealed.append(f"contact loop: {tri.reason}")
            continue
        grid, t = tri
        ids = np.r_[lp[ring], len(v) + np.arange(len(grid))]
        cap = ids[t]
        # the cap must run each loop edge against the object's half-edge (a -> b becomes b -> a)
        a, b = lp[0], lp[1]
        che = half_edges(cap)
        if np.any((che[:, 0] == a) & (che[:, 1] == b)):
            cap = cap[:, ::-1]
        v[lp] = p
        v = np.vstack([v, origin + grid[:, :1] * u0 + grid[:, 1:2] * v0])
        state.vertex_plane = np.r_[state.vertex_plane, np.full(len(grid), -1, dtype=np.int64)]
        caps.append(cap)
        footprint += float(poly.area)
    if not caps and len(bnd) and (not loops or any(np.abs(v[lp] @ up + offset).min() <= eps for lp in loops)):
        # an object seen from one side (a single scan): its open boundary runs from the contact up the
        # silhouette, so no loop lies on the plane; give it a bottom: the convex hull of its projection
        # on the plane, facing down (not stitched to the object's faces)
        ov = np.unique(obj_faces)
        r = v[ov] - origin
        hull = shapely.MultiPoint(np.stack([r @ u0, r @ v0], axis=1)).convex_hull
        if isinstance(hull, shapely.Polygon) and hull.area > 0:
            xy = np.asarray(shapely.geometry.polygon.orient(hull).exterior.coords)[:-1]
            seg = np.stack([np.arange(len(xy)), np.roll(np.arange(len(xy)), -1)], axis=1)
            spacing = _auto_spacing(rconf, delta, hull.area)
            tri = triangulate_polygon(xy, seg, hull, spacing=spacing, margin=rconf.grid_margin)
            if not isinstance(tri, PatchProblem):
                grid, t = tri
                pts = np.vstack([xy, grid])
                cap = (len(v) + t)[:, ::-1]  # facing -up, out of the object's bottom
                v = np.vstack([v, origin + pts[:, :1] * u0 + pts[:, 1:2] * v0])
                state.vertex_plane = np.r_[state.vertex_plane, np.full(len(pts), -1, dtype=np.int64)]
                caps.append(cap)
                footprint += float(hull.area)
                unsealed.append("open object: bottom cap from its footprint, not stitched to its faces")
    if caps:
        cap_all = np.vstack(caps)
        f = np.vstack([f, cap_all])
        fo = np.r_[fo, np.full(len(cap_all), index, dtype=np.int64)]
    state.vertices, state.faces, state.face_object = v, f, fo
    # closed: every edge of the object used by exactly two faces, consistently oriented
    of = f[fo == index]
    t = build_topology(len(v), of)
    _, wrong = _orientation_conflicts(of, t.face_edges.ravel(), t.edge_face_count, len(t.edges))
    closed = bool(np.all(t.edge_face_count == 2) and not wrong.any())
    return SupportObject(index, int(plane.id), up.copy(), float(offset), footprint, len(caps), unsealed, closed)
