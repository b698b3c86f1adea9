"""Guards of the repair loop: which refined patches would spoil the faces around them.

Moving a patch's boundary vertices onto its plane must not flip or collapse a face outside the
patch (:class:`FlipGuard`), and the new faces must not make an edge non-manifold
(:class:`EdgeGuard`).  Both look again, round after round, only at what changed since the last
round, which :class:`PatchTracker` keeps.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..intersections import guard_pairs
from ..native import corner_counts_kernel, select_faces_kernel
from ..topology import face_normals, half_edges
from .stitch import moved_positions, spliced_faces

__all__ = [
    "PatchTracker",
    "FlipGuard",
    "EdgeGuard",
    "IntersectionGuard",
    "collapses_clear",
    "collapsed_faces",
    "crossed_by_stage",
    "spoiled_faces",
    "rows_differ",
    "corner_count",
    "faces_with_corners",
]


def spoiled_faces(before: np.ndarray, after: np.ndarray, faces: np.ndarray, scale2: float, n_old=None) -> np.ndarray:
    """(F,) mask of faces that flip or collapse when their vertices move from ``before`` to ``after``.

    Faces already degenerate before the move are never blamed; ``scale2`` is the squared size of the
    mesh, against which "degenerate" is measured; ``n_old``: the faces' normals before, if known.
    """
    n_old = face_normals(before, faces) if n_old is None else n_old
    n_new = face_normals(after, faces)
    old_ok = np.linalg.norm(n_old, axis=1) > 1e-12 * scale2
    flipped = np.einsum("ij,ij->i", n_old, n_new) <= 0
    return old_ok & (flipped | (np.linalg.norm(n_new, axis=1) <= 1e-12 * scale2))


def rows_differ(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) bool: rows of two (N, 3) arrays that differ (column by column: ``any(axis=1)`` on a
    narrow array is several times slower)."""
    return (a[:, 0] != b[:, 0]) | (a[:, 1] != b[:, 1]) | (a[:, 2] != b[:, 2])


_NATIVE_FACES = 50_000  # from this many faces the compiled loops beat numpy's gathers and their set-up


def corner_count(mask: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) int8: how many of each face's three vertices are in ``mask`` (bool)."""
    if len(faces) >= _NATIVE_FACES and mask.dtype == bool and faces.dtype == np.int64:
        kernel = corner_counts_kernel()
        if kernel is not None:
            out = np.empty(len(faces), dtype=np.int8)
            m = np.ascontiguousarray(mask).view(np.uint8)
            if kernel(len(faces), len(mask), np.ascontiguousarray(faces), m, out) == 0:
                return out
    return mask[faces[:, 0]].astype(np.int8) + mask[faces[:, 1]] + mask[faces[:, 2]]


def faces_with_corners(faces: np.ndarray, mask: np.ndarray, at_least: int, skip=None, also=None) -> np.ndarray:
    """Ids of the faces with at least ``at_least`` of their vertices in ``mask`` (or marked in ``also``),
    less those marked in ``skip`` (both (F,) bool or None): one compiled pass over a large mesh."""
    sizes_ok = all(a is None or len(a) == len(faces) for a in (skip, also))
    if len(faces) >= _NATIVE_FACES and mask.dtype == bool and faces.dtype == np.int64 and sizes_ok:
        kernel = select_faces_kernel()
        if kernel is not None:
            out = np.empty(len(faces), dtype=np.int64)
            flags = [None if a is None else np.ascontiguousarray(a, dtype=bool) for a in (skip, also)]
            ptrs = [None if a is None else a.view(np.uint8) for a in flags]
            m = np.ascontiguousarray(mask).view(np.uint8)
            count = kernel(len(faces), len(mask), np.ascontiguousarray(faces), m, at_least, *ptrs, out)
            if count >= 0:
                return out[:count].copy()
    pick = corner_count(mask, faces) >= at_least
    if also is not None:
        pick |= also
    if skip is not None:
        pick &= ~skip
    return np.flatnonzero(pick)


class PatchTracker:
    """The refined patches of the previous round, to tell which came and which went since.

    After :meth:`update`: ``fresh`` and ``gone`` list the (patch, tri) that came and went,
    ``removed`` marks the faces some current patch replaces, ``returned`` those no patch
    replaces any more.  The repair guards read it; whoever calls them updates it first.
    """

    def __init__(self, n_faces: int):
        self.known: dict[int, tuple] = {}
        self.removed = np.zeros(n_faces, dtype=bool)
        self.returned = np.zeros(n_faces, dtype=bool)
        self.fresh: list = []
        self.gone: list = []

    def update(self, results) -> None:
        current = {id(t): (p, t) for p, t, *_ in results}
        self.gone = [self.known.pop(k) for k in [k for k in self.known if k not in current]]
        self.fresh = [current[k] for k in current if k not in self.known]
        before = self.removed.copy()
        for p, _ in self.gone:
            self.removed[p.face_ids] = False
        for p, _ in self.fresh:
            self.removed[p.face_ids] = True
        self.returned = before & ~self.removed
        self.known.update((id(t), (p, t)) for p, t in self.fresh)


