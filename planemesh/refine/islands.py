"""Small unassigned islands next to one plane: noise bumps enclosed by it, and curled flaps at open borders."""

from __future__ import annotations

import numpy as np

from ..topology import face_normals, subgraph_components

__all__ = ["island_planes", "absorb_islands"]


def absorb_islands(vertices, topology, label, surfaces, config):
    """Give small enclosed unassigned islands to the single plane around them (a copy of ``label``)."""
    ids, plane = island_planes(vertices, topology, label, surfaces, config)
    out = label.copy()
    out[ids] = plane
    return out


def island_planes(vertices, topology, label, surfaces, config, *, open_border: bool = False, reach: float = 2.0):
    """Small unassigned islands bordered by one plane only, within ``reach`` times its tolerance of
    its surface (:class:`planemesh.refine.drift.PlaneSurfaces`): ``(vertex ids, plane of each)``.  Small: at most ``config.max_island_vertices`` vertices, or
    an area of at most ``config.max_island_area_factor`` times the plane's tolerance squared.

    ``open_border=False``: the islands enclosed by their plane (none of their vertices on an open
    boundary of the mesh), which :func:`assign_vertices_to_planes` gives to it.  True: only those that
    touch an open boundary instead, the curled flaps at the edge of a scan that the refinement snaps
    onto the plane without labelling them.
    """
    tolerance = surfaces.tolerance
    free = label < 0
    none = np.zeros(0, dtype=np.int64)
    ids, comp, n_comp = subgraph_components(topology, free)
    if n_comp == 0:
        return none, none
    size = np.bincount(comp, minlength=n_comp)
    comp_of = np.full(len(label), -1, dtype=np.int64)
    comp_of[ids] = comp
    e0, e1 = topology.edges[:, 0], topology.edges[:, 1]
    # edges between an island vertex and an assigned vertex, both directions (only edges at an island
    # vertex can be one: the others are not gathered)
    at = np.flatnonzero(free[e0] | free[e1])
    e0, e1 = e0[at], e1[at]
    c0, c1, l0, l1 = comp_of[e0], comp_of[e1], label[e0], label[e1]
    fwd, back = (c0 >= 0) & (l1 >= 0), (c1 >= 0) & (l0 >= 0)
    ca, lb = np.r_[c0[fwd], c1[back]], np.r_[l1[fwd], l0[back]]
    lo = np.full(n_comp, np.iinfo(np.int64).max)
    hi = np.full(n_comp, -1)
    np.minimum.at(lo, ca, lb)
    np.maximum.at(hi, ca, lb)
    touches_open = np.zeros(n_comp, dtype=bool)
    open_v = topology.open_vertex_mask
    touches_open[comp[open_v[ids]]] = True
    cand = (hi >= 0) & (lo == hi) & (touches_open == open_border)
    plane = np.where(cand, hi, 0)
    small = size <= config.max_island_vertices
    big = cand & ~small
    area_factor = config.max_island_area_factor
    if area_factor > 0 and big.any():
        # a bump of a given size has more vertices on a denser mesh: by area, in units of τ²; a third
        # of each face's area goes to each of its corners in a big candidate island
        in_big = np.zeros(len(label), dtype=bool)
        in_big[ids[big[comp]]] = True
        tf = topology.faces
        f = tf[in_big[tf[:, 0]] | in_big[tf[:, 1]] | in_big[tf[:, 2]]]
        fa = 0.5 * np.linalg.norm(face_normals(vertices, f), axis=1)
        corner = f.ravel()
        inside = in_big[corner]
        area = np.bincount(comp_of[corner[inside]], weights=np.repeat(fa / 3, 3)[inside], minlength=n_comp)
        small |= area <= area_factor * tolerance[plane] ** 2
    cand &= small
    if not cand.any():
        return none, none
    # the farthest vertex of each candidate from its plane's surface (no other island is measured)
    inner = cand[comp]
    ids, comp = ids[inner], comp[inner]
    dist = surfaces.distance(vertices[ids], plane[comp])
    worst = np.zeros(n_comp)
    np.maximum.at(worst, comp, dist)
    cand &= worst <= reach * tolerance[plane]
    take = cand[comp]
    return ids[take], plane[comp[take]]
