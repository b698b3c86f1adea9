"""Mesh-quality measurements and assertion helpers for tests (like shapely.testing).

All counts are exact topological properties of the face array; distances are
measured between dense surface samples.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .intersections import faces_as_in, new_self_intersections
from .limits import check_limit
from .topology import build_topology, face_normals, orientation_conflict_mask, pinched_vertices, topology_summary

__all__ = [
    "edge_stats",
    "open_edges_by_source",
    "degenerate_face_count",
    "orientation_conflicts",
    "sample_surface",
    "hausdorff_distance",
    "surface_area",
    "assert_no_new_cracks",
    "faces_as_in",
    "new_self_intersections",
    "assert_no_new_self_intersections",
    "check_refinement",
    "topology_summary",
    "pinched_vertices",
]


def edge_stats(n_vertices: int, faces: np.ndarray) -> dict:
    """Counts of open (1 face), manifold (2) and non-manifold (> 2 faces) edges."""
    t = build_topology(n_vertices, faces)
    c = t.edge_face_count
    return {"open": int((c == 1).sum()), "manifold": int((c == 2).sum()), "non_manifold": int((c > 2).sum())}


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
    _, conflict = orientation_conflict_mask(t.faces, t.face_edges.ravel(), t.edge_face_count, len(t.edges))
    return int(conflict.sum())


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    return 0.5 * float(np.linalg.norm(face_normals(vertices, faces), axis=1).sum())


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, spacing: float, *, seed: int = 0, with_vertices: bool = True
) -> np.ndarray:
    """About one point per ``spacing**2`` of area (deterministic), plus every used vertex unless
    ``with_vertices`` is False (then the samples are uniform by area whatever the vertex density)."""
    rng = np.random.default_rng(seed)
    area = 0.5 * np.linalg.norm(face_normals(vertices, faces), axis=1)
    total = float(area.sum()) / spacing**2 if spacing > 0 else float("inf")
    check_limit(total, "PLANEMESH_MAX_SAMPLES", f"surface samples every {spacing:g} units over {area.sum():.4g} units²")
    count = rng.poisson(area / spacing**2)
    owner = np.repeat(np.arange(len(faces)), count)
    r1, r2 = rng.random(owner.size), rng.random(owner.size)
    s = np.sqrt(r1)
    tri = vertices[faces[owner]]
    pts = (1 - s)[:, None] * tri[:, 0] + (s * (1 - r2))[:, None] * tri[:, 1] + (s * r2)[:, None] * tri[:, 2]
    return np.vstack([vertices[np.unique(faces)], pts]) if with_vertices else pts


def hausdorff_distance(mesh_a, mesh_b, spacing: float) -> float:
    """Symmetric Hausdorff distance between two surfaces, from samples at ``spacing``.

    Underestimates the true value by at most about ``spacing``.
    """
    pa = sample_surface(*mesh_a, spacing)
    pb = sample_surface(*mesh_b, spacing)
    d_ab = cKDTree(pb).query(pa, k=1)[0].max()
    d_ba = cKDTree(pa).query(pb, k=1)[0].max()
    return float(max(d_ab, d_ba))


def open_edges_by_source(vertex_source: np.ndarray, faces: np.ndarray) -> set:
    """Open edges as pairs of *input* vertex ids (``vertex_source`` maps output to input, -1 new)."""
    t = build_topology(len(vertex_source), faces)
    src = vertex_source[t.edges[t.edge_face_count == 1]]
    return {(int(min(a, b)), int(max(a, b))) for a, b in src}


def _shortcuts_open_chain(edge, removed: set, adjacency: dict) -> bool:
    """Whether ``edge`` (a, c) replaces a chain a - r1 - ... - c of input open edges whose inner
    vertices were all removed: an open boundary straightened, not a crack."""
    a, c = edge
    seen, stack = {a}, [a]
    while stack:
        x = stack.pop()
        for y in adjacency.get(x, ()):
            if y == c and x != a:
                return True
            if y in removed and y not in seen:
                seen.add(y)
                stack.append(y)
    return False


def assert_no_new_cracks(vertices_in: np.ndarray, faces_in: np.ndarray, result) -> None:
    """No cracks: every open edge of a refinement result was an open edge of its input
    (by vertex identity, so a moved boundary vertex still counts as itself) or straightens
    a chain of input open edges whose inner vertices were dropped, no new vertex lies on
    an open edge, and no edge became non-manifold."""
    before = open_edges_by_source(np.arange(len(vertices_in)), faces_in)
    after = open_edges_by_source(result.vertex_source, result.faces)
    if -1 in {a for a, _ in after}:
        raise AssertionError("a new grid vertex lies on an open edge")
    new = after - before
    if new:
        kept = set(int(x) for x in np.asarray(result.vertex_source) if x >= 0)
        adjacency: dict = {}
        for a, b in before:
            adjacency.setdefault(a, []).append(b)
            adjacency.setdefault(b, []).append(a)
        removed = set(adjacency) - kept
        cracks = [e for e in new if not _shortcuts_open_chain(e, removed, adjacency)]
        if cracks:
            raise AssertionError(f"{len(cracks)} new open boundary edges")
    nb = edge_stats(len(vertices_in), faces_in)["non_manifold"]
    na = edge_stats(len(result.vertices), result.faces)["non_manifold"]
    if na > nb:
        raise AssertionError(f"new non-manifold edges ({nb} -> {na})")


def assert_no_new_self_intersections(vertices_in, faces_in, vertices_out, faces_out) -> None:
    """No face of the output passes through another unless both are input faces as they were."""
    pairs = new_self_intersections(vertices_in, faces_in, vertices_out, faces_out)
    if len(pairs):
        raise AssertionError(f"{len(pairs)} new self-intersecting face pairs, the first {pairs[:3].tolist()}")


def check_refinement(vin, fin, planes, result, *, hausdorff_bound=None, sample=None) -> dict:
    """Assert the invariants of a refinement and return a dict of measurements.

    Planar vertices lie on their plane (within 1e-9 of the extent), no crack opens
    (:func:`assert_no_new_cracks`), no face passes through another that did not before
    (:func:`assert_no_new_self_intersections`), no new degenerate face or orientation conflict, and, with
    ``hausdorff_bound``, the Hausdorff distance to the input (surface samples ``sample`` apart) within it.
    """
    scale = float(np.ptp(vin, axis=0).max())
    eq = planes.as_array()
    on = result.vertex_plane >= 0
    k = result.vertex_plane[on]
    dist = np.abs(np.einsum("ij,ij->i", result.vertices[on], eq[k, :3]) + eq[k, 3])
    assert dist.size == 0 or dist.max() <= 1e-9 * scale, f"planar vertex {dist.max():.3g} off its plane"
    assert_no_new_cracks(vin, fin, result)
    assert_no_new_self_intersections(vin, fin, result.vertices, result.faces)
    sb, sa = edge_stats(len(vin), fin), edge_stats(len(result.vertices), result.faces)
    assert degenerate_face_count(result.vertices, result.faces) <= degenerate_face_count(vin, fin)
    assert orientation_conflicts(len(result.vertices), result.faces) <= orientation_conflicts(len(vin), fin)
    out = {"open_before": sb["open"], "open_after": sa["open"]}
    if hausdorff_bound is not None:
        h = hausdorff_distance((vin, fin), (result.vertices, result.faces), sample)
        assert h <= hausdorff_bound, f"Hausdorff {h:.4g} > {hausdorff_bound:.4g}"
        out["hausdorff"] = h
    return out
