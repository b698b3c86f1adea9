"""The exact ground-truth surface of a synthetic room: tessellated primitives, hidden parts removed."""

from __future__ import annotations

import numpy as np

from ..topology import compact_vertices
from .room import Scene, plane_table

__all__ = ["gt_mesh", "inside_any"]


def inside_any(scene: Scene, p: np.ndarray, skip: int, eps: float) -> np.ndarray:
    """(P,) bool: points deeper than ``eps`` inside a solid other than ``scene.solids[skip]``."""
    inside = np.zeros(len(p), dtype=bool)
    for i, s in enumerate(scene.solids):
        if i != skip:
            inside |= s.sdf(p) < -eps
    return inside


def gt_mesh(scene: Scene, *, res: float = 0.02, planes=None):
    """Exact GT surface: tessellated primitive surfaces, hidden triangles removed.

    Returns ``(vertices, faces, face_plane)`` with ``face_plane`` indexing the plane table (-1 curved).
    """
    planes = planes if planes is not None else plane_table(scene)
    index = {(p["solid"], p["face"]): k for k, p in enumerate(planes)}
    verts, faces, fplane = [], [], []
    count = 0
    room_lo, room_hi = np.asarray(scene.room_lo), np.asarray(scene.room_hi)
    pieces = [(-1, piece) for piece in scene.room.surface(res, inward=True)]
    for i, s in enumerate(scene.solids):
        pieces.extend((i, piece) for piece in s.surface(res))
    for solid_idx, (v, f, face, normal_out) in pieces:
        plane_id = -1 if face is None else index[(solid_idx, face)]
        tri = v[f]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        flip = np.einsum("ij,ij->i", fn, normal_out(tri.mean(axis=1))) < 0
        f = f + count
        f[flip] = f[flip][:, ::-1]
        cent = tri.mean(axis=1)
        # hidden: inside or touching another solid (contact areas), or flush with the room's boundary
        keep = ~inside_any(scene, cent, solid_idx, -1e-6)
        if solid_idx >= 0:
            keep &= np.all((cent > room_lo + 1e-6) & (cent < room_hi - 1e-6), axis=1)
        verts.append(v)
        faces.append(f[keep])
        fplane.append(np.full(int(keep.sum()), plane_id, dtype=np.int64))
        count += len(v)
    v, f, _ = compact_vertices(np.vstack(verts), np.vstack(faces))
    return v, f, np.concatenate(fplane)
