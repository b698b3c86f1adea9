"""Concise seams: removing the vertices a refinement leaves where planes meet each other or the rest.

Refined plane interiors are sparse, but every boundary vertex of a patch stays, and so does the
rounded band of unassigned vertices between two planes (a floor meeting a wall).  This stage runs
on the stitched mesh, after the seams of one plane are merged:

1. **Band collapse**: vertices of the seam zone (members of planes, and unassigned vertices
   within a tolerance of a nearby plane) are removed by *half-edge collapses* into a neighbour.
   Nothing moves, so planar vertices stay exactly on their planes; a vertex on planes P may only
   go into a neighbour that lies on all of P (a crease vertex slides along its line, a corner
   stays).  A collapse is taken when it flips no face (normals turn less than ``max_turn_deg``),
   makes no sliver worse than the fan had (``min_angle_deg``), keeps the link condition (no
   non-manifold edge, no pinch), moves an open border only along itself, makes no edge longer
   than the grid spacing of the planes around it, and keeps a bound on the distance to the refined
   surface (before the concise-seams stage; within a ring of an open border, to the input) both ways (the
   removed vertex's distance to the new fan, the new faces' centroids' distance to the old fan, and
   a border's new edge's distance to the removed vertex, plus what the fan had already absorbed)
   within ``tolerance``; a collapse that moves no surface (every face around the vertex on one of
   its planes) is not charged what its fan absorbed.  Ties of cost go by the vertices' distance to
   the centroid, so any numbering of the vertices gives the same result.  Collapses run one at a
   time, cheapest first, in the C kernel of :mod:`planemesh.native` (only the vertices within two
   rings of a collapse are evaluated again); without a C compiler, in vectorised rounds of
   independent vertices (no two within two rings of each other), cheapest first, under the same
   rules.  A vertex of more than ``max_fan`` faces (a hub) neither goes nor takes a collapse.
2. **Crisp creases**: a vertex on plane A next to vertices of plane B (angle at least 20°) moves
   onto the line A∩B (or the corner of three planes) where it lies within B's tolerance and no
   face flips: the faces between the two rows then lie on B exactly, and the crease is the
   planes' intersection.  Only the vertices of the lower-index plane of a pair move, so the faces
   between the rows do not collapse onto the line.
3. Band collapse again: the line is sampled where the crease allows (its ends, where a third
   surface meets it, and at the grid spacing), and the row of B that became interior goes.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..native import collapse_kernel
from ..topology import (
    build_topology,
    expand_rows,
    face_normals,
    faces_near,
    group_reduce,
    grow_rings,
    ring_min,
    triangle_normals,
    vertex_faces,
)
from .guards import collapsed_faces, collapses_clear, crossed_by_stage
from .snapping import snap_crease_rows
from .stitch import StitchedMesh
from .trimetrics import corner_min_angles, dot, fan_deviation, min_angles, point_triangle_distance, segment_distance

__all__ = ["ConciseOptions", "plane_membership", "concise_seams", "point_triangle_distance", "min_angles"]


log = logging.getLogger(__name__)

_CHUNK = 1 << 16  # candidate collapses evaluated at once


@dataclass(frozen=True)
class ConciseOptions:
    """Limits of :func:`concise_seams` (lengths absolute, in the mesh's units)."""

    tolerance: float
    spacing: np.ndarray  # (K,) longest new edge next to each plane
    band: np.ndarray  # (K,) unassigned vertices within this of plane k (near its members) may go
    cap_factor: float = 1.5
    max_turn_deg: float = 45.0
    min_angle_deg: float = 8.0
    max_rounds: int = 60
    snap_creases: bool = True
    max_fan: int = 512  # a vertex with more faces neither goes nor takes a collapse (a hostile hub)
    threads: int = 1  # the compiled kernel's evaluations in this many threads (the same collapses)


def _reach(vertices, topology, vertex_plane, n_planes: int, rings: int):
    """``(vertex, plane)`` pairs of the plane labels within ``rings`` rings of each vertex."""
    n = len(vertices)
    lab = np.flatnonzero(vertex_plane >= 0)
    if lab.size == 0 or n_planes == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    reach = sp.csr_matrix((np.ones(lab.size), (lab, vertex_plane[lab])), shape=(n, n_planes))
    adj = topology.adjacency.astype(np.float64)
    for _ in range(rings):
        reach = reach + adj @ reach
    reach = reach.tocoo()
    return reach.row.astype(np.int64), reach.col.astype(np.int64)


def plane_membership(vertices, topology, vertex_plane, equations, eps: float, rings: int = 2) -> np.ndarray:
    """(N, 3) planes each vertex lies on exactly (within ``eps``), sorted, -1 padded; candidates are
    the plane labels within ``rings`` rings (a crease vertex carries no label of its own)."""
    r, c = _reach(vertices, topology, vertex_plane, len(equations), rings)
    return _membership(vertices, r, c, equations, eps)


def _membership(vertices, r, c, equations, eps):
    out = np.full((len(vertices), 3), -1, dtype=np.int64)
    on = np.abs(np.einsum("ij,ij->i", vertices[r], equations[c, :3]) + equations[c, 3]) <= eps
    r, c = r[on], c[on]
    order = np.lexsort((c, r))
    r, c = r[order], c[order]
    if r.size == 0:
        return out
    first = np.r_[0, np.flatnonzero(np.diff(r)) + 1]
    slot = np.arange(r.size) - np.repeat(first, np.diff(np.r_[first, r.size]))
    keep = slot < 3
    out[r[keep], slot[keep]] = c[keep]
    return out


def _subset(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(C,) whether every plane of each row of ``a`` (C, 3) is in the matching row of ``b``."""
    hit = (a[:, :, None] == b[:, None, :]).any(axis=2) | (a < 0)
    return hit.all(axis=1)


@dataclass
class _Region:
    """The faces the collapses may touch (global vertex ids), and per-vertex state."""

    faces: np.ndarray  # (R, 3)
    source: np.ndarray  # (R,) input face, -1 new or changed
    alive: np.ndarray  # (R,) bool
    removable: np.ndarray  # (N,) bool
    frozen: np.ndarray  # (N,) bool: touches faces outside the region
    member: np.ndarray  # (N, 3)
    cap: np.ndarray  # (N,) longest edge a collapse of the vertex may make
    err: np.ndarray  # (N,) bound on the distance to the refined surface absorbed around the vertex
    origin: (
        np.ndarray
    )  # (N, 3) where each vertex was before the concise-seams stage (removed ones are measured from there)
    rank: np.ndarray  # (N,) order of the vertices by position (ties between collapses go by it, not by id)
    dirty: np.ndarray = None  # (N,) bool: vertices whose candidates must be evaluated again
    best_w: np.ndarray = None  # (N,) each vertex's cheapest collapse target ...
    best_cost: np.ndarray = None  # (N,) ... and its cost (inf: none)
    # the geometric part of each evaluated collapse u -> w (key u * N + w, sorted), valid while the
    # faces around u stay as they are (``stale``: they changed since)
    geo_key: np.ndarray = None
    geo_near: np.ndarray = None
    stale: np.ndarray = None
    size: float = 1.0  # the region's extent at the start (ties and "tiny" are measured by it)

    def __post_init__(self):
        n = len(self.removable)
        self.size = _extent(self.origin, self.faces)
        self.reset()
        self.best_w = np.full(n, -1, dtype=np.int64)

    def reset(self, moved: np.ndarray | None = None):
        """Evaluate every removable vertex again (planes changed); the geometry of a collapse is kept
        unless its fan has a vertex of ``moved`` (a vertex mask; None: every vertex moved)."""
        self.dirty = self.removable.copy()
        self.best_cost = np.full(len(self.removable), np.inf)
        if moved is None:
            self.stale = np.ones(len(self.removable), dtype=bool)
            self.geo_key = np.zeros(0, dtype=np.int64)
            self.geo_near = np.zeros(0)
            return
        faces = self.faces[self.alive]
        self.stale[faces[moved[faces].any(axis=1)].ravel()] = True


def _candidates(v, reg: _Region, topo, max_fan: int):
    """Directed edges (u, w) a collapse u -> w may take, by topology and planes alone, and for a
    border vertex u its other neighbour along the border (-1 for an inner one).  A vertex of more than
    ``max_fan`` faces is neither."""
    n = len(v)
    e, cnt = topo.edges, topo.edge_face_count
    n_nb = np.diff(topo.adjacency.indptr)
    open_count = np.bincount(e[cnt == 1].ravel(), minlength=n)
    bad = np.zeros(n, dtype=bool)
    bad[e[cnt > 2].ravel()] = True
    deg = topo.vertex_face_count
    bad |= deg > max_fan
    # one disk or one half-disk around the vertex
    manifold = ~bad & ((open_count == 0) & (deg == n_nb) | (open_count == 2) & (deg == n_nb - 1))
    ok_u = reg.removable & reg.dirty & manifold & ~reg.frozen & (deg > 0)
    u = np.r_[e[:, 0], e[:, 1]]
    w = np.r_[e[:, 1], e[:, 0]]
    eid = np.r_[np.arange(len(e)), np.arange(len(e))]
    keep = ok_u[u] & ~reg.frozen[w] & ~bad[w]
    u, w, eid = u[keep], w[keep], eid[keep]
    # open borders move only along themselves; an inner vertex of degree 3 would close a tetrahedron
    border = open_count[u] > 0
    keep = np.where(border, cnt[eid] == 1, (open_count[w] == 0) | (cnt[eid] == 2)) & ~(~border & (deg[u] == 3))
    u, w, eid = u[keep], w[keep], eid[keep]
    keep = _subset(reg.member[u], reg.member[w])
    u, w, eid = u[keep], w[keep], eid[keep]
    # link condition: u and w share exactly the neighbours opposite their common edge
    adj = topo.adjacency
    owner, pos = expand_rows(adj.indptr, u)
    x = adj.indices[pos]
    ekey = e[:, 0] * np.int64(n) + e[:, 1]
    a, b = np.minimum(x, w[owner]), np.maximum(x, w[owner])
    key = a * np.int64(n) + b
    at = np.minimum(np.searchsorted(ekey, key), len(ekey) - 1)
    common = np.bincount(owner, weights=(ekey[at] == key) & (x != w[owner]), minlength=u.size)
    keep = common == cnt[eid]
    u, w = u[keep], w[keep]
    # a border vertex's other border neighbour (its two border edges: the one it collapses along and this)
    be = e[cnt == 1]
    nb_sum = np.bincount(be.ravel(), weights=be[:, ::-1].ravel(), minlength=n).astype(np.int64)
    other = np.where(open_count[u] > 0, nb_sum[u] - w, -1)
    return u, w, other


def _evaluate(v, faces, reg: _Region, u, w, x, opts: ConciseOptions, ring, scale: float):
    """Cost of each candidate collapse (inf where it is not allowed): the error its fan absorbed
    already plus its distance to the refined surface (:func:`_geometry`).  ``ring``:
    :func:`~planemesh.topology.vertex_faces` of ``faces``; ``scale``: the size of their vertices.  The
    geometric part of a collapse is kept in ``reg`` and computed again only once the faces around its
    vertex change: the absorbed error of its fan can grow meanwhile (a neighbour's collapse), its
    geometry cannot."""
    n = len(v)
    ptr, vf = ring
    # the error each vertex's fan absorbed already: the largest of its faces' vertices'
    face_err = reg.err[faces].max(axis=1)[vf]
    has = np.flatnonzero(ptr[1:] > ptr[:-1])
    fan_err = np.zeros(n)
    if has.size:
        fan_err[has] = np.maximum.reduceat(face_err, ptr[has])
    # an inner vertex whose fan lies on its planes changes no surface by its collapse along them (the
    # new fan covers the same polygons): what its fan absorbed before is not added to its cost
    absorbed = np.where(_flat(faces, reg.member, n)[u] & (x < 0), 0.0, fan_err[u])
    key = u * np.int64(n) + w
    at = np.minimum(np.searchsorted(reg.geo_key, key), max(reg.geo_key.size - 1, 0))
    known = ~reg.stale[u] & (reg.geo_key[at] == key) if reg.geo_key.size else np.zeros(u.size, dtype=bool)
    near = np.full(u.size, np.inf)
    near[known] = reg.geo_near[at[known]]
    todo = np.flatnonzero(~known)
    if todo.size:
        # absorbed errors only grow: a collapse over the tolerance now stays over it (inf is kept)
        # in chunks: a candidate's rows are its fan's faces, and the rows of all of them at once would
        # cost a gigabyte on a million-vertex room (each candidate's answer is its own)
        n0 = face_normals(v, faces)
        old = (n0, np.sqrt(dot(n0, n0)), min_angles(v, faces, n0))
        for lo in range(0, todo.size, _CHUNK):
            t = todo[lo : lo + _CHUNK]
            near[t] = _geometry(v, faces, old, reg, (u[t], w[t], x[t]), absorbed[t], opts, ring, scale)
        keep = ~reg.stale[reg.geo_key // np.int64(n)]
        all_key = np.concatenate([reg.geo_key[keep], key[todo]])
        all_near = np.concatenate([reg.geo_near[keep], near[todo]])
        order = np.argsort(all_key, kind="stable")
        reg.geo_key, reg.geo_near = all_key[order], all_near[order]
        reg.stale[u[todo]] = False
    cost = absorbed + near
    return np.where(cost <= opts.tolerance, cost, np.inf)


def _flat(faces, member, n: int) -> np.ndarray:
    """(N,) whether every face around each vertex lies on a plane (its three vertices members of it),
    then one of the vertex's: a plane's interior, or a straight crease between two planes, where a
    collapse along the planes moves no surface."""
    m = member[faces]  # (F, 3 vertices, 3 planes)
    on = np.zeros(len(faces), dtype=bool)
    for j in range(3):
        p = m[:, 0, j][:, None]
        on |= (p[:, 0] >= 0) & (m[:, 1] == p).any(axis=1) & (m[:, 2] == p).any(axis=1)
    return (np.bincount(faces[~on].ravel(), minlength=n) == 0) & (member[:, 0] >= 0)


def _geometry(v, faces, old, reg: _Region, uwx, absorbed, opts: ConciseOptions, ring, scale: float):
    """The distance of each collapse's removed vertex (where it was before the concise-seams stage) to its new fan, or inf
    where the collapse flips or degenerates a face, makes a sliver worse than the fan had (or than
    ``min_angle_deg``), an edge longer than the cap, or would pass the tolerance with ``absorbed``.
    ``old``: the normals, their lengths and the smallest angles of ``faces``; ``uwx``: the collapses
    u -> w and u's other border neighbour x (-1 inside), whose new border edge w-x must pass within
    the distance too (the fan may cover u where a hole's corner is cut off).  The distance is the
    larger of that, u's distance to the new fan and the new faces'
    (:func:`~planemesh.refine.trimetrics.fan_deviation`).  The checks run cheapest first, each on the
    candidates the ones before it leave."""
    u, w, x = uwx
    m = u.size
    ptr, vf = ring
    owner, pos = expand_rows(ptr, u)  # sorted by candidate
    g = vf[pos]
    n0_all, l0_all, a0_all = old
    tri = faces[g]
    wo = w[owner]
    gone = (tri == wo[:, None]).any(axis=1)
    new = np.where(tri == u[owner][:, None], wo[:, None], tri)
    corners = [v[new[:, j]] for j in range(3)]  # gathered once for the normals, edges and angles
    n1 = triangle_normals(*corners)
    l1 = np.sqrt(dot(n1, n1))
    tiny = 1e-14 * scale * scale
    cos_turn = math.cos(math.radians(opts.max_turn_deg))
    l0 = l0_all[g]
    turned = dot(n0_all[g], n1) < cos_turn * np.maximum(l0 * l1, tiny)
    fail = ~gone & ((l1 <= tiny) | (turned & (l0 > tiny)))
    # the edges of the new faces at w (sqrt of the largest square: the same as the largest length)
    longest2 = np.zeros(owner.size)
    pw = v[wo]
    for j in range(3):
        d = corners[j] - pw
        np.maximum(longest2, np.where(gone | (new[:, j] == wo), 0.0, dot(d, d)), out=longest2)
    longest = np.sqrt(group_reduce(np.maximum, longest2, owner, m, 0.0))
    bad = np.bincount(owner, weights=fail, minlength=m) > 0
    bad |= longest > reg.cap[u]
    bad |= ~(absorbed <= opts.tolerance)
    # no sliver worse than the fan had (or than min_angle_deg)
    rows = np.flatnonzero(~bad[owner])
    old_min = group_reduce(np.minimum, a0_all[g[rows]], owner[rows], m, 180.0)
    rows = rows[~gone[rows]]
    new_min = corner_min_angles(corners[0][rows], corners[1][rows], corners[2][rows], n1[rows])
    new_min = group_reduce(np.minimum, new_min, owner[rows], m, 180.0)
    bad |= new_min < np.minimum(opts.min_angle_deg, old_min)
    # the distance of the removed vertex's place before the concise-seams stage to its new fan, for what is left
    rows = rows[~bad[owner[rows]]]
    dist = point_triangle_distance(reg.origin[u[owner[rows]]], corners[0][rows], corners[1][rows], corners[2][rows])
    near = group_reduce(np.minimum, dist, owner[rows], m, np.inf)
    # and the new faces' distance to the old fan (the bound both ways), where it can still matter
    rows = rows[near[owner[rows]] + absorbed[owner[rows]] <= opts.tolerance]
    if rows.size:
        limit = opts.tolerance - absorbed[owner[rows]]
        dev = fan_deviation(v, tri, corners, n0_all[g], wo[rows], rows, owner, limit, scale)
        near = np.maximum(near, group_reduce(np.maximum, dev, owner[rows], m, 0.0))
    edge = np.flatnonzero(~bad & (x >= 0))
    if edge.size:
        a = v[w[edge]]
        near[edge] = np.maximum(near[edge], segment_distance(reg.origin[u[edge]], a, v[x[edge]] - a))
    return np.where(bad, np.inf, near)


def _independent(adj, u, cost, tolerance: float, rank):
    """Among vertices ``u`` (one candidate each), a set no two of which lie within two rings of each
    other: cheap ones first (cost in quarters of the tolerance), in hashed order of their ``rank``
    within a quarter (so a chain of equal costs does not go one by one from its end), passes until
    none is left."""
    n = adj.shape[0]
    bucket = np.minimum(np.floor(4.0 * cost / max(tolerance, 1e-300) + 1e-6), 4).astype(np.int64)
    r = rank[u]
    scramble = (r * np.int64(2654435761)) % np.int64(4294967291)
    order = np.lexsort((r, scramble, bucket))
    big = np.iinfo(np.int64).max
    prio = np.full(n, big)
    prio[u[order]] = np.arange(u.size)
    chosen = np.zeros(u.size, dtype=bool)
    blocked = np.zeros(n, dtype=bool)
    for _ in range(4):
        p = np.where(blocked, big, prio)
        m = ring_min(adj, ring_min(adj, p))
        sel = (p[u] == m[u]) & (p[u] < big) & ~chosen
        if not sel.any():
            break
        chosen |= sel
        hit = np.zeros(n, dtype=bool)
        hit[u[sel]] = True
        blocked |= grow_rings(adj, hit, 2)
    return chosen


def _without_hubs(topo, max_fan: int):
    """The adjacency without the vertices of more than ``max_fan`` faces: they take no collapse, so two
    collapses whose fans meet only there are independent (a hub's rim thins in rounds, not one by one)."""
    hub = topo.vertex_face_count > max_fan
    if not hub.any():
        return topo.adjacency
    adj = topo.adjacency.tocoo()
    keep = ~hub[adj.row] & ~hub[adj.col]
    return sp.csr_matrix((adj.data[keep], (adj.row[keep], adj.col[keep])), shape=adj.shape)


def _extent(v, faces) -> float:
    """The largest side of the bounding box of the vertices of ``faces`` (1 without faces)."""
    if not faces.size:
        return 1.0
    used = np.zeros(len(v), dtype=bool)
    used[faces.ravel()] = True
    return max(float(np.ptp(v[used], axis=0).max()), 1e-300)


def _collapse_round(v, reg: _Region, opts: ConciseOptions) -> int:
    """One round of independent collapses on ``reg``; returns how many were made.  Candidates are
    evaluated again only around the last round's collapses (``reg.dirty``)."""
    n = len(v)
    live = np.flatnonzero(reg.alive)
    # only the faces within reach of a vertex that may collapse this round: every vertex within one
    # ring of those keeps its whole fan, which is all the topology, the costs and the independence
    # test below look at (the same answers as on the whole region, for a fraction of it late on)
    live = live[faces_near(reg.faces[live], reg.dirty | np.isfinite(reg.best_cost), rings=2)]
    faces = reg.faces[live]
    topo = build_topology(n, faces)
    u, w, x = _candidates(v, reg, topo, opts.max_fan)
    reg.best_cost[reg.dirty] = np.inf
    ring = vertex_faces(n, faces)
    if u.size:
        cost = _evaluate(v, faces, reg, u, w, x, opts, ring, reg.size)
        ok = np.isfinite(cost)
        u, w, cost = u[ok], w[ok], cost[ok]
    if u.size:
        # each vertex's cheapest collapse (ties: the shorter edge, then the lower id); both rounded,
        # so that a rotated copy of the mesh makes the same choices
        unit = 1e-9 * reg.size
        length = np.round(np.linalg.norm(v[u] - v[w], axis=1) / unit)
        order = np.lexsort((reg.rank[w], length, np.round(cost / unit), u))
        first = np.r_[True, u[order][1:] != u[order][:-1]]
        pick = order[first]
        reg.best_w[u[pick]] = w[pick]
        reg.best_cost[u[pick]] = cost[pick]
    u = np.flatnonzero(np.isfinite(reg.best_cost))
    if u.size == 0:
        return 0
    w, cost = reg.best_w[u], reg.best_cost[u]
    sel = _independent(_without_hubs(topo, opts.max_fan), u, cost, opts.tolerance, reg.rank)
    u, w, cost = u[sel], w[sel], cost[sel]
    keep = collapses_clear(v, reg.faces, reg.alive, live, u, w)
    reg.removable[u[~keep]] = False  # its collapse would make a face cross another: it stays
    reg.best_cost[u[~keep]] = np.inf
    u, w, cost = u[keep], w[keep], cost[keep]
    if u.size == 0:
        return 0
    target = np.full(n, -1, dtype=np.int64)
    target[u] = w
    ptr, vf = ring
    _, pos = expand_rows(ptr, u)
    tri = faces[vf[pos]]
    ring_cost = np.repeat(cost, np.diff(ptr)[u])
    for j in range(3):
        np.maximum.at(reg.err, tri[:, j], ring_cost)
    _, moved, touched, gone = collapsed_faces(faces, target)
    reg.faces[live] = moved
    reg.source[live[touched]] = -1
    reg.alive[live[gone]] = False
    reg.removable[u] = False
    reg.best_cost[u] = np.inf
    changed = np.zeros(n, dtype=bool)
    changed[tri.ravel()] = True
    reg.stale |= changed
    reg.dirty = grow_rings(topo.adjacency, changed, 1) & reg.removable
    return int(u.size)


def concise_seams(stitched, attr: np.ndarray, planes, surfaces, opts: ConciseOptions, input_vertices=None):
    """Concise seams on a stitched refinement (see the module docstring), passing no face through another: the
    faces it changed are tested (:mod:`planemesh.intersections`) against every face, and where one crosses,
    it runs again with the vertices within two rings of it frozen (three tries; then it is left out).

    Returns ``(stitched, attribute_source, vertices removed, vertices moved onto creases)``.
    """
    freeze, topo = np.zeros(len(stitched.vertices), dtype=bool), None
    for _ in range(3):
        out, a, removed, snapped, kept_v, kept_f = _concise_once(
            stitched, attr, planes, surfaces, opts, input_vertices, freeze
        )
        if out is stitched:
            return stitched, attr, 0, 0
        hot = crossed_by_stage(stitched, out, kept_v, kept_f)
        if hot is None:
            return out, a, removed, snapped
        topo = topo or build_topology(len(stitched.vertices), stitched.faces)
        freeze |= grow_rings(topo.adjacency, hot, 2)
        log.info("concise seams: faces would cross; again with %d vertices frozen", freeze.sum())
    log.warning("concise seams: faces would still cross after three tries; the stage is left out")
    return stitched, attr, 0, 0


def _concise_once(stitched, attr, planes, surfaces, opts: ConciseOptions, input_vertices, freeze):
    """One run of the stage with ``freeze`` vertices kept as they are.  A removed vertex is measured from where the refinement put it: the concise-seams bound comes on top of the refinement's
    own distance to the input (a plane vertex projected from a noisy input would otherwise be stuck
    wherever its projection passed the tolerance, with needles around it).  Only within one ring of an
    open border is a vertex measured from its place in ``input_vertices`` (where given): a scan's
    ragged, noisy edge keeps its shape instead of being straightened into long thin ears between
    the border's remaining vertices.

    Returns ``(stitched, attribute source, removed, snapped, kept vertices (their ids in the input), kept
    faces (the same))``, ``stitched`` itself where nothing can change.
    """
    v = np.array(stitched.vertices, dtype=np.float64, copy=True)
    f = stitched.faces
    if len(f) == 0 or len(planes) == 0:
        return stitched, attr, 0, 0, None, None
    eq = planes.as_array()
    vp = stitched.vertex_plane
    scale = float(np.ptp(v, axis=0).max())
    eps = 1e-9 * scale
    topo = build_topology(len(v), f)
    r, c = _reach(v, topo, vp, len(eq), rings=2)
    member = _membership(v, r, c, eq, eps)
    near = surfaces.distance(v[r], c) <= opts.band[c]
    zone = np.zeros(len(v), dtype=bool)
    zone[r[near]] = True
    zone |= member[:, 0] >= 0
    zone &= (stitched.vertex_source >= 0) & (topo.vertex_face_count > 0)
    if not zone.any():
        return stitched, attr, 0, 0, None, None
    cap = np.full(len(v), np.inf)
    np.minimum.at(cap, r, opts.cap_factor * opts.spacing[c])
    # the region: faces within two rings of the zone, vertices with faces outside it stay; the kernel holds every
    # face all the same (a collapse's new faces are tested against all)
    frozen = freeze | np.isin(np.arange(len(v)), f[~grow_rings(topo.adjacency, zone, 2)[f].any(axis=1)])
    origin = v.copy()  # the crease snap moves vertices: the collapses after it are measured from before
    if input_vertices is not None:
        edge = np.zeros(len(v), dtype=bool)
        edge[topo.edges[topo.edge_face_count == 1].ravel()] = True
        edge = grow_rings(topo.adjacency, edge, 1) & (stitched.vertex_source >= 0)
        origin[edge] = input_vertices[stitched.vertex_source[edge]]
    reg = _Region(
        faces=f.copy(),
        source=stitched.face_source.copy(),
        alive=np.ones(len(f), dtype=bool),
        removable=zone & ~frozen,
        frozen=frozen,
        member=member,
        cap=cap,
        err=np.zeros(len(v)),
        origin=origin,
        rank=_position_rank(origin),
    )
    _rounds(v, reg, opts)
    n_snapped = 0
    if opts.snap_creases:
        faces = reg.faces[reg.alive]
        snapped, dist = snap_crease_rows(v, faces, reg.member, reg.frozen, eq, surfaces, scale)
        n_snapped = int(snapped.size)
        if n_snapped:
            topo = build_topology(len(v), reg.faces[reg.alive])
            reg.member = plane_membership(v, topo, _labels(vp, reg.member), eq, eps)
            reg.removable = zone & ~frozen & (np.bincount(reg.faces[reg.alive].ravel(), minlength=len(v)) > 0)
            moved = np.zeros(len(v), dtype=bool)
            moved[snapped] = True
            reg.err[snapped] += dist
            reg.source[moved[reg.faces].any(axis=1)] = -1  # their faces are new ones now
            reg.reset(moved)
            _rounds(v, reg, opts)
    keep = np.flatnonzero(reg.alive)
    faces, source = reg.faces[keep], reg.source[keep]
    used = np.zeros(len(v), dtype=bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    out = StitchedMesh(
        vertices=v[used],
        faces=remap[faces],
        face_source=source,
        vertex_source=stitched.vertex_source[used],
        vertex_plane=vp[used],
    )
    return out, attr[used], int(len(v) - used.sum()), n_snapped, np.flatnonzero(used), keep


def _position_rank(p) -> np.ndarray:
    """(N,) rank of each point by its distance to the points' centroid (ids break exact ties): the same
    for any numbering of the vertices, and under a rigid motion or scaling of the mesh but where two
    distances are equal to the last bits (a symmetric mesh without noise)."""
    d = p - p.mean(axis=0)
    order = np.lexsort((np.arange(len(p)), dot(d, d)))
    rank = np.empty(len(p), dtype=np.int64)
    rank[order] = np.arange(len(p))
    return rank


def _labels(vp, member):
    """A plane label per vertex for :func:`plane_membership`: its own, else its first exact plane."""
    out = vp.copy()
    none = out < 0
    out[none] = member[none, 0]
    return out


def _rounds(v, reg: _Region, opts: ConciseOptions) -> int:
    """The collapses: one at a time, cheapest first, in the compiled kernel (:mod:`planemesh.native`),
    else in rounds of independent vertices (:func:`_collapse_round`)."""
    kernel = collapse_kernel()
    if kernel is not None:
        # views, not copies: the kernel writes alive and removable in place (it refuses a strided array)
        as_u8 = [a.view(np.uint8) for a in (reg.frozen, reg.alive, reg.removable)]
        made = kernel(len(v), len(reg.faces), v, reg.origin, reg.cap, reg.member, reg.rank, as_u8[0], reg.faces,
                      reg.source, as_u8[1], as_u8[2], reg.err, opts.tolerance, opts.max_turn_deg,
                      opts.min_angle_deg, reg.size, opts.max_fan, max(int(opts.threads), 1))  # fmt: skip
        if made < 0:
            raise MemoryError("concise seams: out of memory in the collapse kernel")
        return int(made)
    total = 0
    first = None
    for _ in range(opts.max_rounds):
        k = _collapse_round(v, reg, opts)
        total += k
        first = first or k
        if k == 0 or k < 0.002 * first:
            break
    return total
