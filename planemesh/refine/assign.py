"""Vertex-to-plane assignment (GSPlane Sec. 3.3, Eq. 2), made robust to sparse member points, to
noisy and drifting reconstructions, and to planes files that list both sides of a surface.

The rule, step by step:

1. **Seeds (the paper's rule).**  A vertex ``v`` is seeded to plane A when a member point of A lies
   within ``1.5δ`` of ``v`` and every member point of every other plane lies farther than ``0.5δ``;
   when several planes pass, the one with the nearest member point wins; vertices within 0.5δ of
   points of two planes are *blocked* (a seam).  A plane whose points reach no vertex at 1.5δ (the
   mesh sits a little off them) tries twice and four times that radius.  Planes without member points
   are seeded by geometry: vertices near the plane whose normal agrees with it.
2. **The surface a plane's vertices lie on.**  From the seeds, the median offset from the plane and
   the spread around it are estimated separately; a loose region grows over mesh edges to vertices
   within ``max_drift_factor`` δ of that offset whose smoothed normal agrees with the plane
   (``normal_angle_deg``), and on it a smooth *drift* of the surface from the plane is fitted
   (:mod:`planemesh.refine.drift`: robust offsets on a coarse grid over the plane).  τ is the noise left
   around that surface: ``clip(3 * 1.4826 * MAD, δ, max_distance_factor * δ)`` of the region's
   residuals, unless ``max_distance`` is given.
3. **Growth.**  A plane's region is the part of the loose region within τ of its surface, connected
   to its seeds: it follows low-frequency drift (a wall bowing 3δ from its plane stays one wall) and
   stops at creases (normals), steps and relief (residuals).  A vertex reached by several planes goes
   to the one whose plane its neighbourhood (two rings) lies nearest on average, except between twins:
   two planes of one slightly bent wall both follow the whole wall with their drift, and the nearest
   surface at each vertex would be the noise's pick.
4. **Twins.**  Planes that are one surface within their tolerances, either way round (a floor found
   twice; a box's bottom listed with the table it stands on), never split it: each connected part of
   what they reach goes whole to one of them: where the mesh is consistently oriented and the twins
   face opposite ways, to the one its faces agree with; otherwise to the one with most seeds in it.
5. **Crease ring.**  Unassigned vertices next to a plane's region within τ/2 of its surface join it,
   whatever their normal (at a crease the last floor vertices' normals lean towards the wall).
6. **Islands.**  Small unassigned islands enclosed by one plane (noise bumps: at most
   ``max_island_vertices``, or of an area within ``max_island_area_factor`` τ²) that stay within 2τ
   of its surface join it.
7. **Opening.**  Each region is opened morphologically (one ring): spurs and one-vertex bridges,
   which would pinch its boundary, are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.spatial import cKDTree

from ..config import RefineConfig
from ..fitting import robust_sigma
from ..noise import DepthQuantisation, angular_pitch, noise_scale, normals_lost
from ..planes import PlaneSet
from ..topology import (
    MeshTopology,
    consistently_oriented,
    gather_rows,
    subgraph_components,
    vertex_normals,
)
from .contest import contested
from .drift import PlaneSurfaces, fit_drift
from .forkpool import fork_available, fork_map, state
from .islands import absorb_islands
from .regions import pinch_vertices
from .slabs import SlabIndex
from .twins import twin_groups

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
        τ used for each plane (around its surface).
    voxel_size : float
        δ.
    surfaces : PlaneSurfaces or None
        Each plane's surface (plane + drift); residuals of later steps are measured to it.
    twins : (K,) int64
        Twin group of each plane (planes alone have their own index).
    """

    vertex_plane: np.ndarray
    seed_mask: np.ndarray
    blocked_mask: np.ndarray
    tolerance: np.ndarray
    voxel_size: float
    surfaces: PlaneSurfaces | None = None
    twins: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def counts(self, n_planes: int) -> np.ndarray:
        """(K,) number of vertices assigned to each plane."""
        lab = self.vertex_plane[self.vertex_plane >= 0]
        return np.bincount(lab, minlength=n_planes)


