"""Mesh input/output and array validation.

Meshes are read through trimesh with ``process=False`` (trimesh's default merges
vertices and renumbers them, which would break vertex identity), validated, and
written atomically: the output goes to a temporary file in the target folder
which is renamed over the target only once it is complete.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import tempfile
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._alloc import big_job
from .errors import InvalidMeshError, OutputError

__all__ = [
    "MeshData",
    "as_mesh_arrays",
    "load_mesh",
    "save_mesh",
    "atomic_write",
    "check_output_path",
    "same_file",
    "StagedFolder",
    "OutputSet",
    "read_json",
    "read_array",
    "check_input_file",
]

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


# largest coordinate magnitude a mesh may have (a kilometre in nanometres is 1e12)
MAX_COORDINATE = 1e15


def _validate(vertices, faces, name: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidMeshError(f"{name}vertices: expected an (N, 3) array of numbers") from None
    if v.size == 0:
        v = v.reshape(0, 3)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidMeshError(f"{name}vertices: expected shape (N, 3), got {v.shape}")
    # one pass for the common case: NaN makes the max NaN, which fails the comparison
    clean = v.size == 0 or bool(np.abs(v).max() <= MAX_COORDINATE)
    bad = np.zeros(0, dtype=np.int64) if clean else np.flatnonzero(~np.all(np.isfinite(v), axis=1))
    if bad.size:
        raise InvalidMeshError(
            f"{name}vertices[{bad[0]}]: non-finite coordinate {v[bad[0]].tolist()} ({bad.size} such vertices)"
        )
    # squared lengths and areas of larger coordinates overflow (a corrupted file, not a scene in any unit)
    huge = np.zeros(0, dtype=np.int64) if clean else np.flatnonzero(np.any(np.abs(v) > MAX_COORDINATE, axis=1))
    if huge.size:
        raise InvalidMeshError(
            f"{name}vertices[{huge[0]}]: coordinate {v[huge[0]].tolist()} beyond ±{MAX_COORDINATE:g} "
            f"({huge.size} such vertices)"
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
    if f.size and not (f.min() >= 0 and f.max() < len(v)):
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


@big_job()
def load_mesh(path: str | os.PathLike) -> MeshData:
    """Read a triangle mesh (PLY, OBJ, OFF, GLB/GLTF, STL) without renumbering vertices.

    PLY, OBJ and OFF go through the strict readers of :mod:`planemesh.formats` (counts checked
    against the body, integer indices only); GLB, GLTF and STL through trimesh.

    Raises
    ------
    InvalidMeshError
        When the file cannot be read, holds no triangles, or has NaN coordinates.
    """
    from .formats import read_obj, read_off, read_ply

    path = Path(path)
    if not path.exists():
        raise InvalidMeshError(f"{path}: no such file")
    if not path.is_file():
        raise InvalidMeshError(f"{path}: not a regular file")
    readers = {".ply": read_ply, ".obj": read_obj, ".off": read_off}
    reader = readers.get(path.suffix.lower())
    try:
        if reader is not None:
            raw_v, raw_f, colors = reader(path)
        else:
            raw_v, raw_f, colors = _read_with_trimesh(path)
        vertices, faces = _validate(raw_v, raw_f, f"{path}: ")
    except InvalidMeshError:
        raise
    except (MemoryError, RecursionError) as exc:
        raise InvalidMeshError(f"{path}: cannot read mesh: {type(exc).__name__}") from None
    except Exception as exc:  # trimesh raises many types on malformed files
        raise InvalidMeshError(f"{path}: cannot read mesh: {type(exc).__name__}: {exc}".strip()) from None
    if len(faces) == 0:
        raise InvalidMeshError(f"{path}: faces: mesh has no triangles ({len(vertices)} vertices)")
    return MeshData(vertices=vertices, faces=faces, vertex_colors=colors)


def _read_with_trimesh(path: Path):
    import trimesh

    loaded = trimesh.load(str(path), process=False, force="mesh")
    if isinstance(loaded, list) or not hasattr(loaded, "faces"):
        raise InvalidMeshError(f"{path}: faces: file holds no triangle mesh")
    colors = None
    visual = getattr(loaded, "visual", None)
    if visual is not None and getattr(visual, "kind", None) == "vertex":
        vc = np.asarray(visual.vertex_colors)
        if vc.shape[0] == len(loaded.vertices):
            colors = vc.astype(np.uint8)
    return loaded.vertices, loaded.faces, colors


def check_input_file(path: str | os.PathLike, error=InvalidMeshError) -> Path:
    """``path`` when it is an existing regular file (a FIFO, device or folder would hang or mislead a
    reader), else ``error`` naming it."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: no such file")
    if not path.is_file():
        raise error(f"{path}: not a regular file")
    return path


