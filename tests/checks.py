"""Geometric invariants every refinement must satisfy (used by several test modules)."""

from __future__ import annotations

import numpy as np

from planemesh.testing import (
    assert_no_new_cracks,
    degenerate_face_count,
    edge_stats,
    hausdorff_distance,
    orientation_conflicts,
)


def check_refinement(vin, fin, planes, result, *, hausdorff_bound=None, sample=None):
    """Assert the invariants of a refinement; returns a dict of measurements."""
    scale = float(np.ptp(vin, axis=0).max())
    eq = planes.as_array()
    # planar vertices exactly on their plane
    on = result.vertex_plane >= 0
    k = result.vertex_plane[on]
    dist = np.abs(np.einsum("ij,ij->i", result.vertices[on], eq[k, :3]) + eq[k, 3])
    assert dist.size == 0 or dist.max() <= 1e-9 * scale, f"planar vertex {dist.max():.3g} off its plane"
    assert_no_new_cracks(vin, fin, result)
    sb, sa = edge_stats(len(vin), fin), edge_stats(len(result.vertices), result.faces)
    assert degenerate_face_count(result.vertices, result.faces) <= degenerate_face_count(vin, fin)
    assert orientation_conflicts(len(result.vertices), result.faces) <= orientation_conflicts(len(vin), fin)
    out = {"open_before": sb["open"], "open_after": sa["open"]}
    if hausdorff_bound is not None:
        h = hausdorff_distance((vin, fin), (result.vertices, result.faces), sample)
        assert h <= hausdorff_bound, f"Hausdorff {h:.4g} > {hausdorff_bound:.4g}"
        out["hausdorff"] = h
    return out
