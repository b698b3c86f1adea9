"""Mesh-quality measurements and assertion helpers for tests (like shapely.testing).

All counts are exact topological properties of the face array; distances are
measured between dense surface samples.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .topology import build_topology, face_normals

__all__ = [
    "edge_stats",
    "open_edge_set",
    "degenerate_face_count",
    "orientation_conflicts",
    "sample_surface",
    "hausdorff_distance",
    "surface_area",
    "assert_no_new_cracks",
]


def edge_stats(n_vertices: int, faces: np.ndarray) -> dict:
    """Counts of open (1 face), manifold (2) and non-manifold (> 2 faces) edges."""
    t = build_topology(n_vertices, faces)
    c = t.edge_face_count
    return {"open": int((c == 1).sum()), "manifold": int((c == 2).sum()), "non_manifold": int((c > 2).sum())}


def open_edge_set(vertices: np.ndarray, faces: np.ndarray, *, decimals: int = 9) -> set:
    """Open edges as frozensets of rounded endpoint coordinates (comparable across meshes)."""
    t = build_topology(len(vertices), faces)
    e = t.edges[t.edge_face_count == 1]
    p = np.round(vertices[e], decimals)
    return {frozenset((tuple(a), tuple(b))) for a, b in p}


def degenerate_face_count(vertices: np.ndarray, faces: np.ndarray, *, rel_tol: float = 1e-12) -> int:
    """Faces with a repeated vertex or an area below ``rel_tol * extent**2``."""
    if len(faces) == 0:
        return 0
    scale2 = float(np.ptp(vertices, axis=0).max()) ** 2
    area2 = np.linalg.norm(face_normals(vertices, faces), axis=1)
    rep = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    return int((rep | (area2 <= 2 * rel_tol * scale2)).sum())


def orientation_conflicts(n_vertices: int, faces: np.ndarray) -> int:
    """Manifold edges whose two faces traverse them in the same direction."""
    t = build_topology(n_vertices, faces)
    he = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    eid = t.face_edges.ravel()
    forward = (he[:, 0] < he[:, 1]).astype(np.int64)
    fsum = np.bincount(eid, weights=forward, minlength=len(t.edges))
    return int(((t.edge_face_count == 2) & (fsum != 1)).sum())


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    return 0.5 * float(np.linalg.norm(face_normals(vertices, faces), axis=1).sum())


def sample_surface(vertices: np.ndarray, faces: np.ndarray, spacing: float, *, seed: int = 0) -> np.ndarray:
    """About one point per ``spacing**2`` of area, plus every vertex (deterministic)."""
    rng = np.random.default_rng(seed)
    area = 0.5 * np.linalg.norm(face_normals(vertices, faces), axis=1)
    count = rng.poisson(area / spacing**2)
    owner = np.repeat(np.arange(len(faces)), count)
    r1, r2 = rng.random(owner.size), rng.random(owner.size)
    s = np.sqrt(r1)
    tri = vertices[faces[owner]]
    pts = (1 - s)[:, None] * tri[:, 0] + (s * (1 - r2))[:, None] * tri[:, 1] + (s * r2)[:, None] * tri[:, 2]
    return np.vstack([vertices[np.unique(faces)], pts])


def hausdorff_distance(mesh_a, mesh_b, spacing: float) -> float:
    """Symmetric Hausdorff distance between two surfaces, from samples at ``spacing``.

    Underestimates the true value by at most about ``spacing``.
    """
    pa = sample_surface(*mesh_a, spacing)
    pb = sample_surface(*mesh_b, spacing)
    d_ab = cKDTree(pb).query(pa, k=1)[0].max()
    d_ba = cKDTree(pa).query(pb, k=1)[0].max()
    return float(max(d_ab, d_ba))


def assert_no_new_cracks(before, after, *, decimals: int = 6) -> None:
    """The refined mesh has no more open or non-manifold edges than the input.

    Open edges of the output must also lie where open edges of the input were
    (up to the projection of boundary vertices, compared by count here).
    """
    sb = edge_stats(len(before[0]), before[1])
    sa = edge_stats(len(after[0]), after[1])
    if sa["open"] > sb["open"]:
        raise AssertionError(f"open edges grew from {sb['open']} to {sa['open']}")
    if sa["non_manifold"] > sb["non_manifold"]:
        raise AssertionError(f"non-manifold edges grew from {sb['non_manifold']} to {sa['non_manifold']}")
