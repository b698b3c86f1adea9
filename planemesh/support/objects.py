"""Objects standing on a supportive plane: finding them, giving them their own vertices, sealing them.

Candidates are the edge-connected components of the faces that rise from the plane
(:func:`object_components`); :mod:`~planemesh.support.completion` decides which of them stand on a
patch.  :func:`detach_and_seal` gives an accepted object its own copies of the vertices it shares
with the scene and caps each open contact loop lying on the plane with a planar triangulation
oriented against the object's faces, so a closed object stays closed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..config import RefineConfig
from ..intersections import guard_pairs
from ..planes import Plane
from ..refine.guards import rows_differ
from ..refine.regions import PatchProblem, chain_cycles, planar_face_labels
from ..refine.retriangulate import auto_grid_spacing, signed_area, triangulate_polygon
from ..topology import build_topology, face_adjacency_pairs, face_normals, half_edges, orientation_conflict_mask
from .types import SupportObject

__all__ = [
    "PlaneSide",
    "object_components",
    "detach_and_seal",
    "open_loops",
    "triangulate_clear_of",
    "edge_set",
    "edge_ids",
    "grid_spacing_for",
]


@dataclass(frozen=True, eq=False)
class PlaneSide:
    """A supportive plane seen from the side its objects stand on.

    ``up`` is its unit normal on that side, ``offset`` the plane's offset along it
    (``up . x + offset = 0``), ``origin, u, v`` a frame on the plane with ``u x v = up``, so
    counter-clockwise faces in (u, v) look up.
    """

    index: int
    plane: Plane
    up: np.ndarray
    offset: float
    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray

    @classmethod
    def of(cls, index: int, plane: Plane, up: np.ndarray, offset: float) -> PlaneSide:
        _, u, v = plane.frame()
        if float(np.cross(u, v) @ up) < 0:
            u, v = v, u
        return cls(index, plane, up, offset, -offset * up, u, v)

    def to_2d(self, points: np.ndarray) -> np.ndarray:
        """(P, 3) points -> (P, 2) coordinates in the frame (their projection onto the plane)."""
        r = points - self.origin
        return np.stack([r @ self.u, r @ self.v], axis=1)

    def to_3d(self, xy: np.ndarray) -> np.ndarray:
        """(P, 2) frame coordinates -> (P, 3) points on the plane."""
        return self.origin + xy[:, :1] * self.u + xy[:, 1:2] * self.v

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed height of (P, 3) points above the plane."""
        return points @ self.up + self.offset


def grid_spacing_for(rconf: RefineConfig, delta: float, area: float) -> float:
    """The refinement's grid spacing for a polygon of ``area`` (its ``grid_spacing`` when set)."""
    if rconf.grid_spacing is not None:
        return rconf.grid_spacing
    return auto_grid_spacing(area, delta, spacing_factor=rconf.grid_spacing_factor, grid_cells=rconf.grid_cells)


def boundary_half_edges(faces: np.ndarray) -> np.ndarray:
    """(B, 2) half-edges of ``faces`` whose edge no other face of the set uses."""
    if len(faces) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    t = build_topology(int(faces.max()) + 1, faces)
    return half_edges(faces)[t.edge_face_count[t.face_edges.ravel()] == 1]


def open_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Open boundary loops of a face set, in the direction of its half-edges ([] when pinched)."""
    bnd = boundary_half_edges(faces)
    if len(bnd) == 0 or np.unique(bnd[:, 0]).size != len(bnd):
        return []
    return chain_cycles(bnd[:, 0], bnd[:, 1]) or []


def edge_set(faces: np.ndarray) -> set:
    """The undirected edges of ``faces`` as sorted id pairs."""
    e = half_edges(faces)
    return set(map(tuple, np.unique(np.sort(e, axis=1), axis=0).tolist()))


def edge_ids(topo, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Index into ``topo.edges`` of each edge ``(a[i], b[i])`` (which must exist)."""
    n = np.int64(max(topo.n_vertices, 1))
    keys = topo.edges[:, 0] * n + topo.edges[:, 1]
    q = np.minimum(a, b) * n + np.maximum(a, b)
    return np.searchsorted(keys, q)


