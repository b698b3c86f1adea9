"""Compiled kernels: plain C in one CPython extension (``planemesh.native._kernels``), built at install time.

``pip install .`` (or ``pip wheel .``) compiles the C sources of this folder and the Cython wrapper
``_kernels.pyx`` into one extension module; ``kernels.h`` holds the prototypes that both the C sources and the
wrapper are compiled against, so a call with the wrong argument types does not build.  Nothing is compiled at
run time.  The wrappers check each array's element type and layout before they hand it to C, and release
the GIL while the kernel runs.

Each ``*_kernel()`` function below returns the compiled entry point, or None where the extension is missing
(an sdist installed without a C compiler: one WARNING names the slower path) or ``PLANEMESH_NATIVE=0`` asks
for the numpy path; the callers then run their numpy (scipy) path, which is also the reference the tests
compare the kernels against.

The collapse kernel's threads are POSIX threads: the extension builds with gcc or clang (Linux, macOS, MinGW);
with MSVC it is not built and refine runs its numpy path.
"""

from __future__ import annotations

import logging
import os

import numpy as np

__all__ = [
    "collapse_kernel",
    "components_kernel",
    "face_components_kernel",
    "region_pinches_kernel",
    "subset_components_kernel",
    "mesh_edges_kernels",
    "patch_counts_kernel",
    "orientation_kernel",
    "normal_kernels",
    "graded_points_kernel",
    "grid_keep_kernel",
    "face_normals_kernel",
    "corner_counts_kernel",
    "select_faces_kernel",
    "douglas_peucker_kernel",
    "self_intersections_kernel",
    "native_enabled",
    "kernels_available",
    "kernels_status",
    "csr32",
    "native_mesh_edges",
    "native_normal_sums",
]

log = logging.getLogger(__name__)

try:
    from . import _kernels
except ImportError:  # an install without the compiled part
    _kernels = None
    _IMPORT_ERROR = "the extension planemesh.native._kernels is not in this install"
else:
    _IMPORT_ERROR = ""
_WARNED = False


def native_enabled() -> bool:
    """False where ``PLANEMESH_NATIVE`` is ``0``, ``no``, ``off`` or ``false``."""
    return os.environ.get("PLANEMESH_NATIVE", "1").strip().lower() not in ("0", "no", "off", "false")


def kernels_available() -> bool:
    """True where the compiled extension is installed (whatever ``PLANEMESH_NATIVE`` says)."""
    return _kernels is not None


def kernels_status() -> str:
    """One line for ``planemesh --version``: whether the compiled kernels are in use, and if not, why."""
    if _kernels is None:
        return f"compiled kernels: not installed, numpy path ({_IMPORT_ERROR})"
    if not native_enabled():
        return "compiled kernels: installed, off (PLANEMESH_NATIVE=0), numpy path"
    return f"compiled kernels: in use ({os.path.basename(_kernels.__file__)})"


def _entry(name: str):
    """The compiled entry point ``name``, or None (see the module docstring)."""
    global _WARNED
    if not native_enabled():
        return None
    if _kernels is None:
        if not _WARNED:
            _WARNED = True
            log.warning(
                "compiled kernels not installed (%s): running the numpy path, several times slower on large "
                "meshes; reinstall with a C compiler present (pip install --force-reinstall gsplane)",
                _IMPORT_ERROR,
            )
        return None
    fn = getattr(_kernels, name, None)
    if fn is None and not _WARNED:  # an extension built from older sources (an editable install not rebuilt)
        _WARNED = True
        log.warning("compiled kernels lack %s: rebuild them (pip install -e . again); numpy path meanwhile", name)
    return fn


def collapse_kernel():
    """The greedy collapse of :mod:`planemesh.refine.concise` (``concise_collapse``), or None."""
    return _entry("concise_collapse")


def components_kernel():
    """The union-find of :func:`planemesh.topology.edge_components` (``edge_components``), or None."""
    return _entry("edge_components")


def face_components_kernel():
    """The union-find of :func:`planemesh.topology.face_components` (``face_components``; its label argument
    an int64 array or None), or None."""
    return _entry("face_components")


def region_pinches_kernel():
    """The pinch count of :func:`planemesh.refine.regions.pinch_vertices` (``region_pinches``), or None."""
    return _entry("region_pinches")


def mesh_edges_kernels():
    """``(mesh_edges, edge_adjacency)``: the edges and the adjacency of
    :func:`planemesh.topology.build_topology`, or None."""
    edges = _entry("mesh_edges")
    return None if edges is None else (edges, _entry("edge_adjacency"))


def patch_counts_kernel():
    """The edge and vertex counts of a large patch in :func:`planemesh.refine.regions.patch_topology`
    (``patch_counts``), or None."""
    return _entry("patch_counts")


def orientation_kernel():
    """The count of :func:`planemesh.topology.consistently_oriented` (``orientation_conflicts``), or None."""
    return _entry("orientation_conflicts")


def normal_kernels():
    """``(vertex_normal_sums, ring_sums)``: the sums of :func:`planemesh.topology.vertex_normals`, or None."""
    sums = _entry("vertex_normal_sums")
    return None if sums is None else (sums, _entry("ring_sums"))


