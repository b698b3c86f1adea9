"""The Mesh Layout Refinement pipeline: the only place that knows the order of stages.

assign -> regions (patches, loops) -> retriangulate -> flip check -> stitch.

Example
-------
>>> import numpy as np
>>> from planemesh import Plane, PlaneSet, refine
>>> from planemesh.synthetic import grid_plane
>>> v, f = grid_plane(20, 20, spacing=0.05)          # a flat 1 m x 1 m sheet, 441 vertices
>>> res = refine((v, f), PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0)]))
>>> res.n_vertices < 100, res.patches[0].status
(True, 'refined')
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ._alloc import heap_allocation
from ._progress import progress_bar
from .assign import _island_planes, assign_vertices_to_planes
from .config import RefineConfig
from .errors import PatchError, PlanesSchemaError
from .io import as_mesh_arrays
from .planes import PlaneSet
from .regions import (
    PatchProblem,
    PatchTopology,
    patch_topology,
    planar_face_labels,
    plane_patches,
    shrink_patch,
    split_by_label,
    split_patches,
)
from .retriangulate import PatchTriangulation, retriangulate_patch
from .stitch import StitchedMesh, moved_positions, spliced_faces, stitch_patches
from .topology import build_topology, exact_duplicate_map, face_normals, gather_rows, median_edge_length

__all__ = ["PatchReport", "RefineResult", "refine"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PatchReport:
    """What happened to one patch.

    ``status`` is ``"refined"``, ``"skipped"`` (kept its original faces; ``reason``
    says why) or ``"small"`` (fewer than ``min_patch_faces`` faces, left alone).
    ``repairs`` counts how often the patch was shrunk before it succeeded or gave up.
    ``n_pinned_vertices``: boundary vertices kept where they were, off the plane, because moving
    them would have flipped a face outside the patch.
    """

    plane_index: int
    plane_id: int
    status: str
    reason: str = ""
    n_faces_before: int = 0
    n_faces_after: int = 0
    n_boundary_vertices: int = 0
    n_removed_vertices: int = 0
    n_pinned_vertices: int = 0
    n_grid_vertices: int = 0
    area_before: float = 0.0
    area_projected_before: float = 0.0
    area_after: float = 0.0
    grid_spacing: float = 0.0
    repairs: int = 0


@dataclass(frozen=True, eq=False)
class RefineResult:
    """The refined mesh, its provenance and the per-patch report.

    Attributes
    ----------
    vertices : (N', 3) float64
    faces : (M', 3) int64
    face_source : (M',) int64
        Input face of each output face, -1 for new faces.
    vertex_source : (N',) int64
        Input vertex of each output vertex, -1 for new grid vertices.
    attribute_source : (N',) int64
        Input vertex to copy attributes (colour) from: the vertex itself, or for a
        grid vertex the nearest vertex of the patch it replaced.
    vertex_plane : (N',) int64
        Plane index (into the PlaneSet) of vertices on refined patches, else -1.
    plane_ids : (K,) int64
        Plane id of each plane index.
    assigned_counts : (K,) int64
        Input vertices assigned to each plane.
    input_vertex_plane : (N,) int64
        Plane index assigned to each *input* vertex (-1 none): the assignment stage's output.
    patches : list of PatchReport
    voxel_size : float
        δ used.
    seam_vertices_removed : int
        Boundary vertices between refined patches of one plane dropped afterwards
        (``RefineConfig.merge_seams``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_source: np.ndarray
    vertex_source: np.ndarray
    attribute_source: np.ndarray
    vertex_plane: np.ndarray
    plane_ids: np.ndarray
    assigned_counts: np.ndarray
    input_vertex_plane: np.ndarray
    patches: list = field(default_factory=list)
    voxel_size: float = 0.0
    n_vertices_before: int = 0
    n_faces_before: int = 0
    seconds: float = 0.0
    seam_vertices_removed: int = 0

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def n_planar_vertices_before(self) -> int:
        return int(self.assigned_counts.sum())

    @property
    def n_planar_vertices(self) -> int:
        return int((self.vertex_plane >= 0).sum())

    @property
    def n_planar_vertices_unrefined(self) -> int:
        """Assigned input vertices still in the output off refined patches (skipped or small patches)."""
        src = self.vertex_source
        keep = (src >= 0) & (self.vertex_plane < 0)
        return int((self.input_vertex_plane[src[keep]] >= 0).sum())

    @property
    def n_patches_refined(self) -> int:
        return sum(p.status == "refined" for p in self.patches)

    @property
    def n_patches_skipped(self) -> int:
        return sum(p.status == "skipped" for p in self.patches)

    def to_trimesh(self):
        """The refined mesh as a ``trimesh.Trimesh`` (``process=False``)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    def preview(self, input_mesh, *, size: tuple[int, int] = (640, 480)) -> np.ndarray:
        """Before/after picture (H, 2W, 3) uint8: planar faces coloured by plane, wireframe on.

        ``input_mesh`` is what was passed to :func:`refine`.  Write it with
        :func:`planemesh.render.write_png`.
        """
        from .render import plane_colors, render_meshes

        vin, fin = as_mesh_arrays(input_mesh)
        lab_in = planar_face_labels(fin, self.input_vertex_plane)
        lab_out = planar_face_labels(self.faces, self.vertex_plane)
        return render_meshes(
            [(vin, fin), (self.vertices, self.faces)],
            size=size,
            face_colors=[plane_colors(lab_in), plane_colors(lab_out)],
        )

    def summary(self) -> dict:
        """Counts before/after, patches refined/skipped, δ and seconds."""
        return {
            "vertices_before": self.n_vertices_before,
            "vertices_after": self.n_vertices,
            "faces_before": self.n_faces_before,
            "faces_after": self.n_faces,
            "planar_vertices_before": self.n_planar_vertices_before,
            "planar_vertices_after": self.n_planar_vertices,
            "planar_vertices_unrefined": self.n_planar_vertices_unrefined,
            "patches_refined": self.n_patches_refined,
            "patches_skipped": self.n_patches_skipped,
            "patches_small": sum(p.status == "small" for p in self.patches),
            "seam_vertices_removed": self.seam_vertices_removed,
            "voxel_size": self.voxel_size,
            "seconds": round(self.seconds, 3),
        }

    def report(self) -> dict:
        """JSON-ready report: summary, per-plane counts, per-patch records."""
        planes = []
        for k, pid in enumerate(self.plane_ids.tolist()):
            mine = [p for p in self.patches if p.plane_index == k]
            planes.append(
                {
                    "id": int(pid),
                    "assigned_vertices": int(self.assigned_counts[k]),
                    "patches_refined": sum(p.status == "refined" for p in mine),
                    "patches_skipped": sum(p.status == "skipped" for p in mine),
                    "vertices_after": int((self.vertex_plane == k).sum()),
                    "unmatched": bool(self.assigned_counts[k] == 0),
                }
            )
        return {
            "summary": self.summary(),
            "planes": planes,
            "patches": [p.__dict__.copy() for p in self.patches if p.status != "small"],
        }


def _empty_result(vertices, faces, planes, delta, t0) -> RefineResult:
    k = len(planes)
    n = len(vertices)
    used = np.zeros(n, dtype=bool)
    used[faces.ravel()] = True
    src = np.flatnonzero(used)
    remap = np.full(n, -1, dtype=np.int64)
    remap[src] = np.arange(src.size)
    return RefineResult(
        vertices=np.array(vertices[src], dtype=np.float64).reshape(-1, 3),
        faces=remap[faces].reshape(-1, 3),
        face_source=np.arange(len(faces), dtype=np.int64),
        vertex_source=src.astype(np.int64),
        attribute_source=src.astype(np.int64),
        vertex_plane=np.full(src.size, -1, dtype=np.int64),
        plane_ids=planes.ids,
        assigned_counts=np.zeros(k, dtype=np.int64),
        input_vertex_plane=np.full(n, -1, dtype=np.int64),
        voxel_size=float(delta),
        n_vertices_before=n,
        n_faces_before=len(faces),
        seconds=time.perf_counter() - t0,
    )


def resolve_voxel_size(config: RefineConfig, planes: PlaneSet, vertices, edges) -> float:
    """δ: ``config.voxel_size``, else the planes.json ``voxel_size``, else the median edge length."""
    if config.voxel_size is not None:
        return float(config.voxel_size)
    if planes.voxel_size is not None:
        return float(planes.voxel_size)
    return median_edge_length(vertices, edges)


@heap_allocation()
def refine(mesh, planes: PlaneSet, *, config: RefineConfig | None = None) -> RefineResult:
    """Refine the planar regions of a mesh (GSPlane Mesh Layout Refinement).

    Parameters
    ----------
    mesh : trimesh.Trimesh, MeshData or (vertices (N,3), faces (M,3))
        Any triangle mesh; it is not modified.
    planes : PlaneSet
    config : RefineConfig, optional

    Returns
    -------
    RefineResult

    Raises
    ------
    InvalidMeshError
        NaN coordinates, bad face indices or shapes.
    PatchError
        With ``config.strict``, when a patch cannot be refined safely.
    """
    t0 = time.perf_counter()
    config = config or RefineConfig()
    if not isinstance(planes, PlaneSet):
        raise PlanesSchemaError(f"planes: expected a PlaneSet, got {type(planes).__name__}")
    vertices, faces = as_mesh_arrays(mesh)
    if config.weld_duplicates is not False and len(faces):
        canonical = exact_duplicate_map(vertices, faces)
        if canonical is not None and config.weld_duplicates is None:
            # auto: weld soups and seam-split meshes (many duplicates), not a few stray coincident
            # vertices of a surface mesh, where welding could join two sheets into a non-manifold edge
            n_dup = int((canonical != np.arange(len(vertices))).sum())
            if n_dup < 0.01 * len(np.unique(faces)):
                canonical = None
        if canonical is not None:
            log.info("welded %d duplicate vertices", int((canonical != np.arange(len(vertices))).sum()))
            faces = canonical[faces]
    topology = build_topology(len(vertices), faces)
    delta = resolve_voxel_size(config, planes, vertices, topology.edges)
    if len(faces) == 0 or len(planes) == 0 or not delta > 0:
        return _empty_result(vertices, faces, planes, delta if delta > 0 else 0.0, t0)

    fn_all = face_normals(vertices, faces)
    assignment = assign_vertices_to_planes(
        vertices, topology, planes, voxel_size=delta, config=config, face_normal=fn_all
    )
    face_plane = planar_face_labels(faces, assignment.vertex_plane)
    queue: deque = deque((k, comp, 0, "") for k, comp in plane_patches(topology, face_plane))

    bar = progress_bar(enabled=config.progress, total=len(queue), desc="refine patches")
    results: list[tuple[PatchTopology, PatchTriangulation, int, str]] = []
    reports: list[PatchReport] = []
    workers = config.workers if config.workers is not None else _default_workers(len(faces))
    runner = _PatchRunner(vertices, topology, planes, config, delta, workers=max(int(workers), 1), face_normal=fn_all)
    try:
        runner.drain(queue, results, reports, bar)
        # moving boundary vertices onto their plane must not flip or collapse the faces around them, and
        # new faces must not make an edge non-manifold: shrink the offending patches there and retry;
        # give up on a patch after flip_repair_rounds
        flip_round = 0
        track = _Tracker(len(faces))
        guard = _FlipGuard(vertices, faces, fn_all, track)
        edge_guard = _EdgeGuard(len(vertices), faces, track)
        while True:
            track.update(results)
            flips = guard.hits(results)
            clashes = edge_guard.hits(results)
            if not flips and not clashes:
                break
            flip_round += 1
            keep = []
            for i, item in enumerate(results):
                if i not in flips and i not in clashes:
                    keep.append(item)
                    continue
                patch, tri, repairs, why = item
                if i not in clashes and flip_round <= config.flip_repair_rounds:
                    # keep the boundary vertices whose move would flip a face where they are: the
                    # triangles keep their layout on the plane, the face outside keeps its side
                    keep.append((patch, tri.with_pinned(vertices, flips[i]), repairs, why))
                    continue
                hit = np.union1d(flips.get(i, np.zeros(0, dtype=np.int64)), clashes.get(i, np.zeros(0, dtype=np.int64)))
                if flip_round > config.flip_repair_rounds:
                    reason = "would flip or degenerate neighbouring faces, or make an edge non-manifold"
                    runner.skip(reports, patch.plane_index, patch.face_ids, reason, repairs)
                    continue
                remaining = shrink_patch(topology, patch.face_ids, hit, rings=1)
                comps = split_patches(topology, remaining)
                if not comps:
                    reason = "nothing left after shrinking away edge clashes"
                    runner.skip(reports, patch.plane_index, patch.face_ids, reason, repairs)
                for comp in comps:
                    queue.append((patch.plane_index, comp, repairs, "edge clash"))
                    bar.total += 1
            results = keep
            runner.drain(queue, results, reports, bar)
    finally:
        runner.close()
        bar.close()

    pairs = [(p, t) for p, t, _, _ in results]
    snapped = (
        _snap_leftovers(
            vertices,
            faces,
            pairs,
            assignment.vertex_plane,
            planes,
            guard.scale2,
            extra=_leftover_targets(vertices, topology, assignment, planes, config),
        )
        if config.snap_leftovers
        else None
    )
    stitched = stitch_patches(vertices, faces, pairs, snapped=snapped)
    for patch, tri, repairs, why in results:
        reports.append(
            PatchReport(
                plane_index=patch.plane_index,
                plane_id=int(planes.planes[patch.plane_index].id),
                status="refined",
                reason=f"repaired: {why}" if why else "",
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
                repairs=repairs,
            )
        )
    reports.sort(key=lambda r: (r.plane_index, -r.n_faces_before))
    attr = _attribute_source(vertices, stitched, results)
    n_seam = 0
    if config.merge_seams:
        stitched, attr, n_seam = _merge_seams(stitched, attr, planes, delta)
    return RefineResult(
        vertices=stitched.vertices,
        faces=stitched.faces,
        face_source=stitched.face_source,
        vertex_source=stitched.vertex_source,
        attribute_source=attr,
        vertex_plane=stitched.vertex_plane,
        seam_vertices_removed=n_seam,
        plane_ids=planes.ids,
        assigned_counts=assignment.counts(len(planes)),
        input_vertex_plane=assignment.vertex_plane,
        patches=reports,
        voxel_size=delta,
        n_vertices_before=len(vertices),
        n_faces_before=len(faces),
        seconds=time.perf_counter() - t0,
    )


def _tiles(vertices, topology, face_ids, plane, config, delta, size=None) -> list[np.ndarray]:
    """Split a large patch that has a defect into square tiles on its plane (cut along mesh edges).

    Tiles share their seam vertices, which every tile moves onto the same plane, so
    they stitch without cracks; a defect (pinch, fold) then costs one tile, not a whole
    floor, and each constrained triangulation stays small.
    """
    if size is None:
        size = config.tile_size if config.tile_size is not None else config.tile_size_factor * delta
    if size <= 0:
        return [face_ids]
    origin, u, v = plane.frame()
    f = topology.faces[face_ids]
    cent = (vertices[f[:, 0]] + vertices[f[:, 1]] + vertices[f[:, 2]]) / 3.0 - origin
    iu = np.floor((cent @ u) / size).astype(np.int64)
    iv = np.floor((cent @ v) / size).astype(np.int64)
    if iu.max() == iu.min() and iv.max() == iv.min():
        return [face_ids]
    key = (iu - iu.min()) * (int(iv.max() - iv.min()) + 1) + (iv - iv.min())
    return [part for _, part in split_by_label(topology, face_ids, key)]


_WORKER_RUNNER = None  # the runner a forked worker inherits


def _work(batch):
    return [_WORKER_RUNNER.step(item) for item in batch]


def _batches(order: list[int], sizes: list[int], faces_per_batch: int = 20_000, items_per_batch: int = 64):
    """Consecutive runs of ``order`` (largest first) with about ``faces_per_batch`` faces or
    ``items_per_batch`` items each: big patches go alone, small ones travel together, so the
    per-message cost of the pool does not dwarf a small patch's work."""
    out, cur, total = [], [], 0
    for i in order:
        cur.append(i)
        total += sizes[i]
        if total >= faces_per_batch or len(cur) >= items_per_batch:
            out.append(cur)
            cur, total = [], 0
    if cur:
        out.append(cur)
    return out


def _default_workers(n_faces: int) -> int:
    """Processes for the patch queue: one per core (at most 8) on meshes of 1M faces or more, where
    fork exists (below that, forking costs more than it saves; measured in BENCHMARKS.md)."""
    if n_faces < 1_000_000 or "fork" not in multiprocessing.get_all_start_methods():
        return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    return max(1, min(cores, 8))


class _PatchRunner:
    """Runs the queue of patches: topology -> triangulation, shrinking and retrying on problems.

    The queue is worked in rounds: every item of a round is processed independently
    (:meth:`step`, a pure function of the read-only mesh), in forked worker processes
    when there are several, and the outcomes are merged in queue order, so the result
    does not depend on the number of workers.
    """

    def __init__(self, vertices, topology, planes, config, delta, workers: int = 1, face_normal=None):
        self.vertices, self.topology, self.planes = vertices, topology, planes
        self.face_normal = face_normals(vertices, topology.faces) if face_normal is None else face_normal
        self.config, self.delta = config, delta
        self.workers = workers
        self._pool = None

    def close(self):
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None

    def skip(self, reports, k, face_ids, reason, repairs):
        if self.config.strict:
            raise PatchError(f"plane {self.planes.planes[k].id}: patch of {face_ids.size} faces: {reason}")
        log.info("plane %s: patch of %d faces kept as is: %s", self.planes.planes[k].id, face_ids.size, reason)
        reports.append(
            PatchReport(
                plane_index=k,
                plane_id=int(self.planes.planes[k].id),
                status="skipped",
                reason=reason,
                n_faces_before=int(face_ids.size),
                n_faces_after=int(face_ids.size),
                repairs=repairs,
            )
        )

    def _map(self, items):
        if self.workers <= 1 or len(items) < 2:
            return [self.step(it) for it in items]
        if self._pool is None:
            global _WORKER_RUNNER
            _WORKER_RUNNER = self
            try:
                self._pool = multiprocessing.get_context("fork").Pool(self.workers)
            finally:
                _WORKER_RUNNER = None
        # largest first, so one big patch does not finish alone at the end of a round
        order = sorted(range(len(items)), key=lambda i: -items[i][1].size)
        batches = _batches(order, [int(it[1].size) for it in items])
        out = [None] * len(items)
        for idx, res in zip(batches, self._pool.imap(_work, [[items[i] for i in b] for b in batches], chunksize=1)):
            for i, r in zip(idx, res):
                out[i] = r
        return out

    def drain(self, queue, results, reports, bar):
        while queue:
            items = list(queue)
            queue.clear()
            for kind, payload, follow in self._map(items):
                bar.update(1)
                if kind == "small":
                    reports.append(payload)
                elif kind == "ok":
                    results.append(payload)
                elif kind == "skip":
                    self.skip(reports, *payload)
                queue.extend(follow)
                bar.total += len(follow)

    def step(self, item):
        """One queue item -> ("small", report, []), ("ok", (patch, tri, repairs, why), []),
        ("skip", (k, face_ids, reason, repairs), follow-ups) or ("retry", None, follow-ups)."""
        cfg = self.config
        k, face_ids, repairs, why = item
        if face_ids.size < max(cfg.min_patch_faces, 1):
            report = PatchReport(
                plane_index=k,
                plane_id=int(self.planes.planes[k].id),
                status="small",
                n_faces_before=int(face_ids.size),
                n_faces_after=int(face_ids.size),
                repairs=repairs,
            )
            return "small", report, []
        faces0 = self.topology.faces[face_ids]
        fn = self.face_normal[face_ids]
        out = patch_topology(self.topology, k, face_ids, facing=fn @ self.planes.planes[k].normal)
        if not isinstance(out, PatchProblem):
            patch = out
            flipped = patch.faces[:, 1] != faces0[:, 1]  # rows patch_topology reversed
            if flipped.any():
                fn[flipped] *= -1.0
            out = retriangulate_patch(
                self.vertices,
                patch,
                self.planes.planes[k],
                spacing=cfg.grid_spacing,
                spacing_factor=cfg.grid_spacing_factor,
                grid_cells=cfg.grid_cells,
                margin=cfg.grid_margin,
                voxel_size=self.delta,
                simplify_tolerance=cfg.open_boundary_tolerance_factor * self.delta,
                fill_hole_area=cfg.fill_hole_area_factor * self.delta**2,
                normals=fn,
            )
            if not isinstance(out, PatchProblem):
                return "ok", (patch, out, repairs, why), []
        if face_ids.size >= cfg.min_tile_faces and not why.startswith("tile"):
            # a large patch with a defect: retry it in tiles, so a defect costs one tile
            tiles = _tiles(self.vertices, self.topology, face_ids, self.planes.planes[k], cfg, self.delta)
            if len(tiles) > 1:
                return "retry", None, [(k, t, 0, f"tile of a patch with: {out.reason}") for t in tiles]
        if out.bad_vertex_ids.size and repairs < cfg.repair_iterations:
            rings = 1 + repairs // 2  # widen slowly: shrinking by many rings opens new defects
            remaining = shrink_patch(self.topology, face_ids, out.bad_vertex_ids, rings=rings)
            comps = split_patches(self.topology, remaining)
            follow = [(k, comp, repairs + 1, why if why.startswith("tile") else out.reason) for comp in comps]
            if not comps:
                return "skip", (k, face_ids, f"nothing left after repair: {out.reason}", repairs), []
            return "retry", None, follow
        if face_ids.size >= cfg.min_subtile_faces and (cfg.tile_size is None or cfg.tile_size > 0):
            # repairs did not converge (defects everywhere, as on noisy scans): quarter the patch and
            # start again on each quarter, so the defect costs a quarter, then a sixteenth, ...
            plane = self.planes.planes[k]
            origin, u, v = plane.frame()
            xy = (self.vertices[np.unique(self.topology.faces[face_ids])] - origin) @ np.stack([u, v], axis=1)
            half = 0.5 * float(np.ptp(xy, axis=0).max())
            quarters = _tiles(self.vertices, self.topology, face_ids, plane, cfg, self.delta, size=half)
            if len(quarters) > 1 and half > 0:
                return "retry", None, [(k, t, 0, f"tile of a patch with: {out.reason}") for t in quarters]
        return "skip", (k, face_ids, out.reason, repairs), []


def _spoiled(before: np.ndarray, after: np.ndarray, faces: np.ndarray, scale2: float, n_old=None) -> np.ndarray:
    """(F,) mask of faces that flip or collapse when their vertices move from ``before`` to ``after``.

    Faces already degenerate before the move are never blamed; ``scale2`` is the squared size of the
    mesh, against which "degenerate" is measured; ``n_old``: the faces' normals before, if known.
    """
    n_old = face_normals(before, faces) if n_old is None else n_old
    n_new = face_normals(after, faces)
    old_ok = np.linalg.norm(n_old, axis=1) > 1e-12 * scale2
    flipped = np.einsum("ij,ij->i", n_old, n_new) <= 0
    return old_ok & (flipped | (np.linalg.norm(n_new, axis=1) <= 1e-12 * scale2))


def _rows_differ(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) bool: rows of two (N, 3) arrays that differ (column by column: ``any(axis=1)`` on a
    narrow array is several times slower)."""
    return (a[:, 0] != b[:, 0]) | (a[:, 1] != b[:, 1]) | (a[:, 2] != b[:, 2])


def _corners(mask: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) how many of each face's three vertices are in ``mask``."""
    return mask[faces[:, 0]].astype(np.int8) + mask[faces[:, 1]] + mask[faces[:, 2]]


class _Tracker:
    """The refined patches of the previous round, to tell which came and which went since.

    After :meth:`update`: ``fresh`` and ``gone`` list the (patch, tri) that came and went,
    ``removed`` marks the faces some current patch replaces, ``returned`` those no patch
    replaces any more.  The repair guards read it; whoever calls them updates it first.
    """

    def __init__(self, n_faces: int):
        self.known: dict[int, tuple] = {}
        self.removed = np.zeros(n_faces, dtype=bool)
        self.returned = np.zeros(n_faces, dtype=bool)
        self.fresh: list = []
        self.gone: list = []

    def update(self, results) -> None:
        current = {id(t): (p, t) for p, t, *_ in results}
        self.gone = [self.known.pop(k) for k in [k for k in self.known if k not in current]]
        self.fresh = [current[k] for k in current if k not in self.known]
        before = self.removed.copy()
        for p, _ in self.gone:
            self.removed[p.face_ids] = False
        for p, _ in self.fresh:
            self.removed[p.face_ids] = True
        self.returned = before & ~self.removed
        self.known.update((id(t), (p, t)) for p, t in self.fresh)


class _FlipGuard:
    """Finds refined patches whose moved boundary would flip or collapse an untouched face.

    It is called once per repair round, and only looks again at faces whose state can have
    changed since the last call: faces touching a boundary vertex of a patch that came or went,
    and faces no patch replaces any more.  Every other face was checked before with the same
    positions.
    """

    def __init__(self, vertices, faces, face_normal, track: _Tracker):
        self.vertices, self.faces, self.face_normal = vertices, faces, face_normal
        self.scale2 = float(np.ptp(vertices, axis=0).max()) ** 2 if len(vertices) else 0.0
        self.pos = np.array(vertices, dtype=np.float64, copy=True)
        self.proj = self.pos.copy()  # each boundary vertex's place on its plane (the same from every patch)
        self.movers = np.zeros(len(vertices), dtype=np.int64)  # current patches moving each vertex
        self.pinners = np.zeros(len(vertices), dtype=np.int64)  # current patches keeping it in place
        self.track = track

    def hits(self, results) -> dict[int, np.ndarray]:
        """{index into results: offending vertex ids}; the tracker must have seen ``results``."""
        vertices, faces = self.vertices, self.faces
        changed = np.zeros(len(vertices), dtype=bool)
        for sign, group in ((-1, self.track.gone), (1, self.track.fresh)):
            for _, t in group:
                b = t.boundary_vertex_ids
                pin = np.zeros(b.size, dtype=bool) if t.pinned is None else t.pinned
                self.movers[b[~pin]] += sign
                self.pinners[b[pin]] += sign
                if sign > 0:
                    self.proj[b[~pin]] = t.boundary_points[~pin]
                changed[b] = True
        moved = (self.movers > 0) & (self.pinners == 0)
        at = np.flatnonzero(changed)
        self.pos[at] = np.where(moved[at, None], self.proj[at], vertices[at])
        removed = self.track.removed
        cand = np.flatnonzero(~removed & ((_corners(changed, faces) > 0) | self.track.returned))
        cand = cand[_corners(moved, faces[cand]) > 0]
        if cand.size == 0:
            return {}
        f = faces[cand]
        bad = _spoiled(vertices, self.pos, f, self.scale2, n_old=self.face_normal[cand])
        if not bad.any():
            return {}
        bad_v = np.zeros(len(vertices), dtype=bool)
        bad_v[f[bad].ravel()] = True
        bad_v &= moved
        hit = {}
        for i, (_p, t, *_) in enumerate(results):
            b = t.boundary_vertex_ids
            mine = b[bad_v[b]]
            if mine.size:
                hit[i] = np.unique(mine)
        return hit


class _EdgeGuard:
    """Finds refined patches whose new faces would make an edge non-manifold.

    A constrained triangulation may add a chord between two boundary vertices that an untouched
    face (or another patch's new faces) already joins; the edge would then carry three or more
    faces.  Only an edge between two kept boundary vertices can gain a third face (grid vertices
    are new, and each patch's own triangulation is manifold), and after the first call only an edge
    whose faces changed: both its ends are then boundary vertices of a patch that came, or vertices
    of faces no patch replaces any more.  So each call counts faces on those edges only.
    """

    def __init__(self, n_vertices: int, faces, track: _Tracker):
        self.n = np.int64(max(n_vertices, 1))
        self.faces = faces
        self.track = track

    def hits(self, results) -> dict[int, np.ndarray]:
        """{index into results: the clashing chord's vertices}; the tracker must have seen ``results``."""
        n, faces = self.n, self.faces
        removed = self.track.removed
        hot = np.zeros(int(n), dtype=bool)  # vertices whose edges may have gained a face
        for _, t in self.track.fresh:
            hot[t.boundary_vertex_ids] = True
        hot[faces[self.track.returned].ravel()] = True
        if not results or not hot.any():
            return {}
        rows = [i for i, (_p, t, *_) in enumerate(results) if hot[t.boundary_vertex_ids].any()]
        mine = [results[i] for i in rows]
        new_f = np.vstack(spliced_faces(mine, int(n))) if mine else np.zeros((0, 3), dtype=np.int64)
        new_owner = np.concatenate([np.full(len(results[i][1].faces), i, dtype=np.int64) for i in rows] or [[]])
        in_b = np.zeros(int(n) + sum(len(t.grid_points) for _, t, *_ in mine), dtype=bool)
        in_b[: int(n)] = hot
        take_new = _corners(in_b, new_f) >= 2
        new_f, new_owner = new_f[take_new], new_owner[take_new].astype(np.int64)
        old_f = faces[~removed & (_corners(hot, faces) >= 2)]
        all_f = np.vstack([old_f, new_f])
        is_new = np.r_[np.zeros(len(old_f), bool), np.ones(len(new_f), bool)]
        he = all_f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        he_ok = in_b[he[:, 0]] & in_b[he[:, 1]]
        he, he_new = he[he_ok], np.repeat(is_new, 3)[he_ok]
        he_row = np.repeat(np.arange(len(all_f)), 3)[he_ok]
        key = np.minimum(he[:, 0], he[:, 1]) * n + np.maximum(he[:, 0], he[:, 1])
        uniq, inv, count = np.unique(key, return_inverse=True, return_counts=True)
        from_new = np.zeros(uniq.size, dtype=bool)
        from_new[inv[he_new]] = True
        bad_edge = (count > 2) & from_new
        if not bad_edge.any():
            return {}
        he_bad = bad_edge[inv] & he_new
        owner_rows = he_row[he_bad] - len(old_f)
        hit: dict[int, list] = {}
        for r, e in zip(new_owner[owner_rows], he[he_bad]):
            hit.setdefault(int(r), []).extend(int(x) for x in e if x < n)
        return {i: np.unique(np.asarray(v, dtype=np.int64)) for i, v in hit.items()}


def _onto_planes(points: np.ndarray, eq: np.ndarray) -> np.ndarray:
    """Each of the (N, 3) points projected onto its own plane, the matching row of (N, 4) ``eq``."""
    return points - (np.einsum("ij,ij->i", points, eq[:, :3]) + eq[:, 3])[:, None] * eq[:, :3]


def _snap_leftovers(vertices, faces, pairs, vertex_plane, planes, scale2: float, extra=None, rounds: int = 20):
    """Move assigned vertices that no refined patch took (skipped patches, faces shed by repairs)
    onto their plane, in place, where that flips or collapses none of their faces.

    A vertex that cannot go all the way goes half, or a quarter, of the way where that is safe
    (flatter, though not on the plane: it keeps no plane label).

    ``extra = (ids, targets)``: more vertices to move the same way, to targets of their own
    (creases: :func:`_crease_targets`); they keep no plane label.

    Returns ``(ids, positions, plane)`` for :func:`stitch_patches` (plane -1 for part-way moves).
    """
    pos = moved_positions(vertices, pairs)
    removed = np.zeros(len(faces), dtype=bool)
    for p, _ in pairs:
        removed[p.face_ids] = True
    moved = _rows_differ(pos, vertices)
    kept = faces[~removed]
    used = np.zeros(len(vertices), dtype=bool)
    used[kept.ravel()] = True
    cand = np.flatnonzero((vertex_plane >= 0) & ~moved & used)
    eq = planes.as_array()
    k = vertex_plane[cand]
    target = _onto_planes(vertices[cand], eq[k])
    if extra is not None and len(extra[0]):
        ok = ~moved[extra[0]] & used[extra[0]] & (vertex_plane[extra[0]] < 0)
        cand = np.r_[cand, extra[0][ok]]
        target = np.vstack([target, extra[1][ok]])
        k = np.r_[k, np.full(int(ok.sum()), -1, dtype=np.int64)]
    if cand.size == 0:
        return None
    in_cand = np.zeros(len(vertices), dtype=bool)
    in_cand[cand] = True
    touch = kept[_corners(in_cand, kept) > 0]
    ids, where, plane = [], [], []
    left = np.ones(cand.size, dtype=bool)
    for frac in (1.0, 0.5, 0.25):
        goal = vertices[cand] + frac * (target - vertices[cand])
        active = left.copy()
        for _ in range(rounds):
            trial = pos.copy()
            trial[cand[active]] = goal[active]
            bad = _spoiled(vertices, trial, touch, scale2)
            if not bad.any():
                break
            offenders = np.isin(cand, touch[bad].ravel())
            if not (offenders & active).any():
                active[:] = False
                break
            active &= ~offenders
        else:
            active[:] = False
        if active.any():
            pos[cand[active]] = goal[active]
            ids.append(cand[active])
            where.append(goal[active])
            plane.append(k[active] if frac == 1.0 else np.full(int(active.sum()), -1, dtype=np.int64))
            left &= ~active
        if not left.any():
            break
    if not ids:
        return None
    return np.concatenate(ids), np.vstack(where), np.concatenate(plane)


def _leftover_targets(vertices, topology, assignment, planes, config):
    """Unassigned vertices to move with the leftovers: ``(ids, targets)`` of the creases
    (:func:`_crease_targets`, with ``config.snap_creases``) and of the curled flaps at open
    borders of the mesh, small unassigned islands bordered by one plane only and within three times
    its tolerance (a curl grows towards the border), which go onto that plane (with
    ``config.snap_flaps``)."""
    ids, targets = [np.zeros(0, dtype=np.int64)], [np.zeros((0, 3))]
    label, tol = assignment.vertex_plane, assignment.tolerance
    if config.snap_creases:
        i, t = _crease_targets(vertices, topology, label, planes, tol)
        ids.append(i)
        targets.append(t)
    if config.snap_flaps and config.max_island_vertices > 0:
        eq = planes.as_array()
        i, k = _island_planes(vertices, topology, label, eq, tol, config, open_border=True, reach=3.0)
        ids.append(i)
        targets.append(_onto_planes(vertices[i], eq[k]))
    return np.concatenate(ids), np.vstack(targets)


def _crease_targets(vertices, topology, vertex_plane, planes, tolerance, min_angle_deg: float = 20.0):
    """Unassigned vertices between two or three planes (the crease where a wall meets the floor, a
    room's corner): the nearest point of the planes' common line (or point), where that is within
    each plane's tolerance.  Returns ``(ids, targets)``.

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
    eq = planes.as_array()
    cos_max = math.cos(math.radians(min_angle_deg))
    ids, targets = [], []
    starts = np.r_[0, np.cumsum(count)[:-1]]
    for n_planes in (2, 3):
        rows = np.flatnonzero(count == n_planes)
        if rows.size == 0:
            continue
        ks = k_[starts[rows][:, None] + np.arange(n_planes)]  # (R, n) plane indices
        normals = eq[ks, :3]
        offsets = eq[ks, 3]
        p = vertices[free[rows]]
        # nearest point on the intersection: x = p - N^T (N N^T)^-1 (N p + d)
        gram = np.einsum("rik,rjk->rij", normals, normals)
        resid = np.einsum("rik,rk->ri", normals, p) + offsets
        det = np.linalg.det(gram)
        off = np.abs(gram[:, 0, 1])
        if n_planes == 3:
            off = np.maximum(off, np.maximum(np.abs(gram[:, 0, 2]), np.abs(gram[:, 1, 2])))
        good = (off < cos_max) & (det > 1e-6)
        if not good.any():
            continue
        coef = np.linalg.solve(gram[good], resid[good][:, :, None])[:, :, 0]
        x = p[good] - np.einsum("rik,ri->rk", normals[good], coef)
        close = np.all(np.abs(resid[good]) <= tolerance[ks[good]], axis=1)
        close &= np.linalg.norm(x - p[good], axis=1) <= tolerance[ks[good]].min(axis=1)
        ids.append(free[rows[good][close]])
        targets.append(x[close])
    if not ids:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    return np.concatenate(ids), np.vstack(targets)


def _merge_seams(stitched: StitchedMesh, attr: np.ndarray, planes: PlaneSet, delta: float):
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
    results = []
    todo = [(k, comp, 0) for k, comp in split_by_label(topo, ring, lab[ring])]
    while todo:
        k, comp, tries = todo.pop()
        out = patch_topology(topo, k, comp)
        if not isinstance(out, PatchProblem):
            if out.interior_vertex_ids.size == 0:
                continue
            patch = out
            out = retriangulate_patch(v, patch, planes.planes[k], spacing=0.0, voxel_size=delta)
            if not isinstance(out, PatchProblem):
                results.append((patch, out))
                continue
        if out.bad_vertex_ids.size and tries < 3:
            # where seam fans touch at one vertex (a pinch): leave that vertex's faces, retry the rest
            rest = shrink_patch(topo, comp, out.bad_vertex_ids, rings=1)
            todo.extend((k, c, tries + 1) for c in split_patches(topo, rest))
    track = _Tracker(len(f))
    edge_guard = _EdgeGuard(len(v), f, track)
    for _ in range(3):  # dropping a clashing component can only remove clashes
        track.update(results)
        clash = edge_guard.hits(results)
        if not clash:
            break
        results = [r for i, r in enumerate(results) if i not in clash]
    if not results or clash:
        return stitched, attr, 0
    merged = stitch_patches(v, f, results)
    src = merged.vertex_source  # no new vertices: every one is a vertex of ``stitched``
    fs = merged.face_source
    return (
        StitchedMesh(
            vertices=merged.vertices,
            faces=merged.faces,
            face_source=np.where(fs >= 0, stitched.face_source[np.maximum(fs, 0)], -1),
            vertex_source=stitched.vertex_source[src],
            vertex_plane=vp[src],
        ),
        attr[src],
        len(v) - len(merged.vertices),
    )


def _attribute_source(vertices, stitched, results) -> np.ndarray:
    """Input vertex to copy attributes from: itself, or for a grid vertex the nearest vertex it replaced."""
    attr = stitched.vertex_source.copy()
    new = np.flatnonzero(attr < 0)
    donors = []
    for patch, tri, *_ in results:  # grid vertices are appended in the order of `results`
        if len(tri.grid_points):
            ids = np.r_[patch.boundary_vertex_ids, patch.interior_vertex_ids]
            _, j = cKDTree(vertices[ids]).query(tri.grid_points, k=1)
            donors.append(ids[j])
    if donors:
        attr[new] = np.concatenate(donors)
    return attr
