"""The queue of patches to refine: one job per patch, worked in rounds, in forked processes when asked.

A :class:`PatchJob` is one edge-connected patch of one plane.  :meth:`PatchRunner.step` turns it
into a :class:`StepResult`: a refined patch (topology and new triangulation), a small patch left
alone, a patch given up on (kept as it is, with the reason), or follow-up jobs: the patch shrunk
around the vertices at fault, cut into tiles, or quartered.  Every job of a round is a pure
function of the read-only mesh, and the outcomes are merged in queue order, so the result does not
depend on the number of worker processes.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import PatchError
from ..topology import face_normals
from .forkpool import capped_workers, cores, cost_batches, fork_available, open_pool, state
from .regions import (
    PatchProblem,
    PatchTopology,
    drop_minor_fans,
    patch_topology,
    shrink_patch,
    split_by_label,
    split_patches,
)
from .result import PatchReport
from .retriangulate import PatchTriangulation, retriangulate_patch

__all__ = ["PatchJob", "Outcome", "StepResult", "RefinedPatch", "PatchRunner", "default_workers", "tiles"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class PatchJob:
    """One patch to refine.

    Attributes
    ----------
    plane_index : int
    face_ids : (F,) int64
    repairs : int
        How often this patch was shrunk already.
    why : str
        Why the job exists when it is not an original patch (a tile of a patch with a defect, a
        repaired part, an edge clash): the report's ``repaired: ...`` reason.
    tiled : bool
        The job is a tile (or quarter) of a larger patch: it is not tiled again, and its repairs keep
        the tile's reason.
    """

    plane_index: int
    face_ids: np.ndarray
    repairs: int = 0
    why: str = ""
    tiled: bool = False


class RefinedPatch(NamedTuple):
    """A patch and its new triangulation (unpacks as ``patch, tri, repairs, why``)."""

    patch: PatchTopology
    tri: PatchTriangulation
    repairs: int
    why: str


class Outcome(enum.Enum):
    """What became of a job."""

    SMALL = "small"  # too few faces: left alone
    REFINED = "refined"
    SKIPPED = "skipped"  # kept as it is, with a reason
    RETRY = "retry"  # replaced by follow-up jobs


@dataclass(frozen=True, eq=False)
class StepResult:
    """The outcome of one job: ``report`` (SMALL), ``refined`` (REFINED), ``reason`` (SKIPPED) and
    the follow-up jobs (RETRY; none otherwise)."""

    outcome: Outcome
    job: PatchJob
    report: PatchReport | None = None
    refined: RefinedPatch | None = None
    reason: str = ""
    follow: tuple = ()


def tiles(vertices, topology, face_ids, plane, config, delta, size=None) -> list[np.ndarray]:
    """Split a large patch that has a defect into square tiles on its plane (cut along mesh edges).

    Tiles share their seam vertices, which every tile moves onto the same plane, so
    they stitch without cracks; a defect (pinch, fold) then costs one tile, not a whole
    floor, and each constrained triangulation stays small.  The seams are merged away after
    stitching (:func:`planemesh.refine.seams.merge_seams`).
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


def _work(batch):
    runner = state()
    return [runner.step(job) for job in batch]


def default_workers(n_faces: int) -> int:
    """Processes for the patch queue: one per core (at most 8) on meshes of 1M faces or more, where
    fork exists (below that, forking costs more than it saves: BENCHMARKS.md, *Refine against its peers*)."""
    if n_faces < 1_000_000 or not fork_available():
        return 1
    return max(1, min(cores(), 8))


