"""Re-triangulation of one planar patch (GSPlane Sec. 3.3, Algorithm 2).

The patch's boundary loops are projected into a 2D frame on the plane; the
minimum enclosing (rotated) rectangle of the projected outer loop defines a
uniform grid aligned with it; grid points outside the patch or within a margin
of its boundary are dropped; and a *constrained* Delaunay triangulation of
boundary and grid points, with the loops as constraint edges and the holes
removed, replaces the patch (the paper uses plain Delaunay, which fills concave
notches and holes).

The grid is cell-centred and symmetric about the rectangle centre, so it does
not depend on which corner or side of the rectangle comes first: the result
moves rigidly with the mesh and scales with it.

Every check that could make the replacement unsafe returns a
:class:`~planemesh.refine.regions.PatchProblem` instead of a result: loops whose
projection crosses itself (folds), coincident projected vertices, a constrained
triangulation that fails or needs extra points, a wrong triangle count or area.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..native import grid_keep_kernel
from ..planes import Plane
from ..topology import face_normals, half_edges
from .grading import graded_points
from .polyline import loop_areas, loop_starts, simplify_open_boundary
from .regions import PatchProblem, PatchTopology

__all__ = [
    "PatchTriangulation",
    "retriangulate_patch",
    "simplify_open_boundary",
    "patch_frame",
    "grid_in_rectangle",
    "triangulate_polygon",
    "signed_area",
    "auto_grid_spacing",
]


@dataclass(frozen=True, eq=False)
class PatchTriangulation:
    """New triangulation of a patch.

    Attributes
    ----------
    boundary_vertex_ids : (B,) int64
        Original ids of the boundary vertices the triangulation keeps (local indices 0..B-1): all of
        the patch's, less open-boundary vertices dropped by straightening or with a closed pinhole.
    boundary_points : (B, 3) float64
        Their positions projected onto the plane.
    grid_points : (G, 3) float64
        New interior vertices on the plane (local indices B..B+G-1).
    faces : (T, 3) int64
        Triangles in local indices, oriented like the faces they replace.
    area_before, area_after : float
        3D area of the original patch faces and of the new triangles.
    area_projected_before : float
        Signed area of the original patch faces projected onto the plane (what a
        faithful re-triangulation must keep: notches and holes included).
    spacing : float
        Grid spacing used (0 for none).
    pinned : (B,) bool or None
        Boundary vertices kept where they are instead of moved onto the plane (moving them
        would flip a face outside the patch); their ``boundary_points`` are their input
        positions.  The triangles keep their layout on the plane, so none of them flips.
    """

    boundary_vertex_ids: np.ndarray
    boundary_points: np.ndarray
    grid_points: np.ndarray
    faces: np.ndarray
    area_before: float
    area_after: float
    area_projected_before: float
    spacing: float
    pinned: np.ndarray | None = None

    def with_pinned(self, vertices: np.ndarray, ids: np.ndarray) -> PatchTriangulation:
        """A copy with the boundary vertices ``ids`` (original ids) also pinned at their input positions."""
        pin = np.isin(self.boundary_vertex_ids, ids)
        if self.pinned is not None:
            pin |= self.pinned
        points = self.boundary_points.copy()
        points[pin] = vertices[self.boundary_vertex_ids[pin]]
        return dataclasses.replace(self, boundary_points=points, pinned=pin)


def patch_frame(plane: Plane, orientation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(origin, u, v)`` of the plane, mirrored when the patch faces point along -n.

    Counter-clockwise in (u, v) then means "oriented like the patch faces".
    """
    origin, u, v = plane.frame()
    if orientation < 0:
        u, v = v, u
    return origin, u, v


def signed_area(xy: np.ndarray) -> float:
    """Signed (shoelace) area of one (P, 2) loop: positive when counter-clockwise."""
    x, y = xy[:, 0], xy[:, 1]
    if len(x) < 3:
        return 0.0
    return 0.5 * float(np.dot(x[:-1], y[1:]) - np.dot(x[1:], y[:-1]) + x[-1] * y[0] - x[0] * y[-1])


def auto_grid_spacing(area: float, voxel_size: float, *, spacing_factor: float, grid_cells: float) -> float:
    """The automatic grid spacing of a patch of ``area``: ``max(spacing_factor * δ, sqrt(area) / grid_cells)``."""
    return max(spacing_factor * voxel_size, np.sqrt(area) / max(grid_cells, 1e-9))