def triangulate_clear_of(xy, seg, poly, ids, avoid, *, spacing, margin, rounds: int = 6):
    """:func:`~planemesh.refine.retriangulate.triangulate_polygon`, with no chord between two known vertices
    that is an edge in ``avoid``.

    ``ids`` maps the local ring vertices to mesh vertex ids (-1 new); ``avoid`` is a set of
    sorted id pairs already used by faces that stay.  A chord that would duplicate one of
    them (a non-manifold edge) is split by inserting its midpoint, and the triangulation redone.
    """
    extra = np.zeros((0, 2))
    nb = len(xy)
    ring = set((seg[:, 0] * nb + seg[:, 1]).tolist()) | set((seg[:, 1] * nb + seg[:, 0]).tolist())
    for _ in range(rounds):
        out = triangulate_polygon(xy, seg, poly, spacing=spacing, margin=margin, extra=extra)
        if isinstance(out, PatchProblem):
            return out
        grid, tris = out
        e = tris[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        e = e[(e[:, 0] < nb) & (e[:, 1] < nb)]
        e = e[[int(x) not in ring for x in e[:, 0] * nb + e[:, 1]]]  # chords only: the loops are meant to be shared
        a, b = ids[e[:, 0]], ids[e[:, 1]]
        ok = (a >= 0) & (b >= 0)
        clash = [i for i in np.flatnonzero(ok) if (min(a[i], b[i]), max(a[i], b[i])) in avoid]
        if not clash:
            return grid, tris
        mids = 0.5 * (xy[e[clash, 0]] + xy[e[clash, 1]])
        extra = np.unique(np.vstack([extra, mids]), axis=0)
    return PatchProblem("triangulation keeps duplicating an existing edge", np.zeros(0, dtype=np.int64))


def object_components(state, topo, side: PlaneSide, delta: float, config) -> tuple[np.ndarray, np.ndarray]:
    """Edge-connected components of the faces that rise from the plane (candidate objects).

    Returns ``(component of each face or -1, height of each vertex above the plane)``.
    """
    v, f = state.vertices, state.faces
    h = side.height(v)
    hv = h[f]
    fn = face_normals(v, f)
    norm = np.linalg.norm(fn, axis=1)
    level = np.abs(fn @ side.up) > math.cos(math.radians(45.0)) * np.maximum(norm, 1e-300)
    fl = planar_face_labels(f, state.vertex_plane)
    eps = config.contact_tolerance_factor * delta
    lo, hi = hv.min(axis=1), hv.max(axis=1)
    # rises from the plane (more above it than below), or lies flat on it (an overhanging bottom)
    cand = (fl != side.index) & (state.face_object < 0) & (lo >= -eps) & ((hi > -lo) | level)
    cid = np.flatnonzero(cand)
    comp = np.full(len(f), -1, dtype=np.int64)
    if cid.size == 0:
        return comp, h
    a, b = face_adjacency_pairs(topo.face_edges[cid])
    g = sp.coo_matrix((np.ones(a.size, dtype=bool), (a, b)), shape=(cid.size, cid.size))
    _, lab = connected_components(g, directed=False)
    comp[cid] = lab
    return comp, h


def _own_vertices(state, index: int, plane_index: int) -> None:
    """Give object ``index`` its own copies of the vertices it shares with anything else (in place)."""
    v, f, fo = state.vertices, state.faces, state.face_object
    mine = fo == index
    other_used = np.zeros(len(v), dtype=bool)
    other_used[f[~mine].ravel()] = True
    ov = np.unique(f[mine])
    shared = ov[other_used[ov]]
    if shared.size:
        remap = np.arange(len(v), dtype=np.int64)
        remap[shared] = len(v) + np.arange(shared.size)
        v = np.vstack([v, v[shared]])
        state.vertex_plane = np.r_[state.vertex_plane, np.full(shared.size, -1, dtype=np.int64)]
        f = f.copy()
        f[mine] = remap[f[mine]]
    mv = np.unique(f[mine])
    state.vertex_plane[mv[state.vertex_plane[mv] == plane_index]] = -1  # contact vertices belong to the object
    state.vertices, state.faces = v, f


CAP_LIFT = 1e-10  # caps of detached objects lie this much of the scene's size above their plane


def _lift(state, index: int, caps: list, side: PlaneSide, lift: float) -> None:
    """Caps up by ``lift``, the rest of object ``index`` to at least twice that above the plane."""
    f, fo = state.faces, state.face_object
    on_cap = np.unique(np.vstack(caps)) if caps else np.zeros(0, dtype=np.int64)
    state.vertices[on_cap] += lift * side.up
    ov = np.setdiff1d(np.unique(f[fo == index]), on_cap)
    h = side.height(state.vertices[ov])
    low = h < 2 * lift
    state.vertices[ov[low]] += np.outer(2 * lift - h[low], side.up)


def _clear_caps(state, home, index: int, caps: list, footprint: float, unsealed: list, side, lift: float):
    """Caps that pass through the scene's faces go: a stitched cap whole (the contact stays open, as it was), a
    bottom from the footprint (stitched to nothing) by its crossing faces; where the lift itself would make
    faces cross, the object stays where it was.  Returns ``(caps, footprint)``."""
    n_cap = sum(len(c) for c in caps)
    first = len(state.faces) - n_cap
    loose = bool(unsealed) and unsealed[-1].startswith("open object")
    for trial in range(4 if loose else 1):
        bad = _crosses(state, home, first, index)
        bad = bad[bad >= first]
        if not caps or bad.size == 0:
            break
        if not loose or trial == 3:
            state.vertices[: len(home)] = home
            state.faces, state.face_object = state.faces[:first], state.face_object[:first]
            caps, footprint, n_cap = [], 0.0, 0
            unsealed.append("its cap would cross other faces")
            _lift(state, index, caps, side, lift)
            break
        t = state.vertices[state.faces[bad]]
        footprint -= 0.5 * float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())
        keep = np.ones(len(state.faces), dtype=bool)
        keep[bad] = False
        state.faces, state.face_object = state.faces[keep], state.face_object[keep]
        n_cap -= bad.size
        caps = [state.faces[first:]] if n_cap else []
    if _crosses(state, home, len(state.faces), index).size:
        state.vertices[: len(home)] = home
    return caps, max(footprint, 0.0)