class PatchRunner:
    """Runs the queue of patches: topology -> triangulation, shrinking and retrying on problems.

    The queue is worked in rounds: every job of a round is processed independently
    (:meth:`step`, a pure function of the read-only mesh), in forked worker processes
    when there are several, and the outcomes are merged in queue order, so the result
    does not depend on the number of workers.
    """

    def __init__(self, vertices, topology, planes, config, delta, *, workers: int = 1, strict=False, face_normal=None,
                 along_rays: bool = False):  # fmt: skip
        self.vertices, self.topology, self.planes = vertices, topology, planes
        self.face_normal = face_normals(vertices, topology.faces) if face_normal is None else face_normal
        self.config, self.delta, self.along_rays = config, delta, along_rays
        self.workers = capped_workers(workers)
        self.strict = strict
        self._pool = None

    def close(self):
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None

    def skip(self, reports, k, face_ids, reason, repairs):
        """Keep a patch as it is and report why (``strict``: raise :class:`PatchError` instead)."""
        if self.strict:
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

    def _map(self, jobs: list[PatchJob]) -> list[StepResult]:
        if self.workers <= 1 or len(jobs) < 2:
            return [self.step(job) for job in jobs]
        if self._pool is None:
            self._pool = open_pool(self.workers, self)
        # largest first, so one big patch does not finish alone at the end of a round
        order = sorted(range(len(jobs)), key=lambda i: -jobs[i].face_ids.size)
        batches = cost_batches(order, [int(job.face_ids.size) for job in jobs], 20_000)
        out = [None] * len(jobs)
        for idx, res in zip(batches, self._pool.imap(_work, [[jobs[i] for i in b] for b in batches], chunksize=1)):
            for i, r in zip(idx, res):
                out[i] = r
        return out

    def drain(self, queue, results: list[RefinedPatch], reports: list[PatchReport], bar) -> None:
        """Work ``queue`` (a deque of :class:`PatchJob`) until it is empty."""
        while queue:
            jobs = list(queue)
            queue.clear()
            for step in self._map(jobs):
                bar.update(1)
                if step.outcome is Outcome.SMALL:
                    reports.append(step.report)
                elif step.outcome is Outcome.REFINED:
                    results.append(step.refined)
                elif step.outcome is Outcome.SKIPPED:
                    self.skip(reports, step.job.plane_index, step.job.face_ids, step.reason, step.job.repairs)
                queue.extend(step.follow)
                bar.total += len(step.follow)

    def _triangulate(self, job: PatchJob) -> RefinedPatch | PatchProblem:
        cfg = self.config
        k, face_ids = job.plane_index, job.face_ids
        faces0 = self.topology.faces[face_ids]
        fn = self.face_normal[face_ids]
        out = patch_topology(self.topology, k, face_ids, facing=fn @ self.planes.planes[k].normal)
        if isinstance(out, PatchProblem):
            return out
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
            grading=cfg.grid_grading,
            along_rays=self.along_rays,
        )
        if isinstance(out, PatchProblem):
            return out
        return RefinedPatch(patch, out, job.repairs, job.why)

    def _split(self, job: PatchJob, parts: list[np.ndarray], reason: str) -> StepResult:
        follow = tuple(PatchJob(job.plane_index, t, 0, f"tile of a patch with: {reason}", True) for t in parts)
        return StepResult(Outcome.RETRY, job, follow=follow)

    def step(self, job: PatchJob) -> StepResult:
        """One job -> its :class:`StepResult`."""
        cfg = self.config
        k, face_ids, repairs = job.plane_index, job.face_ids, job.repairs
        if face_ids.size < max(cfg.min_patch_faces, 1):
            report = PatchReport(
                plane_index=k,
                plane_id=int(self.planes.planes[k].id),
                status="small",
                n_faces_before=int(face_ids.size),
                n_faces_after=int(face_ids.size),
                repairs=repairs,
            )
            return StepResult(Outcome.SMALL, job, report=report)
        out = self._triangulate(job)
        if not isinstance(out, PatchProblem):
            return StepResult(Outcome.REFINED, job, refined=out)
        plane = self.planes.planes[k]
        if face_ids.size >= cfg.min_tile_faces and not job.tiled and not out.reason.startswith("pinched"):
            # a large patch with a defect: retry it in tiles, so a defect costs one tile (pinches are
            # undone where they are, which costs a few faces, before anything is tiled)
            parts = tiles(self.vertices, self.topology, face_ids, plane, cfg, self.delta)
            if len(parts) > 1:
                return self._split(job, parts, out.reason)
        if out.bad_vertex_ids.size and repairs < cfg.repair_iterations:
            if out.reason.startswith("pinched") and repairs < 2:
                # a pinch costs the smaller fans at the vertex, not a ring of faces around it
                remaining = drop_minor_fans(self.topology, face_ids, out.bad_vertex_ids, self.vertices)
            else:
                rings = 1 + repairs // 2  # widen slowly: shrinking by many rings opens new defects
                remaining = shrink_patch(self.topology, face_ids, out.bad_vertex_ids, rings=rings)
            comps = split_patches(self.topology, remaining)
            if not comps:
                return StepResult(Outcome.SKIPPED, job, reason=f"nothing left after repair: {out.reason}")
            why = job.why if job.tiled else out.reason
            follow = tuple(PatchJob(k, comp, repairs + 1, why, job.tiled) for comp in comps)
            return StepResult(Outcome.RETRY, job, follow=follow)
        if face_ids.size >= cfg.min_subtile_faces and (cfg.tile_size is None or cfg.tile_size > 0):
            # repairs did not converge (defects everywhere, as on noisy scans): quarter the patch and
            # start again on each quarter, so the defect costs a quarter, then a sixteenth, ...
            origin, u, v = plane.frame()
            xy = (self.vertices[np.unique(self.topology.faces[face_ids])] - origin) @ np.stack([u, v], axis=1)
            half = 0.5 * float(np.ptp(xy, axis=0).max())
            quarters = tiles(self.vertices, self.topology, face_ids, plane, cfg, self.delta, size=half)
            if len(quarters) > 1 and half > 0:
                return self._split(job, quarters, out.reason)
        return StepResult(Outcome.SKIPPED, job, reason=out.reason)
