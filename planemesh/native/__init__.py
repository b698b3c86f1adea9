"""Compiled kernels: plain C (no Python headers) loaded with ctypes, built on first use.

The C source ships inside the package.  The first process that needs it compiles it with the system's C
compiler (``$CC``, else ``cc`` or ``gcc``: ``-O2 -pthread -shared -fPIC``, about a second) into a per-user cache
(``$PLANEMESH_CACHE``, else ``$XDG_CACHE_HOME/planemesh``, else ``~/.cache/planemesh``), named by a hash of
the source and the flags, written under a temporary name and renamed, so concurrent first runs do not
clash and a half-written library is never loaded; builds of other sources unused for 30 days are removed
then.  A cache directory that is not the user's own, or that
others may write to, is not used (the library is then built in a private temporary directory).

Where no compiler is found, the build fails, or ``PLANEMESH_NATIVE=0``, :func:`collapse_kernel` and
the other kernels return None and the callers run their numpy (scipy) path.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import stat
import subprocess
import tempfile
import time
from pathlib import Path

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
    "native_enabled",
    "csr32",
    "native_mesh_edges",
    "native_normal_sums",
]

log = logging.getLogger(__name__)

_FLAGS = ["-O2", "-std=c99", "-pthread", "-shared", "-fPIC"]
_SOURCE = Path(__file__).with_name("collapse.c")
_COMPONENTS = Path(__file__).with_name("components.c")
_TOPOLOGY = Path(__file__).with_name("topology.c")
_GRADING = Path(__file__).with_name("grading.c")
_LOADED: dict = {}  # (source, the environment that picks the build) -> library or None


def native_enabled() -> bool:
    """False where ``PLANEMESH_NATIVE`` is ``0``, ``no``, ``off`` or ``false``."""
    return os.environ.get("PLANEMESH_NATIVE", "1").strip().lower() not in ("0", "no", "off", "false")


def _cache_dir() -> Path | None:
    """The per-user cache directory, created private; None where it is not safe to load from."""
    root = os.environ.get("PLANEMESH_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "planemesh"
    )
    path = Path(root)
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.stat()
    except OSError:
        return None
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return None
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return None
    return path


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


_PRUNE_AGE_S = 30 * 86400


def _prune(target: Path) -> None:
    """Remove from ``target``'s folder the builds of other versions of its source not built or used for
    ``_PRUNE_AGE_S`` (two installed versions used in turn do not rebuild each other; a process still using
    one keeps its mapping)."""
    stem = target.name.rsplit("-", 1)[0]
    now = time.time()
    for old in target.parent.glob(f"{stem}-*.so"):
        digest = old.name[len(stem) + 1 : -3]
        if old == target or len(digest) != 16 or any(ch not in "0123456789abcdef" for ch in digest):
            continue
        try:
            st = old.stat()
            if now - max(st.st_mtime, st.st_atime) > _PRUNE_AGE_S:
                old.unlink()
        except OSError:
            pass


def _build(source: Path, target: Path, cc: str) -> bool:
    fd, tmp = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        done = subprocess.run(
            [cc, *_FLAGS, "-o", tmp, str(source), "-lm"], capture_output=True, text=True, timeout=120, check=False
        )
        if done.returncode != 0:
            log.info("native kernels not built (%s): %s", cc, done.stderr.strip()[:500])
            return False
        os.replace(tmp, target)
        _prune(target)
        return True
    except (OSError, subprocess.SubprocessError) as exc:
        log.info("native kernels not built: %s", exc)
        return False
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _library(source: Path):
    """The compiled ``source`` as a ctypes library, or None (see the module docstring)."""
    key = (source, *(os.environ.get(k) for k in ("PLANEMESH_NATIVE", "PLANEMESH_CACHE", "XDG_CACHE_HOME", "CC")))
    if key in _LOADED:
        return _LOADED[key]
    lib = None
    cc = _compiler() if native_enabled() else None
    if cc is not None:
        digest = hashlib.sha256(source.read_bytes() + " ".join(_FLAGS).encode()).hexdigest()[:16]
        folder = _cache_dir()
        private = None
        if folder is None:
            private = tempfile.TemporaryDirectory(prefix="planemesh-")
            folder = Path(private.name)
        target = folder / f"{source.stem}-{digest}.so"
        if target.exists() or _build(source, target, cc):
            try:
                lib = ctypes.CDLL(str(target))
            except OSError as exc:
                log.info("native kernels not loaded: %s", exc)
        if private is not None:
            private.cleanup()  # the loaded library stays mapped
    _LOADED[key] = lib
    return lib


def _arg(dtype):
    return np.ctypeslib.ndpointer(dtype=dtype, flags="C_CONTIGUOUS")


def _function(source: Path, name: str, argtypes: list):
    """The C function ``name`` of the compiled ``source`` (returning int64), or None."""
    lib = _library(source)
    if lib is None:
        return None
    fn = getattr(lib, name)
    if fn.argtypes is None:
        fn.restype = ctypes.c_int64
        fn.argtypes = argtypes
    return fn


def collapse_kernel():
    """The greedy collapse of :mod:`planemesh.concise` (``concise_collapse`` of collapse.c), or None."""
    f64, i64, u8 = _arg(np.float64), _arg(np.int64), _arg(np.uint8)
    args = [ctypes.c_int64, ctypes.c_int64, f64, f64, f64, i64, i64, u8, i64, i64, u8, u8, f64]
    return _function(_SOURCE, "concise_collapse", args + [ctypes.c_double] * 4 + [ctypes.c_int64] * 2)


def components_kernel():
    """The union-find of :func:`planemesh.topology.edge_components` (``edge_components`` of components.c), or
    None."""
    i64 = _arg(np.int64)
    return _function(_COMPONENTS, "edge_components", [ctypes.c_int64, ctypes.c_int64, i64, i64, i64])


def face_components_kernel():
    """The union-find of :func:`planemesh.topology.face_components` (``face_components`` of components.c; its
    label argument: an int64 array's address or None), or None."""
    i64 = _arg(np.int64)
    return _function(_COMPONENTS, "face_components", [ctypes.c_int64, ctypes.c_int64, i64, ctypes.c_void_p, i64])


def region_pinches_kernel():
    """The pinch count of :func:`planemesh.regions.pinch_vertices` (``region_pinches`` of components.c), or None."""
    i64 = _arg(np.int64)
    return _function(_COMPONENTS, "region_pinches", [ctypes.c_int64] * 3 + [i64] * 4)


def mesh_edges_kernels():
    """``(mesh_edges, edge_adjacency)`` of topology.c, the edges and the adjacency of
    :func:`planemesh.topology.build_topology`, or None."""
    i64 = _arg(np.int64)
    edges = _function(_TOPOLOGY, "mesh_edges", [ctypes.c_int64, ctypes.c_int64] + [i64] * 4)
    if edges is None:
        return None
    return edges, _function(_TOPOLOGY, "edge_adjacency", [ctypes.c_int64, ctypes.c_int64] + [i64] * 3)


def patch_counts_kernel():
    """The edge and vertex counts of a large patch in :func:`planemesh.regions.patch_topology`
    (``patch_counts`` of topology.c), or None."""
    i64 = _arg(np.int64)
    return _function(_TOPOLOGY, "patch_counts", [ctypes.c_int64] * 3 + [i64] * 8)


def orientation_kernel():
    """The count of :func:`planemesh.topology.consistently_oriented` (``orientation_conflicts`` of topology.c),
    or None."""
    i64 = _arg(np.int64)
    return _function(_TOPOLOGY, "orientation_conflicts", [ctypes.c_int64, ctypes.c_int64] + [i64] * 3)


def normal_kernels():
    """``(vertex_normal_sums, ring_sums)`` of topology.c, the sums of :func:`planemesh.topology.vertex_normals`,
    or None."""
    i64, f64 = _arg(np.int64), _arg(np.float64)
    sums = _function(_TOPOLOGY, "vertex_normal_sums", [ctypes.c_int64, ctypes.c_int64, i64, f64, f64])
    if sums is None:
        return None
    i32 = _arg(np.int32)
    return sums, _function(_TOPOLOGY, "ring_sums", [ctypes.c_int64, i32, i32, f64, f64])


def graded_points_kernel():
    """The quadtree of :func:`planemesh.grading.graded_points` (``graded_points`` of grading.c), or None."""
    i64, f64 = _arg(np.int64), _arg(np.float64)
    args = [f64, ctypes.c_int64, i64, f64, ctypes.c_int64, f64, f64, f64] + [ctypes.c_double] * 6
    return _function(_GRADING, "graded_points", args + [ctypes.c_int64, f64, ctypes.c_int64])


def subset_components_kernel():
    """The union-find of :func:`planemesh.topology.subgraph_components` (``subset_components`` of
    components.c: the components induced by a vertex subset, optionally cut where values step), or None."""
    i64, f64 = _arg(np.int64), _arg(np.float64)
    i32 = _arg(np.int32)
    args = [ctypes.c_int64, ctypes.c_int64, i64, f64, ctypes.c_double, i32, i32, i64]
    return _function(_COMPONENTS, "subset_components", args)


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
    """The rows of :func:`planemesh.topology.face_normals` for a large mesh (``face_normal_rows`` of
    topology.c), or None."""
    i64, f64 = _arg(np.int64), _arg(np.float64)
    return _function(_TOPOLOGY, "face_normal_rows", [ctypes.c_int64, ctypes.c_int64, f64, i64, f64])


def corner_counts_kernel():
    """The count of :func:`planemesh.guards.corner_count` for many faces (``corner_counts`` of topology.c),
    or None."""
    i64, u8, i8 = _arg(np.int64), _arg(np.uint8), _arg(np.int8)
    return _function(_TOPOLOGY, "corner_counts", [ctypes.c_int64, ctypes.c_int64, i64, u8, i8])


def douglas_peucker_kernel():
    """The straightening of :func:`planemesh.polyline.simplify_open_boundary` (``douglas_peucker`` of
    topology.c), or None."""
    i64, f64, u8 = _arg(np.int64), _arg(np.float64), _arg(np.uint8)
    return _function(_TOPOLOGY, "douglas_peucker", [ctypes.c_int64, f64, i64, i64, i64, i64, ctypes.c_double, u8])


def grid_keep_kernel():
    """The containment and margin test of a plain grid in :mod:`planemesh.retriangulate` (``grid_keep`` of
    grading.c), or None."""
    i64, f64, u8 = _arg(np.int64), _arg(np.float64), _arg(np.uint8)
    args = [f64, ctypes.c_int64, i64, ctypes.c_int64, f64, ctypes.c_int64, f64, ctypes.c_double, u8]
    return _function(_GRADING, "grid_keep", args)


def select_faces_kernel():
    """The face selection of :func:`planemesh.guards.faces_with_corners` (``select_faces`` of topology.c),
    or None."""
    i64, u8 = _arg(np.int64), _arg(np.uint8)
    args = [ctypes.c_int64, ctypes.c_int64, i64, u8, ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, i64]
    return _function(_TOPOLOGY, "select_faces", args)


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