def _narrow(xy, starts, sizes, radius: float) -> np.ndarray:
    """Whether every point of each loop's polygon lies within ``radius`` of the loop (its inward
    buffer by ``radius`` is empty)."""
    import shapely

    if len(starts) == 0:
        return np.zeros(0, dtype=bool)
    out = np.ones(len(starts), dtype=bool)  # a loop of under 3 vertices encloses nothing
    big = np.flatnonzero(np.asarray(sizes) >= 3)
    polys = [shapely.Polygon(xy[starts[k] : starts[k] + sizes[k]]) for k in big.tolist()]
    out[big] = shapely.is_empty(shapely.buffer(np.array(polys, dtype=object), -radius))
    return out


def grid_in_rectangle(rect: np.ndarray, spacing: float) -> np.ndarray:
    """Cell-centred grid points in a rectangle given by its 4 corners (4, 2)."""
    c = rect.mean(axis=0)
    a = rect[1] - rect[0]
    b = rect[2] - rect[1]
    la, lb = np.linalg.norm(a), np.linalg.norm(b)
    if la <= 0 or lb <= 0 or spacing <= 0:
        return np.zeros((0, 2))
    na = max(int(np.round(la / spacing)), 1)
    nb = max(int(np.round(lb / spacing)), 1)
    if na * nb > 4_000_000:
        raise ValueError(f"grid of {na}x{nb} points: spacing {spacing:g} too small for the patch")
    sa = (np.arange(na) + 0.5) / na - 0.5
    sb = (np.arange(nb) + 0.5) / nb - 0.5
    ga, gb = np.meshgrid(sa, sb, indexing="ij")
    return c + ga.reshape(-1, 1) * a + gb.reshape(-1, 1) * b


_SMALL_SEGMENTS = 48  # up to this many segments, all pairs are tested at once instead of through a tree
# graded cells stop at this many δ: a boundary's voxel-sized steps get points about their size away,
# not a cascade of cells down to half a voxel (more vertices for no better angles past ~10 degrees)
MIN_CELL = 2.0


