"""Graded Steiner points between a patch's boundary and its grid (no fans of slivers).

The MER grid of a refined patch is 10-20 δ coarse while its boundary keeps the vertices it shares with
the rest of the mesh, often one per voxel; a constrained Delaunay triangulation of the two alone
fans long slivers from each grid point to a row of boundary vertices.  Here the grid's cells are
split as a quadtree near the boundary: a cell is quartered while it is larger than
``min over boundary segments of (segment length + rate * distance to it)``, a size field that grows
by ``rate`` per unit of distance from every segment (the size a well-shaped mesh has there), and the
centres of the cells that stay whole are the points.  Cells that never split are the grid's own
cells, with the grid's margin rule, so far from the boundary the grid is unchanged and the points
move rigidly with the patch like the grid does.
"""

from __future__ import annotations

import numpy as np

from ..native import graded_points_kernel

__all__ = ["graded_points"]

_MAX_LEVELS = 8
_TIE = 1e-9  # relative


def graded_points(
    xy: np.ndarray,
    seg: np.ndarray,
    poly,
    rect: np.ndarray,
    spacing: float,
    *,
    margin: float,
    rate: float,
    min_cell: float = 0.0,
) -> np.ndarray:
    """Grid points of ``rect`` (4 corners, as :func:`~planemesh.refine.retriangulate.grid_in_rectangle`)
    inside ``poly``, with the cells near the loops ``seg`` of ``xy`` refined (``rate`` > 0, see the
    module) but never below ``min_cell``; a point is kept when it lies at least ``margin`` times its
    cell's size from every loop."""
    import shapely

    from .retriangulate import grid_in_rectangle

    centres = grid_in_rectangle(rect, spacing)
    if len(centres) == 0 or len(seg) == 0:
        return centres
    a, b = rect[1] - rect[0], rect[2] - rect[1]
    na = max(int(np.round(np.linalg.norm(a) / spacing)), 1)
    nb = max(int(np.round(np.linalg.norm(b) / spacing)), 1)
    da, db = a / na, b / nb  # one level-0 cell's edge vectors
    size0 = float(max(np.linalg.norm(da), np.linalg.norm(db)))
    p0, p1 = xy[seg[:, 0]], xy[seg[:, 1]]
    seglen = np.linalg.norm(p1 - p0, axis=1)
    smallest = float(seglen[seglen > 0].min()) if np.any(seglen > 0) else size0
    kernel = graded_points_kernel()
    if kernel is not None:
        found = _native(kernel, xy, seg, seglen, centres, da, db, size0, margin, rate, min_cell, smallest)
        if found is not None:
            return found
    lines = shapely.linestrings(np.stack([p0, p1], axis=1))
    tree = shapely.STRtree(lines)
    out = []
    f = 1.0
    for level in range(_MAX_LEVELS + 1):
        pts = shapely.points(centres)
        nearest, dist = tree.query_nearest(pts, return_distance=True, all_matches=False)
        d = np.full(len(centres), np.inf)
        d[nearest[0]] = dist
        s = f * size0
        # the size a cell may have: min over loop segments j of len_j + rate * dist(x, j), so that a
        # short segment's small size reaches past its own neighbourhood (only segments within s / rate
        # can go below s)
        size = np.full(len(centres), np.inf)
        pi, sj = tree.query(pts, predicate="dwithin", distance=s / rate)
        if pi.size:
            want = seglen[sj] + rate * shapely.distance(pts[pi], lines[sj])
            np.minimum.at(size, pi, want)
        # ties within rounding (a boundary along the grid's lines, exactly half a cell from the centres)
        # go one way, so that a moved or rotated copy of the patch gets the same points
        split = (
            (s > size * (1 + _TIE)) & (s > 0.5 * smallest) & (0.5 * s >= min_cell * (1 - _TIE)) & (level < _MAX_LEVELS)
        )
        leaf = ~split & (d >= margin * s * (1 - _TIE))
        if leaf.any():
            keep = leaf.copy()
            keep[leaf] = shapely.contains_xy(poly, centres[leaf, 0], centres[leaf, 1])
            out.append(centres[keep])
        if not split.any():
            break
        c = centres[split]
        qa, qb = 0.25 * f * da, 0.25 * f * db
        centres = np.concatenate([c - qa - qb, c + qa - qb, c - qa + qb, c + qa + qb])
        f *= 0.5
    return np.vstack(out) if out else np.zeros((0, 2))


def _native(kernel, xy, seg, seglen, centres, da, db, size0, margin, rate, min_cell, smallest):
    """:func:`graded_points` in the compiled kernel (the same points in the same order), or None when it ran
    out of memory."""
    args = [np.ascontiguousarray(xy, dtype=np.float64), len(seg), np.ascontiguousarray(seg, dtype=np.int64)]
    args += [np.ascontiguousarray(seglen), len(centres), np.ascontiguousarray(centres, dtype=np.float64)]
    args += [np.ascontiguousarray(da, dtype=np.float64), np.ascontiguousarray(db, dtype=np.float64)]
    args += [size0, margin, rate, min_cell, smallest, _TIE, _MAX_LEVELS]
    room = 4 * len(centres) + 1024
    for _ in range(2):
        out = np.empty((room, 2))
        n = kernel(*args, out, room)
        if n < 0:
            return None
        if n <= room:
            return out[:n].copy()
        room = n
    return None