def _crosses(state, home: np.ndarray, first_new: int, index: int) -> np.ndarray:
    """The faces of the pairs where a face from ``first_new`` on, or one at a vertex that moved from ``home``,
    passes through a face of the scene (vertices at one place count as one: the object meets the scene where
    it stood).  A cap against the object's own faces is not counted: an overhanging bottom, flat on the plane,
    that the cap doubles inside the closed object (the benchmarks count those)."""
    f = state.faces
    moved = np.zeros(len(state.vertices), dtype=bool)
    moved[: len(home)] = rows_differ(state.vertices[: len(home)], home)
    interest = moved[f].any(axis=1)
    interest[first_new:] = True
    if not interest.any():
        return np.zeros(0, dtype=np.int64)
    pairs = guard_pairs(state.vertices, f, faces_of_interest=interest, weld=True)
    pairs = pairs[~(state.face_object[pairs] == index).all(axis=1)]
    return np.unique(pairs.ravel())


def _contact_loops(bnd: np.ndarray, unsealed: list) -> list[np.ndarray]:
    if not len(bnd):
        return []
    starts = bnd[:, 0]
    if np.unique(starts).size != starts.size:
        unsealed.append("pinched open boundary")
        return []
    loops = chain_cycles(starts, bnd[:, 1]) or []
    if not loops:
        unsealed.append("open boundary does not close into loops")
    return loops


def _cap_contact_loop(state, lp, side: PlaneSide, avoid, eps, delta, rconf, unsealed):
    """Cap one open loop lying on the plane: ``(cap faces, area)`` (vertices moved onto the plane,
    grid vertices appended to the state), or None (left open; ``unsealed`` says why when it is a
    contact loop that failed)."""
    import shapely

    v = state.vertices
    hl = side.height(v[lp])
    if np.abs(hl).max() > eps:
        return None  # an open boundary away from the plane (unseen side of the object): left open
    p = v[lp] - np.outer(hl, side.up)
    xy = side.to_2d(p)
    area = signed_area(xy)
    ring = np.arange(len(lp)) if area > 0 else np.arange(len(lp))[::-1]
    poly = shapely.Polygon(xy[ring])
    if len(lp) < 3 or not poly.is_valid or poly.area <= 0:
        unsealed.append(f"contact loop of {len(lp)} vertices is not a simple polygon on the plane")
        return None
    seg = np.stack([np.arange(len(lp)), np.roll(np.arange(len(lp)), -1)], axis=1)
    spacing = grid_spacing_for(rconf, delta, poly.area)
    tri = triangulate_clear_of(xy[ring], seg, poly, lp[ring], avoid, spacing=spacing, margin=rconf.grid_margin)
    if isinstance(tri, PatchProblem):
        unsealed.append(f"contact loop: {tri.reason}")
        return None
    grid, t = tri
    ids = np.r_[lp[ring], len(v) + np.arange(len(grid))]
    cap = ids[t]
    # the cap must run each loop edge against the object's half-edge (a -> b becomes b -> a)
    a, b = lp[0], lp[1]
    che = half_edges(cap)
    if np.any((che[:, 0] == a) & (che[:, 1] == b)):
        cap = cap[:, ::-1]
    v[lp] = p
    state.vertices = np.vstack([v, side.to_3d(grid)])
    state.vertex_plane = np.r_[state.vertex_plane, np.full(len(grid), -1, dtype=np.int64)]
    return cap, float(poly.area)