class FlipGuard:
    """Finds refined patches whose moved boundary would flip or collapse an untouched face.

    It is called once per repair round, and only looks again at faces whose state can have
    changed since the last call: faces touching a boundary vertex of a patch that came or went,
    and faces no patch replaces any more.  Every other face was checked before with the same
    positions.
    """

    def __init__(self, vertices, faces, face_normal, track: PatchTracker):
        self.vertices, self.faces, self.face_normal = vertices, faces, face_normal
        self.scale2 = float(np.ptp(vertices, axis=0).max()) ** 2 if len(vertices) else 0.0
        self.pos = np.array(vertices, dtype=np.float64, copy=True)
        self.proj = self.pos.copy()  # each boundary vertex's place on its plane (the same from every patch)
        self.movers = np.zeros(len(vertices), dtype=np.int64)  # current patches moving each vertex
        self.pinners = np.zeros(len(vertices), dtype=np.int64)  # current patches keeping it in place
        self.track = track

    def hits(self, results) -> dict[int, np.ndarray]:
        """{index into results: offending vertex ids}; the tracker must have seen ``results``."""
        vertices, faces = self.vertices, self.faces
        changed = np.zeros(len(vertices), dtype=bool)
        for sign, group in ((-1, self.track.gone), (1, self.track.fresh)):
            for _, t in group:
                b = t.boundary_vertex_ids
                pin = np.zeros(b.size, dtype=bool) if t.pinned is None else t.pinned
                self.movers[b[~pin]] += sign
                self.pinners[b[pin]] += sign
                if sign > 0:
                    self.proj[b[~pin]] = t.boundary_points[~pin]
                changed[b] = True
        moved = (self.movers > 0) & (self.pinners == 0)
        at = np.flatnonzero(changed)
        self.pos[at] = np.where(moved[at, None], self.proj[at], vertices[at])
        removed = self.track.removed
        cand = faces_with_corners(faces, changed, 1, skip=removed, also=self.track.returned)
        cand = cand[corner_count(moved, faces[cand]) > 0]
        if cand.size == 0:
            return {}
        f = faces[cand]
        bad = spoiled_faces(vertices, self.pos, f, self.scale2, n_old=self.face_normal[cand])
        if not bad.any():
            return {}
        bad_v = np.zeros(len(vertices), dtype=bool)
        bad_v[f[bad].ravel()] = True
        bad_v &= moved
        hit = {}
        for i, (_p, t, *_) in enumerate(results):
            b = t.boundary_vertex_ids
            mine = b[bad_v[b]]
            if mine.size:
                hit[i] = np.unique(mine)
        return hit


