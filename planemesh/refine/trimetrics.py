"""Measures of triangles given as rows: smallest angles, point-to-triangle and point-to-segment distances,
and how far the new fan of an edge collapse strays from the old one."""

from __future__ import annotations

import numpy as np

from ..topology import expand_rows, face_normals, group_reduce

__all__ = ["min_angles", "corner_min_angles", "point_triangle_distance", "segment_distance", "fan_deviation", "dot"]


def min_angles(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """(M,) smallest interior angle of each face, in degrees (0 for a degenerate face).

    The angle at a corner is ``atan2(|n|, u . w)`` with ``n`` the face normal (``u x w`` at every
    corner); it falls as the dot product grows, so the smallest is at the largest of the three dots.
    ``normals``: :func:`~planemesh.topology.face_normals` of the faces, when the caller has them.
    """
    faces = np.asarray(faces)
    n = face_normals(vertices, faces) if normals is None else normals
    return corner_min_angles(vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]], n)


def corner_min_angles(p0, p1, p2, n):
    """:func:`min_angles` of triangles given by their corners and normals."""
    e0, e1, e2 = p1 - p0, p2 - p1, p0 - p2
    c = -dot(e0, e2)
    np.maximum(c, -dot(e0, e1), out=c)
    np.maximum(c, -dot(e1, e2), out=c)
    # the largest corner dot of a triangle is never negative (two of its angles are at most 90°);
    # adding 0 turns the -0 of three coincident vertices into +0 (atan2(0, -0) is 180°)
    np.maximum(c, 0.0, out=c)
    c += 0.0
    return np.degrees(np.arctan2(np.sqrt(dot(n, n)), c))


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(N,) distance from each point ``p`` to the triangle ``(a, b, c)`` of its row (Ericson's regions)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        # edges ab, ac, bc: the nearest point of each segment
        t_ab = np.nan_to_num(np.clip(d1 / (d1 - d3), 0, 1))
        t_ac = np.nan_to_num(np.clip(d2 / (d2 - d6), 0, 1))
        t_bc = np.nan_to_num(np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1))
    dist = np.linalg.norm(p - (a + ab * t_ab[:, None]), axis=1)
    np.minimum(dist, np.linalg.norm(p - (a + ac * t_ac[:, None]), axis=1), out=dist)
    np.minimum(dist, np.linalg.norm(p - (b + (c - b) * t_bc[:, None]), axis=1), out=dist)
    inside = (va >= 0) & (vb >= 0) & (vc >= 0) & (denom > 0)
    if inside.any():  # the projection falls inside the face: the distance to its plane
        i = np.flatnonzero(inside)
        q = a[i] + ab[i] * (vb[i] / denom[i])[:, None] + ac[i] * (vc[i] / denom[i])[:, None]
        dist[i] = np.minimum(dist[i], np.linalg.norm(p[i] - q, axis=1))
    return dist


def dot(x, y):
    """(N,) row-wise dot products of two (N, 3) arrays."""
    return np.einsum("ij,ij->i", x, y)


def segment_distance(p, a, ab):
    """(N,) distance from each point ``p`` to the segment from ``a`` along ``ab``."""
    ap = p - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.nan_to_num(np.clip(dot(ap, ab) / dot(ab, ab), 0.0, 1.0))
    return np.linalg.norm(ap - ab * t[:, None], axis=1)


def fan_deviation(v, tri, corners, n0, w_rows, rows, owner, limit, scale):
    """(len(rows),) for each new face of ``rows`` (a face ``tri`` of its candidate's old fan, the target
    ``w_rows`` in place of the removed vertex), a bound on the distance of its centroid to the old fan: 0
    where the target lies on the plane of the face it replaces (``n0``: its normal; the face then stays in
    that plane, where the flip test keeps it), else the distance to that face, and where that passes
    ``limit`` the distance to the whole old fan (every face of the candidate's rows)."""
    n = n0[rows]
    off = np.abs(dot(v[w_rows] - v[tri[rows, 0]], n))
    out = np.zeros(rows.size)
    sel = np.flatnonzero(off > 1e-12 * scale * np.sqrt(dot(n, n)))
    if sel.size == 0:
        return out
    r = rows[sel]
    samples = (corners[0][r] + corners[1][r] + corners[2][r]) / 3.0
    t = tri[r]
    out[sel] = point_triangle_distance(samples, v[t[:, 0]], v[t[:, 1]], v[t[:, 2]])
    far = np.flatnonzero(out[sel] > limit[sel])
    if far.size == 0:
        return out
    sel, r, samples = sel[far], r[far], samples[far]
    # each sample against every row of its candidate (the rows are sorted by candidate)
    ptr = np.zeros(int(owner.max()) + 2, dtype=np.int64)
    np.cumsum(np.bincount(owner), out=ptr[1:])
    pair_s, pair_old = expand_rows(ptr, owner[r])
    t = tri[pair_old]
    d = point_triangle_distance(samples[pair_s], v[t[:, 0]], v[t[:, 1]], v[t[:, 2]])
    out[sel] = group_reduce(np.minimum, d, pair_s, r.size, np.inf)
    return out