def _footprint_bottom(state, obj_faces, side: PlaneSide, delta, rconf):
    """An object seen from one side (a single scan): its open boundary runs from the contact up the
    silhouette, so no loop lies on the plane; its bottom is the convex hull of its projection on the
    plane, facing down (not stitched to the object's faces).  ``(cap faces, area)`` or None."""
    import shapely

    v = state.vertices
    ov = np.unique(obj_faces)
    hull = shapely.MultiPoint(side.to_2d(v[ov])).convex_hull
    if not (isinstance(hull, shapely.Polygon) and hull.area > 0):
        return None
    xy = np.asarray(shapely.geometry.polygon.orient(hull).exterior.coords)[:-1]
    seg = np.stack([np.arange(len(xy)), np.roll(np.arange(len(xy)), -1)], axis=1)
    spacing = grid_spacing_for(rconf, delta, hull.area)
    tri = triangulate_polygon(xy, seg, hull, spacing=spacing, margin=rconf.grid_margin)
    if isinstance(tri, PatchProblem):
        return None
    grid, t = tri
    pts = np.vstack([xy, grid])
    cap = (len(v) + t)[:, ::-1]  # facing -up, out of the object's bottom
    state.vertices = np.vstack([v, side.to_3d(pts)])
    state.vertex_plane = np.r_[state.vertex_plane, np.full(len(pts), -1, dtype=np.int64)]
    return cap, float(hull.area)


def detach_and_seal(state, index: int, side: PlaneSide, delta: float, rconf: RefineConfig) -> SupportObject:
    """Give object ``index`` its own vertices and cap its contact loops on the plane."""
    _own_vertices(state, index, side.index)
    home = state.vertices.copy()  # where the object's vertices were, to go back to where a cap would cross
    obj_faces = state.faces[state.face_object == index]
    bnd = boundary_half_edges(obj_faces)
    caps, unsealed, footprint = [], [], 0.0
    eps = max(delta, 1e-12)
    loops = _contact_loops(bnd, unsealed)
    avoid = None
    for lp in loops:
        if avoid is None and np.abs(side.height(state.vertices[lp])).max() <= eps:
            on_open = np.zeros(len(state.vertices), dtype=bool)
            on_open[bnd.ravel()] = True
            avoid = edge_set(obj_faces[on_open[obj_faces].any(axis=1)])
        got = _cap_contact_loop(state, lp, side, avoid, eps, delta, rconf, unsealed)
        if got is not None:
            caps.append(got[0])
            footprint += got[1]
    v = state.vertices
    if not caps and len(bnd) and (not loops or any(np.abs(side.height(v[lp])).min() <= eps for lp in loops)):
        got = _footprint_bottom(state, obj_faces, side, delta, rconf)
        if got is not None:
            caps.append(got[0])
            footprint += got[1]
            unsealed.append("open object: bottom cap from its footprint, not stitched to its faces")
    f, fo = state.faces, state.face_object
    if caps:
        cap_all = np.vstack(caps)
        f = np.vstack([f, cap_all])
        fo = np.r_[fo, np.full(len(cap_all), index, dtype=np.int64)]
    state.faces, state.face_object = f, fo
    # the object stands a hair above the plane (1e-10 of the scene's size, its extent or its distance from the
    # origin: a million times the rounding of its coordinates, far below any noise): its caps on the plane would
    # overlap the completed plane under them face against face, and its vertices on the plane would touch it.
    # Caps and bottoms go up by that much, the rest of the object to at least twice that (a bottom not
    # stitched to the object's faces stays clear of them)
    v_all = state.vertices
    lift = CAP_LIFT * max(float(np.ptp(v_all, axis=0).max()), float(np.abs(v_all).max()), 1e-300)
    _lift(state, index, caps, side, lift)
    caps, footprint = _clear_caps(state, home, index, caps, footprint, unsealed, side, lift)
    # closed: every edge of the object used by exactly two faces, consistently oriented
    of = f[fo == index]
    t = build_topology(len(state.vertices), of)
    _, wrong = orientation_conflict_mask(of, t.face_edges.ravel(), t.edge_face_count, len(t.edges))
    closed = bool(np.all(t.edge_face_count == 2) and not wrong.any())
    plane = side.plane
    return SupportObject(
        index, int(plane.id), side.up.copy(), float(side.offset), footprint, len(caps), unsealed, closed
    )
