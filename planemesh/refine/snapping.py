"""Snapping what no refined patch took onto the planes: leftovers, creases and flaps.

- **Leftovers**: assigned vertices no refined patch took (patches skipped, faces shed by repairs)
  move onto their plane in place, where that flips or collapses none of their faces and makes no face
  pass through another (else they stay).
- **Creases**: unassigned vertices between two or three planes (where a wall meets the floor, a
  room's corner) move onto the planes' common line or point, within the planes' tolerances.
- **Flaps**: small unassigned islands at open borders of the mesh, bordered by one plane, within
  three times its tolerance of it (the curled edge of a scan), move onto that plane.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..intersections import guard_pairs
from ..topology import build_topology, face_normals, gather_rows
from .guards import corner_count, rows_differ, spoiled_faces
from .islands import island_planes
from .stitch import moved_positions

__all__ = [
    "onto_planes",
    "snap_leftovers",
    "unsnap_crossings",
    "leftover_targets",
    "crease_targets",
    "crease_points",
    "snap_crease_rows",
]


def onto_planes(points: np.ndarray, eq: np.ndarray) -> np.ndarray:
    """Each of the (N, 3) points projected onto its own plane, the matching row of (N, 4) ``eq``."""
    return points - (np.einsum("ij,ij->i", points, eq[:, :3]) + eq[:, 3])[:, None] * eq[:, :3]


def snap_leftovers(vertices, faces, pairs, vertex_plane, planes, scale2: float, extra=None, rounds: int = 20,
                   along_rays: bool = False):  # fmt: skip
    """Move assigned vertices that no refined patch took (skipped patches, faces shed by repairs)
    onto their plane, in place, where that flips or collapses none of their faces.

    A vertex that cannot go all the way stays where it is.  (A part of the way would keep a flat region flat
    but tilt it: the terraces of a depth frame, exactly flat in camera coordinates, would become tilted flat
    patches whose faces floating-point clients see crossing each other by rounding; see
    :mod:`~planemesh.refine.bowl`.)

    ``extra = (ids, targets)``: more vertices to move the same way, to targets of their own
    (creases: :func:`crease_targets`); they keep no plane label.

    ``along_rays``: onto the plane along the vertex's ray from the origin (a depth sensor's frame), where
    its ray meets the plane steeply enough (:meth:`~planemesh.planes.Plane.project_along_rays`).

    Returns ``(ids, positions, plane)`` for :func:`stitch_patches` (plane -1 for the extra ones).
    """
    pos = moved_positions(vertices, pairs)
    removed = np.zeros(len(faces), dtype=bool)
    for p, _ in pairs:
        removed[p.face_ids] = True
    moved = rows_differ(pos, vertices)
    kept = faces[~removed]
    used = np.zeros(len(vertices), dtype=bool)
    used[kept.ravel()] = True
    cand = np.flatnonzero((vertex_plane >= 0) & ~moved & used)
    eq = planes.as_array()
    k = vertex_plane[cand]
    if along_rays:
        target = np.empty((len(cand), 3))
        for j in np.unique(k).tolist():
            at = np.flatnonzero(k == j)
            target[at] = planes.planes[j].project_along_rays(vertices[cand[at]])
    else:
        target = onto_planes(vertices[cand], eq[k])
    if extra is not None and len(extra[0]):
        ok = ~moved[extra[0]] & used[extra[0]] & (vertex_plane[extra[0]] < 0)
        cand = np.r_[cand, extra[0][ok]]
        target = np.vstack([target, extra[1][ok]])
        k = np.r_[k, np.full(int(ok.sum()), -1, dtype=np.int64)]
    if cand.size == 0:
        return None
    in_cand = np.zeros(len(vertices), dtype=bool)
    in_cand[cand] = True
    touch = kept[corner_count(in_cand, kept) > 0]
    # the trials move only the candidates, and only the faces around them are measured: on their own
    # vertices (every candidate is one of them), with the faces' normals before worked out once
    tv = np.unique(touch)
    touch_l, cand_l = np.searchsorted(tv, touch), np.searchsorted(tv, cand)
    v_l, pos_l = vertices[tv], pos[tv]
    n_old = face_normals(v_l, touch_l)
    active = np.ones(cand.size, dtype=bool)
    for _ in range(rounds):
        trial = pos_l.copy()
        trial[cand_l[active]] = target[active]
        bad = spoiled_faces(v_l, trial, touch_l, scale2, n_old=n_old)
        if not bad.any():
            break
        offenders = np.isin(cand, touch[bad].ravel())
        if not (offenders & active).any():
            return None
        active &= ~offenders
    else:
        return None
    if not active.any():
        return None
    return cand[active], target[active], k[active]


def revert_crossings(v: np.ndarray, faces: np.ndarray, home: np.ndarray, active: np.ndarray, rounds: int = 16) -> int:
    """Send home (``v[i] = home[i]``, in place) the ``active`` vertices of faces that pass through another face
    (:mod:`planemesh.intersections`), round after round until no face at an active vertex crosses one (where
    ``home`` is free of crossings but the input's own, that is the bound).  Returns how many went home."""
    back = 0
    active &= rows_differ(v, home)  # a vertex that did not move changes no face
    interest = corner_count(active, faces) > 0
    for _ in range(rounds):
        now = guard_pairs(v, faces, faces_of_interest=interest)
        live = corner_count(active, faces[now.ravel()]).reshape(-1, 2).max(axis=1) > 0 if now.size else []
        now = now[live] if now.size else now  # a pair of faces both home is the input's own
        if now.size == 0:
            return back
        corners = faces[now.ravel()].ravel()
        corners = np.unique(corners[active[corners]])
        v[corners] = home[corners]
        active[corners] = False
        back += corners.size
        # only faces at the vertices that went home changed: a crossing now involves one of them
        went = np.zeros(len(v), dtype=bool)
        went[corners] = True
        interest = corner_count(went, faces) > 0
    interest = corner_count(active, faces) > 0
    rest = np.unique(faces[interest].ravel())  # not settled: every active vertex of the faces in question
    rest = rest[active[rest]]
    v[rest] = home[rest]
    active[rest] = False
    return back + rest.size


def unsnap_crossings(stitched, input_vertices: np.ndarray, snapped, rounds: int = 16):
    """Put back where they were the snapped vertices (:func:`snap_leftovers`) whose faces would pass through
    another face: a pair of faces at snapped vertices that intersects (:mod:`planemesh.intersections`) sends
    the snapped corners of both home, round after round until none is left (the mesh before the snapping,
    where a pair of faces that both stayed is the input's own, is the bound).  Returns ``(stitched, vertices
    put back)``.
    """
    if snapped is None or not len(snapped[0]):
        return stitched, 0
    src = stitched.vertex_source
    where = np.full(len(input_vertices), -1, dtype=np.int64)
    where[src[src >= 0]] = np.flatnonzero(src >= 0)
    s = where[snapped[0]]
    s = s[s >= 0]
    v, f = stitched.vertices.copy(), stitched.faces
    home = v.copy()
    home[s] = input_vertices[src[s]]
    active = np.zeros(len(v), dtype=bool)
    active[s] = True
    back = revert_crossings(v, f, home, active, rounds)
    if back == 0:
        return stitched, 0
    vp = stitched.vertex_plane.copy()
    vp[rows_differ(v, stitched.vertices)] = -1
    return dataclasses.replace(stitched, vertices=v, vertex_plane=vp), back


def leftover_targets(vertices, topology, assignment, planes, config):
    """Unassigned vertices to move with the leftovers: ``(ids, targets)`` of the creases
    (:func:`crease_targets`, with ``config.snap_creases``) and of the curled flaps at open
    borders of the mesh, small unassigned islands bordered by one plane only and within three times
    its tolerance (a curl grows towards the border), which go onto that plane (with
    ``config.snap_flaps``)."""
    ids, targets = [np.zeros(0, dtype=np.int64)], [np.zeros((0, 3))]
    label, surfaces = assignment.vertex_plane, assignment.surfaces
    if config.snap_creases:
        i, t = crease_targets(vertices, topology, label, planes, surfaces)
        ids.append(i)
        targets.append(t)
    if config.snap_flaps and config.max_island_vertices > 0:
        eq = planes.as_array()
        i, k = island_planes(vertices, topology, label, surfaces, config, open_border=True, reach=3.0)
        ids.append(i)
        targets.append(onto_planes(vertices[i], eq[k]))
    return np.concatenate(ids), np.vstack(targets)


def crease_targets(vertices, topology, vertex_plane, planes, surfaces, min_angle_deg: float = 20.0):
    """Unassigned vertices between two or three planes (the crease where a wall meets the floor, a
    room's corner): the nearest point of the planes' common line (or point), where the vertex is
    within each plane's tolerance of its surface (:class:`planemesh.refine.drift.PlaneSurfaces`) and the
    move no longer than the planes' drift there plus their tolerance.  Returns ``(ids, targets)``.

    Their neighbours went onto the planes; moving them onto the crease keeps the corner sharp
    instead of leaving a bevel of noise.
    """
    free = np.flatnonzero((vertex_plane < 0) & (topology.vertex_face_count > 0))
    if free.size == 0 or len(planes) < 2:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    nb, row = gather_rows(topology.adjacency, free)
    lab = vertex_plane[nb]
    on = lab >= 0
    pair = np.unique(row[on] * np.int64(len(planes)) + lab[on])  # (vertex row, plane), each once
    r_, k_ = pair // len(planes), pair % len(planes)
    count = np.bincount(r_, minlength=free.size)
    ids, targets = [], []
    starts = np.r_[0, np.cumsum(count)[:-1]]
    for n_planes in (2, 3):
        rows = np.flatnonzero(count == n_planes)
        if rows.size == 0:
            continue
        ks = k_[starts[rows][:, None] + np.arange(n_planes)]  # (R, n) plane indices
        sel, x = crease_points(vertices[free[rows]], ks, planes.as_array(), surfaces, min_angle_deg)
        ids.append(free[rows[sel]])
        targets.append(x)
    if not ids:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    return np.concatenate(ids), np.vstack(targets)


def crease_points(points: np.ndarray, ks: np.ndarray, equations: np.ndarray, surfaces, min_angle_deg: float = 20.0):
    """The nearest point of the common line (two planes) or point (three) of each row's planes ``ks``
    (R, n), for the rows whose planes meet at ``min_angle_deg`` or more, whose point lies within each
    plane's tolerance of its surface (:class:`planemesh.refine.drift.PlaneSurfaces`), and whose move is no
    longer than the planes' drift there plus their tolerance.  Returns ``(rows, targets)``."""
    n = ks.shape[1]
    normals, offsets = equations[ks, :3], equations[ks, 3]
    # nearest point on the intersection: x = p - N^T (N N^T)^-1 (N p + d)
    gram = np.einsum("rik,rjk->rij", normals, normals)
    resid = np.einsum("rik,rk->ri", normals, points) + offsets
    iu = np.triu_indices(n, 1)
    off = np.abs(gram[:, iu[0], iu[1]]).max(axis=1)
    good = np.flatnonzero((off < math.cos(math.radians(min_angle_deg))) & (np.linalg.det(gram) > 1e-6))
    if good.size == 0:
        return good, np.zeros((0, 3))
    coef = np.linalg.solve(gram[good], resid[good][:, :, None])[:, :, 0]
    x = points[good] - np.einsum("rik,ri->rk", normals[good], coef)
    kg, pg = ks[good], points[good]
    flat_p = np.repeat(pg, n, axis=0)
    tol = surfaces.tolerance[kg]
    to_surface = surfaces.distance(flat_p, kg.ravel()).reshape(kg.shape)
    drift = np.abs(surfaces.offset(flat_p, kg.ravel())).reshape(kg.shape)
    close = np.all(to_surface <= tol, axis=1)
    close &= np.linalg.norm(x - pg, axis=1) <= (tol + drift).min(axis=1)
    return good[close], x[close]


def snap_crease_rows(v, faces, member, frozen, eq, surfaces, scale: float, min_angle_deg: float = 20.0):
    """Move the vertices of plane A next to vertices of plane B onto the line A∩B (or the corner of three
    planes) where they lie within B's tolerance and no face of ``faces`` flips (the crisp creases of
    :mod:`~planemesh.refine.concise`) and no face passes through another; only the vertices of the lower-index
    plane of a pair move.  ``member``:
    the (N, 3) planes each vertex lies on (-1 padded); ``frozen`` vertices stay; ``v`` is changed in
    place.  Returns ``(ids that moved, how far each moved)``."""
    n = len(v)
    none = np.zeros(0, dtype=np.int64), np.zeros(0)
    topo = build_topology(n, faces)
    e = topo.edges
    a, b = np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]]
    mem = member
    ok = (mem[a, 0] >= 0) & ~frozen[a]
    a, b = a[ok], b[ok]
    pu, pq = [], []
    for j in range(3):
        q = mem[b, j]
        other = (q >= 0) & ~(mem[a] == q[:, None]).any(axis=1)
        pu.append(a[other])
        pq.append(q[other])
    pu, pq = np.concatenate(pu), np.concatenate(pq)
    if pu.size == 0:
        return none
    k = np.int64(len(eq))
    qk = np.unique(pu * k + pq)
    qu, qq = qk // k, qk % k
    min_q = np.full(n, k)
    np.minimum.at(min_q, qu, qq)
    own = mem[:, 0]  # sorted: the lowest own plane
    # all planes of the crease: own and the neighbours'
    pairs = [qk]
    for j in range(3):
        has = np.flatnonzero((mem[:, j] >= 0) & (min_q < k))
        pairs.append(has * k + mem[has, j])
    tk = np.unique(np.concatenate(pairs))
    tu, tp = tk // k, tk % k
    count = np.bincount(tu, minlength=n)
    starts = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(count, out=starts[1:])
    ids, targets = [], []
    for m in (2, 3):
        rows = np.flatnonzero((count == m) & (own >= 0) & (own < min_q))
        if rows.size == 0:
            continue
        ks = tp[starts[rows][:, None] + np.arange(m)]
        sel, x = crease_points(v[rows], ks, eq, surfaces, min_angle_deg)
        ids.append(rows[sel])
        targets.append(x)
    if not ids:
        return none
    ids, targets = np.concatenate(ids), np.vstack(targets)
    active = np.ones(ids.size, dtype=bool)
    mask = np.zeros(n, dtype=bool)
    mask[ids] = True
    touch = faces[mask[faces].any(axis=1)]
    before = v.copy()
    for _ in range(20):
        trial = before.copy()
        trial[ids[active]] = targets[active]
        bad = spoiled_faces(before, trial, touch, scale * scale)
        if not bad.any():
            break
        active &= ~np.isin(ids, touch[bad].ravel())
    else:
        return none
    moved, where = ids[active], targets[active]
    v[moved] = where
    going = np.zeros(n, dtype=bool)
    going[moved] = True
    if revert_crossings(v, faces, before, going):  # a move that would make faces cross stays undone
        moved, where = moved[going[moved]], where[going[moved]]
    return moved, np.linalg.norm(where - before[moved], axis=1)
