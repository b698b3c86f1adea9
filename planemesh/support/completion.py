"""Completion of one supportive plane: objects standing on each patch, new outline, re-triangulation.

For each patch of the plane (:func:`correct_plane`): the objects standing on it are chosen among
the candidate components; holes whose boundary touches only objects or nothing (occlusion voids)
are filled; the footprints of objects welded to the plane's side join the outline; the outline grows
to the requested extent (convex hull, minimum rectangle) across open edges and object contacts only;
and the new polygon is triangulated with every edge shared with the rest of the scene kept as a
constraint edge with its vertex ids, so nothing that stays is cracked.  Failures are
:class:`~planemesh.refine.regions.PatchProblem` s, as in the refinement.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..config import RefineConfig
from ..fitting import robust_sigma
from ..intersections import guard_pairs
from ..refine.regions import PatchProblem, PatchTopology, patch_topology, shrink_patch, split_patches
from ..refine.retriangulate import signed_area
from ..topology import build_topology, face_normals
from .objects import (
    PlaneSide,
    detach_and_seal,
    edge_ids,
    edge_set,
    grid_spacing_for,
    object_components,
    open_loops,
    triangulate_clear_of,
)
from .types import PatchCompletion, PlaneReport, SupportConfig

__all__ = ["CorrectionState", "Completion", "correct_plane"]

log = logging.getLogger(__name__)


@dataclass
class CorrectionState:
    """The scene while planes are corrected one after the other (arrays replaced as they change)."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_plane: np.ndarray
    face_object: np.ndarray
    objects: list
    reports: list
    input_residuals: dict = field(default_factory=dict)

    def copy(self) -> CorrectionState:
        return CorrectionState(
            self.vertices.copy(),
            self.faces.copy(),
            self.vertex_plane.copy(),
            self.face_object.copy(),
            list(self.objects),
            list(self.reports),
            dict(self.input_residuals),
        )

    def input_sigma(self, k: int) -> float:
        """Robust noise of plane ``k``'s input vertices (0 when unknown)."""
        res = self.input_residuals.get(k)
        return 0.0 if res is None or res.size == 0 else robust_sigma(res)

    def area(self, face_ids) -> float:
        return 0.5 * float(np.linalg.norm(face_normals(self.vertices, self.faces[face_ids]), axis=1).sum())


@dataclass(eq=False)
class PatchContext:
    """Everything the completion of one patch reads."""

    state: CorrectionState
    topo: object
    patch: PatchTopology
    comp: np.ndarray  # candidate object component of each face, -1 none
    h: np.ndarray  # height of each vertex above the plane
    side: PlaneSide
    face_in_patch: np.ndarray
    config: SupportConfig
    rconf: RefineConfig
    delta: float
    next_id: int


@dataclass(eq=False)
class Completion:
    """A completed patch: new faces (mesh ids, new vertices numbered from ``next_id``), the new
    vertices' positions, the objects standing on it (their face ids) and the report's figures."""

    faces: np.ndarray
    points: np.ndarray
    objects: list
    info: dict


@dataclass(eq=False)
class _Outline:
    """The patch's loops in the plane's frame."""

    loops: list
    loop_ids: np.ndarray
    loop_xy: list
    outer: int
    outer_poly: object
    scale: float
    on_loop: np.ndarray
    on_outer: np.ndarray


def _outline(ctx: PatchContext) -> _Outline | PatchProblem:
    import shapely

    v = ctx.state.vertices
    loops = ctx.patch.loops
    loop_ids = ctx.patch.boundary_vertex_ids
    xy_all = ctx.side.to_2d(v[loop_ids])
    sizes = np.array([len(lp) for lp in loops])
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    loop_xy = [xy_all[s : s + n] for s, n in zip(starts, sizes)]
    signed = np.array([signed_area(xy) for xy in loop_xy])
    outer = int(np.argmax(signed))
    none = np.zeros(0, dtype=np.int64)
    if signed[outer] <= 0:
        return PatchProblem("no counter-clockwise outer loop", none)
    scale = float(np.ptp(xy_all, axis=0).max()) or 1.0
    on_loop = np.zeros(len(v), dtype=bool)
    on_loop[loop_ids] = True
    on_outer = np.zeros(len(v), dtype=bool)
    on_outer[loops[outer]] = True
    outer_poly = shapely.Polygon(loop_xy[outer])
    if not outer_poly.is_valid:
        reason = f"outer loop is not a simple polygon on the plane ({shapely.is_valid_reason(outer_poly)})"
        return PatchProblem(reason, none)
    return _Outline(loops, loop_ids, loop_xy, outer, outer_poly, scale, on_loop, on_outer)