class EdgeGuard:
    """Finds refined patches whose new faces would make an edge non-manifold.

    A constrained triangulation may add a chord between two boundary vertices that an untouched
    face (or another patch's new faces) already joins; the edge would then carry three or more
    faces.  Only an edge between two kept boundary vertices can gain a third face (grid vertices
    are new, and each patch's own triangulation is manifold), and after the first call only an edge
    whose faces changed: both its ends are then boundary vertices of a patch that came, or vertices
    of faces no patch replaces any more.  So each call counts faces on those edges only.
    """

    def __init__(self, n_vertices: int, faces, track: PatchTracker):
        self.n = np.int64(max(n_vertices, 1))
        self.faces = faces
        self.track = track

    def hits(self, results) -> dict[int, np.ndarray]:
        """{index into results: the clashing chord's vertices}; the tracker must have seen ``results``."""
        n, faces = self.n, self.faces
        removed = self.track.removed
        hot = np.zeros(int(n), dtype=bool)  # vertices whose edges may have gained a face
        for _, t in self.track.fresh:
            hot[t.boundary_vertex_ids] = True
        hot[faces[self.track.returned].ravel()] = True
        if not results or not hot.any():
            return {}
        rows = [i for i, (_p, t, *_) in enumerate(results) if hot[t.boundary_vertex_ids].any()]
        mine = [results[i] for i in rows]
        new_f = np.vstack(spliced_faces(mine, int(n))) if mine else np.zeros((0, 3), dtype=np.int64)
        new_owner = np.concatenate([np.full(len(results[i][1].faces), i, dtype=np.int64) for i in rows] or [[]])
        in_b = np.zeros(int(n) + sum(len(t.grid_points) for _, t, *_ in mine), dtype=bool)
        in_b[: int(n)] = hot
        take_new = corner_count(in_b, new_f) >= 2
        new_f, new_owner = new_f[take_new], new_owner[take_new].astype(np.int64)
        old_f = faces[faces_with_corners(faces, hot, 2, skip=removed)]
        all_f = np.vstack([old_f, new_f])
        is_new = np.r_[np.zeros(len(old_f), bool), np.ones(len(new_f), bool)]
        he = half_edges(all_f)
        he_ok = in_b[he[:, 0]] & in_b[he[:, 1]]
        he, he_new = he[he_ok], np.repeat(is_new, 3)[he_ok]
        he_row = np.repeat(np.arange(len(all_f)), 3)[he_ok]
        key = np.minimum(he[:, 0], he[:, 1]) * n + np.maximum(he[:, 0], he[:, 1])
        uniq, inv, count = np.unique(key, return_inverse=True, return_counts=True)
        from_new = np.zeros(uniq.size, dtype=bool)
        from_new[inv[he_new]] = True
        bad_edge = (count > 2) & from_new
        if not bad_edge.any():
            return {}
        he_bad = bad_edge[inv] & he_new
        owner_rows = he_row[he_bad] - len(old_f)
        hit: dict[int, list] = {}
        for r, e in zip(new_owner[owner_rows], he[he_bad]):
            hit.setdefault(int(r), []).extend(int(x) for x in e if x < n)
        return {i: np.unique(np.asarray(v, dtype=np.int64)) for i, v in hit.items()}


class IntersectionGuard:
    """Finds refined patches whose new faces, or the untouched faces their moved boundary carries, would pass
    through another face (:mod:`planemesh.intersections`: exact, touching and coplanar overlap included).

    It runs after :class:`FlipGuard` in each repair round, on the positions that guard settled (boundary
    vertices on their plane unless pinned; without one, :func:`~planemesh.refine.stitch.moved_positions`), and
    tests only what can have changed since the last round: the new faces of patches that came, faces at
    vertices that moved, and faces no patch replaces any more, against every face around them.  A pair of untouched faces whose vertices all stay where they were is
    the input's own and never blamed.  The hit vertices of a patch are where to shrink it: its moved
    boundary vertices in a blamed untouched face, and for a blamed new face its boundary corners, or the
    patch's input vertex nearest to it where it has none.
    """

    def __init__(self, vertices, faces, track: PatchTracker, flip_guard: FlipGuard | None = None):
        self.vertices, self.faces, self.track, self.flip = vertices, faces, track, flip_guard
        self.last = np.array(vertices, dtype=np.float64, copy=True)
        self.first = True

    def hits(self, results) -> dict[int, np.ndarray]:
        """{index into results: vertex ids to shrink around}; the tracker and the flip guard must have seen
        ``results``."""
        vertices, faces, track = self.vertices, self.faces, self.track
        n = len(vertices)
        pos = self.flip.pos if self.flip is not None else moved_positions(vertices, results)
        changed = rows_differ(pos, self.last)
        self.last = pos.copy()
        if not results:
            self.first = False
            return {}
        moved = rows_differ(pos, vertices)
        kept_ids = np.flatnonzero(~track.removed)
        new_f = spliced_faces(results, n)
        owner = np.concatenate([np.full(len(x), i, dtype=np.int64) for i, x in enumerate(new_f)])
        grid = [t.grid_points for _, t, *_ in results]
        all_v = np.vstack([pos, *grid])
        all_f = np.vstack([faces[kept_ids], *new_f])
        n_kept = kept_ids.size
        # what to test: everything new the first time; then the faces of patches that came, faces at vertices
        # whose place changed, faces back from a patch that went
        fresh = {id(t) for _, t in track.fresh}
        interest = np.zeros(len(all_f), dtype=bool)
        if self.first:
            interest[n_kept:] = True
        else:
            is_fresh = np.array([id(t) in fresh for _, t, *_ in results], dtype=bool)
            interest[n_kept:] = is_fresh[owner]
            interest[:n_kept] |= track.returned[kept_ids]
        self.first = False
        ch = np.zeros(len(all_v), dtype=bool)
        ch[:n] = changed
        interest |= corner_count(ch, all_f) > 0
        if not interest.any():
            return {}
        pairs = guard_pairs(all_v, all_f, faces_of_interest=interest)
        if pairs.size == 0:
            return {}
        mv = np.zeros(len(all_v), dtype=bool)
        mv[:n] = moved
        still = np.zeros(len(all_f), dtype=bool)  # untouched faces whose vertices stay: as in the input
        still[:n_kept] = corner_count(mv, all_f[:n_kept]) == 0
        pairs = pairs[~(still[pairs[:, 0]] & still[pairs[:, 1]])]
        if pairs.size == 0:
            return {}
        bad = np.unique(pairs.ravel())
        return self._blame(results, all_v, all_f, bad[bad >= n_kept], bad[bad < n_kept], owner, n_kept, moved)

    def _blame(self, results, all_v, all_f, bad_new, bad_kept, owner, n_kept, moved):
        n = len(self.vertices)
        hit: dict[int, list] = {}
        if bad_kept.size:
            # moved corners of blamed untouched faces: shrink every patch that moves them
            mv_ids = np.zeros(n, dtype=bool)
            corners = all_f[bad_kept].ravel()
            mv_ids[corners[moved[corners]]] = True
            for i, (_p, t, *_) in enumerate(results):
                b = t.boundary_vertex_ids
                mine = b[mv_ids[b]]
                if mine.size:
                    hit.setdefault(i, []).append(mine)
        for i in np.unique(owner[bad_new - n_kept]).tolist():
            rows = bad_new[owner[bad_new - n_kept] == i]
            f = all_f[rows]
            corners = f[f < n]
            hit.setdefault(i, []).append(corners)
            lone = rows[(f >= n).all(axis=1)]
            if lone.size:  # faces of grid vertices only: the patch's input vertices nearest to them
                patch = results[i][0]
                ids = np.r_[patch.boundary_vertex_ids, patch.interior_vertex_ids]
                _, near = cKDTree(self.vertices[ids]).query(all_v[all_f[lone]].mean(axis=1))
                hit[i].append(ids[np.atleast_1d(near)])
        return {i: np.unique(np.concatenate(v)) for i, v in hit.items()}


