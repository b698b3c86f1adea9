"""Self-intersections of a triangle mesh: the face pairs that pass through each other, decided exactly.

Two faces intersect when their closed triangles share a point their common vertices do not explain: with no
common vertex, any common point (touching counts); with one, a point other than it; with a common edge, when
they are coplanar and on the same side of it (a fold onto itself); a duplicate face always.  Faces with a
repeated vertex or no area intersect nothing.  Every decision is an exact sign of the doubles' real values
(orient3d and orient2d with a floating-point filter and an expansion-arithmetic fallback), so the answer does
not depend on the CPU, the units or the position of the mesh.

The compiled kernel (:mod:`planemesh.native`, ``intersect.c``) buckets the faces' bounding boxes in a uniform
grid and tests the overlapping pairs; ``faces_of_interest`` limits the test to pairs with at least one of them
(what a stage touched against everything around it).  Without the kernel the same rules run in Python with
rational arithmetic (:func:`reference_pairs`, the tests' reference), on candidates from the same box overlaps:
correct, but only for small meshes.

Example
-------
>>> import numpy as np
>>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -0.5], [0.2, 0.2, 0.5], [0.3, 0.9, 0]], float)
>>> self_intersecting_pairs(v, np.array([[0, 1, 2], [3, 4, 5]])).tolist()
[[0, 1]]
"""

from __future__ import annotations

import logging
import os
from fractions import Fraction

import numpy as np

from .native import self_intersections_kernel
from .topology import exact_duplicate_map

__all__ = [
    "self_intersecting_pairs",
    "guard_pairs",
    "self_intersecting_count",
    "self_intersecting_faces",
    "faces_as_in",
    "new_self_intersections",
    "reference_pairs",
]

log = logging.getLogger(__name__)

_PYTHON_FACES = 20_000  # without the compiled kernel, larger meshes are refused (the rational path is slow)


