"""Mesh Layout Refinement: the stages of ``refine``, one module each, in the order data flows through them.

``planemesh.refine`` is both this package and the function: ``planemesh.refine(mesh, planes)`` calls
:func:`planemesh.refine.pipeline.refine`, and ``planemesh.refine.<stage>`` is a stage's module.

Stages
------
weld and topology -> ``assign`` (vertex-to-plane assignment: seeds, growth, twins; ``slabs``, ``drift``,
``islands`` help it) -> ``regions`` (planar faces, patches, boundary loops, pinches) -> ``patch_queue`` (one job
per patch, tiles and repairs, in ``forkpool``'s workers) -> ``retriangulate`` (2D frame, MER grid, constrained
Delaunay; ``polyline`` and ``grading`` help it) -> ``guards`` (flip and non-manifold-edge guards of the repair
rounds) -> ``snapping`` (leftovers, creases and flaps onto the planes) -> ``stitch`` (splicing the new faces in by
vertex id) -> ``seams`` (merging the seams between patches of one plane, re-grading) -> ``concise`` (concise seams:
constrained half-edge collapses where planes meet each other or the rest; ``trimetrics`` measures the fans) ->
``flips`` (Delaunay flips on each plane) -> ``result`` (:class:`RefineResult`).  ``pipeline`` is the only
module that knows this order; ``simplify`` is the opt-in decimation of the rest (``--simplify-rest``).

Example
-------
>>> from planemesh import Plane, PlaneSet, refine
>>> from planemesh.synth import grid_plane
>>> v, f = grid_plane(20, 20, spacing=0.05)
>>> res = refine((v, f), PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0)]))
>>> res.n_vertices < 100
True
"""

from __future__ import annotations

import sys
import types

from ..config import RefineConfig, RunOptions
from .assign import Assignment, assign_vertices_to_planes
from .pipeline import refine
from .regions import PatchProblem, PatchTopology, patch_topology, split_patches
from .result import PatchReport, RefineResult
from .retriangulate import PatchTriangulation, retriangulate_patch
from .stitch import StitchedMesh, stitch_patches

__all__ = [
    "Assignment",
    "PatchProblem",
    "PatchReport",
    "PatchTopology",
    "PatchTriangulation",
    "RefineConfig",
    "RefineResult",
    "RunOptions",
    "StitchedMesh",
    "assign_vertices_to_planes",
    "patch_topology",
    "refine",
    "retriangulate_patch",
    "split_patches",
    "stitch_patches",
]


class _RefinePackage(types.ModuleType):
    """The package's module type: calling it calls :func:`planemesh.refine.pipeline.refine`."""

    def __call__(self, mesh, planes, *, config=None, run=None):
        return refine(mesh, planes, config=config, run=run)

    __call__.__doc__ = refine.__doc__


sys.modules[__name__].__class__ = _RefinePackage