def _standing_objects(ctx: PatchContext, ol: _Outline) -> list[np.ndarray]:
    """Face ids of each candidate component that stands on this patch."""
    import shapely

    v, f, h, config, delta = ctx.state.vertices, ctx.state.faces, ctx.h, ctx.config, ctx.delta
    pt = ctx.patch
    touching = np.unique(ctx.comp[ol.on_loop[f].any(axis=1)])
    touching = touching[touching >= 0]
    buffered = ol.outer_poly.convex_hull.buffer(0.1 * math.sqrt(ol.outer_poly.area) + 2 * delta)
    # noise bumps are not objects: an object rises above the plane's noise (6 sigma of its residuals)
    near = np.abs(h[pt.boundary_vertex_ids]) <= 4 * delta
    pv = np.unique(f[ctx.face_in_patch])
    res = np.r_[h[pv], h[pt.boundary_vertex_ids[near]]]
    sigma = max(robust_sigma(res), ctx.state.input_sigma(pt.plane_index))
    min_h = max(
        config.min_object_height_factor * delta,
        6.0 * sigma,
        config.min_object_height_fraction * math.sqrt(ol.outer_poly.area),
    )
    n_outer = max(len(ol.loops[ol.outer]), 1)
    accepted = []
    for c in touching:
        fids = np.flatnonzero(ctx.comp == c)
        vids = np.unique(f[fids])
        if h[vids].max() < min_h:
            continue
        if ol.on_outer[vids].sum() > config.max_outer_fraction * n_outer:
            continue
        xy = ctx.side.to_2d(v[vids])
        inside = shapely.contains_xy(buffered, xy[:, 0], xy[:, 1])
        if inside.mean() < config.min_inside_fraction:
            continue
        accepted.append(fids)
    return accepted


def _footprints(ctx: PatchContext, accepted, edge_kept):
    """The objects' contact loops on the plane as polygons, and the footprint edges shared with kept
    faces ("rim" edges: an object welded to kept geometry along the plane, such as a box flush with
    the table's side), which become part of the completed plane's boundary so the side is stitched to
    the completed top instead of being left open."""
    import shapely

    v, f = ctx.state.vertices, ctx.state.faces
    eps = ctx.config.contact_tolerance_factor * ctx.delta
    flat = np.abs(ctx.h) <= eps
    footprints, rim_edges = [], []
    for fids in accepted:
        for lp in open_loops(f[fids]):
            if flat[lp].all() and len(lp) >= 3:
                fp = shapely.Polygon(ctx.side.to_2d(v[lp]))
                if fp.is_valid and fp.area > 0:
                    footprints.append(fp)
                    nb = np.roll(lp, -1)
                    rim = edge_kept[edge_ids(ctx.topo, lp, nb)]
                    rim_edges.extend(zip(lp[rim].tolist(), nb[rim].tolist()))
    return footprints, rim_edges


def _grown_outline(ctx: PatchContext, ol: _Outline, base, fixed_outer, rim_edges):
    """The outline grown to the requested extent across free (open or object) edges only."""
    import shapely

    config, v = ctx.config, ctx.state.vertices
    lo_ = ol.loop_xy[ol.outer]
    mids = [0.5 * (lo_ + np.roll(lo_, -1, axis=0))[fixed_outer]]
    if rim_edges:
        re_ = np.asarray(rim_edges)
        r0, r1 = v[re_[:, 0]] - ctx.side.origin, v[re_[:, 1]] - ctx.side.origin
        mids.append(0.5 * np.stack([(r0 + r1) @ ctx.side.u, (r0 + r1) @ ctx.side.v], axis=1))
    mid = np.vstack(mids)
    if config.extent == "region":
        return base
    ext = base.convex_hull if config.extent == "hull" else shapely.minimum_rotated_rectangle(base)
    pieces = ext.difference(base)
    parts = list(getattr(pieces, "geoms", [pieces])) if not pieces.is_empty else []
    good = []
    for piece in parts:
        if not isinstance(piece, shapely.Polygon) or piece.area <= 1e-12 * ol.scale * ol.scale:
            continue
        if mid.size and np.any(shapely.distance(piece, shapely.points(mid)) <= 1e-9 * ol.scale):
            continue
        good.append(piece)
    if good:
        union = shapely.unary_union([base, *good])
        if isinstance(union, shapely.Polygon) and union.is_valid:
            return shapely.Polygon(union.exterior)
    return base