def _intersecting_pairs(xy: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``i < j`` of segments that intersect (touching and collinear overlap included)."""
    if len(seg) > _SMALL_SEGMENTS:
        import shapely

        lines = shapely.linestrings(np.stack([xy[seg[:, 0]], xy[seg[:, 1]]], axis=1))
        i, j = shapely.STRtree(lines).query(lines, predicate="intersects")
        keep = i < j
        return i[keep], j[keep]
    i, j = np.triu_indices(len(seg), k=1)
    p0, p1 = xy[seg[i, 0]], xy[seg[i, 1]]
    q0, q1 = xy[seg[j, 0]], xy[seg[j, 1]]

    def orient(a, b, c):
        return np.sign((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))

    o1, o2, o3, o4 = orient(p0, p1, q0), orient(p0, p1, q1), orient(q0, q1, p0), orient(q0, q1, p1)
    boxes = (np.minimum(p0, p1) <= np.maximum(q0, q1)).all(axis=1) & (np.minimum(q0, q1) <= np.maximum(p0, p1)).all(
        axis=1
    )
    hit = boxes & (o1 * o2 <= 0) & (o3 * o4 <= 0)
    return i[hit], j[hit]


def _crossing_vertices(xy: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Local ids of the endpoints of loop segments that cross non-adjacent ones."""
    i, j = _intersecting_pairs(xy, seg)
    share = (seg[i, 0] == seg[j, 0]) | (seg[i, 0] == seg[j, 1]) | (seg[i, 1] == seg[j, 0]) | (seg[i, 1] == seg[j, 1])
    # adjacent segments touch at their shared vertex; they are bad only if they overlap: collinear,
    # pointing away from each other's far end (seen from the shared vertex, the same direction)
    if np.any(share):
        si, sj = i[share], j[share]
        a0, a1, b0, b1 = seg[si, 0], seg[si, 1], seg[sj, 0], seg[sj, 1]
        common = np.where((a0 == b0) | (a0 == b1), a0, a1)
        fa = np.where(a0 == common, a1, a0)
        fb = np.where(b0 == common, b1, b0)
        da, db = xy[fa] - xy[common], xy[fb] - xy[common]
        cross = da[:, 0] * db[:, 1] - da[:, 1] * db[:, 0]
        dot = np.einsum("ij,ij->i", da, db)
        scale = np.linalg.norm(da, axis=1) * np.linalg.norm(db, axis=1)
        overlap = (np.abs(cross) <= 1e-12 * scale) & (dot > 0)
        bad_pairs = np.r_[np.flatnonzero(~share), np.flatnonzero(share)[overlap]]
    else:
        bad_pairs = np.flatnonzero(~share)
    return np.unique(np.r_[seg[i[bad_pairs]].ravel(), seg[j[bad_pairs]].ravel()])


def retriangulate_patch(
    vertices: np.ndarray,
    patch: PatchTopology,
    plane: Plane,
    *,
    spacing: float | None,
    spacing_factor: float = 10.0,
    grid_cells: float = 8.0,
    margin: float = 0.5,
    voxel_size: float,
    simplify_tolerance: float = 0.0,
    fill_hole_area: float = 0.0,
    normals: np.ndarray | None = None,
    grading: float = 0.0,
    along_rays: bool = False,
) -> PatchTriangulation | PatchProblem:
    """Constrained Delaunay re-triangulation of one patch on its plane.

    Parameters
    ----------
    vertices : (N, 3) float64
        Input mesh vertices.
    patch : PatchTopology
    plane : Plane
    spacing : float or None
        Grid spacing; None = ``max(spacing_factor * voxel_size, sqrt(area) / grid_cells)``;
        0 = no interior points.
    margin : float
        Grid points closer than ``margin * spacing`` to the boundary are dropped.
    voxel_size : float
        δ, used for the automatic spacing.
    simplify_tolerance : float
        > 0: boundary vertices on an open boundary of the mesh (``patch.free_boundary``)
        are dropped where the straightened loop stays within this distance of them
        (:func:`simplify_open_boundary`).  Vertices shared with other faces always stay,
        so no crack can open.  When the straightened loops fail a check, the patch is
        triangulated with all its boundary vertices instead.
    fill_hole_area : float
        > 0: holes of the patch no larger than this whose vertices all lie on an open boundary
        of the mesh (pinholes of a reconstruction) are closed.
    normals : (F, 3) float64, optional
        ``face_normals(vertices, patch.faces)`` when the caller has it already.
    grading : float
        Graded points between the boundary and the grid (:func:`triangulate_polygon`); 0 = none.
    along_rays : bool
        Boundary vertices onto the plane along their rays from the origin (:meth:`Plane.project_along_rays`).
    """
    fn = face_normals(vertices, patch.faces) if normals is None else normals
    area_before = 0.5 * float(np.linalg.norm(fn, axis=1).sum())
    orientation = float(np.sign(fn.sum(axis=0) @ plane.normal)) or 1.0
    origin, u, v = patch_frame(plane, orientation)

    bids = patch.boundary_vertex_ids
    proj = plane.project_along_rays(vertices[bids]) if along_rays else plane.project(vertices[bids])
    rel = proj - origin
    xy = np.stack([rel @ u, rel @ v], axis=1)
    sizes = np.array([len(lp) for lp in patch.loops])
    n_frame = plane.normal if orientation > 0 else -plane.normal  # u x v of the (mirrored) frame
    area_proj = 0.5 * float(fn.sum(axis=0) @ n_frame)

    options = dict(spacing=spacing, spacing_factor=spacing_factor, grid_cells=grid_cells, margin=margin)
    options["grading"] = grading

    def result(ids, points, filled):
        grid, tris, used = filled
        grid3 = origin + grid[:, :1] * u + grid[:, 1:2] * v
        area_after = 0.5 * float(np.linalg.norm(face_normals(np.vstack([points, grid3]), tris), axis=1).sum())
        return PatchTriangulation(ids, points, grid3, tris, area_before, area_after, area_proj, float(used))

    free = patch.free_boundary
    if fill_hole_area > 0 and free is not None and len(sizes) > 1:
        # pinholes: holes (clockwise loops) of only free vertices, smaller than fill_hole_area and with
        # every point within δ of their border (the surface added stays within δ of the input), are closed
        starts = loop_starts(sizes)
        areas = loop_areas(xy, sizes)
        all_free = np.logical_and.reduceat(free, starts)
        drop = (areas < 0) & (-areas <= fill_hole_area) & all_free
        drop[drop] = _narrow(xy, starts[drop], sizes[drop], voxel_size)
        if drop.any() and not drop.all():
            take = np.repeat(~drop, sizes)
            bids, proj, xy, free, sizes = bids[take], proj[take], xy[take], free[take], sizes[~drop]
    if simplify_tolerance > 0 and free is not None and free.any():
        keep = simplify_open_boundary(xy, sizes, free, simplify_tolerance)
        starts = loop_starts(sizes)
        loop_of = np.repeat(np.arange(len(sizes)), sizes)
        for _attempt in range(4):
            if keep.all():
                break
            kept_sizes = np.add.reduceat(keep.astype(np.int64), starts)
            filled = _fill_loops(xy[keep], kept_sizes, bids[keep], voxel_size, **options)
            if not isinstance(filled, PatchProblem):
                return result(bids[keep], proj[keep], filled)
            # straightening made a problem there: restore the runs on both sides of the vertices at fault
            at = np.flatnonzero(np.isin(bids, filled.bad_vertex_ids) & keep)
            if at.size == 0:
                break
            if not _restore_runs(keep, at, starts, sizes, loop_of):
                break  # the runs at fault are whole already: another try would fail the same way
    filled = _fill_loops(xy, sizes, bids, voxel_size, **options)
    return filled if isinstance(filled, PatchProblem) else result(bids, proj, filled)


def _restore_runs(keep, at, starts, sizes, loop_of) -> bool:
    """Keep again every vertex of the straightened runs on both sides of the loop positions ``at``;
    whether anything changed."""
    before = int(keep.sum())
    for p in at.tolist():
        lo, n = int(starts[loop_of[p]]), int(sizes[loop_of[p]])
        ring = np.flatnonzero(keep[lo : lo + n])
        j = int(np.searchsorted(ring, p - lo))
        a, b = int(ring[j - 1]), int(ring[(j + 1) % ring.size])
        idx = np.arange(a, b + (n if b <= a else 0) + 1) % n
        keep[lo + idx] = True
    return int(keep.sum()) != before


def _fill_loops(xy, sizes, bids, voxel_size, *, spacing, spacing_factor, grid_cells, margin, grading):
    """Check the projected loops and triangulate them with a grid: ``(grid (G, 2), triangles, spacing)``,
    or a PatchProblem naming original vertex ids."""
    import shapely

    starts = loop_starts(sizes)
    local = np.arange(bids.size)
    nxt = local + 1
    nxt[starts + sizes - 1] = starts
    seg = np.stack([local, nxt], axis=1)
    areas = loop_areas(xy, sizes)
    outer = np.flatnonzero(areas > 0)
    if outer.size != 1:
        # extra counter-clockwise loops are holes whose projection folded over (noise around a
        # small hole): shrink the patch there; without any, the patch is not a disk on this plane
        bad = np.zeros(0, dtype=np.int64)
        if outer.size > 1:
            main = outer[np.argmax(areas[outer])]
            bad = np.concatenate([bids[starts[k] : starts[k] + sizes[k]] for k in outer if k != main])
        return PatchProblem(f"projected boundary has {outer.size} counter-clockwise loops (expected 1 outer loop)", bad)

    # exact duplicates after projection make the polygon degenerate
    order = np.lexsort((xy[:, 1], xy[:, 0]))
    xs = xy[order]
    same = (xs[1:, 0] == xs[:-1, 0]) & (xs[1:, 1] == xs[:-1, 1])
    if same.any():
        return PatchProblem("boundary vertices coincide after projection", bids[np.unique(order[1:][same])])
    o = int(outer[0])
    shell = xy[starts[o] : starts[o] + sizes[o]]
    holes = [xy[s : s + n] for k, (s, n) in enumerate(zip(starts, sizes)) if k != o]
    try:
        poly = shapely.Polygon(shell, holes)
    except (ValueError, shapely.errors.GEOSException) as exc:
        return PatchProblem(f"projected boundary is not a polygon: {exc}", bids[np.unique(seg.ravel())])
    if not poly.is_valid:
        # GEOS's validity test is the fast accept; the pairwise test names the folded vertices
        crossing = _crossing_vertices(xy, seg)
        if crossing.size:
            return PatchProblem("projected boundary crosses itself (fold)", bids[crossing])
        reason = shapely.is_valid_reason(poly)
        found = re.search(r"\[([-+0-9.eE]+)\s+([-+0-9.eE]+)", reason)
        bad = np.zeros(0, dtype=np.int64)
        if found:
            loc = np.array([float(found.group(1)), float(found.group(2))])
            bad = bids[np.atleast_1d(cKDTree(xy).query(loc)[1])]
        return PatchProblem(f"projected boundary is not a valid polygon: {reason}", bad)
    area2d = float(poly.area)

    if spacing is None:
        spacing = auto_grid_spacing(area2d, voxel_size, spacing_factor=spacing_factor, grid_cells=grid_cells)
    filled = triangulate_polygon(
        xy, seg, poly, spacing=spacing, margin=margin, grading=grading, min_cell=MIN_CELL * voxel_size
    )
    if isinstance(filled, PatchProblem):
        return PatchProblem(filled.reason, bids[filled.bad_vertex_ids])
    grid, tris = filled
    return grid, tris, spacing


def _interior_points(xy, seg, poly, spacing: float, margin: float, grading: float, min_cell: float = 0.0):
    """The grid points (graded with ``grading`` > 0) inside ``poly`` that :func:`triangulate_polygon`
    inserts, or a PatchProblem when the grid would be too large."""
    import shapely

    grid = np.zeros((0, 2))
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    # a grid point survives only ~margin * spacing from every loop (less the sampling step below),
    # which a polygon narrower than twice that in x or y cannot hold
    wide = 0.5 * float((hi - lo).min()) >= margin * spacing * (1.0 - 1.0 / 8.0)
    if spacing <= 0 or not (wide or grading > 0):
        return grid
    mer = shapely.minimum_rotated_rectangle(shapely.MultiPoint(np.asarray(poly.exterior.coords)))
    if not (isinstance(mer, shapely.Polygon) and len(mer.exterior.coords) >= 5):
        return grid
    rect = np.asarray(mer.exterior.coords)[:4]
    try:
        if grading > 0:  # graded points come inside and clear of the loops already
            return graded_points(xy, seg, poly, rect, spacing, margin=margin, rate=grading, min_cell=min_cell)
        grid = grid_in_rectangle(rect, spacing)
    except ValueError as exc:
        return PatchProblem(str(exc), np.zeros(0, dtype=np.int64))
    if len(grid) == 0:
        return grid
    # distance to the boundary: nearest sample on the densified loops
    step = max(margin * spacing / 4.0, 1e-12 * spacing)
    p0, p1 = xy[seg[:, 0]], xy[seg[:, 1]]
    seglen = np.linalg.norm(p1 - p0, axis=1)
    nsub = np.maximum(np.ceil(seglen / step).astype(np.int64), 1)
    owner = np.repeat(np.arange(len(seg)), nsub)
    t = (np.arange(nsub.sum()) - np.repeat(np.cumsum(nsub) - nsub, nsub)) / nsub[owner]
    samples = p0[owner] + t[:, None] * (p1 - p0)[owner]
    kernel = grid_keep_kernel()
    if kernel is not None:  # inside and clear of the samples, in one compiled pass: the same points
        keep = np.empty(len(grid), dtype=np.uint8)
        args = (np.ascontiguousarray(xy, dtype=np.float64), len(seg), np.ascontiguousarray(seg, dtype=np.int64))
        grid = np.ascontiguousarray(grid, dtype=np.float64)
        if kernel(*args, len(grid), grid, len(samples), samples, margin * spacing, keep) == 0:
            return grid[keep.view(bool)]
    grid = grid[shapely.contains_xy(poly, grid[:, 0], grid[:, 1])]
    if len(grid):
        d, _ = cKDTree(samples).query(grid, k=1)
        grid = grid[d >= margin * spacing]
    return grid


def triangulate_polygon(
    xy: np.ndarray,
    seg: np.ndarray,
    poly,
    *,
    spacing: float,
    margin: float = 0.5,
    extra: np.ndarray | None = None,
    grading: float = 0.0,
    min_cell: float = 0.0,
) -> tuple[np.ndarray, np.ndarray] | PatchProblem:
    """Constrained Delaunay triangulation of a polygon with holes, plus a grid inside it.

    Parameters
    ----------
    xy : (B, 2) float64
        Loop vertices (2D).
    seg : (B, 2) int
        Constraint segments (the loops) in local indices of ``xy``.
    poly : shapely.Polygon
        The same polygon (used for the containment and area checks).
    spacing : float
        Grid spacing on the polygon's minimum enclosing rectangle (0 = no grid points).
    margin : float
        Grid points closer than ``margin * spacing`` to a loop are dropped.
    extra : (E, 2) float64, optional
        More interior points, inserted after the grid (kept whatever their distance).
    grading : float
        > 0: the grid's cells near the loops are refined as a quadtree to ``local loop spacing +
        grading * distance`` (:func:`~planemesh.refine.grading.graded_points`): no fans of slivers from a
        dense boundary to a coarse grid.  0: the plain grid (the paper's).
    min_cell : float
        With ``grading``: no graded cell smaller than this.

    Returns
    -------
    (grid (G, 2), triangles (T, 3)) with triangles counter-clockwise in local indices
    (0..B-1 loop vertices, B.. grid points), or a PatchProblem whose ``bad_vertex_ids``
    are *local* loop indices.
    """
    import pythoncdt as cdt

    area2d = float(poly.area)
    n_holes = len(poly.interiors)
    grid = _interior_points(xy, seg, poly, spacing, margin, grading, min_cell)
    if isinstance(grid, PatchProblem):
        return grid
    if extra is not None and len(extra):
        grid = np.vstack([grid, extra])

    pts = np.ascontiguousarray(np.vstack([xy, grid]), dtype=np.float64)
    # the points and constraints in an order of their coordinates: where Delaunay ties (the grid's squares are
    # cocircular), the same diagonals whatever the mesh's numbering or where its loops start
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    cseg = rank[np.asarray(seg, dtype=np.int64)]
    cseg = cseg[np.lexsort((cseg[:, 1], cseg[:, 0]))]
    tri = cdt.Triangulation(cdt.VertexInsertionOrder.AUTO, cdt.IntersectingConstraintEdges.NOT_ALLOWED, 0.0)
    try:
        tri.insert_vertices(np.ascontiguousarray(pts[order]))
        tri.insert_edges(np.ascontiguousarray(cseg, dtype=np.uint32))
        tri.erase_outer_triangles_and_holes()
    except Exception as exc:  # the CDT library raises on overlapping/intersecting constraints
        return PatchProblem(f"constrained Delaunay failed: {exc}", np.zeros(0, dtype=np.int64))
    out_v = tri.vertices_array()
    if len(out_v) != len(pts):
        return PatchProblem("constrained Delaunay added vertices", np.zeros(0, dtype=np.int64))
    tris = order[tri.triangles_array()["vertices"].astype(np.int64)]
    expected = len(xy) + 2 * len(grid) + 2 * n_holes - 2
    if len(tris) != expected:
        return PatchProblem(
            f"constrained Delaunay gave {len(tris)} triangles, expected {expected}", np.zeros(0, dtype=np.int64)
        )
    a = pts[tris]
    cross = (a[:, 1, 0] - a[:, 0, 0]) * (a[:, 2, 1] - a[:, 0, 1]) - (a[:, 1, 1] - a[:, 0, 1]) * (
        a[:, 2, 0] - a[:, 0, 0]
    )
    scale2 = float(np.ptp(xy, axis=0).max()) ** 2
    tiny = cross <= 1e-14 * scale2
    if np.any(tiny):
        bad = np.unique(tris[tiny][tris[tiny] < len(xy)])
        return PatchProblem("degenerate triangle between boundary vertices", bad)
    if abs(0.5 * float(cross.sum()) - area2d) > 1e-6 * max(area2d, 1e-300):
        return PatchProblem("triangulated area differs from the patch polygon", np.zeros(0, dtype=np.int64))
    # every constraint edge must appear once, in the loop's direction
    he = half_edges(tris)
    n_pts = np.int64(len(pts))
    he_key = np.sort(he[:, 0] * n_pts + he[:, 1])
    seg_key = seg[:, 0] * n_pts + seg[:, 1]
    pos = np.clip(np.searchsorted(he_key, seg_key), 0, len(he_key) - 1)
    if not np.all(he_key[pos] == seg_key):
        return PatchProblem("boundary edge missing or reversed in the triangulation", np.zeros(0, dtype=np.int64))

    return grid, tris
