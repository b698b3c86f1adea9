"""The Mesh Layout Refinement pipeline: the only place that knows the order of stages.

weld -> assign (:mod:`~planemesh.refine.assign`) -> patches (:mod:`~planemesh.refine.regions`) -> queue of patch
jobs (:mod:`~planemesh.refine.patch_queue`: topology, re-triangulation, shrinking, tiles) -> repair rounds
(:mod:`~planemesh.refine.guards`: flips, non-manifold edges) -> snapping (:mod:`~planemesh.refine.snapping`:
leftovers, creases, flaps) -> stitch (:mod:`~planemesh.refine.stitch`) -> seams (:mod:`~planemesh.refine.seams`)
-> bowl (:mod:`~planemesh.refine.bowl`) -> :class:`~planemesh.refine.result.RefineResult`.

Example
-------
>>> import numpy as np
>>> from planemesh import Plane, PlaneSet, refine
>>> from planemesh.synth import grid_plane
>>> v, f = grid_plane(20, 20, spacing=0.05)          # a flat 1 m x 1 m sheet, 441 vertices
>>> res = refine((v, f), PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0)]))
>>> res.n_vertices < 100, res.patches[0].status
(True, 'refined')
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import deque

import numpy as np

from .._alloc import big_job
from ..config import RefineConfig, RunOptions
from ..errors import PlanesSchemaError
from ..intersections import guard_pairs
from ..io import as_mesh_arrays
from ..limits import check_limit
from ..noise import depth_quantisation
from ..planes import PlaneSet
from ..progress import progress_bar
from ..topology import build_topology, exact_duplicate_map, face_normals, median_edge_length
from .assign import Assignment, assign_vertices_to_planes
from .bowl import bowl_planes
from .concise import ConciseOptions, concise_seams
from .flips import flip_to_delaunay
from .forkpool import cores
from .guards import EdgeGuard, FlipGuard, IntersectionGuard, PatchTracker
from .patch_queue import PatchJob, PatchRunner, RefinedPatch, default_workers
from .regions import exact_face_labels, planar_face_labels, plane_patches, shrink_patch, split_patches
from .result import PatchReport, RefineResult, empty_result
from .seams import attribute_source, merge_seams, regrade_planes
from .snapping import leftover_targets, snap_leftovers, unsnap_crossings
from .stitch import StitchedMesh, stitch_patches

__all__ = ["refine", "resolve_voxel_size"]

log = logging.getLogger(__name__)


def resolve_voxel_size(config: RefineConfig, planes: PlaneSet, vertices, edges) -> float:
    """δ: ``config.voxel_size``, else the planes.json ``voxel_size``, else the median edge length."""
    if config.voxel_size is not None:
        return float(config.voxel_size)
    if planes.voxel_size is not None:
        return float(planes.voxel_size)
    return median_edge_length(vertices, edges)


def _welded_faces(vertices, faces, config: RefineConfig):
    """``faces`` with exact duplicate vertices welded (``config.weld_duplicates``; auto: 1% or more)."""
    if config.weld_duplicates is False or not len(faces):
        return faces
    canonical = exact_duplicate_map(vertices, faces)
    if canonical is not None and config.weld_duplicates is None:
        # auto: weld soups and seam-split meshes (many duplicates), not a few stray coincident
        # vertices of a surface mesh, where welding could join two sheets into a non-manifold edge
        n_dup = int((canonical != np.arange(len(vertices))).sum())
        if n_dup < 0.01 * len(np.unique(faces)):
            canonical = None
    if canonical is None:
        return faces
    log.info("welded %d duplicate vertices", int((canonical != np.arange(len(vertices))).sum()))
    return canonical[faces]


@big_job()
def refine(
    mesh, planes: PlaneSet, *, config: RefineConfig | None = None, run: RunOptions | None = None
) -> RefineResult:
    """Refine the planar regions of a mesh (GSPlane Mesh Layout Refinement).

    Parameters
    ----------
    mesh : trimesh.Trimesh, MeshData or (vertices (N,3), faces (M,3))
        Any triangle mesh; it is not modified.
    planes : PlaneSet
    config : RefineConfig, optional
        What to compute.
    run : RunOptions, optional
        How to run it (processes, strictness, progress); the result does not depend on it.

    Returns
    -------
    RefineResult

    Raises
    ------
    InvalidMeshError
        NaN coordinates, bad face indices or shapes.
    PatchError
        With ``run.strict``, when a patch cannot be refined safely.
    """
    t0 = time.perf_counter()
    config = config or RefineConfig()
    run = run or RunOptions()
    if not isinstance(planes, PlaneSet):
        raise PlanesSchemaError(f"planes: expected a PlaneSet, got {type(planes).__name__}")
    vertices, faces = as_mesh_arrays(mesh)
    faces = _welded_faces(vertices, faces, config)
    topology = build_topology(len(vertices), faces)
    delta = resolve_voxel_size(config, planes, vertices, topology.edges)
    if len(faces) == 0 or len(planes) == 0 or not delta > 0:
        return empty_result(vertices, faces, planes, delta if delta > 0 else 0.0, t0)

    fn_all = face_normals(vertices, faces)
    workers = max(int(run.workers if run.workers is not None else default_workers(len(faces))), 1)
    # a depth sensor's frame: noise that follows the depth, and vertices onto their planes along their rays
    sensor = depth_quantisation(vertices[topology.vertex_face_count > 0]) if config.far_range else None
    assignment = assign_vertices_to_planes(
        vertices, topology, planes, voxel_size=delta, config=config, face_normal=fn_all, workers=workers, noise=sensor
    )
    face_plane = planar_face_labels(faces, assignment.vertex_plane)
    if config.grid_spacing:
        # a grid point per spacing² of planar area: refuse before the work a tiny --grid-spacing would ask for
        area = 0.5 * float(np.linalg.norm(fn_all[face_plane >= 0], axis=1).sum())
        check_limit(
            area / config.grid_spacing**2,
            "PLANEMESH_MAX_GRID_POINTS",
            f"grid_spacing {config.grid_spacing:g}: grid points",
        )
    queue: deque = deque(PatchJob(k, comp) for k, comp in plane_patches(topology, face_plane))

    bar = progress_bar(enabled=run.progress, total=len(queue), desc="refine patches")
    results: list[RefinedPatch] = []
    reports: list[PatchReport] = []
    # with the concise-seams stage, graded points come after it (regrade_planes), on the borders it leaves
    patch_config = dataclasses.replace(config, grid_grading=0.0) if config.concise_seams else config
    runner = PatchRunner(
        vertices,
        topology,
        planes,
        patch_config,
        delta,
        workers=workers,
        strict=run.strict,
        face_normal=fn_all,
        along_rays=sensor is not None,
    )
    try:
        runner.drain(queue, results, reports, bar)
        results, guard = _repair(runner, queue, results, reports, bar, fn_all)
    finally:
        runner.close()
        bar.close()

    pairs = [(r.patch, r.tri) for r in results]
    snapped = None
    if config.snap_leftovers:
        extra = leftover_targets(vertices, topology, assignment, planes, config)
        snapped = snap_leftovers(
            vertices, faces, pairs, assignment.vertex_plane, planes, guard.scale2, extra=extra,
            along_rays=sensor is not None,
        )  # fmt: skip
    stitched = stitch_patches(vertices, faces, pairs, snapped=snapped)
    stitched, _ = unsnap_crossings(stitched, vertices, snapped)
    reports.extend(_refined_report(r, planes) for r in results)
    reports.sort(key=lambda r: (r.plane_index, -r.n_faces_before))
    attr = attribute_source(vertices, stitched, results)
    n_seam = 0
    if config.merge_seams:
        stitched, attr, n_seam = merge_seams(stitched, attr, planes, delta)
    if config.concise_seams:
        stitched, attr, n_concise = _thin(stitched, attr, planes, assignment, results, delta, vertices, config, workers)
        n_seam += n_concise
    stitched = bowl_planes(stitched, planes.as_array(), config.plane_bowl)
    return _result(stitched, attr, n_seam, planes, assignment, reports, delta, vertices, faces, t0, sensor)


def _thin(stitched, attr, planes: PlaneSet, assignment: Assignment, results, delta, vertices, config, workers):
    """The concise-seams stage, the planes graded again from their borders after the concise-seams stage, the Delaunay flips:
    ``(stitched, attribute source, vertices removed)``."""
    # the kernel's threads share the cores; more than there are would only wait for each other, and a batch
    # (the ~40 vertices around one collapse) splits usefully among a few threads, not many
    opts = dataclasses.replace(_concise_options(config, assignment, results, delta), threads=min(workers, cores(), 4))
    stitched, attr, n_concise, _ = concise_seams(
        stitched, attr, planes, assignment.surfaces, opts, input_vertices=vertices
    )
    if config.grid_grading > 0:
        stitched, attr = regrade_planes(
            stitched,
            attr,
            planes,
            delta,
            opts.spacing,
            margin=config.grid_margin,
            rate=config.grid_grading,
            workers=workers,
        )
    return _delaunay_flips(stitched, planes), attr, n_concise


def _delaunay_flips(stitched: StitchedMesh, planes: PlaneSet) -> StitchedMesh:
    """Flip the diagonals of flat quads of new faces on one plane (along creases too) to the Delaunay
    criterion (the collapses of the concise-seams stage leave fans that are not): nothing moves, no face
    flips, and a flip whose faces would cross another face is not made."""
    lab = exact_face_labels(stitched.vertices, stitched.faces, stitched.vertex_plane, planes.as_array())
    flat = np.where(stitched.face_source < 0, lab, -1)
    for _ in range(4):  # a flip whose faces would cross another face: its faces stay as they were
        faces, _ = flip_to_delaunay(stitched.vertices, stitched.faces, flat)
        changed = (faces != stitched.faces).any(axis=1)
        pairs = guard_pairs(stitched.vertices, faces, faces_of_interest=changed)
        if pairs.size == 0:
            return dataclasses.replace(stitched, faces=faces)
        flat[pairs.ravel()] = -1
    return stitched


def _concise_options(config: RefineConfig, assignment: Assignment, results, delta: float) -> ConciseOptions:
    """Limits of the concise-seams stage: the longest new edge next to a plane is its grid spacing (the
    largest of its refined patches; ``grid_spacing_factor`` δ where it has none), the band of
    unassigned vertices that may go is the plane's tolerance τ."""
    k = len(assignment.tolerance)
    spacing = np.zeros(k)
    for r in results:
        spacing[r.patch.plane_index] = max(spacing[r.patch.plane_index], r.tri.spacing)
    spacing[spacing <= 0] = config.grid_spacing_factor * delta
    return ConciseOptions(
        tolerance=config.seam_tolerance_factor * delta,
        spacing=spacing,
        band=np.asarray(assignment.tolerance, dtype=np.float64),
        snap_creases=config.snap_creases,
    )


