"""planemesh: clean, flat, light planar regions on any triangle mesh.

The Mesh Layout Refinement of GSPlane (ICLR 2026) as a standalone toolkit::

    import planemesh
    mesh = planemesh.load_mesh("scan.ply")
    planes = planemesh.read_planes("planes.json")
    result = planemesh.refine(mesh, planes)
    planemesh.save_mesh("scan_refined.ply", result.vertices, result.faces)
"""

from . import refine  # the package of the refine stages; calling it refines (planemesh.refine(mesh, planes))
from .camera import Camera, PosedCamera
from .config import RefineConfig, RunOptions
from .detect import DetectConfig, DetectedPlane, DetectResult, detect_planes
from .errors import InvalidMeshError, MissingDependencyError, PatchError, PlaneMeshError, PlanesSchemaError
from .io import MeshData, load_mesh, save_mesh
from .planes import Plane, PlaneSet, read_planes, write_planes
from .refine import (
    Assignment,
    PatchProblem,
    PatchReport,
    PatchTopology,
    PatchTriangulation,
    RefineResult,
    StitchedMesh,
    assign_vertices_to_planes,
    patch_topology,
    retriangulate_patch,
    split_patches,
    stitch_patches,
)
from .support import NoSupportivePlaneError, SupportConfig, SupportObject, SupportResult, support_correct
from .topology import MeshTopology, build_topology

__version__ = "0.1.0"


def view(items, planes=None, **kw):
    """Show meshes, a ``RefineResult`` or a ``SupportResult`` in the browser; returns the server handle
    (:func:`planemesh.viewer.view`, needs the extra ``[view]``)."""
    from .viewer import view as _view

    return _view(items, planes, **kw)


__all__ = [
    "Assignment",
    "Camera",
    "DetectConfig",
    "DetectResult",
    "DetectedPlane",
    "InvalidMeshError",
    "MeshData",
    "MeshTopology",
    "MissingDependencyError",
    "NoSupportivePlaneError",
    "PatchError",
    "PatchProblem",
    "PatchReport",
    "PatchTopology",
    "PatchTriangulation",
    "Plane",
    "PlaneMeshError",
    "PlaneSet",
    "PlanesSchemaError",
    "PosedCamera",
    "RefineConfig",
    "RefineResult",
    "RunOptions",
    "StitchedMesh",
    "SupportConfig",
    "SupportObject",
    "SupportResult",
    "assign_vertices_to_planes",
    "build_topology",
    "detect_planes",
    "load_mesh",
    "patch_topology",
    "read_planes",
    "refine",
    "retriangulate_patch",
    "save_mesh",
    "split_patches",
    "stitch_patches",
    "support_correct",
    "view",
    "write_planes",
]
