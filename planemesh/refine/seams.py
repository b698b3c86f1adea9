"""Merging seams between refined patches of one plane, and where the attributes of new vertices come from.

Tiles, quarters and repaired parts of one patch each keep their boundary vertices; where both sides
of such a seam were refined, :func:`merge_seams` drops the seam vertices and re-triangulates their
fans on the plane, so no line of vertices is left across a floor.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..planes import PlaneSet
from ..topology import build_topology
from .forkpool import fork_available, fork_map, state
from .guards import EdgeGuard, IntersectionGuard, PatchTracker
from .regions import (
    PatchProblem,
    drop_minor_fans,
    exact_face_labels,
    patch_topology,
    planar_face_labels,
    shrink_patch,
    split_by_label,
    split_patches,
)
from .retriangulate import MIN_CELL, retriangulate_patch
from .stitch import StitchedMesh, stitch_patches

__all__ = ["merge_seams", "regrade_planes", "attribute_source"]

REGRADE_TRIES = 6  # retries of a component's remainder after a defect (as RefineConfig.repair_iterations)


def merge_seams(stitched: StitchedMesh, attr: np.ndarray, planes: PlaneSet, delta: float):
    """Drop the seams between refined patches of one plane (tiles, quarters, repaired parts).

    A seam vertex is a kept boundary vertex all of whose faces are new faces on its own plane, and
    not on an open boundary: its whole fan is flat, so it can go without moving anything.  The new
    faces touching seam vertices are re-triangulated, component by component, from their outer
    loops (constrained Delaunay, no new points); a component whose loops do not make a valid
    polygon, or whose triangulation would add an edge that faces outside it already use, keeps its
    faces.  Returns ``(stitched, attribute_source, seam vertices removed)``.
    """
    v, f = stitched.vertices, stitched.faces
    if len(f) == 0:
        return stitched, attr, 0
    vp = stitched.vertex_plane
    lab = planar_face_labels(f, vp)
    lab[stitched.face_source >= 0] = -1  # only new faces
    topo = build_topology(len(v), f)
    on_own = np.bincount(f[lab >= 0].ravel(), minlength=len(v))
    seam = (
        (vp >= 0)
        & (stitched.vertex_source >= 0)
        & (on_own == topo.vertex_face_count)
        & (topo.vertex_face_count >= 3)
        & ~topo.open_vertex_mask
    )
    if not seam.any():
        return stitched, attr, 0
    ring = np.flatnonzero((lab >= 0) & (seam[f[:, 0]] | seam[f[:, 1]] | seam[f[:, 2]]))
    results = _retriangulate(v, topo, ring, lab[ring], planes, delta, lambda k: 0.0, skip_flat=True)
    out = _restitch(stitched, attr, results)
    return (*out, len(v) - len(out[0].vertices)) if out else (stitched, attr, 0)


def _retriangulate(
    v,
    topo,
    face_ids,
    labels,
    planes: PlaneSet,
    delta: float,
    spacing,
    *,
    skip_flat=False,
    keep_small=0.0,
    workers=1,
    **kw,
):
    """Re-triangulate each component of ``face_ids`` (labelled with their plane) from its boundary
    loops, with ``spacing(k)`` grid points (:func:`retriangulate_patch`, ``kw`` passed on; see
    :func:`_component`), in ``workers`` forked processes where there are several components; the
    results come in the components' order whatever the number of workers.  ``skip_flat``: parts
    without interior vertices are left as they are; ``keep_small``: so are components without one
    whose edges are all shorter than this (:func:`_small_and_flat`)."""
    comps = split_by_label(topo, face_ids, labels)
    if keep_small > 0 and comps:
        small = _small_and_flat(v, topo, comps, keep_small)
        comps = [c for c, s in zip(comps, small) if not s]
    jobs = [(k, comp, float(spacing(k))) for k, comp in comps]
    shared = (v, topo, planes, delta, skip_flat, kw)
    if workers > 1 and len(jobs) > 1 and fork_available():
        found = fork_map(_component_job, jobs, workers, shared, [len(comp) for _, comp, _ in jobs])
    else:
        found = [_component(*shared, job) for job in jobs]
    return [r for part in found for r in part]


def _small_and_flat(v, topo, comps, longest: float) -> np.ndarray:
    """(C,) components of ``comps`` without an interior vertex whose edges are all shorter than ``longest``
    (the graded cells' smallest size): every point inside lies within ``longest / sqrt(3)`` of a corner,
    so a point placed there could only be a lone cell's centre, splitting good triangles into more of
    them.  Such a component keeps its faces, and the Delaunay flips after the re-grading give it the
    triangulation its boundary would get; on a room these are thousands of strips along the creases,
    most of the re-grading's time."""
    sizes = np.array([len(c) for _, c in comps])
    owner = np.repeat(np.arange(len(comps)), sizes)
    fids = np.concatenate([c for _, c in comps])
    n_e = np.int64(len(topo.edges))
    fe = topo.face_edges[fids]
    key, count = np.unique((owner[:, None] * n_e + fe).ravel(), return_counts=True)
    e = key % n_e
    ends = topo.edges[e[count == 1]]
    n_v = np.int64(topo.n_vertices)
    on_border = np.unique((key[count == 1] // n_e)[:, None] * n_v + ends)
    used = np.unique(owner[:, None] * n_v + topo.faces[fids])
    interior = np.bincount(used[~np.isin(used, on_border)] // n_v, minlength=len(comps)) > 0
    d = v[topo.edges[e, 0]] - v[topo.edges[e, 1]]
    long = np.zeros(len(comps))
    np.maximum.at(long, key // n_e, np.sqrt(np.einsum("ij,ij->i", d, d)))
    return ~interior & (long < longest)


def _component_job(job):
    return _component(*state(), job)


def _component(v, topo, planes: PlaneSet, delta: float, skip_flat: bool, kw, job) -> list:
    """The re-triangulated parts of one component ``job = (plane, faces, spacing)``: where fans touch
    at one vertex (a pinch), the smaller fans there keep their faces; where the projection folds or
    another defect is named, the faces around those vertices do; the rest is retried
    (``REGRADE_TRIES`` times)."""
    k, comp, spacing = job
    results = []
    todo = [(comp, 0)]
    while todo:
        comp, tries = todo.pop()
        out = patch_topology(topo, k, comp)
        if not isinstance(out, PatchProblem):
            if skip_flat and out.interior_vertex_ids.size == 0:
                continue
            patch = out
            out = retriangulate_patch(v, patch, planes.planes[k], spacing=spacing, voxel_size=delta, **kw)
            if not isinstance(out, PatchProblem):
                results.append((patch, out))
                continue
        if out.bad_vertex_ids.size and tries < REGRADE_TRIES:
            if out.reason.startswith("pinched"):
                # the concise-seams stage pinches big planes at dozens of vertices; a ring of faces around
                # each would open new pinches, and after a few tries the whole plane kept its fans
                rest = drop_minor_fans(topo, comp, out.bad_vertex_ids, v)
            else:
                rest = shrink_patch(topo, comp, out.bad_vertex_ids, rings=1)
            todo.extend((c, tries + 1) for c in split_patches(topo, rest))
    return results


def _restitch(stitched: StitchedMesh, attr: np.ndarray, results):
    """``stitched`` with the re-triangulated components of ``results`` spliced in (those whose new
    edges clash with faces outside them, or whose faces cross others, dropped): ``(stitched, attribute source)``, or None when
    nothing is left.  New (grid) vertices copy the attributes of the nearest vertex they replaced."""
    v, f = stitched.vertices, stitched.faces
    track = PatchTracker(len(f))
    edge_guard = EdgeGuard(len(v), f, track)
    cross_guard = IntersectionGuard(v, f, track)
    for _ in range(8):  # dropping a clashing component can only remove clashes
        track.update(results)
        clash = edge_guard.hits(results)
        clash.update(cross_guard.hits(results))
        if not clash:
            break
        results = [r for i, r in enumerate(results) if i not in clash]
    if not results or clash:
        return None
    merged = stitch_patches(v, f, results)
    src = merged.vertex_source  # -1: a new grid vertex
    old = np.maximum(src, 0)
    fs = merged.face_source
    return (
        StitchedMesh(
            vertices=merged.vertices,
            faces=merged.faces,
            face_source=np.where(fs >= 0, stitched.face_source[np.maximum(fs, 0)], -1),
            vertex_source=np.where(src >= 0, stitched.vertex_source[old], -1),
            vertex_plane=np.where(src >= 0, stitched.vertex_plane[old], merged.vertex_plane),
        ),
        attr[attribute_source(v, merged, results)],
    )


def regrade_planes(
    stitched: StitchedMesh, attr: np.ndarray, planes: PlaneSet, delta: float, spacing, *, margin, rate, workers=1
):
    """Re-triangulate each component of new faces on one plane from its boundary loops with a fresh
    grid of its plane's ``spacing[k]`` and graded points (:mod:`planemesh.refine.grading`): run after the
    concise seams, whose collapses leave the grid of the first triangulation next to much sparser
    borders.  Boundary vertices stay; a component whose loops do not make a valid polygon keeps its
    faces (where it pinches or folds: the faces around that vertex).  ``workers``: forked processes.
    Returns ``(stitched, attribute_source)``."""
    v, f = stitched.vertices, stitched.faces
    lab = exact_face_labels(v, f, stitched.vertex_plane, planes.as_array())  # crease faces too
    lab[stitched.face_source >= 0] = -1  # only new faces
    if not np.any(lab >= 0):
        return stitched, attr
    topo = build_topology(len(v), f)
    on = np.flatnonzero(lab >= 0)
    results = _retriangulate(
        v,
        topo,
        on,
        lab[on],
        planes,
        delta,
        lambda k: float(spacing[k]),
        keep_small=MIN_CELL * delta,
        workers=workers,
        margin=margin,
        grading=rate,
    )
    out = _restitch(stitched, attr, results)
    return out if out else (stitched, attr)


def attribute_source(vertices, stitched, results) -> np.ndarray:
    """Input vertex to copy attributes from: itself, or for a grid vertex the nearest vertex it replaced."""
    attr = stitched.vertex_source.copy()
    new = np.flatnonzero(attr < 0)
    donors = []
    for patch, tri, *_ in results:  # grid vertices are appended in the order of `results`
        if len(tri.grid_points):
            ids = np.r_[patch.boundary_vertex_ids, patch.interior_vertex_ids]
            # a tree built once for a few queries: the unbalanced build is twice as fast (the same nearest)
            _, j = cKDTree(vertices[ids], balanced_tree=False, compact_nodes=False).query(tri.grid_points, k=1)
            donors.append(ids[j])
    if donors:
        attr[new] = np.concatenate(donors)
    return attr
