"""Splice re-triangulated patches back into the mesh by vertex index.

Boundary vertices keep their ids and move onto their plane, so the untouched
faces around a patch follow them and no crack can open: stitching is index
concatenation, never merging by distance.  Interior vertices of refined patches
are dropped, grid vertices are appended, unreferenced vertices are removed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .regions import PatchTopology
from .retriangulate import PatchTriangulation

__all__ = ["StitchedMesh", "stitch_patches", "moved_positions", "spliced_faces", "pinned_ids"]


@dataclass(frozen=True, eq=False)
class StitchedMesh:
    """The refined mesh and where each element came from.

    Attributes
    ----------
    vertices : (N', 3) float64
    faces : (M', 3) int64
    face_source : (M',) int64
        Input face of each face, -1 for a new face.
    vertex_source : (N',) int64
        Input vertex of each vertex, -1 for a new grid vertex.
    vertex_plane : (N',) int64
        Plane index of vertices of refined patches (boundary and grid), else -1.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_source: np.ndarray
    vertex_source: np.ndarray
    vertex_plane: np.ndarray


def moved_positions(vertices: np.ndarray, results: list[tuple[PatchTopology, PatchTriangulation]]) -> np.ndarray:
    """Copy of ``vertices`` with the boundary vertices of refined patches on their planes."""
    out = np.array(vertices, dtype=np.float64, copy=True)
    for _, tri in results:
        out[tri.boundary_vertex_ids] = tri.boundary_points
    pins = pinned_ids(results)
    out[pins] = vertices[pins]  # a vertex one patch pins stays put for every patch that shares it
    return out


def pinned_ids(results) -> np.ndarray:
    """Original ids of the boundary vertices some patch keeps in place (``PatchTriangulation.pinned``)."""
    ids = [t.boundary_vertex_ids[t.pinned] for _, t, *_ in results if t.pinned is not None]
    return np.unique(np.concatenate(ids)) if ids else np.zeros(0, dtype=np.int64)


def spliced_faces(results: list, first_new_id: int) -> list[np.ndarray]:
    """Each patch's new faces in output ids: boundary vertices keep theirs, grid vertices are
    numbered from ``first_new_id`` on, patch after patch."""
    out = []
    next_id = first_new_id
    for _, tri, *_ in results:
        g = len(tri.grid_points)
        out.append(np.r_[tri.boundary_vertex_ids, np.arange(next_id, next_id + g)][tri.faces])
        next_id += g
    return out


def stitch_patches(
    vertices: np.ndarray,
    faces: np.ndarray,
    results: list[tuple[PatchTopology, PatchTriangulation]],
    *,
    snapped: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> StitchedMesh:
    """Replace each patch's faces by its new triangulation.

    Parameters
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    results : list of (PatchTopology, PatchTriangulation)
        Patches must not share faces.
    snapped : (ids (S,), positions (S, 3), plane (S,)), optional
        Further vertices moved onto their plane in place (faces kept as they are).
    """
    n, m = len(vertices), len(faces)
    pos = moved_positions(vertices, results)
    removed = np.zeros(m, dtype=bool)
    plane_of = np.full(n, -1, dtype=np.int64)
    new_pts, new_plane = [], []
    new_faces = spliced_faces(results, n)
    for patch, tri in results:
        removed[patch.face_ids] = True
        plane_of[tri.boundary_vertex_ids] = patch.plane_index
        new_pts.append(tri.grid_points)
        new_plane.append(np.full(len(tri.grid_points), patch.plane_index, dtype=np.int64))
    plane_of[pinned_ids(results)] = -1  # kept in place: not on the plane
    if snapped is not None and len(snapped[0]):
        pos[snapped[0]] = snapped[1]
        plane_of[snapped[0]] = snapped[2]
    all_v = np.vstack([pos, *new_pts]) if new_pts else pos
    all_plane = np.concatenate([plane_of, *new_plane]) if new_plane else plane_of
    kept = np.flatnonzero(~removed)
    all_f = np.vstack([faces[kept], *new_faces]) if new_faces else faces[kept]
    face_source = np.r_[kept, np.full(len(all_f) - kept.size, -1, dtype=np.int64)]
    used = np.zeros(len(all_v), dtype=bool)
    used[all_f.ravel()] = True
    remap = np.full(len(all_v), -1, dtype=np.int64)
    remap[used] = np.arange(int(used.sum()))
    source = np.r_[np.arange(n), np.full(len(all_v) - n, -1, dtype=np.int64)]
    return StitchedMesh(
        vertices=all_v[used],
        faces=remap[all_f].astype(np.int64).reshape(-1, 3),
        face_source=face_source.astype(np.int64),
        vertex_source=source[used],
        vertex_plane=all_plane[used],
    )
