"""Flat for floating-point clients: the vertices on each plane in a bowl of a ten-billionth of the scene's size.

Vertices projected onto a tilted plane lie on it only to the rounding of their coordinates.  A client that tests
faces against each other in floating point without exact predicates (MeshLab's per-face self-intersection
selection, Open3D's ``get_self_intersecting_triangles``) then sees rounding noise where two faces of one plane
are near each other: the signs of the corners' distances to the other face's plane are random, and it reports
faces crossing that only touch the plane they share.  On a refined wall tilted by a few degrees MeshLab selects
several per cent of the faces.

This last stage bends each plane into a paraboloid bowl, opening along its normal: a vertex at distance ``r``
from the centre of its plane's vertices (of their bounding box) moves ``depth * r**2 / R**2`` along the normal (``R`` the largest such
distance, ``depth`` 1e-10 of the scene's extent by default).  On a convex surface every vertex lies strictly on
one side of every face's plane, far above the rounding of the coordinates (half a million ulps at the rim;
the neighbours of a face sit above its plane by the bowl's curvature times their distance squared), so the
faces of one plane are seen apart, as they are.  Nothing a user measures moves: 1e-10 of a 5 m room is half a
nanometre, below any sensor and hundreds of times below float32 rounding; vertices stay on their planes within 1e-9 of
the extent.  A plane along an axis (a normal like (0, 0, 1), as given planes of rooms have) stays exactly flat:
its vertices' coordinate along the axis is the plane's own, every sign those clients compute on it is an exact
zero, and they see it right.  A vertex on two or three planes (a crease, a corner) moves to meet each plane's
bowl; a vertex on coincident planes (twins) follows one of them.  Moves that would make faces cross (exact
test) are undone.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..topology import build_topology
from .concise import plane_membership
from .snapping import revert_crossings
from .stitch import StitchedMesh

__all__ = ["bowl_planes", "BOWL_DEPTH"]

BOWL_DEPTH = 1e-10  # of the scene's extent


def bowl_planes(stitched: StitchedMesh, equations: np.ndarray, depth: float = BOWL_DEPTH) -> StitchedMesh:
    """``stitched`` with its plane vertices in each plane's bowl (the module docstring); ``depth`` a fraction of
    the mesh's extent (0: unchanged)."""
    v, f = stitched.vertices, stitched.faces
    if depth <= 0 or len(f) == 0 or len(equations) == 0:
        return stitched
    scale = float(np.ptp(v, axis=0).max())
    if not scale > 0:
        return stitched
    topo = build_topology(len(v), f)
    member = plane_membership(v, topo, stitched.vertex_plane, equations, 1e-12 * scale, rings=1)
    member = _without_twins(member, stitched.vertex_plane, equations)
    on = member[:, 0] >= 0
    if not on.any():
        return stitched
    want = np.zeros(member.shape)  # each vertex's distance to each of its planes in the bowl
    rows, slots = np.nonzero(member >= 0)
    ks = member[rows, slots]
    normals = equations[:, :3]
    axis = (normals == 0).sum(axis=1) == 2  # planes along an axis: exact coordinates, nothing to bend
    for k in np.unique(ks):
        if axis[k]:
            continue
        sel = ks == k
        p = v[rows[sel]]
        d = p - 0.5 * (p.min(axis=0) + p.max(axis=0))  # the box's centre: the same for any order of the vertices
        d -= np.outer(d @ normals[k], normals[k])
        r2 = np.einsum("ij,ij->i", d, d)
        big = r2.max()
        if big > 0:
            want[rows[sel], slots[sel]] = depth * scale * r2 / big
    # the move m with n_k . m = want_k for each plane k of the vertex (least norm: m = N^T (N N^T)^-1 want)
    at = np.flatnonzero(on)
    mk = member[at]
    n = np.where((mk >= 0)[:, :, None], normals[np.maximum(mk, 0)], 0.0)  # (A, 3, 3): rows are normals
    w = want[at]
    gram = np.einsum("aik,ajk->aij", n, n) + np.where(np.eye(3, dtype=bool) & (mk < 0)[:, :, None], 1.0, 0.0)
    coef = np.linalg.solve(gram, w[:, :, None])[:, :, 0]
    move = np.einsum("aik,ai->ak", n, coef)
    if not move.any():
        return stitched
    out = v.copy()
    out[at] += move
    for j in range(3):  # on a plane along an axis the coordinate stays exactly what it was
        along = (mk >= 0) & axis[np.maximum(mk, 0)] & (normals[np.maximum(mk, 0)][:, :, j] != 0)
        keep = along.any(axis=1)
        out[at[keep], j] = v[at[keep], j]
    active = np.zeros(len(v), dtype=bool)
    active[at] = True
    revert_crossings(out, f, v, active)  # where a move would make faces cross, the vertex stays as it was
    return dataclasses.replace(stitched, vertices=out)


def _without_twins(member: np.ndarray, vertex_plane: np.ndarray, equations: np.ndarray) -> np.ndarray:
    """``member`` less the planes of a vertex that coincide with another of its planes (normals within about 1°,
    either way: twin planes facing away from each other): its own plane stays, else the first; and less
    vertices on planes that meet too flatly to solve (normals within about 10°)."""
    out = member.copy()
    normals = equations[:, :3]
    for i in range(3):
        for j in range(i + 1, 3):
            both = (out[:, i] >= 0) & (out[:, j] >= 0)
            if not both.any():
                continue
            c = np.abs(np.einsum("ij,ij->i", normals[np.maximum(out[:, i], 0)], normals[np.maximum(out[:, j], 0)]))
            twin = both & (c > 0.9998)
            drop_i = twin & (out[:, i] != vertex_plane) & (out[:, j] == vertex_plane)
            out[drop_i, i] = out[drop_i, j]
            out[twin, j] = -1
            flat = both & ~twin & (c > 0.985)
            out[flat] = -1  # a vertex between nearly parallel planes keeps its place
    # compact: valid slots first
    order = np.argsort(out < 0, axis=1, kind="stable")
    return np.take_along_axis(out, order, axis=1)
