"""Vertex-to-plane assignment (GSPlane Sec. 3.3, Eq. 2), made robust to sparse member points.

The rule, in three steps:

1. **Seeds (the paper's rule).**  A vertex ``v`` is seeded to plane A when a member
   point of A lies within ``1.5δ`` of ``v`` and every member point of every other
   plane lies farther than ``0.5δ``.  When several planes pass (points of two
   planes between 0.5δ and 1.5δ away) the plane with the nearest member point
   wins.  Vertices within 0.5δ of points of two planes are *blocked*: they sit on
   a seam and stay unassigned.  Planes without member points are seeded by
   geometry instead: vertices within τ of the plane whose normal agrees.
   Seeds farther than τ from the plane itself (an outlier member point) are dropped.
2. **Growth over the mesh.**  Member points are usually far sparser than the mesh,
   so from the seeds the assignment spreads over mesh edges to every vertex
   within τ of the plane whose (smoothed, unoriented) normal is within
   ``normal_angle_deg`` of the plane normal; only connected regions that hold a
   seed are taken, so a plane never jumps to unrelated geometry that happens to
   cross it.  A vertex reached by several planes goes to the nearest plane, except
   between twins (planes that are one surface within their tolerances, such as a
   floor found twice): there it goes to the twin with the nearest seed, since the
   nearer plane would be decided by noise.  Then one more ring joins whatever its
   normal: unassigned vertices next to a plane's region within τ/2 of the plane (at a
   crease the last vertices on the floor have normals leaning towards the wall).
3. **Islands.**  Small unassigned islands enclosed by one plane (noise bumps: at most
   ``max_island_vertices``, or of an area within ``max_island_area_factor`` τ²)
   that stay within 2τ of it join that plane.
4. **Opening.**  Each region is opened morphologically (one ring): spurs and
   one-vertex bridges, which would pinch its boundary, are dropped.

τ (``max_distance``) is, unless given, estimated per plane from the residuals of
its seeds: ``clip(3 * 1.4826 * MAD, δ, max_distance_factor * δ)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .config import RefineConfig
from .fitting import robust_sigma
from .islands import absorb_islands
from .planes import PlaneSet
from .slabs import SlabIndex
from .topology import MeshTopology, gather_rows, subgraph_components, vertex_normals

__all__ = ["Assignment", "assign_vertices_to_planes"]


@dataclass(frozen=True, eq=False)
class Assignment:
    """Result of :func:`assign_vertices_to_planes`.

    Attributes
    ----------
    vertex_plane : (N,) int64
        Index into the PlaneSet of each vertex's plane, -1 for none.
    seed_mask : (N,) bool
        Vertices assigned by step 1.
    blocked_mask : (N,) bool
        Vertices within the exclusion radius of points of two planes.
    tolerance : (K,) float64
        τ used for each plane.
    voxel_size : float
        δ.
    """

    vertex_plane: np.ndarray
    seed_mask: np.ndarray
    blocked_mask: np.ndarray
    tolerance: np.ndarray
    voxel_size: float

    def counts(self, n_planes: int) -> np.ndarray:
        """(K,) number of vertices assigned to each plane."""
        lab = self.vertex_plane[self.vertex_plane >= 0]
        return np.bincount(lab, minlength=n_planes)


def _robust_tolerance(residuals: np.ndarray, delta: float, config: RefineConfig) -> float:
    if config.max_distance is not None:
        return float(config.max_distance)
    lo, hi = delta, max(config.max_distance_factor, 1.0) * delta
    if residuals.size < 8:
        return lo
    sigma = robust_sigma(residuals)
    return float(np.clip(3.0 * sigma, lo, hi))


def _seed_from_points(vertices, planes: PlaneSet, delta: float, config: RefineConfig, k_near: int = 8):
    """Step 1 for planes with member points: (seed plane or -1, blocked).

    The nearest member point within the seed radius names the plane; a vertex is blocked when
    points of two or more planes lie within the exclusion radius.  One tree over all member
    points answers both: its ``k_near`` nearest points within the exclusion radius, and, for the
    rare vertex where all of those are within it and share one plane, a per-plane look.
    """
    n = len(vertices)
    r_seed = config.seed_radius_factor * delta
    r_excl = min(config.exclusion_radius_factor * delta, r_seed)
    own = [(k, p.points) for k, p in enumerate(planes) if p.points is not None and len(p.points)]
    if not own or n == 0:
        return np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=bool)
    pts = np.vstack([p for _, p in own])
    lab = np.concatenate([np.full(len(p), k, dtype=np.int64) for k, p in own])
    # a point that is a member of several planes goes in once, under the lowest plane (which wins
    # ties, as plane order does), marked as shared (it blocks on its own)
    order = np.lexsort((lab, pts[:, 2], pts[:, 1], pts[:, 0]))
    ps, ls = pts[order], lab[order]
    new = np.r_[True, np.any(ps[1:] != ps[:-1], axis=1)]
    group = np.cumsum(new) - 1
    pts, lab = ps[new], ls[new]
    shared = np.zeros(len(pts), dtype=bool)
    shared[group[1:][~new[1:] & (ls[1:] != ls[:-1])]] = True
    tree = cKDTree(pts)
    workers = -1 if n >= 100_000 else 1
    d1, i1 = tree.query(vertices, k=1, distance_upper_bound=r_seed, workers=workers)
    seed = np.where(np.isfinite(d1) & (d1 < r_seed), lab[np.minimum(i1, len(pts) - 1)], -1)
    blocked = np.zeros(n, dtype=bool)
    near = np.flatnonzero(d1 <= r_excl)
    if near.size:
        k = min(k_near, len(pts))
        dk, ik = tree.query(vertices[near], k=k, distance_upper_bound=r_excl * (1 + 1e-12), workers=workers)
        dk, ik = dk.reshape(len(near), -1), ik.reshape(len(near), -1)
        inside = dk <= r_excl
        j = np.minimum(ik, len(pts) - 1)
        other = inside & ((lab[j] != seed[near, None]) | shared[j])
        blocked[near[other.any(axis=1)]] = True
        # all k neighbours inside and of one plane: more points may lie inside; look plane by plane
        unsure = near[inside.all(axis=1) & ~other.any(axis=1)] if k < len(pts) else near[:0]
        if unsure.size:
            count = np.zeros(unsure.size, dtype=np.int64)
            for _k, p in own:
                d, _ = cKDTree(p).query(vertices[unsure], k=1, distance_upper_bound=r_excl * (1 + 1e-12))
                count += d <= r_excl
            blocked[unsure[count >= 2]] = True
    seed[blocked] = -1
    return seed, blocked


def _ids_by_label(label: np.ndarray, k: int) -> list[np.ndarray]:
    """For each label 0..k-1, the (ascending) ids that carry it."""
    order = np.argsort(label, kind="stable")
    bounds = np.searchsorted(label[order], np.arange(k + 1))
    return [order[bounds[i] : bounds[i + 1]] for i in range(k)]


def assign_vertices_to_planes(
    vertices: np.ndarray,
    topology: MeshTopology,
    planes: PlaneSet,
    *,
    voxel_size: float,
    config: RefineConfig | None = None,
    face_normal: np.ndarray | None = None,
) -> Assignment:
    """Assign mesh vertices to planes (see the module docstring for the rule).

    Parameters
    ----------
    vertices : (N, 3) float64
    topology : MeshTopology
    planes : PlaneSet
    voxel_size : float
        δ, > 0.
    config : RefineConfig, optional
    face_normal : (M, 3) float64, optional
        Area-weighted face normals of ``topology.faces``, when the caller has them.

    Returns
    -------
    Assignment
    """
    config = config or RefineConfig()
    n = len(vertices)
    k_planes = len(planes)
    delta = float(voxel_size)
    if n == 0 or k_planes == 0:
        return Assignment(
            np.full(n, -1, dtype=np.int64), np.zeros(n, bool), np.zeros(n, bool), np.zeros(k_planes), delta
        )
    eq = planes.as_array()
    normals = vertex_normals(
        vertices, topology.faces, adjacency=topology.adjacency, smooth=config.normal_smoothing, face_normal=face_normal
    )
    cos_min = math.cos(math.radians(config.normal_angle_deg))

    seed_label, blocked = _seed_from_points(vertices, planes, delta, config)
    label = np.full(n, -1, dtype=np.int64)
    seed_mask = np.zeros(n, dtype=bool)
    tolerance = np.zeros(k_planes)
    has_faces = topology.vertex_face_count > 0
    slabs = SlabIndex(vertices, topology.edges)
    by_seed = _ids_by_label(seed_label, k_planes)
    for k in range(k_planes):
        plane = planes.planes[k]
        if plane.points is not None and len(plane.points):
            cand = by_seed[k]
            dist = vertices[cand] @ eq[k, :3] + eq[k, 3]
            tol = _robust_tolerance(dist, delta, config)
            seeds = cand[np.abs(dist) <= tol]
        else:
            cand, dist = slabs.band(eq[k], max(config.max_distance_factor, 1.5) * delta)
            ok = has_faces[cand] & (np.abs(normals[cand] @ eq[k, :3]) >= cos_min)
            cand, dist = cand[ok], dist[ok]
            tol = _robust_tolerance(dist, delta, config)
            seeds = cand[(np.abs(dist) <= tol) & ~blocked[cand]]
        tolerance[k] = tol
        seed_mask[seeds] = True
        label[seeds[label[seeds] < 0]] = k

    if config.grow:
        label = _grow(vertices, topology, label, blocked, eq, tolerance, normals, cos_min, slabs)
        label = _join_ring(vertices, topology, label, eq, tolerance, blocked)

    if config.max_island_vertices > 0:
        label = absorb_islands(vertices, topology, label, eq, tolerance, config)
    if config.open_regions:
        label = _open_regions(topology, label)
        if config.max_island_vertices > 0:
            # what the opening dropped inside one plane's region (a few vertices a nearly coplanar
            # plane had taken) is now an island of that region: give it back
            label = absorb_islands(vertices, topology, label, eq, tolerance, config)
    label[~has_faces] = -1  # vertices no face uses are not part of any surface
    return Assignment(label, seed_mask & has_faces, blocked, tolerance, delta)


def _grow(vertices, topology, label, blocked, eq, tolerance, normals, cos_min, slabs):
    """Step 2: from each plane's seeds over mesh edges to the open vertices within its tolerance whose
    normal agrees; a vertex reached by several planes goes to the nearest, between twins to the twin
    with the nearest seed.  Returns the new labels."""
    n, k_planes = len(vertices), len(eq)
    label = label.copy()
    best = np.full(n, np.inf)
    grown = np.full(n, -1, dtype=np.int64)
    open_label = (label < 0) & ~blocked
    by_label = _ids_by_label(label, k_planes)
    group = _twin_groups(vertices, eq, tolerance, by_label)
    contested = np.zeros(n, dtype=bool)
    for k in range(k_planes):
        # each plane looks only at the vertices within its tolerance (a slab of the mesh), not at all
        # of them: the cost follows the planes' sizes, not planes x vertices
        cand, dist = slabs.band(eq[k], tolerance[k], near=by_label[k])
        ok = open_label[cand] & (np.abs(normals[cand] @ eq[k, :3]) >= cos_min)
        cand, dist = cand[ok], np.abs(dist[ok])
        # ``cand`` holds unlabelled vertices only, so it is disjoint from the plane's labelled ones
        ids, comp, n_comp = subgraph_components(topology, np.sort(np.r_[by_label[k], cand]))
        if n_comp == 0:
            continue
        has_seed = np.zeros(n_comp, dtype=bool)
        has_seed[comp[label[ids] == k]] = True
        reach = ids[has_seed[comp] & (label[ids] < 0)]
        d = dist[np.searchsorted(cand, reach)]  # every reached vertex comes from ``cand`` (sorted)
        held = grown[reach]
        twin = held >= 0
        twin[twin] = group[held[twin]] == group[k]
        contested[reach[twin]] = True
        closer = d < best[reach]
        best[reach[closer]] = d[closer]
        grown[reach[closer]] = k
    _split_twins(vertices, grown, contested, group, by_label)
    take = grown >= 0
    label[take] = grown[take]
    return label


def _join_ring(vertices, topology, label, eq, tolerance, blocked, reach: float = 0.5):
    """Unassigned vertices next to a plane's region and within ``reach`` times its tolerance of the
    plane join it, whatever their normal: at a crease the smoothed normal of the last vertex on the
    floor leans towards the wall, though the vertex lies on the floor.  One ring only; next to
    several planes, the one nearest relative to its tolerance wins."""
    free = np.flatnonzero((label < 0) & ~blocked & (topology.vertex_face_count > 0))
    if free.size == 0:
        return label
    nb, row = gather_rows(topology.adjacency, free)
    k = label[nb]
    on = k >= 0
    row, k = row[on], k[on]
    rel = np.abs(np.einsum("ij,ij->i", vertices[free[row]], eq[k, :3]) + eq[k, 3]) / tolerance[k]
    near = rel <= reach
    if not near.any():
        return label
    row, k, rel = row[near], k[near], rel[near]
    order = np.lexsort((rel, row))
    row, k = row[order], k[order]
    first = np.r_[True, row[1:] != row[:-1]]
    out = label.copy()
    out[free[row[first]]] = k[first]
    return out


def _twin_groups(vertices, eq, tolerance, by_label, angle_deg: float = 2.0, samples: int = 64) -> np.ndarray:
    """(K,) group of each plane: planes that are the same surface within their tolerances (normals
    within ``angle_deg``, same orientation, each one's seeds within the other's tolerance) share a
    group; the rest are alone.

    Such twins (a floor found twice by a detector, one plane per tile of a split surface) reach the
    same vertices, and the nearest-plane rule would deal those out by noise: a speckle of tiny
    regions.  :func:`_split_twins` divides them by their seeds instead.
    """
    k = len(eq)
    group = np.arange(k)
    seeded = np.flatnonzero([len(s) > 0 for s in by_label])
    if seeded.size < 2:
        return group
    cos = eq[seeded, :3] @ eq[seeded, :3].T
    ii, jj = np.nonzero(np.triu(cos >= math.cos(math.radians(angle_deg)), 1))
    if ii.size == 0:
        return group
    # a few seeds of each plane, evenly spread over its list (ascending ids follow the mesh order)
    pick = np.stack([by_label[p][np.linspace(0, len(by_label[p]) - 1, samples).astype(np.int64)] for p in seeded])
    pts = vertices[pick]  # (S, samples, 3)
    a, b = seeded[ii], seeded[jj]
    d_ab = np.median(np.abs(np.einsum("psk,pk->ps", pts[ii], eq[b, :3]) + eq[b, 3][:, None]), axis=1)
    d_ba = np.median(np.abs(np.einsum("psk,pk->ps", pts[jj], eq[a, :3]) + eq[a, 3][:, None]), axis=1)
    lim = np.minimum(tolerance[a], tolerance[b])
    same = (d_ab <= lim) & (d_ba <= lim)
    if not same.any():
        return group
    g = sp.coo_matrix((np.ones(int(same.sum()), dtype=bool), (a[same], b[same])), shape=(k, k))
    return connected_components(g, directed=False)[1].astype(np.int64)


def _split_twins(vertices, grown, contested, group, by_label, max_seeds: int = 20_000) -> None:
    """Give each vertex that twin planes both reached to the twin with the nearest seed (in place).

    With two twins that is one of the planes that reached it; with three or more, the nearest seed
    may belong to a twin that did not (its seeds are not connected to the vertex through its band),
    which later steps see as a small stray region of that plane."""
    idx = np.flatnonzero(contested & (grown >= 0))
    if idx.size == 0:
        return
    gid = group[grown[idx]]
    for g in np.unique(gid).tolist():
        members = np.flatnonzero(group == g)
        seeds = [by_label[m][:: max(1, len(by_label[m]) // max_seeds)] for m in members.tolist()]
        owner = np.concatenate([np.full(len(s), m, dtype=np.int64) for m, s in zip(members.tolist(), seeds)])
        at = idx[gid == g]
        _, nearest = cKDTree(vertices[np.concatenate(seeds)]).query(vertices[at], k=1)
        grown[at] = owner[nearest]


def _open_regions(topology, label):
    """Morphological opening of each plane's region on the mesh graph (one ring).

    Erode (drop vertices with a neighbour of another label or none), then dilate back
    within the original region: spurs, one-vertex bridges and threads thinner than
    two rings disappear.  Those are what make a noisy region's boundary pinch.
    """
    e = topology.edges
    a, b = e[:, 0], e[:, 1]
    border = np.zeros(len(label), dtype=bool)
    diff = label[a] != label[b]
    border[a[diff]] = True
    border[b[diff]] = True
    core = (label >= 0) & ~border
    keep = core.copy()
    same = label[a] == label[b]
    keep[b[same & core[a]]] = True
    keep[a[same & core[b]]] = True
    out = label.copy()
    out[(label >= 0) & ~keep] = -1
    return out
