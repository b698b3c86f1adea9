"""What :func:`planemesh.refine` returns: the refined mesh with its provenance, and a report per patch."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..io import as_mesh_arrays
from ..topology import compact_vertices
from .regions import exact_face_labels, planar_face_labels
from .trimetrics import min_angles

__all__ = ["PatchReport", "RefineResult"]


@dataclass(frozen=True)
class PatchReport:
    """What happened to one patch.

    ``status`` is ``"refined"``, ``"skipped"`` (kept its original faces; ``reason``
    says why) or ``"small"`` (fewer than ``min_patch_faces`` faces, left alone).
    ``repairs`` counts how often the patch was shrunk before it succeeded or gave up.
    ``n_pinned_vertices``: boundary vertices kept where they were, off the plane, because moving
    them would have flipped a face outside the patch.
    """

    plane_index: int
    plane_id: int
    status: str
    reason: str = ""
    n_faces_before: int = 0
    n_faces_after: int = 0
    n_boundary_vertices: int = 0
    n_removed_vertices: int = 0
    n_pinned_vertices: int = 0
    n_grid_vertices: int = 0
    area_before: float = 0.0
    area_projected_before: float = 0.0
    area_after: float = 0.0
    grid_spacing: float = 0.0
    repairs: int = 0


@dataclass(frozen=True, eq=False)
class RefineResult:
    """The refined mesh, its provenance and the per-patch report.

    Attributes
    ----------
    vertices : (N', 3) float64
    faces : (M', 3) int64
    face_source : (M',) int64
        Input face of each output face, -1 for new faces.
    vertex_source : (N',) int64
        Input vertex of each output vertex, -1 for new grid vertices.
    attribute_source : (N',) int64
        Input vertex to copy attributes (colour) from: the vertex itself, or for a
        grid vertex the nearest vertex of the patch it replaced.
    vertex_plane : (N',) int64
        Plane index (into the PlaneSet) of vertices on refined patches, else -1.
    plane_ids : (K,) int64
        Plane id of each plane index.
    assigned_counts : (K,) int64
        Input vertices assigned to each plane.
    input_vertex_plane : (N,) int64
        Plane index assigned to each *input* vertex (-1 none): the assignment stage's output.
    patches : list of PatchReport
    voxel_size : float
        δ used.
    seam_vertices_removed : int
        Boundary vertices between refined patches of one plane dropped afterwards
        (``RefineConfig.merge_seams``).
    twin_group : (K,) int64
        Twin group of each plane index: planes found to be one surface (coplanar, either way round)
        share a group, and the surface went whole to one of them; a plane alone has its own index.
    plane_equations : (K, 4) float64
        ``(a, b, c, d)`` of each plane index (the faces along a crease are told by them).
    depth_frame : dict or None
        The depth sensor model read from the input (:meth:`planemesh.noise.DepthQuantisation.as_dict`) when
        the mesh is one frame in camera coordinates and ``RefineConfig.far_range`` is on: distances were
        measured in units of its noise and planar vertices moved along their rays.  None otherwise.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_source: np.ndarray
    vertex_source: np.ndarray
    attribute_source: np.ndarray
    vertex_plane: np.ndarray
    plane_ids: np.ndarray
    assigned_counts: np.ndarray
    input_vertex_plane: np.ndarray
    patches: list = field(default_factory=list)
    voxel_size: float = 0.0
    n_vertices_before: int = 0
    n_faces_before: int = 0
    seconds: float = 0.0
    seam_vertices_removed: int = 0
    twin_group: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    plane_equations: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    depth_frame: dict | None = None

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def n_planar_vertices_before(self) -> int:
        return int(self.assigned_counts.sum())

    @property
    def n_planar_vertices(self) -> int:
        return int((self.vertex_plane >= 0).sum())

    @property
    def n_planar_vertices_unrefined(self) -> int:
        """Assigned input vertices still in the output off refined patches (skipped or small patches)."""
        src = self.vertex_source
        keep = (src >= 0) & (self.vertex_plane < 0)
        return int((self.input_vertex_plane[src[keep]] >= 0).sum())

    @property
    def n_patches_refined(self) -> int:
        return sum(p.status == "refined" for p in self.patches)

    @property
    def n_patches_skipped(self) -> int:
        return sum(p.status == "skipped" for p in self.patches)

    def to_trimesh(self):
        """The refined mesh as a ``trimesh.Trimesh`` (``process=False``)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    def preview(self, input_mesh, *, size: tuple[int, int] = (640, 480)) -> np.ndarray:
        """Before/after picture (H, 2W, 3) uint8: planar faces coloured by plane, wireframe on.

        ``input_mesh`` is what was passed to :func:`refine`.  Write it with
        :func:`planemesh.render.write_png`.
        """
        from ..render import plane_colors, render_meshes

        vin, fin = as_mesh_arrays(input_mesh)
        lab_in = planar_face_labels(fin, self.input_vertex_plane)
        lab_out = planar_face_labels(self.faces, self.vertex_plane)
        return render_meshes(
            [(vin, fin), (self.vertices, self.faces)],
            size=size,
            face_colors=[plane_colors(lab_in), plane_colors(lab_out)],
        )

    def summary(self) -> dict:
        """Counts before/after, patches refined/skipped, δ and seconds (and the depth sensor model, when used)."""
        return {
            "vertices_before": self.n_vertices_before,
            "vertices_after": self.n_vertices,
            "faces_before": self.n_faces_before,
            "faces_after": self.n_faces,
            "planar_vertices_before": self.n_planar_vertices_before,
            "planar_vertices_after": self.n_planar_vertices,
            "planar_vertices_unrefined": self.n_planar_vertices_unrefined,
            "patches_refined": self.n_patches_refined,
            "patches_skipped": self.n_patches_skipped,
            "patches_small": sum(p.status == "small" for p in self.patches),
            "seam_vertices_removed": self.seam_vertices_removed,
            **self.triangle_quality(),
            "voxel_size": self.voxel_size,
            "seconds": round(self.seconds, 3),
        } | ({"depth_frame": self.depth_frame} if self.depth_frame is not None else {})

    def triangle_quality(self) -> dict:
        """Smallest angle (degrees) of the faces on refined planes (all three vertices on one plane,
        those along a crease included): 5th percentile and median, and the number of such faces."""
        if len(self.faces) == 0:
            return {"refined_faces": 0, "min_angle_p5_deg": None, "min_angle_median_deg": None}
        on = exact_face_labels(self.vertices, self.faces, self.vertex_plane, self.plane_equations) >= 0
        if not on.any():
            return {"refined_faces": 0, "min_angle_p5_deg": None, "min_angle_median_deg": None}
        ang = min_angles(self.vertices, self.faces[on])
        return {
            "refined_faces": int(on.sum()),
            "min_angle_p5_deg": round(float(np.percentile(ang, 5)), 2),
            "min_angle_median_deg": round(float(np.median(ang)), 2),
        }

    def report(self) -> dict:
        """JSON-ready report: summary, per-plane counts, per-patch records."""
        planes = []
        ids = self.plane_ids.tolist()
        group = self.twin_group if len(self.twin_group) == len(ids) else np.arange(len(ids))
        for k, pid in enumerate(ids):
            mine = [p for p in self.patches if p.plane_index == k]
            planes.append(
                {
                    "id": int(pid),
                    "assigned_vertices": int(self.assigned_counts[k]),
                    "patches_refined": sum(p.status == "refined" for p in mine),
                    "patches_skipped": sum(p.status == "skipped" for p in mine),
                    "vertices_after": int((self.vertex_plane == k).sum()),
                    "unmatched": bool(self.assigned_counts[k] == 0),
                    "twins": [ids[j] for j in np.flatnonzero(group == group[k]).tolist() if j != k],
                }
            )
        return {
            "summary": self.summary(),
            "planes": planes,
            "patches": [p.__dict__.copy() for p in self.patches if p.status != "small"],
        }


def empty_result(vertices, faces, planes, delta, t0) -> RefineResult:
    """The result of a refinement that changes nothing (no faces, no planes or no δ): the used vertices, compacted."""
    k = len(planes)
    n = len(vertices)
    v, f, src = compact_vertices(vertices, faces)
    return RefineResult(
        vertices=np.array(v, dtype=np.float64).reshape(-1, 3),
        faces=f,
        face_source=np.arange(len(faces), dtype=np.int64),
        vertex_source=src.astype(np.int64),
        attribute_source=src.astype(np.int64),
        vertex_plane=np.full(src.size, -1, dtype=np.int64),
        plane_ids=planes.ids,
        assigned_counts=np.zeros(k, dtype=np.int64),
        input_vertex_plane=np.full(n, -1, dtype=np.int64),
        voxel_size=float(delta),
        n_vertices_before=n,
        n_faces_before=len(faces),
        seconds=time.perf_counter() - t0,
    )
