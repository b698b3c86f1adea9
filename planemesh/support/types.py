"""What Supportive Plane Correction takes and gives: options, objects, reports and the corrected scene."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import RefineConfig
from ..errors import ConfigError, PlaneMeshError
from ..io import StagedFolder, save_mesh
from ..planes import PlaneSet
from ..refine.regions import planar_face_labels
from ..topology import compact_vertices

__all__ = [
    "EXTENTS",
    "NoSupportivePlaneError",
    "SupportConfig",
    "SupportObject",
    "PatchCompletion",
    "PlaneReport",
    "SupportResult",
    "along_plane",
]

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
        completed planes' grids).  None: the defaults without the concise-seams stage
        (``concise_seams=False``): the correction finds the objects' contacts in the band of
        vertices the concise-seams stage would collapse; and without the far-range handling
        (``far_range=False``): the completion needs each plane's outline simple, and on the Kinect
        table the noise-scaled assignment and the moves along rays each make its jagged outline
        cross itself.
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
            raise ConfigError(f"extent: expected one of {', '.join(EXTENTS)}, got {self.extent!r}")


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


def along_plane(offset, up) -> np.ndarray:
    """``offset`` (3,) with its component along the plane normal ``up`` removed: how an object moves on its
    plane (:meth:`SupportResult.move_object`, the viewer's object moves)."""
    offset = np.asarray(offset, dtype=np.float64).reshape(3)
    up = np.asarray(up, dtype=np.float64).reshape(3)
    up = up / np.linalg.norm(up)
    return offset - (offset @ up) * up


@dataclass
class PatchCompletion:
    """What became of one patch of a corrected plane (``status``: ``completed`` or ``skipped: <reason>``).

    ``info`` holds, for a completed patch, the area after, holes filled and kept, whether the extent
    grew, the grid spacing and the face count after.
    """

    faces_before: int
    area_before: float
    status: str = ""
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"faces_before": self.faces_before, "area_before": self.area_before, **self.info, "status": self.status}


@dataclass
class PlaneReport:
    """One corrected plane: its id, label and up direction, the extent asked for, its area before and
    after, a :class:`PatchCompletion` per patch, and the indices of the objects detached from it."""

    plane_id: int
    label: str | None
    up: list
    extent: str
    area_before: float
    area_after: float = 0.0
    patches: list = field(default_factory=list)
    objects: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "plane_id": self.plane_id,
            "label": self.label,
            "up": self.up,
            "extent": self.extent,
            "area_before": self.area_before,
            "area_after": self.area_after,
            "patches": [p.to_dict() for p in self.patches],
            "objects": self.objects,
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
    plane_reports : list of PlaneReport
        Per corrected plane: id, extent, area before/after, its patches, objects.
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
        v, f, _ = compact_vertices(self.vertices, self.faces[self.face_object == index])
        return v, f

    def scene_parts(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """``(name, vertices, faces)`` per part: each plane's faces, each object, the rest."""
        parts = []
        fp = self.face_plane
        free = self.face_object < 0
        for k, plane in enumerate(self.planes):
            sel = free & (fp == k)
            if sel.any():
                label = f"_{plane.label}" if plane.label else ""
                parts.append((f"plane_{plane.id}{label}", *compact_vertices(self.vertices, self.faces[sel])[:2]))
        for obj in self.objects:
            sel = self.face_object == obj.index
            if sel.any():
                parts.append((f"object_{obj.index}", *compact_vertices(self.vertices, self.faces[sel])[:2]))
        sel = free & (fp < 0)
        if sel.any():
            parts.append(("rest", *compact_vertices(self.vertices, self.faces[sel])[:2]))
        return parts

    def report(self) -> dict:
        return {
            "planes": [r.to_dict() for r in self.plane_reports],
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
        v, f, used = compact_vertices(self.vertices, self.faces[keep])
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
        along = along_plane(offset, obj.up)
        ids = np.unique(self.faces[self.face_object == index])
        v = self.vertices.copy()
        v[ids] += along
        return replace(self, vertices=v)

    def _check_index(self, index: int) -> None:
        if not 0 <= int(index) < len(self.objects) or self.objects[int(index)].removed:
            raise IndexError(f"object {index}: no such object (the scene has {len(self.objects)})")

    # -- output --------------------------------------------------------------------------------------------------
    def write(self, outdir: str | os.PathLike, *, vertex_colors=None, commit=None) -> list[Path]:
        """Write ``scene.glb``, ``scene.ply``, ``objects/object_K.ply`` and ``report.json`` into ``outdir``.

        Everything is first written into a temporary folder beside ``outdir`` and
        moved into place file by file, so a failure leaves no partial file.  ``commit``: the function
        that moves the staged files (default :meth:`StagedFolder.commit`).
        """
        import trimesh

        outdir = Path(outdir)
        with StagedFolder(outdir) as stage:
            tmp = stage.path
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
            written = (commit or StagedFolder.commit)(stage)
        (outdir / "objects").mkdir(exist_ok=True)
        for stale in (outdir / "objects").glob("object_*.ply"):
            if stale not in written:  # left by an earlier run with more objects
                stale.unlink()
        return written