def graded_points_kernel():
    """The quadtree of :func:`planemesh.refine.grading.graded_points` (``graded_points``), or None."""
    return _entry("graded_points")


def subset_components_kernel():
    """The union-find of :func:`planemesh.topology.subgraph_components` (``subset_components``: the components
    induced by a vertex subset, optionally cut where values step), or None."""
    return _entry("subset_components")


def csr32(matrix):
    """``(indptr, indices)`` of a scipy CSR matrix as contiguous int32 arrays (the kernels' index type; no
    copy where scipy keeps them so, as it does below 2**31 entries), or None where they do not fit."""
    indptr, indices = matrix.indptr, matrix.indices
    if indptr.dtype != np.int32 or indices.dtype != np.int32:
        if len(indptr) and int(indptr[-1]) >= 2**31 - 1:
            return None
        indptr, indices = indptr.astype(np.int32), indices.astype(np.int32)
    return np.ascontiguousarray(indptr), np.ascontiguousarray(indices)


def face_normals_kernel():
    """The rows of :func:`planemesh.topology.face_normals` for a large mesh (``face_normal_rows``), or None."""
    return _entry("face_normal_rows")


def corner_counts_kernel():
    """The count of :func:`planemesh.refine.guards.corner_count` for many faces (``corner_counts``), or None."""
    return _entry("corner_counts")


def douglas_peucker_kernel():
    """The straightening of :func:`planemesh.refine.polyline.simplify_open_boundary` (``douglas_peucker``), or
    None."""
    return _entry("douglas_peucker")


def grid_keep_kernel():
    """The containment and margin test of a plain grid in :mod:`planemesh.refine.retriangulate`
    (``grid_keep``), or None."""
    return _entry("grid_keep")


def self_intersections_kernel():
    """The exact self-intersection test of :mod:`planemesh.intersections` (``self_intersections``), or None.

    It has no numpy twin (the Python path is rational arithmetic, for small meshes), and refine's guards need it
    on every mesh: it runs compiled wherever the extension is installed, ``PLANEMESH_NATIVE=0`` or not."""
    if _kernels is None:
        return _entry("self_intersections")  # None, with the one warning
    return getattr(_kernels, "self_intersections", None)


def select_faces_kernel():
    """The face selection of :func:`planemesh.refine.guards.faces_with_corners` (``select_faces``), or None."""
    return _entry("select_faces")


def native_mesh_edges(n_vertices: int, faces: np.ndarray):
    """``(edges, face_edges, edge_face_count, (indptr, indices))`` of :func:`planemesh.topology.build_topology`
    in the compiled kernels (a counting sort, no sort of all half-edges): the same arrays as its numpy path,
    or None where there is no kernel or it could not run (out of memory)."""
    kernels = mesh_edges_kernels()
    if kernels is None:
        return None
    mesh_edges, edge_adjacency = kernels
    faces = np.ascontiguousarray(faces)
    m = faces.size
    face_edges = np.empty(m, dtype=np.int64)
    edges = np.empty((max(m, 1), 2), dtype=np.int64)
    count = np.empty(max(m, 1), dtype=np.int64)
    n_edges = mesh_edges(n_vertices, len(faces), faces, face_edges, edges, count)
    if n_edges == -2:
        raise ValueError(f"build_topology: a face index outside 0..{n_vertices - 1}")
    if n_edges < 0:
        return None
    edges, count = edges[:n_edges].copy(), count[:n_edges].copy()
    indptr = np.empty(n_vertices + 1, dtype=np.int64)
    indices = np.empty(max(2 * n_edges, 1), dtype=np.int64)
    nnz = edge_adjacency(n_vertices, n_edges, edges, indptr, indices)
    if nnz < 0:
        return None
    return edges, face_edges.reshape(-1, 3), count, (indptr, indices[:nnz].copy())


def native_normal_sums(n, faces, fn, adjacency, smooth):
    """:func:`planemesh.topology.vertex_normals`' sums before normalising, in the compiled kernels: the same
    values (the same additions in the same order), or None where there is no kernel, they do not apply (an
    adjacency that is not a sorted boolean CSR without diagonal) or the input is out of range."""
    kernels = normal_kernels()
    if kernels is None:
        return None
    sums, rings = kernels
    smoothing = bool(smooth) and adjacency is not None
    if smoothing and not (
        getattr(adjacency, "format", None) == "csr" and adjacency.dtype == bool and adjacency.has_sorted_indices
    ):
        return None
    out = np.empty((n, 3))
    fv = np.ascontiguousarray(faces, dtype=np.int64)
    if sums(n, len(fv), fv, np.ascontiguousarray(fn, dtype=np.float64), out) != 0:
        return None
    rows = csr32(adjacency) if smoothing else None
    if smoothing and rows is None:
        return None
    if smoothing:
        indptr, indices = rows
        other = np.empty_like(out)
        for _ in range(smooth):
            if rings(n, indptr, indices, out, other) != 0:
                return None
            out, other = other, out
    return out