def collapsed_faces(faces: np.ndarray, target: np.ndarray):
    """``faces`` after half-edge collapses u -> ``target[u]`` (-1: the vertex stays): ``(has_u (F, 3) corners
    that collapse, moved (F, 3) the faces after, touched (F,) faces that change, gone (F,) faces that vanish)``."""
    has_u = target[faces] >= 0
    moved = np.where(has_u, target[faces], faces)
    touched = has_u.any(axis=1)
    gone = touched & ((moved[:, 0] == moved[:, 1]) | (moved[:, 1] == moved[:, 2]) | (moved[:, 0] == moved[:, 2]))
    return has_u, moved, touched, gone


def collapses_clear(v, all_faces, alive, live, u, w) -> np.ndarray:
    """(U,) bool: which of the independent half-edge collapses u -> w (independent: their fans are disjoint)
    make no new face pass through another.  ``all_faces`` (F, 3) with ``alive`` (F,) is the mesh, ``live``
    the rows that hold every fan of a collapsing vertex (the concise seams' numpy path, the twin of the
    collapse kernel's own check)."""
    faces = all_faces[live]
    target = np.full(len(v), -1, dtype=np.int64)
    target[u] = w
    has_u, moved, touched, gone = collapsed_faces(faces, target)
    after = all_faces.copy()
    after[live] = moved
    keep_row = alive.copy()
    keep_row[live[gone]] = False
    rows = np.flatnonzero(keep_row)
    interest = np.zeros(len(after), dtype=bool)
    interest[live[touched & ~gone]] = True
    pairs = guard_pairs(v, after[rows], faces_of_interest=interest[rows])
    if pairs.size == 0:
        return np.ones(u.size, dtype=bool)
    hot = np.isin(live, rows[pairs.ravel()])  # this round's rows of the crossing faces
    return ~np.isin(u, faces[hot][has_u[hot]])


def crossed_by_stage(before, after, kept_v, kept_f):
    """The vertices (a (N,) bool mask, in ``before``'s ids) of the faces of ``after`` that a stage changed and
    that pass through another face, or None where none does.  ``after`` keeps a subset of ``before``'s
    vertices and faces, ``kept_v`` and ``kept_f`` their ids there; a face is the stage's where its corners
    changed or moved."""
    old = before.faces[kept_f]
    changed = (kept_v[after.faces] != old).any(axis=1)
    changed |= rows_differ(after.vertices, before.vertices[kept_v])[after.faces].any(axis=1)
    pairs = guard_pairs(after.vertices, after.faces, faces_of_interest=changed)
    if pairs.size == 0:
        return None
    hot = np.zeros(len(before.vertices), dtype=bool)
    hot[np.r_[kept_v[after.faces[pairs.ravel()]].ravel(), old[pairs.ravel()].ravel()]] = True
    return hot
