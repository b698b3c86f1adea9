"""Geometric invariants every refinement must satisfy (used by several test modules)."""

from __future__ import annotations

import numpy as np

from planemesh import Plane, PlaneSet
from planemesh.testing import check_refinement

__all__ = ["check_refinement", "refine_bound", "transform_planes", "gt_planes_found"]


def refine_bound(scene) -> float:
    """Hausdorff bound of a refinement of a generated scene: noise (white 3 sigma + bias amplitude) + δ."""
    return 3 * scene.noise + 2 * 0.05 * scene.voxel_size + scene.voxel_size


def transform_planes(planes, rot, t, s=1.0):
    """``planes`` under ``x -> s R x + t`` (``rot`` a scipy Rotation), member points included."""
    out = []
    for p in planes:
        n = rot.apply(np.array(p.normal))  # scipy's apply needs writable arrays
        pts = s * rot.apply(np.array(p.points)) + t
        # n . (s R x + t) + d' = 0  <=>  d' = s d - n . t
        out.append(Plane(id=p.id, normal=n, offset=s * p.offset - n @ t, points=pts, label=p.label))
    return PlaneSet(out, voxel_size=planes.voxel_size * s)


def gt_planes_found(gt_planes, gt_labels, points, predicted, *, angle_deg=3.0, dist=0.02) -> int:
    """How many of ``gt_planes`` some predicted plane matches: normals within ``angle_deg`` and the GT
    plane's labelled ``points`` (``gt_labels == id``) within ``dist`` of it (median)."""
    found = 0
    for g in gt_planes:
        m = points[gt_labels == g.id]
        for q in predicted:
            ang = np.degrees(np.arccos(min(1.0, abs(float(g.normal @ q.normal)))))
            if ang < angle_deg and np.median(np.abs(m @ q.normal + q.offset)) < dist:
                found += 1
                break
    return found
