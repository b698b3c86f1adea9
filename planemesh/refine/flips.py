"""Delaunay edge flips on refined planes: no slivers where a flip can remove them, nothing moved.

Two new faces on one plane that share an edge form a flat quad; swapping its diagonal changes no
vertex and no surface (the quad stays where it is), so it is free to do wherever it raises the
smaller of the two faces' smallest angles.  :func:`flip_to_delaunay` flips, in rounds of
independent edges, every such edge whose opposite angles sum to more than π (the Lawson
criterion, which ends at the Delaunay triangulation of each planar region with its borders, creases
and seams held as constraints) where the quad is strictly convex and the new diagonal is not an edge
already.
"""

from __future__ import annotations

import numpy as np

from ..topology import build_topology

__all__ = ["flip_to_delaunay"]

_EPS = 1e-9  # angle sums within this of π are co-circular: no flip (grid squares stay as they are)


def _angle(p, q, r):
    """Angle at ``p`` of the triangles (p, q, r), rows."""
    u, v = q - p, r - p
    cross = np.linalg.norm(np.cross(u, v), axis=1)
    return np.arctan2(cross, np.einsum("ij,ij->i", u, v))


def _candidates(vertices, faces):
    """Edges between two faces with the Lawson flip criterion, as (f1, f2, j1, j2, s, key): the faces
    (f1 < f2), the position in each of the vertex opposite the edge, the opposite angles' sum and the
    edge's key (min * N + max of its ends), in edge-key order."""
    topo = build_topology(len(vertices), faces)
    inner = topo.edge_face_count == 2
    fe = topo.face_edges
    eid = fe.ravel()
    h = np.flatnonzero(inner[eid])
    order = np.argsort(eid[h], kind="stable")
    h = h[order]
    e = eid[h]
    pair = np.flatnonzero(e[1:] == e[:-1])
    h1, h2 = h[pair], h[pair + 1]
    f1, f2 = h1 // 3, h2 // 3
    # the corner opposite half-edge j (from corner j to j+1) is corner j+2
    j1, j2 = (h1 % 3 + 2) % 3, (h2 % 3 + 2) % 3
    a, b = faces[f1, h1 % 3], faces[f1, (h1 % 3 + 1) % 3]
    c, d = faces[f1, j1], faces[f2, j2]
    v = vertices
    s = _angle(v[c], v[a], v[b]) + _angle(v[d], v[a], v[b])
    # strictly convex: a and b on either side of the new diagonal c-d, within the faces' own plane
    n = np.cross(v[b] - v[a], v[c] - v[a])
    side_a = np.einsum("ij,ij->i", np.cross(v[d] - v[c], v[a] - v[c]), n)
    side_b = np.einsum("ij,ij->i", np.cross(v[d] - v[c], v[b] - v[c]), n)
    ok = (s > np.pi + _EPS) & (side_a * side_b < 0) & (c != d)
    key = np.minimum(a, b) * np.int64(len(vertices)) + np.maximum(a, b)
    return f1[ok], f2[ok], j1[ok], j2[ok], s[ok], key[ok]


def _next_candidates(vertices, faces, cand, changed):
    """The candidates of ``faces`` after the faces ``changed`` (a mask) flipped: those of edges between
    two unchanged faces stay as they were (same faces, same angles); the others are found again among
    the faces sharing a vertex with a changed one (an edge's two faces both share its ends)."""
    if not changed.any():
        return cand
    stay = ~(changed[cand[0]] | changed[cand[1]])
    hot = np.zeros(len(vertices), dtype=bool)
    hot[faces[changed].ravel()] = True
    near = np.flatnonzero(hot[faces[:, 0]] | hot[faces[:, 1]] | hot[faces[:, 2]])  # sorted: f1 < f2 kept
    g1, g2, j1, j2, s, key = _candidates(vertices, faces[near])
    g1, g2 = near[g1], near[g2]
    fresh = changed[g1] | changed[g2]
    return tuple(np.concatenate([c[stay], n[fresh]]) for c, n in zip(cand, (g1, g2, j1, j2, s, key)))


def flip_to_delaunay(vertices: np.ndarray, faces: np.ndarray, flat: np.ndarray, *, max_rounds: int = 30):
    """Flip the edges between ``flat`` faces (all on one plane, together) to the Delaunay criterion.

    Parameters
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    flat : (M,) int64
        Plane index of each face whose three vertices lie exactly on that plane and that may change,
        -1 for every other face (never touched).
    max_rounds : int

    Returns
    -------
    faces : (M, 3) int64
        Same count, same order; flipped faces replaced in place (orientation kept).
    flipped : int
    """
    faces = np.array(faces, dtype=np.int64, copy=True)
    flat = np.asarray(flat, dtype=np.int64)
    n = len(vertices)
    topo = build_topology(n, faces)
    # an edge of a flat face that more faces than two share is never flipped: its faces stay out
    shared = (topo.edge_face_count[topo.face_edges] > 2).any(axis=1)
    mine = np.flatnonzero((flat >= 0) & ~shared)
    # the edges a new diagonal could repeat: both ends on the faces that may flip (keys a * n + b, a < b)
    on = np.zeros(n, dtype=bool)
    on[faces[mine].ravel()] = True
    e = topo.edges[on[topo.edges].all(axis=1)]
    known = set((e[:, 0] * np.int64(n) + e[:, 1]).tolist())
    total = 0
    cand = _candidates(vertices, faces[mine])
    for _ in range(max_rounds):
        g1, g2, j1, j2, s, key = cand
        # worst first; the edge key orders ties (as the edges come, by key, in a fresh topology)
        rank = np.lexsort((key, g1, -s))
        g1, g2, j1, j2 = g1[rank], g2[rank], j1[rank], j2[rank]
        f1, f2 = mine[g1], mine[g2]
        same = flat[f1] == flat[f2]
        f1, f2, j1, j2 = f1[same], f2[same], j1[same], j2[same]
        if len(f1) == 0:
            break
        used = np.zeros(len(faces), dtype=bool)
        done = 0
        for x1, x2, k1, k2 in zip(f1.tolist(), f2.tolist(), j1.tolist(), j2.tolist()):
            if used[x1] or used[x2]:
                continue
            c, d = int(faces[x1, k1]), int(faces[x2, k2])
            key = min(c, d) * n + max(c, d)
            if key in known:
                continue
            a, b = int(faces[x1, (k1 + 1) % 3]), int(faces[x1, (k1 + 2) % 3])
            # f1 = (c, a, b) rotated, f2 = (d, b, a) rotated: the quad is a, d, b, c counter-clockwise
            faces[x1] = (a, d, c)
            faces[x2] = (d, b, c)
            known.add(key)
            known.discard(min(a, b) * n + max(a, b))
            used[x1] = used[x2] = True
            done += 1
        total += done
        if done == 0:
            break
        cand = _next_candidates(vertices, faces[mine], cand, used[mine])
    return faces, total