def _tolerance(residuals: np.ndarray, delta: float, config: RefineConfig) -> float:
    """τ from residuals around a plane's surface: ``clip(3 sigma, δ, max_distance_factor δ)``."""
    if config.max_distance is not None:
        return float(config.max_distance)
    lo, hi = delta, max(config.max_distance_factor, 1.0) * delta
    if residuals.size < 8:
        return lo
    return float(np.clip(3.0 * robust_sigma(residuals), lo, hi))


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


def _shifted(eq_row: np.ndarray, offset: float) -> np.ndarray:
    """The plane ``eq_row`` moved by ``offset`` along its normal (distances measured from the offset)."""
    out = eq_row.copy()
    out[3] -= offset
    return out


@dataclass(eq=False)
class _Work:
    """What every plane's steps read: the mesh, its normals, the grid index, the config."""

    vertices: np.ndarray
    topology: MeshTopology
    normals: np.ndarray
    slabs: SlabIndex
    blocked: np.ndarray
    has_faces: np.ndarray
    cos_min: float
    delta: float
    config: RefineConfig
    oriented: bool = False
    scale: np.ndarray | None = None  # (N,) the local noise in units of δ (noise.noise_scale); None: 1
    widest: float = 1.0  # the largest scale: how much wider a band in δ must reach to hold every vertex's
    lost: np.ndarray | None = None  # (N,) vertices whose normals see the depth noise, not the surface


def _agrees(w: _Work, ids: np.ndarray, normal: np.ndarray, side: float = 0.0) -> np.ndarray:
    """Vertices whose smoothed normal lies within ``normal_angle_deg`` of the plane normal: on the
    plane's ``side`` (+1, -1) where the mesh is consistently oriented, either way round otherwise
    (``side`` 0): the two faces of a thin slab are two surfaces, not one.  Where the depth noise is over the
    pixel spacing (the terraces of far sensor depth, :func:`planemesh.noise.normals_lost`: the test detect
    seeds its point search by) normals say nothing and every vertex agrees."""
    dots = w.normals[ids] @ normal
    ok = side * dots >= w.cos_min if side and w.oriented else np.abs(dots) >= w.cos_min
    return ok if w.lost is None else ok | w.lost[ids]


