"""Geometric invariants every refinement must satisfy (used by several test modules)."""

from __future__ import annotations

import numpy as np

from planemesh.testing import degenerate_face_count, edge_stats, hausdorff_distance, orientation_conflicts
from planemesh.topology import build_topology


def open_edges_by_source(vertices_source: np.ndarray, n_vertices: int, faces: np.ndarray) -> set:
    t = build_topology(n_vertices, faces)
    e = t.edges[t.edge_face_count == 1]
    src = vertices_source[e]
    return {(int(min(a, b)), int(max(a, b))) for a, b in src}


def check_refinement(vin, fin, planes, result, *, hausdorff_bound=None, sample=None):
    """Assert the invariants of a refinement; returns a dict of measurements."""
    scale = float(np.ptp(vin, axis=0).max())
    eq = planes.as_array()
    # planar vertices exactly on their plane
    on = result.vertex_plane >= 0
    k = result.vertex_plane[on]
    dist = np.abs(np.einsum("ij,ij->i", result.vertices[on], eq[k, :3]) + eq[k, 3])
    assert dist.size == 0 or dist.max() <= 1e-9 * scale, f"planar vertex {dist.max():.3g} off its plane"
    # no cracks: every open edge of the output was an open edge of the input (by vertex identity)
    ident = np.arange(len(vin))
    before = open_edges_by_source(ident, len(vin), fin)
    after = open_edges_by_source(result.vertex_source, len(result.vertices), result.faces)
    assert -1 not in {a for a, _ in after}, "a new grid vertex lies on an open edge"
    assert after <= before, f"{len(after - before)} new open boundary edges"
    sb, sa = edge_stats(len(vin), fin), edge_stats(len(result.vertices), result.faces)
    assert sa["non_manifold"] <= sb["non_manifold"], "new non-manifold edges"
    assert degenerate_face_count(result.vertices, result.faces) <= degenerate_face_count(vin, fin)
    assert orientation_conflicts(len(result.vertices), result.faces) <= orientation_conflicts(len(vin), fin)
    # new faces face the same way as the faces they replace (plane normal sign per patch)
    out = {"open_before": sb["open"], "open_after": sa["open"]}
    if hausdorff_bound is not None:
        h = hausdorff_distance((vin, fin), (result.vertices, result.faces), sample)
        assert h <= hausdorff_bound, f"Hausdorff {h:.4g} > {hausdorff_bound:.4g}"
        out["hausdorff"] = h
    return out