def read_json(path: str | os.PathLike, error=ValueError):
    """A JSON file, parsed; ``error`` (an exception class) names the file and the problem: not a
    regular file, over ``PLANEMESH_MAX_JSON_BYTES``, not UTF-8, not JSON, nested too deeply."""
    from .limits import check_limit

    path = check_input_file(path, error)
    try:
        check_limit(path.stat().st_size, "PLANEMESH_MAX_JSON_BYTES", f"{path}: bytes")
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read: {exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}") from None
    except RecursionError:
        raise error(f"{path}: not valid JSON: nested too deeply") from None


def read_array(path: str | os.PathLike, error=ValueError, *, key: str | None = None) -> np.ndarray:
    """A numeric array from a ``.npy`` file (or member ``key`` of an ``.npz``), without pickles and
    within ``PLANEMESH_MAX_ARRAY_BYTES`` (checked from the header, before the data is read)."""
    import zipfile

    from .limits import check_limit

    path = check_input_file(path, error)
    try:
        if key is None:
            with open(path, "rb") as fh:
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                else:
                    shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
            check_limit(
                int(np.prod(shape, dtype=np.float64)) * dtype.itemsize, "PLANEMESH_MAX_ARRAY_BYTES", f"{path}: bytes"
            )
            arr = np.load(path, allow_pickle=False)
        else:
            with np.load(path, allow_pickle=False) as z:
                if key not in z.files:
                    raise error(f"{path}: no array {key!r} (has {', '.join(z.files)})")
                info = z.zip.getinfo(key + ".npy")
                check_limit(info.file_size, "PLANEMESH_MAX_ARRAY_BYTES", f"{path}[{key}]: bytes")
                arr = z[key]
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        if isinstance(exc, error):
            raise
        raise error(
            f"{path}: cannot read array: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
        ) from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "biuf":
        raise error(f"{path}: expected a numeric array, got {getattr(arr, 'dtype', type(arr).__name__)}")
    return arr


def check_output_path(path: str | os.PathLike) -> Path:
    """Refuse an output path whose target exists and is not a regular file (a folder, a device such as
    ``/dev/null``, a FIFO or socket): renaming a finished file over it would replace it."""
    path = Path(path)
    try:
        st = path.stat()  # follows a symlink: what the name reaches
    except FileNotFoundError:
        return path
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{path}: is a directory")
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{path}: is not a regular file (a device, FIFO or socket); refusing to replace it")
    return path


def atomic_write(path: str | os.PathLike, writer: Callable) -> None:
    """Call ``writer(fileobj)`` on a temporary file, then rename it to ``path``.

    On any error the temporary file is removed and ``path`` is left untouched.  A target that is not
    a regular file is refused, and a folder that cannot be written raises
    :class:`~planemesh.errors.OutputError` naming ``path``.
    """
    path = check_output_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, (BlockingIOError, InterruptedError)):
            raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
        raise