def _repair(runner: PatchRunner, queue, results: list[RefinedPatch], reports, bar, face_normal):
    """Repair rounds: moving boundary vertices onto their plane must not flip or collapse the faces
    around them, and new faces must not make an edge non-manifold or pass through another face.  A patch
    whose move would flip a face keeps those boundary vertices where they are (pinned); a patch whose faces
    clash with an edge or cross another face, or that still flips after ``flip_repair_rounds`` rounds, is
    shrunk there (by wider rings as its rounds add up) and queued again; a patch and the parts shrunk from it
    share one count of rounds, and it is given up on after twice ``flip_repair_rounds``.  Returns the final
    results and the flip guard (its ``scale2`` measures "degenerate" for the snapping)."""
    config, vertices, faces = runner.config, runner.vertices, runner.topology.faces
    limit = config.flip_repair_rounds
    rounds_of = np.zeros(len(faces), dtype=np.int64)  # repair rounds of the patch each input face was last in
    track = PatchTracker(len(faces))
    guard = FlipGuard(vertices, faces, face_normal, track)
    edge_guard = EdgeGuard(len(vertices), faces, track)
    cross_guard = IntersectionGuard(vertices, faces, track, guard)
    for _ in range(4 * limit + 8):
        track.update(results)
        flips = guard.hits(results)
        clashes = edge_guard.hits(results)
        crossings = cross_guard.hits(results)  # new faces through others: shrunk there, as a clash is
        for i, ids in crossings.items():
            clashes[i] = np.union1d(clashes[i], ids) if i in clashes else ids
        log.debug("repair round: %d patches flip, %d clash or cross", len(flips), len(clashes))
        if not flips and not clashes:
            return results, guard
        keep = []
        for i, item in enumerate(results):
            if i not in flips and i not in clashes:
                keep.append(item)
                continue
            patch, tri, repairs, why = item
            age = int(rounds_of[patch.face_ids].max()) + 1
            rounds_of[patch.face_ids] = age
            if i not in clashes and age <= limit:
                # keep the boundary vertices whose move would flip a face where they are: the
                # triangles keep their layout on the plane, the face outside keeps its side
                keep.append(RefinedPatch(patch, tri.with_pinned(vertices, flips[i]), repairs, why))
                continue
            if age > 2 * limit:
                reason = "would flip or degenerate neighbouring faces, make an edge non-manifold or cross other faces"
                runner.skip(reports, patch.plane_index, patch.face_ids, reason, repairs)
                continue
            none = np.zeros(0, dtype=np.int64)
            hit = np.union1d(flips.get(i, none), clashes.get(i, none))
            remaining = shrink_patch(runner.topology, patch.face_ids, hit, rings=1 + max(age - limit, 0) // 2)
            comps = split_patches(runner.topology, remaining)
            if not comps:
                reason = "nothing left after shrinking away edge clashes and crossings"
                runner.skip(reports, patch.plane_index, patch.face_ids, reason, repairs)
            why = "crossing" if i in crossings else "edge clash"
            for comp in comps:
                queue.append(PatchJob(patch.plane_index, comp, repairs, why))
                bar.total += 1
        results = keep
        runner.drain(queue, results, reports, bar)
    # not settled (a hostile input): what still flips, clashes or crosses is left as it was
    track.update(results)
    bad = set(guard.hits(results)) | set(edge_guard.hits(results)) | set(cross_guard.hits(results))
    for i in sorted(bad):
        patch, _, repairs, _ = results[i]
        runner.skip(reports, patch.plane_index, patch.face_ids, "repairs did not settle", repairs)
    results = [r for i, r in enumerate(results) if i not in bad]
    track.update(results)
    guard.hits(results)
    return results, guard


def _refined_report(r: RefinedPatch, planes: PlaneSet) -> PatchReport:
    patch, tri = r.patch, r.tri
    return PatchReport(
        plane_index=patch.plane_index,
        plane_id=int(planes.planes[patch.plane_index].id),
        status="refined",
        reason=f"repaired: {r.why}" if r.why else "",
        n_faces_before=int(patch.face_ids.size),
        n_faces_after=int(len(tri.faces)),
        n_boundary_vertices=int(patch.boundary_vertex_ids.size),
        n_removed_vertices=int(patch.interior_vertex_ids.size),
        n_pinned_vertices=int(tri.pinned.sum()) if tri.pinned is not None else 0,
        n_grid_vertices=int(len(tri.grid_points)),
        area_before=tri.area_before,
        area_projected_before=tri.area_projected_before,
        area_after=tri.area_after,
        grid_spacing=tri.spacing,
        repairs=r.repairs,
    )


def _result(stitched, attr, n_seam, planes, assignment: Assignment, reports, delta, vertices, faces, t0, sensor=None):
    return RefineResult(
        vertices=stitched.vertices,
        faces=stitched.faces,
        face_source=stitched.face_source,
        vertex_source=stitched.vertex_source,
        attribute_source=attr,
        vertex_plane=stitched.vertex_plane,
        seam_vertices_removed=n_seam,
        twin_group=assignment.twins,
        plane_ids=planes.ids,
        plane_equations=planes.as_array(),
        assigned_counts=assignment.counts(len(planes)),
        input_vertex_plane=assignment.vertex_plane,
        patches=reports,
        voxel_size=delta,
        n_vertices_before=len(vertices),
        n_faces_before=len(faces),
        seconds=time.perf_counter() - t0,
        depth_frame=None if sensor is None else sensor.as_dict(),
    )
