"""Mesh input/output and array validation.

Meshes are read through trimesh with ``process=False`` (trimesh's default merges
vertices and renumbers them, which would break vertex identity), validated, and
written atomically: the output goes to a temporary file in the target folder
which is renamed over the target only once it is complete.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InvalidMeshError

__all__ = ["MeshData", "as_mesh_arrays", "load_mesh", "save_mesh", "atomic_write", "same_file", "StagedFolder"]

MESH_SUFFIXES = (".ply", ".obj", ".off", ".glb", ".gltf", ".stl")


@dataclass(frozen=True, eq=False)
class MeshData:
    """A triangle mesh as plain arrays.

    Attributes
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    vertex_colors : (N, 4) uint8 or None
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None


def _validate(vertices, faces, name: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidMeshError(f"{name}vertices: expected an (N, 3) array of numbers") from None
    if v.size == 0:
        v = v.reshape(0, 3)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidMeshError(f"{name}vertices: expected shape (N, 3), got {v.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
    if bad.size:
        raise InvalidMeshError(
            f"{name}vertices[{bad[0]}]: non-finite coordinate {v[bad[0]].tolist()} ({bad.size} such vertices)"
        )
    f = np.asarray(faces)
    if f.size == 0:
        f = np.zeros((0, 3), dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise InvalidMeshError(f"{name}faces: expected shape (M, 3) triangles, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.mod(f, 1) == 0):
            raise InvalidMeshError(f"{name}faces: expected integer vertex indices")
    f = f.astype(np.int64, copy=False)
    if f.size:
        out = np.flatnonzero(np.any((f < 0) | (f >= len(v)), axis=1))
        if out.size:
            raise InvalidMeshError(
                f"{name}faces[{out[0]}]: vertex index out of range 0..{len(v) - 1}: {f[out[0]].tolist()}"
            )
    return v, f


def as_mesh_arrays(mesh, *, name: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Validated ``(vertices (N,3) float64, faces (M,3) int64)`` of a mesh-like input.

    Accepts a ``trimesh.Trimesh``, a :class:`MeshData`, or a ``(vertices, faces)`` pair.
    The arrays returned may share memory with the input; callers must not write to them.
    """
    if isinstance(mesh, tuple) and len(mesh) == 2:
        vertices, faces = mesh
    elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        vertices, faces = mesh.vertices, mesh.faces
    else:
        raise InvalidMeshError(
            f"{name}mesh: expected a Trimesh, MeshData or (vertices, faces), got {type(mesh).__name__}"
        )
    prefix = f"{name}: " if name else ""
    return _validate(vertices, faces, prefix)


def load_mesh(path: str | os.PathLike) -> MeshData:
    """Read a triangle mesh (PLY, OBJ, OFF, GLB/GLTF, STL) without renumbering vertices.

    Raises
    ------
    InvalidMeshError
        When the file cannot be read, holds no triangles, or has NaN coordinates.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InvalidMeshError(f"{path}: no such file")
    try:
        loaded = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on malformed files
        raise InvalidMeshError(f"{path}: cannot read mesh: {type(exc).__name__}: {exc}".strip()) from None
    if isinstance(loaded, list) or not hasattr(loaded, "faces"):
        raise InvalidMeshError(f"{path}: faces: file holds no triangle mesh")
    try:
        vertices, faces = _validate(loaded.vertices, loaded.faces, f"{path}: ")
    except InvalidMeshError:
        raise
    except Exception as exc:
        raise InvalidMeshError(f"{path}: cannot read mesh: {exc}") from None
    if len(faces) == 0:
        raise InvalidMeshError(f"{path}: faces: mesh has no triangles ({len(vertices)} vertices)")
    colors = None
    visual = getattr(loaded, "visual", None)
    if visual is not None and getattr(visual, "kind", None) == "vertex":
        vc = np.asarray(visual.vertex_colors)
        if vc.shape[0] == len(vertices):
            colors = vc.astype(np.uint8)
    return MeshData(vertices=vertices, faces=faces, vertex_colors=colors)


def atomic_write(path: str | os.PathLike, writer: Callable) -> None:
    """Call ``writer(fileobj)`` on a temporary file, then rename it to ``path``.

    On any error the temporary file is removed and ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


class StagedFolder:
    """A temporary folder beside ``target`` whose files move into ``target`` only on :meth:`commit`.

    Write a whole set of outputs under :attr:`path`, then call :meth:`commit`: every file is moved
    to the same relative place under ``target`` (folders created as needed, files of the same name
    replaced, nothing else in ``target`` touched).  Leaving the ``with`` block removes the staging
    folder, so a failure or an interrupt before the commit leaves ``target`` as it was.

    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "out"
    >>> with StagedFolder(out) as stage:
    ...     _ = (stage.path / "a.txt").write_text("done")
    ...     written = stage.commit()
    >>> [p.name for p in written], (out / "a.txt").read_text()
    (['a.txt'], 'done')
    """

    def __init__(self, target: str | os.PathLike):
        self.target = Path(target)
        self.target.parent.mkdir(parents=True, exist_ok=True)
        self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", dir=self.target.parent))

    def __enter__(self) -> StagedFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.discard()

    def commit(self) -> list[Path]:
        """Move every staged file into ``target``; returns their new paths (sorted)."""
        written = []
        self.target.mkdir(exist_ok=True)
        for src in sorted(self.path.rglob("*")):
            if src.is_file():
                dst = self.target / src.relative_to(self.path)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
                written.append(dst)
        return written

    def discard(self) -> None:
        """Remove the staging folder and whatever is left in it."""
        shutil.rmtree(self.path, ignore_errors=True)


def _ply_bytes(vertices: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray | None) -> bytes:
    """Binary little-endian PLY with *double* coordinates, so vertices on a plane stay on it.

    (trimesh writes float32, which moves a vertex off its plane by up to 1e-7 x its magnitude.)
    """
    n, m = len(vertices), len(faces)
    vfields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment written by planemesh",
        f"element vertex {n}",
        "property double x",
        "property double y",
        "property double z",
    ]
    if vertex_colors is not None:
        vfields += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
        header += ["property uchar red", "property uchar green", "property uchar blue", "property uchar alpha"]
    header += [f"element face {m}", "property list uchar int vertex_indices", "end_header"]
    vrec = np.zeros(n, dtype=vfields)
    vrec["x"], vrec["y"], vrec["z"] = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    if vertex_colors is not None:
        c = np.asarray(vertex_colors, dtype=np.uint8)
        if c.shape[1] == 3:
            c = np.hstack([c, np.full((n, 1), 255, np.uint8)])
        for i, name in enumerate(("red", "green", "blue", "alpha")):
            vrec[name] = c[:, i]
    frec = np.zeros(m, dtype=[("n", "u1"), ("v", "<i4", (3,))])
    frec["n"] = 3
    frec["v"] = faces
    return ("\n".join(header) + "\n").encode("ascii") + vrec.tobytes() + frec.tobytes()


def save_mesh(
    path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray | None = None
) -> None:
    """Write a mesh atomically; the format follows the suffix.

    PLY is written as binary with double-precision coordinates; OBJ with 17
    significant digits; other formats through trimesh.
    """
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InvalidMeshError(f"{path}: unsupported output format {suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if suffix == ".ply":
        data = _ply_bytes(vertices, faces, vertex_colors)
        atomic_write(path, lambda fh: fh.write(data))
        return
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_colors=vertex_colors, process=False)
    if suffix == ".obj":
        from trimesh.exchange.obj import export_obj

        text = export_obj(mesh, digits=17, header=None)
        atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))
        return
    atomic_write(path, lambda fh: mesh.export(fh, file_type=suffix[1:]))


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """True when the two paths name the same existing file (or the same resolved path)."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()