@contextmanager
def _sigint_held():
    """Hold SIGINT back (where the platform can) while the body runs: a Ctrl-C during a commit's renames
    arrives after the last one."""
    import signal

    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class OutputSet:
    """The outputs of one command, written to staging folders beside their targets and renamed into
    place together by :meth:`commit`; leaving the ``with`` block without a commit removes everything
    (also folders it created), so a failed or interrupted run leaves nothing it started.

    :meth:`path` gives where to write a target (same file name, so a planes.json's ``_points.npz``
    sibling travels with it); two outputs on one path are refused.
    """

    def __init__(self):
        self._stages: dict[Path, Path] = {}
        self._targets: list[Path] = []
        self._made: list[Path] = []
        self.committed = False

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, *exc) -> None:
        if not self.committed:
            self.discard()

    def path(self, target: str | os.PathLike) -> Path:
        target = check_output_path(target)
        key = target.absolute()
        for other in self._targets:
            if other.absolute() == key or same_file(other, target):
                raise OutputError(f"{target}: given for two outputs")
        folder = key.parent
        if folder not in self._stages:
            missing = [p for p in [folder, *folder.parents] if not p.exists()]
            try:
                folder.mkdir(parents=True, exist_ok=True)
                self._made.extend(reversed(missing))
                self._stages[folder] = Path(tempfile.mkdtemp(prefix=".planemesh-stage-", dir=folder))
            except OSError as exc:
                raise OutputError(f"{target}: cannot write: {exc.strerror or exc}") from None
        self._targets.append(target)
        return self._stages[folder] / target.name

    def commit(self) -> list[Path]:
        """Rename every staged file into its folder (SIGINT held back meanwhile); returns the new paths."""
        written = []
        with _sigint_held():
            for folder, stage in self._stages.items():
                for src in sorted(stage.iterdir()):
                    if src.is_file():
                        dst = check_output_path(folder / src.name)
                        os.replace(src, dst)
                        written.append(dst)
                shutil.rmtree(stage, ignore_errors=True)
            self.committed = True
        return written

    def discard(self) -> None:
        """Remove the staging folders and the folders this set created (when empty)."""
        for stage in self._stages.values():
            shutil.rmtree(stage, ignore_errors=True)
        for d in reversed(self._made):
            try:
                d.rmdir()
            except OSError:
                pass
        self._stages.clear()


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
        if self.target.exists() and not self.target.is_dir():
            raise OutputError(f"{self.target}: exists and is not a folder")
        parent = self.target.absolute().parent
        self._made = list(reversed([p for p in [parent, *parent.parents] if not p.exists()]))
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.path = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.", dir=parent))
        except OSError as exc:
            self._remove_made()
            raise OutputError(f"{self.target}: cannot write: {exc.strerror or exc}") from None
        self.committed = False

    def __enter__(self) -> StagedFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.discard()

    def commit(self) -> list[Path]:
        """Move every staged file into ``target`` (SIGINT held back meanwhile); returns their new paths (sorted)."""
        written = []
        try:
            with _sigint_held():
                self.target.mkdir(exist_ok=True)
                for src in sorted(self.path.rglob("*")):
                    if src.is_file():
                        dst = check_output_path(self.target / src.relative_to(self.path))
                        dst.parent.mkdir(parents=True, exist_ok=True)
                        os.replace(src, dst)
                        written.append(dst)
                self.committed = True
        except OSError as exc:
            raise OutputError(f"{self.target}: cannot write: {exc.strerror or exc}") from None
        return written

    def discard(self) -> None:
        """Remove the staging folder and whatever is left in it (and, without a commit, the folders
        created for it)."""
        shutil.rmtree(self.path, ignore_errors=True)
        if not self.committed:
            self._remove_made()

    def _remove_made(self) -> None:
        for d in reversed(self._made):
            try:
                d.rmdir()
            except OSError:
                pass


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


@big_job()
def save_mesh(
    path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray | None = None
) -> None:
    """Write a mesh atomically; the format follows the suffix.

    PLY is written as binary with double-precision coordinates; OBJ with 17
    significant digits; other formats through trimesh (imported only for them: it costs a second).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InvalidMeshError(f"{path}: unsupported output format {suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    vertices, faces = _validate(vertices, faces, f"{path}: ")
    if vertex_colors is not None:
        vertex_colors = np.asarray(vertex_colors)
        if vertex_colors.ndim != 2 or vertex_colors.shape[0] != len(vertices) or vertex_colors.shape[1] not in (3, 4):
            raise InvalidMeshError(
                f"{path}: vertex_colors: expected shape ({len(vertices)}, 3 or 4), got {vertex_colors.shape}"
            )
    if suffix == ".ply":
        data = _ply_bytes(vertices, faces, vertex_colors)
        atomic_write(path, lambda fh: fh.write(data))
        return
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_colors=vertex_colors, process=False)
    if suffix == ".obj":
        from trimesh.exchange.obj import export_obj

        text = export_obj(mesh, digits=17, header=None)
        atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))
        return
    if suffix == ".gltf":
        # one self-contained file: the buffers embedded as data URIs (trimesh's default writes them to
        # files beside it, and nothing into the stream)
        from trimesh.exchange.gltf import export_gltf

        files = export_gltf(trimesh.Scene(mesh), embed_buffers=True)
        data = files["model.gltf"]
        atomic_write(path, lambda fh: fh.write(data))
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