def _threads() -> int:
    """The kernel's threads: the cores this process may run on, at most 8 (the same pairs for any count)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(n, 8))


def self_intersecting_pairs(vertices, faces, *, faces_of_interest=None, weld: bool = False) -> np.ndarray:
    """(P, 2) int64 face pairs ``(i, j)``, ``i < j``, that intersect (the module docstring), sorted.

    Parameters
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    faces_of_interest : (M,) bool or (K,) int64 or None
        Test only the pairs with at least one of these faces (default: every pair).
    weld : bool
        Count vertices with the same coordinates as one vertex (two faces meeting at a copy of a vertex share
        it, as in a mesh split into parts: an object detached from the table it stands on).
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if weld and len(f):
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"faces: an index outside 0..{len(v) - 1}")
        canonical = exact_duplicate_map(v, f)
        if canonical is not None:
            f = np.ascontiguousarray(canonical[f])
    query = None
    if faces_of_interest is not None:
        sel = np.asarray(faces_of_interest)
        query = np.zeros(len(f), dtype=np.uint8)
        if sel.dtype == bool:
            if sel.shape != (len(f),):
                raise ValueError(f"faces_of_interest: expected {len(f)} flags, got shape {sel.shape}")
            query[sel] = 1
        else:
            query[sel.astype(np.int64)] = 1
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces: an index outside 0..{len(v) - 1}")
    kernel = self_intersections_kernel()
    if kernel is None:
        if not _decidable(len(f)):
            raise RuntimeError(
                f"self-intersections of {len(f):,} faces need the compiled kernels (planemesh --version tells)"
            )
        return _python_pairs(v, f, query)
    cap = max(64, len(f) // 8)
    while True:
        pairs = np.empty((cap, 2), dtype=np.int64)
        found = kernel(len(v), v, len(f), f, query, cap, pairs, _threads())
        if found == -1:
            raise MemoryError("self-intersections: out of memory in the kernel")
        if found <= cap:
            pairs = pairs[:found]
            return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        cap = int(found)


_GUARD_WARNED = False


def _decidable(n_faces: int) -> bool:
    """Whether the pairs of a mesh of ``n_faces`` can be decided here: by the compiled kernel, or for a small mesh
    in rational arithmetic."""
    return self_intersections_kernel() is not None or n_faces <= _PYTHON_FACES


def guard_pairs(vertices, faces, *, faces_of_interest=None, weld: bool = False) -> np.ndarray:
    """:func:`self_intersecting_pairs` for the guards of refine and support-correct: where the compiled kernel is
    missing and the mesh is too large for the rational path, no pairs (the guards are off), with one warning."""
    global _GUARD_WARNED
    if not _decidable(len(np.asarray(faces).reshape(-1, 3))):
        if not _GUARD_WARNED:
            _GUARD_WARNED = True
            log.warning("the compiled kernels are missing: refine cannot check its faces for self-intersections")
        return np.zeros((0, 2), dtype=np.int64)
    return self_intersecting_pairs(vertices, faces, faces_of_interest=faces_of_interest, weld=weld)


def self_intersecting_count(vertices, faces) -> int | None:
    """How many faces pass through another (:func:`self_intersecting_faces`), or None where that cannot be
    decided here (no compiled kernel, a mesh too large for the rational path)."""
    f = np.asarray(faces).reshape(-1, 3)
    if not _decidable(len(f)):
        return None
    return int(self_intersecting_faces(vertices, f).sum()) if len(f) else 0


def self_intersecting_faces(vertices, faces, *, faces_of_interest=None) -> np.ndarray:
    """(M,) bool: the faces that intersect some other face (what MeshLab's per-face selection selects)."""
    pairs = self_intersecting_pairs(vertices, faces, faces_of_interest=faces_of_interest)
    out = np.zeros(len(np.asarray(faces).reshape(-1, 3)), dtype=bool)
    out[pairs.ravel()] = True
    return out


def faces_as_in(vertices_in, faces_in, vertices_out, faces_out) -> np.ndarray:
    """(M',) bool: the output faces that are faces of the input as they were, the same three corners at the
    same places (by coordinates, so any renumbering of the vertices and any order of the faces' corners
    matches)."""

    def keys(v, f):
        c = np.asarray(v, dtype=np.float64)[np.asarray(f, dtype=np.int64)]  # (M, 3, 3)
        c = np.ascontiguousarray(c)
        order = np.lexsort((c[:, :, 2], c[:, :, 1], c[:, :, 0]), axis=-1) if len(c) else np.zeros((0, 3), int)
        c = np.take_along_axis(c, order[:, :, None], axis=1).reshape(len(c), 9)
        c = np.ascontiguousarray(c) + 0.0  # -0.0 as 0.0
        return c.view(np.dtype((np.void, 72))).ravel()

    if len(faces_out) == 0:
        return np.zeros(0, dtype=bool)
    return np.isin(keys(vertices_out, faces_out), keys(vertices_in, faces_in))


def new_self_intersections(vertices_in, faces_in, vertices_out, faces_out, *, weld: bool = False) -> np.ndarray:
    """(P, 2) face pairs of the output that intersect (:mod:`planemesh.intersections`) and are not a pair of
    the input: at least one of the two faces is not an input face as it was (:func:`faces_as_in`); ``weld`` as
    in :func:`self_intersecting_pairs`."""
    changed = ~faces_as_in(vertices_in, faces_in, vertices_out, faces_out)
    if not changed.any():
        return np.zeros((0, 2), dtype=np.int64)
    return self_intersecting_pairs(vertices_out, faces_out, faces_of_interest=changed, weld=weld)


# ------------------------------------------------------------------------------------------------------
# the same rules in rational arithmetic: the reference of the tests, and the path without the kernel


def _orient3(a, b, c, x) -> int:
    u = [b[k] - a[k] for k in range(3)]
    v = [c[k] - a[k] for k in range(3)]
    w = [x[k] - a[k] for k in range(3)]
    det = u[0] * (v[1] * w[2] - v[2] * w[1]) + u[1] * (v[2] * w[0] - v[0] * w[2]) + u[2] * (v[0] * w[1] - v[1] * w[0])
    return (det > 0) - (det < 0)


def _orient2(a, b, c, drop: int) -> int:
    i, j = (1, 2) if drop == 0 else ((0, 2) if drop == 1 else (0, 1))
    det = (b[i] - a[i]) * (c[j] - a[j]) - (b[j] - a[j]) * (c[i] - a[i])
    return (det > 0) - (det < 0)


def _axis(a, b, c):
    for drop in (2, 1, 0):
        if _orient2(a, b, c, drop) != 0:
            return drop
    return None


def _between(p, q, x, drop) -> bool:
    return all(min(p[k], q[k]) <= x[k] <= max(p[k], q[k]) for k in range(3) if k != drop)


def _segments_meet_2d(p, q, r, s, drop) -> bool:
    o1, o2, o3, o4 = _orient2(p, q, r, drop), _orient2(p, q, s, drop), _orient2(r, s, p, drop), _orient2(r, s, q, drop)
    if o1 * o2 < 0 and o3 * o4 < 0:
        return True
    return any(
        o == 0 and _between(a, b, x, drop)
        for o, a, b, x in ((o1, p, q, r), (o2, p, q, s), (o3, r, s, p), (o4, r, s, q))
    )


def _in_triangle_2d(x, a, b, c, drop) -> bool:
    s = (_orient2(a, b, x, drop), _orient2(b, c, x, drop), _orient2(c, a, x, drop))
    return not (min(s) < 0 < max(s))


def _segment_meets_triangle(u, v, a, b, c, drop) -> bool:
    ou, ov = _orient3(a, b, c, u), _orient3(a, b, c, v)
    if ou * ov > 0:
        return False
    if ou == 0 and ov == 0:
        if _in_triangle_2d(u, a, b, c, drop) or _in_triangle_2d(v, a, b, c, drop):
            return True
        return any(_segments_meet_2d(u, v, p, q, drop) for p, q in ((a, b), (b, c), (c, a)))
    s = (_orient3(u, v, a, b), _orient3(u, v, b, c), _orient3(u, v, c, a))
    return not (min(s) < 0 < max(s))


def _faces_meet(F, G, f, g, axis_f, axis_g) -> bool:
    common = [(i, j) for i in range(3) for j in range(3) if f[i] == g[j]]
    if len(common) == 3:
        return True
    if len(common) == 2:
        (i0, j0), (i1, j1) = common
        cf, cg = 3 - i0 - i1, 3 - j0 - j1
        if _orient3(F[0], F[1], F[2], G[cg]) != 0:
            return False
        return _orient2(F[i0], F[i1], F[cf], axis_f) == _orient2(F[i0], F[i1], G[cg], axis_f)
    if len(common) == 1:
        ((s, t),) = common
        return _segment_meets_triangle(F[(s + 1) % 3], F[(s + 2) % 3], *G, axis_g) or _segment_meets_triangle(
            G[(t + 1) % 3], G[(t + 2) % 3], *F, axis_f
        )
    for k in range(3):
        if _segment_meets_triangle(F[k], F[(k + 1) % 3], *G, axis_g):
            return True
        if _segment_meets_triangle(G[k], G[(k + 1) % 3], *F, axis_f):
            return True
    return False


def reference_pairs(vertices, faces, candidates=None) -> np.ndarray:
    """The intersecting pairs by the rules of the module docstring in rational arithmetic (every pair, or the
    ``(P, 2)`` candidates): slow, exact, the tests' reference."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    pts = [tuple(Fraction(float(x)) for x in row) for row in np.asarray(vertices, dtype=np.float64).reshape(-1, 3)]
    tri = [tuple(pts[k] for k in row) for row in f.tolist()]
    axis = [None if len(set(row)) < 3 else _axis(*t) for row, t in zip(f.tolist(), tri)]
    if candidates is None:
        candidates = [(i, j) for i in range(len(f)) for j in range(i + 1, len(f))]
    out = []
    for i, j in np.asarray(candidates, dtype=np.int64).reshape(-1, 2).tolist():
        if axis[i] is None or axis[j] is None:
            continue
        if _faces_meet(tri[i], tri[j], f[i].tolist(), f[j].tolist(), axis[i], axis[j]):
            out.append((min(i, j), max(i, j)))
    pairs = np.array(sorted(set(out)), dtype=np.int64).reshape(-1, 2)
    return pairs


def _python_pairs(v: np.ndarray, f: np.ndarray, query) -> np.ndarray:
    """Candidates by overlapping bounding boxes (a sweep along x), then :func:`reference_pairs`."""
    if len(f) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    tri = v[f]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    order = np.argsort(lo[:, 0], kind="stable")
    cand = []
    for a_pos, a in enumerate(order.tolist()):
        for b in order[a_pos + 1 :].tolist():
            if lo[b, 0] > hi[a, 0]:
                break
            if (lo[a] <= hi[b]).all() and (lo[b] <= hi[a]).all() and (query is None or query[a] or query[b]):
                cand.append((a, b))
    return reference_pairs(v, f, cand)