def _triangulate_outline(ctx: PatchContext, ol: _Outline, attempts, kept_holes, known_ids, avoid):
    """The first of ``attempts`` (``(outline, required edges)``) that triangulates with every required
    edge kept as a boundary segment: ``(polygon, ring points, ring ids, (grid, triangles), spacing,
    attempt index)`` or None."""
    import shapely

    rel_k = ctx.state.vertices[known_ids] - ctx.side.origin
    tree = cKDTree(np.stack([rel_k @ ctx.side.u, rel_k @ ctx.side.v], axis=1))
    for n_try, (attempt, required) in enumerate(attempts):
        poly = shapely.geometry.polygon.orient(shapely.Polygon(attempt.exterior, [ol.loop_xy[i] for i in kept_holes]))
        if not poly.is_valid:
            continue
        rings = [np.asarray(poly.exterior.coords)[:-1]] + [np.asarray(r.coords)[:-1] for r in poly.interiors]
        xy = np.vstack(rings)
        d, near = tree.query(xy)
        ids = np.where(d <= 1e-9 * ol.scale, known_ids[near], -1)
        known = ids[ids >= 0]
        if np.unique(known).size != known.size:
            continue
        rs = np.array([len(r) for r in rings])
        rst = np.r_[0, np.cumsum(rs)[:-1]]
        local = np.arange(len(xy))
        nxt = local + 1
        nxt[rst + rs - 1] = rst
        seg = np.stack([local, nxt], axis=1)
        # every edge the patch shares with kept geometry must stay a boundary segment
        have = {(min(ids[a_], ids[b_]), max(ids[a_], ids[b_])) for a_, b_ in seg if ids[a_] >= 0 and ids[b_] >= 0}
        if not required <= have:
            continue
        spacing = grid_spacing_for(ctx.rconf, ctx.delta, poly.area)
        margin = ctx.rconf.grid_margin
        filled_tri = triangulate_clear_of(xy, seg, poly, ids, avoid, spacing=spacing, margin=margin)
        if isinstance(filled_tri, PatchProblem):
            continue
        return poly, xy, ids, filled_tri, spacing, n_try
    return None