def _scaled(w: _Work, ids: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distances ``d`` of vertices ``ids`` in units of their local noise."""
    return d if w.scale is None else d / w.scale[ids]


def _side(w: _Work, seeds: np.ndarray, normal: np.ndarray) -> float:
    """Which way the plane's seeds face along its normal (+1, -1; 0 when undecided or unoriented)."""
    seeds = seeds[w.has_faces[seeds]]
    if not w.oriented or seeds.size == 0:
        return 0.0
    dots = w.normals[seeds] @ normal
    up = float(np.mean(dots > 0))
    return 1.0 if up >= 0.8 else (-1.0 if up <= 0.2 else 0.0)


def _seed_candidates(w: _Work, plane, eq_row, point_seeds: np.ndarray) -> np.ndarray:
    """Step 1 for one plane: its seed vertices before the surface is known."""
    cfg = w.config
    if plane.points is not None and len(plane.points):
        seeds = point_seeds
        if seeds.size == 0 and cfg.grow:
            # the mesh sits off the member points (a plane from elsewhere): look a little farther
            for factor in (2.0, 4.0):
                r = factor * cfg.seed_radius_factor * w.delta
                near = cKDTree(plane.points).query(w.vertices, k=1, distance_upper_bound=r)[0] <= r
                more = np.flatnonzero(near & w.has_faces & ~w.blocked)
                if more.size:
                    seeds = more
                    break
        return seeds
    # no points: the vertices near the plane whose normal agrees, as near as gives some (the mesh may
    # sit a little off a plane from elsewhere), not a slab that also takes parallel surfaces nearby
    seeds = np.zeros(0, dtype=np.int64)
    for factor in (1.5, 3.0, 6.0, max(cfg.max_distance_factor, 6.0)):
        cand, _ = w.slabs.band(eq_row, factor * w.delta)
        seeds = cand[w.has_faces[cand] & _agrees(w, cand, eq_row[:3]) & ~w.blocked[cand]]
        if seeds.size >= 8:
            break
    return seeds


def _component_medians(comp: np.ndarray, values: np.ndarray, n_comp: int) -> np.ndarray:
    """(C,) median of ``values`` within each component."""
    if n_comp == 0:
        return np.zeros(0)
    order = np.lexsort((values, comp))
    c, v = comp[order], values[order]
    start = np.searchsorted(c, np.arange(n_comp))
    count = np.bincount(c, minlength=n_comp)
    mid = start + np.maximum(count - 1, 0) // 2
    mid2 = start + count // 2
    return np.where(count > 0, 0.5 * (v[np.minimum(mid, len(v) - 1)] + v[np.minimum(mid2, len(v) - 1)]), 0.0)


def _plane_surface(w: _Work, k: int, plane, eq_row, seeds: np.ndarray, open_mask: np.ndarray):
    """Step 2 for one plane: ``(seeds kept, loose region ids, their residuals, τ, drift field)``."""
    cfg, delta = w.config, w.delta
    none = np.zeros(0, dtype=np.int64)
    seeds = seeds[w.has_faces[seeds]]  # a vertex no face uses (a welded duplicate) is no seed
    if seeds.size == 0:
        return none, none, np.zeros(0), _tolerance(np.zeros(0), delta, cfg), None
    d_seed = w.vertices[seeds] @ eq_row[:3] + eq_row[3]
    offset = float(np.median(d_seed))
    # distances are compared in units of the local noise (all 1 but on a far sensor frame): s_* are scaled
    s_seed = _scaled(w, seeds, d_seed - offset)
    sigma0 = robust_sigma(s_seed, about=0.0)
    if not cfg.follow_drift:
        tol = _tolerance(_scaled(w, seeds, d_seed), delta, cfg)
    seeds = seeds[np.abs(s_seed) <= max(4.0 * sigma0, 2.0 * delta, cfg.max_distance or 0.0)]
    if not cfg.follow_drift:
        cand, dist = w.slabs.band(eq_row, tol * w.widest, near=seeds)
        dist = _scaled(w, cand, dist)
        keep = (open_mask[cand] | np.isin(cand, seeds)) & _agrees(w, cand, eq_row[:3]) & (np.abs(dist) <= tol)
        return seeds, cand[keep], dist[keep], tol, None
    loose = max(cfg.max_drift_factor * delta, 6.0 * sigma0)
    cand, dist = w.slabs.band(_shifted(eq_row, offset), loose * w.widest, near=seeds)
    ok = (open_mask[cand] | np.isin(cand, seeds)) & _agrees(w, cand, eq_row[:3], _side(w, seeds, eq_row[:3]))
    ok &= np.abs(_scaled(w, cand, dist)) <= loose
    cand, dist = cand[ok], dist[ok] + offset
    tol0 = _tolerance(s_seed, delta, cfg)
    # parts through edges across which the distance changes by at most τ0: a step in the surface (a
    # plateau's edge) cuts, noise does not (a random jump is gone around)
    s_all = _scaled(w, cand, dist - offset)
    ids, comp, n_comp = subgraph_components(w.topology, cand, values=s_all, step=tol0)
    d_all = dist
    if n_comp == 0:
        return seeds[:0], ids, np.zeros(0), tol0, None
    held = np.zeros(n_comp, dtype=bool)
    held[comp[np.isin(ids, seeds)]] = True
    # drift is continuous within a connected surface; a separate part (another object's top a little
    # off the plane that some seeds touched) must itself lie on the plane's offset, within the seeds' noise
    size = np.bincount(comp, minlength=n_comp)
    med = _component_medians(comp, s_all, n_comp)
    main = int(np.argmax(np.where(held, size, -1))) if held.any() else -1
    held &= np.abs(med) <= tol0
    if main >= 0:
        held[main] = True
    region = ids[held[comp]]
    d = d_all[held[comp]]
    field = fit_drift(w.vertices[region], d, plane.frame(), min_cell=cfg.drift_cell_factor * delta)
    resid = _scaled(w, region, d - field.at(w.vertices[region]))
    tol = _tolerance(resid, delta, cfg)
    pos = np.minimum(np.searchsorted(region, seeds), max(region.size - 1, 0))
    good = (region[pos] == seeds) & (np.abs(resid[pos]) <= tol) if region.size else np.zeros(seeds.size, bool)
    return seeds[good], region, resid, tol, field


def _surface_job(k: int):
    w, planes, eq, seeds, open_mask = state()
    return _plane_surface(w, k, planes.planes[k], eq[k], seeds[k], open_mask)


def assign_vertices_to_planes(
    vertices: np.ndarray,
    topology: MeshTopology,
    planes: PlaneSet,
    *,
    voxel_size: float,
    config: RefineConfig | None = None,
    face_normal: np.ndarray | None = None,
    workers: int = 1,
    noise: DepthQuantisation | None = None,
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
    workers : int
        Processes for the per-plane step (forked; the result does not depend on it).
    noise : DepthQuantisation, optional
        A depth sensor frame's noise law: distances are compared in units of the noise at each vertex
        (:func:`planemesh.noise.noise_scale`).

    Returns
    -------
    Assignment
    """
    config = config or RefineConfig()
    n, k_planes, delta = len(vertices), len(planes), float(voxel_size)
    if n == 0 or k_planes == 0:
        none = np.zeros(n, bool)
        return Assignment(np.full(n, -1, dtype=np.int64), none, none, np.zeros(k_planes), delta)
    eq = planes.as_array()
    normals = vertex_normals(
        vertices, topology.faces, adjacency=topology.adjacency, smooth=config.normal_smoothing, face_normal=face_normal
    )
    seed_label, blocked = _seed_from_points(vertices, planes, delta, config)
    has_faces = topology.vertex_face_count > 0
    scale = None if noise is None else noise_scale(vertices, delta, noise)
    lost = None if noise is None else normals_lost(vertices, noise, angular_pitch(vertices, topology.edges))
    w = _Work(
        vertices, topology, normals, SlabIndex(vertices, topology.edges), blocked, has_faces,
        math.cos(math.radians(config.normal_angle_deg)), delta, config, consistently_oriented(topology),
        scale, 1.0 if scale is None else float(scale.max()), lost,
    )  # fmt: skip
    by_seed = _ids_by_label(seed_label, k_planes)
    seeds = [_seed_candidates(w, planes.planes[k], eq[k], by_seed[k]) for k in range(k_planes)]
    open_mask = ~blocked & has_faces
    if workers > 1 and k_planes > 1 and fork_available():  # each plane's step 2 is a pure function
        cost = [int(s.size) for s in seeds]
        found = fork_map(_surface_job, list(range(k_planes)), workers, (w, planes, eq, seeds, open_mask), cost)
    else:
        found = [_plane_surface(w, k, planes.planes[k], eq[k], seeds[k], open_mask) for k in range(k_planes)]
    tolerance = np.array([f[3] for f in found])
    by_depth = None if noise is None else partial(noise_scale, base=delta, model=noise)
    surfaces = PlaneSurfaces(eq, tolerance, [f[4] for f in found], by_depth)
    label = np.full(n, -1, dtype=np.int64)
    seed_mask = np.zeros(n, dtype=bool)
    for k, (s, *_rest) in enumerate(found):
        seed_mask[s] = True
        label[s[label[s] < 0]] = k
    twins = twin_groups(vertices, surfaces, [f[0] for f in found], config.twin_angle_deg)
    if config.grow:
        label = _grow(w, label, found, twins, planes)
        label = _join_ring(vertices, topology, label, surfaces, blocked)
    if config.max_island_vertices > 0:
        label = absorb_islands(vertices, topology, label, surfaces, config)
    if config.open_regions:
        label = _open_regions(topology, label)
        if config.max_island_vertices > 0:
            # what the opening dropped inside one plane's region (a few vertices a nearly coplanar
            # plane had taken) is now an island of that region: give it back
            label = absorb_islands(vertices, topology, label, surfaces, config)
    if config.close_pinches:
        label = _close_pinches(vertices, topology, label, surfaces, blocked)
    label[~has_faces] = -1  # vertices no face uses are not part of any surface
    return Assignment(label, seed_mask & has_faces, blocked, tolerance, delta, surfaces, twins)


def _close_pinches(vertices, topology, label, surfaces: PlaneSurfaces, blocked, rounds: int = 4, reach: float = 2.0):
    """Step 8: where a region's boundary touches itself at a vertex (a pinch: noise, or two holes
    meeting), its unassigned neighbours within ``reach`` τ of the plane's surface join it, closing the
    gap instead of leaving the refinement to cut a ring of faces out around the vertex."""
    out = label.copy()
    for _ in range(rounds):
        pinch = pinch_vertices(topology, out)
        if pinch.size == 0:
            break
        nb, row = gather_rows(topology.adjacency, pinch)
        k = out[pinch[row]]
        free = (out[nb] < 0) & ~blocked[nb] & (topology.vertex_face_count[nb] > 0)
        nb, k = nb[free], k[free]
        if nb.size == 0:
            break
        ok = surfaces.distance(vertices[nb], k) <= reach * surfaces.tolerance[k]
        nb, k = nb[ok], k[ok]
        if nb.size == 0:
            break
        u, first = np.unique(nb, return_index=True)
        out[u] = k[first]
    return out


def _grow(w: _Work, label, found, twins, planes):
    """Steps 3 and 4: each plane's region within τ of its surface, connected to its seeds; a part
    reached by twins goes whole to one of them; an open vertex reached by several planes goes to the
    nearest surface (seeds of one plane stay with it, unless its twin took their part)."""
    n = len(w.vertices)
    seed_label = label.copy()
    open_label = (label < 0) & ~w.blocked
    reached = []
    for k, (_seeds, region, resid, tol, _f) in enumerate(found):
        take = np.abs(resid) <= tol
        ids_k, r_k = region[take], np.abs(resid[take])
        mine = (seed_label[ids_k] == k) | open_label[ids_k] | (twins[np.maximum(seed_label[ids_k], 0)] == twins[k])
        ids_k, r_k = ids_k[mine], r_k[mine]
        ids, comp, n_comp = subgraph_components(w.topology, ids_k)
        held = np.zeros(max(n_comp, 1), dtype=bool)
        held[comp[seed_label[ids] == k]] = True
        at = held[comp]
        reached.append((ids[at], r_k[np.searchsorted(ids_k, ids[at])]))
    reached, moved = _resolve_twins(w, reached, twins, found, planes, seed_label)
    reached = contested(w.vertices, w.topology.adjacency, w.scale, reached, open_label | moved, planes.as_array())
    best = np.full(n, np.inf)
    grown = np.full(n, -1, dtype=np.int64)
    for k, (ids, r) in enumerate(reached):
        free = open_label[ids] | moved[ids]
        ids, r = ids[free], r[free]
        closer = r < best[ids]
        best[ids[closer]] = r[closer]
        grown[ids[closer]] = k
    out = seed_label.copy()
    out[moved] = -1
    take = grown >= 0
    out[take] = grown[take]
    return out


def _resolve_twins(w: _Work, reached, twins, found, planes, seed_label):
    """Step 4: twins never fragment a surface.  Where the twins of a group face opposite ways and the
    mesh is oriented, a vertex can only go to a twin its faces agree with (the hidden bottom of a box
    gets nothing of the table top); then, among the twins facing one way, every connected part of what
    they reached goes whole to the one with most seeds in it.  Returns the new reached sets and the
    seed vertices whose plane lost them (a mask)."""
    out = list(reached)
    moved = np.zeros(len(w.vertices), dtype=bool)
    eq = planes.as_array()
    seeds_of = None
    for g in np.unique(twins).tolist():
        members = np.flatnonzero(twins == g)
        if members.size < 2:
            continue
        ref = eq[members[0], :3]
        side = np.where(eq[members, :3] @ ref >= 0, 1, -1)
        if (side < 0).any() and w.oriented:
            for m in members.tolist():
                ids_m, r_m = out[m]
                agree = (w.normals[ids_m] @ eq[m, :3]) > 0
                out[m] = (ids_m[agree], r_m[agree])
                if seeds_of is None:
                    seeds_of = _ids_by_label(seed_label, len(eq))
                seeds_m = seeds_of[m]
                moved[seeds_m[(w.normals[seeds_m] @ eq[m, :3]) <= 0]] = True  # its seeds facing away
            classes = [members[side > 0], members[side < 0]]
        else:
            classes = [members]
        for cls in classes:
            if cls.size >= 2:
                _whole_parts(w, out, moved, cls, seed_label)
    return out, moved


def _whole_parts(w: _Work, out, moved, members, seed_label) -> None:
    """Every connected part of what ``members`` reached goes to the member with most seeds in it (in place;
    linear in what they reached, however many members)."""
    ids = np.unique(np.concatenate([out[m][0] for m in members.tolist()]))
    if ids.size == 0:
        return
    cid, comp, n_comp = subgraph_components(w.topology, ids)
    pos = np.full(int(max(members.max(), seed_label.max(), 0)) + 1, -1, dtype=np.int64)
    pos[members] = np.arange(members.size)
    sl = seed_label[cid]
    j = np.where(sl >= 0, pos[np.maximum(sl, 0)], -1)
    score = np.bincount(comp[j >= 0] * members.size + j[j >= 0], minlength=n_comp * members.size)
    owner = members[np.argmax(score.reshape(n_comp, members.size), axis=1)][comp]  # ties: the first member
    lost = (j >= 0) & (sl != owner)
    moved[cid[lost]] = True
    # each member's new set: the vertices it owns among everything the members reached, each with the
    # residual of its first occurrence in member order
    all_ids = np.concatenate([out[m][0] for m in members.tolist()])
    all_r = np.concatenate([out[m][1] for m in members.tolist()])
    all_own = owner[np.searchsorted(cid, all_ids)]
    order = np.lexsort((np.arange(all_ids.size), all_ids, all_own))
    ids_s, r_s, own_s = all_ids[order], all_r[order], all_own[order]
    first = np.r_[True, (ids_s[1:] != ids_s[:-1]) | (own_s[1:] != own_s[:-1])]
    ids_s, r_s, own_s = ids_s[first], r_s[first], own_s[first]
    bounds = np.searchsorted(own_s, np.stack([members, members + 1]))
    for m, lo, hi in zip(members.tolist(), bounds[0].tolist(), bounds[1].tolist()):
        out[m] = (ids_s[lo:hi], r_s[lo:hi])


def _join_ring(vertices, topology, label, surfaces: PlaneSurfaces, blocked, reach: float = 0.5):
    """Step 5: unassigned vertices next to a plane's region and within ``reach`` times its tolerance of
    its surface join it, whatever their normal.  One ring only; next to several planes, the one
    nearest relative to its tolerance wins."""
    free = np.flatnonzero((label < 0) & ~blocked & (topology.vertex_face_count > 0))
    if free.size == 0:
        return label
    nb, row = gather_rows(topology.adjacency, free)
    k = label[nb]
    on = k >= 0
    row, k = row[on], k[on]
    rel = surfaces.distance(vertices[free[row]], k) / surfaces.tolerance[k]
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