def complete_patch(ctx: PatchContext) -> Completion | PatchProblem:
    """New triangulation of one patch of a supportive plane (see the module docstring)."""
    import shapely

    ol = _outline(ctx)
    if isinstance(ol, PatchProblem):
        return ol
    v, f, topo = ctx.state.vertices, ctx.state.faces, ctx.topo
    accepted = _standing_objects(ctx, ol)
    obj_face = np.zeros(len(f), dtype=bool)
    for fids in accepted:
        obj_face[fids] = True
    kept_face = ~ctx.face_in_patch & ~obj_face
    edge_kept = np.zeros(len(topo.edges), dtype=bool)
    edge_kept[topo.face_edges[kept_face].ravel()] = True

    def fixed_edges(loop):
        return edge_kept[edge_ids(topo, loop, np.roll(loop, -1))]

    kept_holes = [i for i, lp in enumerate(ol.loops) if i != ol.outer and fixed_edges(lp).any()]
    filled = len(ol.loops) - 1 - len(kept_holes)
    footprints, rim_edges = _footprints(ctx, accepted, edge_kept)
    rim_ids = np.unique(np.asarray(rim_edges, dtype=np.int64).reshape(-1, 2)) if rim_edges else np.zeros(0, np.int64)
    base = ol.outer_poly
    if footprints:
        union = shapely.unary_union([ol.outer_poly, *footprints])
        if isinstance(union, shapely.Polygon) and union.is_valid:
            base = shapely.Polygon(union.exterior)
        else:
            rim_edges, rim_ids = [], np.zeros(0, np.int64)
    new_outer = _grown_outline(ctx, ol, base, fixed_edges(ol.loops[ol.outer]), rim_edges)

    known_ids = np.r_[ol.loop_ids, rim_ids]
    is_known = np.zeros(len(v), dtype=bool)
    is_known[known_ids] = True
    avoid = edge_set(f[kept_face & is_known[f].any(axis=1)])  # kept edges a chord could duplicate
    need = set()
    for i in [ol.outer, *kept_holes]:
        lp = ol.loops[i]
        fx = fixed_edges(lp)
        need.update((min(a_, b_), max(a_, b_)) for a_, b_ in zip(lp[fx].tolist(), np.roll(lp, -1)[fx].tolist()))
    need_rim = {(min(a_, b_), max(a_, b_)) for a_, b_ in rim_edges}
    attempts = ((new_outer, need | need_rim), (base, need | need_rim), (ol.outer_poly, need))
    got = _triangulate_outline(ctx, ol, attempts, kept_holes, known_ids, avoid)
    if got is None:
        return PatchProblem("the completed polygon could not be triangulated", np.zeros(0, dtype=np.int64))
    poly, xy, ids, (grid, tris), spacing, n_try = got
    new_xy = np.vstack([xy[ids < 0], grid])
    gid = ids.copy()
    gid[ids < 0] = ctx.next_id + np.arange(int((ids < 0).sum()))
    all_ids = np.r_[gid, ctx.next_id + int((ids < 0).sum()) + np.arange(len(grid))]
    info = {
        "area_after": float(poly.area),
        "holes_filled": int(filled),
        "holes_kept": len(kept_holes),
        "extent_grown": bool(attempts[n_try][0] is not ol.outer_poly and ctx.config.extent != "region"),
        "grid_spacing": float(spacing),
        "faces_after": int(len(tris)),
    }
    return Completion(all_ids[tris], ctx.side.to_3d(new_xy), accepted, info)


def _patch_topology(topo, k, patch_faces, state, up, repair_iterations):
    """The patch's topology, shrunk around pinches and the like (a real scan) up to ``repair_iterations``
    times: the faces given up stay as they are.  Returns ``(faces, topology or PatchProblem)``."""
    v, f = state.vertices, state.faces
    pt = patch_topology(topo, k, patch_faces, facing=face_normals(v, f[patch_faces]) @ up)
    for _ in range(repair_iterations):
        if not isinstance(pt, PatchProblem) or pt.bad_vertex_ids.size == 0:
            break
        comps = split_patches(topo, shrink_patch(topo, patch_faces, pt.bad_vertex_ids, rings=1))
        if not comps:
            break
        patch_faces = comps[0]
        pt = patch_topology(topo, k, patch_faces, facing=face_normals(v, f[patch_faces]) @ up)
    return patch_faces, pt


def correct_plane(state: CorrectionState, side: PlaneSide, pf, config: SupportConfig, rconf, delta) -> None:
    """Complete plane ``side.index`` (its faces ``pf``), detach and seal its objects (state updated in place)."""
    k, plane = side.index, side.plane
    v, f = state.vertices, state.faces
    topo = build_topology(len(v), f)
    comp, h = object_components(state, topo, side, delta, config)
    patches = split_patches(topo, pf)
    areas = np.array([state.area(p) for p in patches])
    report = PlaneReport(int(plane.id), plane.label, side.up.tolist(), config.extent, float(areas.sum()))
    face_in_patch = np.zeros(len(f), dtype=bool)
    done: list[tuple[np.ndarray, Completion]] = []
    next_id = len(v)
    for p_idx, patch_faces in enumerate(patches):
        entry = PatchCompletion(int(patch_faces.size), float(areas[p_idx]))
        report.patches.append(entry)
        if areas[p_idx] < config.min_patch_fraction * areas.max():
            entry.status = "skipped: small fragment"
            report.area_after += float(areas[p_idx])
            continue
        patch_faces, pt = _patch_topology(topo, k, patch_faces, state, side.up, rconf.repair_iterations)
        if not isinstance(pt, PatchProblem):
            face_in_patch[:] = False
            face_in_patch[patch_faces] = True
            pt = complete_patch(
                PatchContext(state, topo, pt, comp, h, side, face_in_patch, config, rconf, delta, next_id)
            )
            if isinstance(pt, PatchProblem):
                log.warning(
                    "plane %d: a patch of %d faces was left as it was: %s", plane.id, patch_faces.size, pt.reason
                )
        if not isinstance(pt, PatchProblem) and _completion_crosses(state, patch_faces, pt, side, comp):
            pt = PatchProblem("its completion would cross other faces", np.zeros(0, dtype=np.int64))
            log.warning("plane %d: a patch of %d faces was left as it was: %s", plane.id, patch_faces.size, pt.reason)
        if isinstance(pt, PatchProblem):
            entry.status = f"skipped: {pt.reason}"
            report.area_after += float(areas[p_idx])
            continue
        entry.info, entry.status = pt.info, "completed"
        report.area_after += pt.info["area_after"]
        next_id += len(pt.points)
        done.append((patch_faces, pt))
    if done:
        _apply(state, side, done, report, delta, rconf)
    state.reports.append(report)


def _covered(faces: np.ndarray, on: np.ndarray, at_least: int = 2) -> np.ndarray:
    """(F,) bool: faces with at least ``at_least`` vertices among a completion's (``on``).  With two, a face
    hangs from the completed plane along an edge (the side of a table top, stitched to it), on one side of the
    plane: it touches the completed faces there and crosses none; with three, it lies in the plane with them
    (a sliver along the outline, under the completed faces)."""
    mask = np.zeros(int(max(faces.max(initial=-1), on.max(initial=-1))) + 1, dtype=bool)
    mask[on] = True
    return mask[faces].sum(axis=1) >= at_least


def _completion_crosses(state: CorrectionState, patch_faces, done: Completion, side: PlaneSide, comp) -> bool:
    """Whether the completed patch's faces, with its vertices on the plane, would pass through a face of the
    scene around it (objects standing on the plane aside: they are lifted off it when detached; and the faces
    stitched to the completion along an edge, :func:`_covered`)."""
    v = np.vstack([state.vertices, done.points])
    on = np.unique(done.faces)
    v[on] -= np.outer(v[on] @ side.up + side.offset, side.up)
    keep = comp < 0
    keep[patch_faces] = False
    keep &= ~_covered(state.faces, on)
    f = np.vstack([state.faces[keep], done.faces])
    moved = np.zeros(len(v), dtype=bool)
    moved[on[on < len(state.vertices)]] = True
    interest = moved[f].any(axis=1)
    interest[int(keep.sum()) :] = True
    return len(guard_pairs(v, f, faces_of_interest=interest, weld=True)) > 0


def _apply(state: CorrectionState, side: PlaneSide, done, report: PlaneReport, delta, rconf) -> None:
    """Drop the old patch faces, add the new ones and their new vertices on the plane, then detach
    and seal the objects standing on the completed patches."""
    k, up, offset = side.index, side.up, side.offset
    v, f = state.vertices, state.faces
    pts_all = np.vstack([c.points for _, c in done])
    v = np.vstack([v, pts_all])
    lab = np.r_[state.vertex_plane, np.full(len(pts_all), k, dtype=np.int64)]
    keep = np.ones(len(f), dtype=bool)
    keep[np.concatenate([faces for faces, _ in done])] = False
    obj_of_face = np.full(len(f), -1, dtype=np.int64)
    first = len(state.objects)
    unique_objects = []
    for fids in (fids for _, c in done for fids in c.objects):
        if np.all(obj_of_face[fids] < 0):  # a component touching two patches of the plane is one object
            obj_of_face[fids] = first + len(unique_objects)
            unique_objects.append(fids)
    tris = np.vstack([c.faces for _, c in done])
    f_new = np.vstack([f[keep], tris])
    fo = np.r_[state.face_object[keep], np.full(len(tris), -1, dtype=np.int64)]
    oo = np.r_[obj_of_face[keep], np.full(len(tris), -1, dtype=np.int64)]
    # the new patch vertices (reused ids included) lie on the plane
    on = np.unique(tris)
    v[on] -= np.outer(v[on] @ up + offset, up)
    lab[on] = k
    state.vertices, state.faces, state.vertex_plane = v, f_new, lab
    state.face_object = np.where(oo >= 0, oo, fo)
    for i in range(len(unique_objects)):
        obj = detach_and_seal(state, first + i, side, delta, rconf)
        state.objects.append(obj)
        report.objects.append(obj.index)
