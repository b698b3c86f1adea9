"""planes.json v1: read, write and validate plane sets.

A plane is stored as a unit normal ``n`` and an offset ``d`` with ``n . x + d = 0``
and/or as three non-collinear *basis points* ``F1, F2, F3`` (GSPlane Eq. 1).  It may
carry *member points* (Gaussian centres, SfM points) used by the vertex assignment
rule, inline (``points``) or in an ``.npz`` beside the JSON (``points_file`` +
``points_key``), a free-text ``label`` and a ``supportive`` flag.

Example
-------
>>> import numpy as np
>>> from planemesh import Plane, PlaneSet
>>> ps = PlaneSet([Plane(id=0, normal=np.array([0.0, 0.0, 2.0]), offset=-1.0)])
>>> ps.planes[0].normal.tolist(), ps.planes[0].offset
([0.0, 0.0, 1.0], -0.5)
>>> ps.as_array().shape
(1, 4)
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import LimitError, PlanesSchemaError
from .io import atomic_write, read_json
from .limits import check_limit, limit

__all__ = ["Plane", "PlaneSet", "read_planes", "write_planes", "spread_basis", "FORMAT_NAME", "FORMAT_VERSION"]

log = logging.getLogger(__name__)

FORMAT_NAME = "gsplane.planes"
FORMAT_VERSION = 1

_TOP_KEYS = {"format", "version", "units", "voxel_size", "planes"}
_PLANE_KEYS = {
    "id",
    "normal",
    "offset",
    "basis",
    "points",
    "points_file",
    "points_key",
    "label",
    "supportive",
}
# normal given by normal+offset and by basis points must agree this well
_AGREE_ANGLE_DEG = 0.5
_AGREE_DIST_REL = 1e-3


def _fmt(value: Any, limit: int = 60) -> str:
    try:
        text = json.dumps(value) if not isinstance(value, np.ndarray) else np.array2string(value)
    except (TypeError, ValueError, RecursionError):
        text = repr(value) if not isinstance(value, (list, dict)) else f"a {type(value).__name__}"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _numeric_array(value: Any) -> np.ndarray | None:
    """``value`` as a float64 array when it holds numbers only (no strings, booleans or objects)."""
    if isinstance(value, (str, bytes, bool, dict)) or value is None:
        return None
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError, RecursionError):
        return None
    if arr.dtype.kind not in "iuf" or (arr.dtype.kind == "f" and arr.dtype.itemsize > 8):
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        return arr.astype(np.float64)


def _as_vec3(value: Any, where: str) -> np.ndarray:
    arr = _numeric_array(value)
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise PlanesSchemaError(f"{where}: expected 3 finite numbers, got {_fmt(value)}")
    return arr


def _as_points(value: Any, where: str) -> np.ndarray:
    arr = _numeric_array(value)
    if arr is None:
        if isinstance(value, (list, tuple)) and len(value) == 0:
            return np.zeros((0, 3))
        raise PlanesSchemaError(f"{where}: expected a list of [x, y, z] points")
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PlanesSchemaError(f"{where}: expected shape (P, 3), got {arr.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        raise PlanesSchemaError(f"{where}[{bad[0]}]: non-finite coordinate {arr[bad[0]].tolist()}")
    return np.ascontiguousarray(arr)


def _unit_normal(n: np.ndarray, offset: float, where: str) -> tuple[np.ndarray, float]:
    """``(n / |n|, offset / |n|)``; a normal of extreme magnitude is scaled first, so its length
    neither overflows (``[1e308] * 3``) nor underflows to zero."""
    scale = float(np.abs(n).max())
    if 1e-150 < scale < 1e150:
        length = float(np.linalg.norm(n))
        if length < 1e-12:
            raise PlanesSchemaError(f"{where}.normal: zero-length normal {n.tolist()}")
        return n / length, float(offset) / length
    if not scale > 0 or scale < 1e-12:
        raise PlanesSchemaError(f"{where}.normal: zero-length normal {n.tolist()}")
    m = n / scale
    length = float(np.linalg.norm(m))
    return m / length, (float(offset) / scale) / length


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _plane_from_basis(basis: np.ndarray, where: str) -> tuple[np.ndarray, float]:
    f1, f2, f3 = basis
    cross = np.cross(f2 - f1, f3 - f1)
    scale = max(np.linalg.norm(f2 - f1), np.linalg.norm(f3 - f1), np.linalg.norm(f3 - f2))
    norm = np.linalg.norm(cross)
    if scale == 0.0 or norm <= 1e-9 * scale * scale:
        raise PlanesSchemaError(f"{where}: basis points are collinear or coincide, got {basis.tolist()}")
    n = cross / norm
    return n, float(-n @ basis.mean(axis=0))


@dataclass(frozen=True, eq=False)
class Plane:
    """One plane of a :class:`PlaneSet`.

    Parameters
    ----------
    id : int
        Identifier, unique within the set; used as the plane label in results.
    normal : (3,) float, optional
        Normal; normalised on construction (``offset`` is scaled with it).
    offset : float, optional
        ``d`` in ``n . x + d = 0``.
    basis : (3, 3) float, optional
        Three non-collinear points on the plane (F1, F2, F3).  When given alone,
        normal and offset are derived from them; when given with a normal, both
        must describe the same plane.
    points : (P, 3) float, optional
        Member points for the 1.5δ/0.5δ assignment rule.
    label : str, optional
    supportive : bool
    extra : dict
        Unknown keys read from JSON, written back unchanged.
    """

    id: int
    normal: np.ndarray | None = None
    offset: float | None = None
    basis: np.ndarray | None = None
    points: np.ndarray | None = None
    label: str | None = None
    supportive: bool = False
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        pid = self.id
        if not isinstance(pid, (int, np.integer)) or isinstance(pid, (bool, np.bool_)) or not 0 <= int(pid) < 2**63:
            raise PlanesSchemaError(f"plane id: expected an integer 0..2^63-1, got {_fmt(pid)}")
        object.__setattr__(self, "id", int(pid))
        where = f"plane {self.id}"
        if not isinstance(self.supportive, (bool, np.bool_)):
            raise PlanesSchemaError(f"{where}.supportive: expected True or False, got {self.supportive!r}")
        object.__setattr__(self, "supportive", bool(self.supportive))
        if self.label is not None and not isinstance(self.label, str):
            raise PlanesSchemaError(f"{where}.label: expected a string, got {self.label!r}")
        if not isinstance(self.extra, dict):
            raise PlanesSchemaError(f"{where}.extra: expected a dict, got {type(self.extra).__name__}")
        basis = None
        if self.basis is not None:
            basis = _numeric_array(self.basis)
            if basis is None or basis.shape != (3, 3) or not np.all(np.isfinite(basis)):
                raise PlanesSchemaError(f"{where}.basis: expected 3 points of 3 finite numbers")
            basis = basis.copy()
            basis.setflags(write=False)
        if self.normal is None and basis is None:
            raise PlanesSchemaError(f"{where}: needs 'normal' and 'offset', or 'basis'")
        if self.normal is not None:
            n = _as_vec3(self.normal, f"{where}.normal")
            if not _is_number(self.offset) or not math.isfinite(float(self.offset)):
                raise PlanesSchemaError(f"{where}.offset: expected a finite number, got {_fmt(self.offset)}")
            n, d = _unit_normal(n, self.offset, where)
            if not (np.all(np.isfinite(n)) and math.isfinite(d)):
                raise PlanesSchemaError(f"{where}.offset: offset {self.offset} overflows with its normal")
            if basis is not None:
                nb, _ = _plane_from_basis(basis, f"{where}.basis")
                if abs(float(n @ nb)) < math.cos(math.radians(_AGREE_ANGLE_DEG)):
                    raise PlanesSchemaError(
                        f"{where}.basis: plane of the basis points disagrees with 'normal' "
                        f"(angle {math.degrees(math.acos(min(1.0, abs(float(n @ nb))))):.3f} deg)"
                    )
                extent = float(np.ptp(basis, axis=0).max())
                dist = np.abs(basis @ n + d)
                if dist.max() > _AGREE_DIST_REL * max(extent, 1e-9) + 1e-9:
                    raise PlanesSchemaError(
                        f"{where}.basis: basis points lie {dist.max():.3g} off the plane given by 'normal'/'offset'"
                    )
        else:
            n, d = _plane_from_basis(basis, f"{where}.basis")
        n.setflags(write=False)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", d)
        object.__setattr__(self, "basis", basis)
        if self.points is not None:
            pts = _as_points(self.points, f"{where}.points")
            pts.setflags(write=False)
            object.__setattr__(self, "points", pts)

    @property
    def equation(self) -> np.ndarray:
        """(4,) float64 ``[nx, ny, nz, d]``."""
        return np.array([*self.normal, self.offset])

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance ``n . x + d`` of (N, 3) points, shape (N,)."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset

    def project(self, points: np.ndarray) -> np.ndarray:
        """Orthogonal projection of (N, 3) points onto the plane."""
        pts = np.asarray(points, dtype=np.float64)
        return pts - np.outer(self.signed_distance(pts), self.normal)

    def project_along_rays(self, points: np.ndarray, min_cos: float = 0.2) -> np.ndarray:
        """(N, 3) points moved along their rays from the origin (a depth sensor's centre: where a depth error
        is) onto the plane; orthogonally where the ray meets it at a cosine under ``min_cos`` or behind.  On a
        depth frame every vertex stays on its pixel: a face seen from the camera cannot turn over."""
        pts = np.asarray(points, dtype=np.float64)
        out, along = self.project(pts), pts @ self.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -self.offset / along
        ok = (np.abs(along) >= min_cos * np.linalg.norm(pts, axis=1)) & (t > 0) & np.isfinite(t)
        out[ok] = pts[ok] * t[ok, None]
        return out

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """An orthonormal frame ``(origin, u, v)`` on the plane with ``u x v = n``.

        ``u`` runs from F1 towards F2 when basis points are known, which makes the
        frame move with the plane under rigid motions; otherwise it is derived from
        the normal alone.  The arrays are read-only and computed once per plane.
        """
        cached = self.__dict__.get("_frame")
        if cached is not None:
            return cached
        n = self.normal
        if self.basis is not None:
            origin = self.project(self.basis[:1])[0]
            u = self.project(self.basis[1:2])[0] - origin
        else:
            origin = -self.offset * n
            axis = np.eye(3)[int(np.argmin(np.abs(n)))]
            u = np.cross(n, axis)
        u = u / np.linalg.norm(u)
        v = np.cross(n, u)
        out = (origin, u, v / np.linalg.norm(v))
        for a in out:
            a.setflags(write=False)
        object.__setattr__(self, "_frame", out)
        return out


@dataclass(frozen=True, eq=False)
class PlaneSet:
    """An ordered set of planes plus the document's metadata.

    Parameters
    ----------
    planes : list of Plane
    voxel_size : float, optional
        δ of the assignment rule, when known from the reconstruction.
    units : str
    extra : dict
        Unknown top-level keys, kept and written back.
    """

    planes: list[Plane] = field(default_factory=list)
    voxel_size: float | None = None
    units: str = "m"
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        planes = list(self.planes)
        ids = [p.id for p in planes]
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise PlanesSchemaError(f"planes: duplicate plane id {dup}")
        if self.voxel_size is not None:
            vs = float(self.voxel_size)
            if not (math.isfinite(vs) and vs > 0):
                raise PlanesSchemaError(f"voxel_size: expected a positive number, got {self.voxel_size}")
            object.__setattr__(self, "voxel_size", vs)
        object.__setattr__(self, "planes", planes)

    def __len__(self) -> int:
        return len(self.planes)

    def __iter__(self):
        return iter(self.planes)

    def __getitem__(self, index: int) -> Plane:
        """The plane at position ``index`` (not its id; see :meth:`by_id`)."""
        return self.planes[index]

    @property
    def ids(self) -> np.ndarray:
        """(K,) int64 plane ids in order."""
        return np.array([p.id for p in self.planes], dtype=np.int64)

    def as_array(self) -> np.ndarray:
        """(K, 4) float64 rows ``[nx, ny, nz, d]``."""
        if not self.planes:
            return np.zeros((0, 4))
        return np.stack([p.equation for p in self.planes])

    def by_id(self, plane_id: int) -> Plane:
        for p in self.planes:
            if p.id == plane_id:
                return p
        raise KeyError(f"no plane with id {plane_id}; ids are {self.ids.tolist()}")

    # ----------------------------------------------------------------- JSON
    @classmethod
    def from_dict(cls, doc: Any, *, base_dir: str | os.PathLike | None = None) -> PlaneSet:
        """Validate a parsed planes.json document and build the set.

        ``base_dir`` resolves relative ``points_file`` paths.
        """
        if not isinstance(doc, dict):
            raise PlanesSchemaError(f"(root): expected a JSON object, got {type(doc).__name__}")
        if doc.get("format", FORMAT_NAME) != FORMAT_NAME:
            raise PlanesSchemaError(f"format: expected {FORMAT_NAME!r}, got {_fmt(doc.get('format'))}")
        if "version" not in doc:
            raise PlanesSchemaError("version: missing (expected 1)")
        if doc["version"] != FORMAT_VERSION or isinstance(doc["version"], bool):
            raise PlanesSchemaError(f"version: unsupported version {_fmt(doc['version'])}, expected 1")
        units = doc.get("units", "m")
        if not isinstance(units, str):
            raise PlanesSchemaError(f"units: expected a string, got {_fmt(units)}")
        voxel = doc.get("voxel_size")
        if voxel is not None and (isinstance(voxel, bool) or not isinstance(voxel, (int, float))):
            raise PlanesSchemaError(f"voxel_size: expected a positive number, got {_fmt(voxel)}")
        if voxel is not None and not (math.isfinite(_as_float(voxel)) and voxel > 0):
            raise PlanesSchemaError(f"voxel_size: expected a positive number, got {_fmt(voxel)}")
        extra = {k: v for k, v in doc.items() if k not in _TOP_KEYS}
        for k in extra:
            log.warning("planes.json: unknown key %r kept", k)
        raw_planes = doc.get("planes")
        if not isinstance(raw_planes, list):
            raise PlanesSchemaError(f"planes: expected a list, got {_fmt(raw_planes)}")
        npz_cache: dict[Path, Any] = {}
        planes = []
        seen: dict[int, int] = {}
        n_points = 0
        for i, raw in enumerate(raw_planes):
            planes.append(cls._plane_from_dict(raw, i, base_dir, npz_cache))
            n_points += 0 if planes[-1].points is None else len(planes[-1].points)
            check_limit(n_points, "PLANEMESH_MAX_POINTS", f"planes[{i}]: member points")
            if planes[-1].id in seen:
                raise PlanesSchemaError(
                    f"planes[{i}].id: duplicate id {planes[-1].id} (also planes[{seen[planes[-1].id]}])"
                )
            seen[planes[-1].id] = i
        return cls(planes=planes, voxel_size=voxel, units=units, extra=extra)

    @staticmethod
    def _plane_from_dict(raw: Any, i: int, base_dir, npz_cache) -> Plane:
        where = f"planes[{i}]"
        if not isinstance(raw, dict):
            raise PlanesSchemaError(f"{where}: expected an object, got {_fmt(raw)}")
        pid = raw.get("id", i)
        if isinstance(pid, bool) or not isinstance(pid, int) or pid < 0:
            raise PlanesSchemaError(f"{where}.id: expected a non-negative integer, got {_fmt(pid)}")
        normal = offset = basis = points = None
        if "normal" in raw or "offset" in raw:
            normal = _as_vec3(raw.get("normal"), f"{where}.normal")
            if not float(np.abs(normal).max()) > 0:
                raise PlanesSchemaError(f"{where}.normal: zero-length normal {normal.tolist()}")
            offset = raw.get("offset")
            if isinstance(offset, bool) or not isinstance(offset, (int, float)) or not math.isfinite(offset):
                raise PlanesSchemaError(f"{where}.offset: expected a finite number, got {_fmt(offset)}")
        if "basis" in raw:
            b = raw["basis"]
            try:
                basis = np.asarray(b, dtype=np.float64)
            except (TypeError, ValueError):
                basis = None
            if basis is None or basis.shape != (3, 3) or not np.all(np.isfinite(basis)):
                raise PlanesSchemaError(f"{where}.basis: expected 3 points of 3 finite numbers, got {_fmt(b)}")
            if normal is None:
                _plane_from_basis(basis, f"{where}.basis")
        if normal is None and basis is None:
            raise PlanesSchemaError(f"{where}: needs 'normal' and 'offset', or 'basis'")
        if "points" in raw and raw["points"] is not None:
            points = _as_points(raw["points"], f"{where}.points")
        if "points_file" in raw:
            points = PlaneSet._load_npz_points(raw, where, base_dir, npz_cache, points)
        label = raw.get("label")
        if label is not None and not isinstance(label, str):
            raise PlanesSchemaError(f"{where}.label: expected a string, got {_fmt(label)}")
        supportive = raw.get("supportive", False)
        if not isinstance(supportive, bool):
            raise PlanesSchemaError(f"{where}.supportive: expected true or false, got {_fmt(supportive)}")
        extra = {k: v for k, v in raw.items() if k not in _PLANE_KEYS}
        for k in extra:
            log.warning("planes.json: unknown key %r in %s kept", k, where)
        try:
            return Plane(
                id=pid,
                normal=normal,
                offset=offset,
                basis=basis,
                points=points,
                label=label,
                supportive=supportive,
                extra=extra,
            )
        except PlanesSchemaError as exc:  # re-anchor the message at the JSON path
            msg = str(exc).replace(f"plane {pid}", where, 1)
            raise PlanesSchemaError(msg) from None

    @staticmethod
    def _load_npz_points(raw, where, base_dir, npz_cache, inline):
        fname = raw["points_file"]
        if not isinstance(fname, str) or not fname:
            raise PlanesSchemaError(f"{where}.points_file: expected a file name, got {_fmt(fname)}")
        key = raw.get("points_key")
        if not isinstance(key, str) or not key:
            raise PlanesSchemaError(f"{where}.points_key: expected the array name inside {fname}")
        path = _points_path(fname, base_dir, where)
        if path not in npz_cache:
            try:
                npz_cache[path] = np.load(path, allow_pickle=False)
            except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise PlanesSchemaError(f"{where}.points_file: cannot read {path}: {exc}") from None
        archive = npz_cache[path]
        if not hasattr(archive, "files"):
            raise PlanesSchemaError(f"{where}.points_file: {path} is not an .npz archive")
        if key not in archive.files:
            raise PlanesSchemaError(f"{where}.points_key: no array {key!r} in {path}")
        _check_npz_member(archive, key, path, where)
        try:
            member = archive[key]
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
            raise PlanesSchemaError(f"{where}.points_file[{key}]: cannot read {path}: {exc}") from None
        pts = _as_points(member, f"{where}.points_file[{key}]")
        if inline is not None and inline.size:
            pts = np.concatenate([inline, pts])
        return pts

    def to_dict(self, *, points_file: str | None = None) -> tuple[dict, dict[str, np.ndarray]]:
        """Serialise; returns the JSON document and the arrays for ``points_file`` (if any)."""
        arrays: dict[str, np.ndarray] = {}
        out_planes = []
        for p in self.planes:
            entry: dict[str, Any] = {"id": int(p.id), "normal": [float(x) for x in p.normal], "offset": float(p.offset)}
            if p.basis is not None:
                entry["basis"] = p.basis.tolist()
            if p.points is not None:
                if points_file is not None:
                    key = f"plane_{p.id}"
                    arrays[key] = np.asarray(p.points)
                    entry["points_file"] = points_file
                    entry["points_key"] = key
                else:
                    entry["points"] = p.points.tolist()
            if p.label is not None:
                entry["label"] = p.label
            entry["supportive"] = bool(p.supportive)
            entry.update(p.extra)
            out_planes.append(entry)
        doc: dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "units": self.units}
        if self.voxel_size is not None:
            doc["voxel_size"] = self.voxel_size
        doc["planes"] = out_planes
        doc.update(self.extra)
        return doc, arrays


def _as_float(value) -> float:
    try:
        return float(value)
    except (OverflowError, TypeError, ValueError):
        return math.inf


def _points_path(fname: str, base_dir, where: str) -> Path:
    """The ``points_file`` of a plane: relative to the JSON's folder, inside it, a regular file."""
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    rel = Path(fname)
    if rel.is_absolute() or "\x00" in fname:
        raise PlanesSchemaError(f"{where}.points_file: {fname!r} must be a path relative to the planes.json folder")
    path = base / rel
    try:
        inside = path.resolve().is_relative_to(base.resolve())
    except (OSError, RuntimeError):
        inside = False
    if not inside:
        raise PlanesSchemaError(f"{where}.points_file: {fname!r} leaves the planes.json folder {base}")
    if not path.exists():
        raise PlanesSchemaError(f"{where}.points_file: cannot read {path}: no such file")
    if not path.is_file():
        raise PlanesSchemaError(f"{where}.points_file: {path} is not a regular file")
    return path


def _check_npz_member(archive, key: str, path: Path, where: str) -> None:
    """Refuse an npz member whose uncompressed size (read from the zip's directory, before inflating)
    exceeds the member-point budget: a small file must not expand to gigabytes."""
    try:
        info = archive.zip.getinfo(key + ".npy")
    except (KeyError, AttributeError):
        return
    budget = limit("PLANEMESH_MAX_POINTS") * 3 * 8 + 4096
    if info.file_size > budget:
        raise LimitError(
            f"{where}.points_file[{key}]: {path} holds {info.file_size:,} bytes uncompressed, more than "
            f"{limit('PLANEMESH_MAX_POINTS'):,} points (raise it with PLANEMESH_MAX_POINTS=N)"
        )


def spread_basis(points: np.ndarray) -> np.ndarray | None:
    """Three well-spread points of a planar point set, usable as a plane's ``basis``.

    The point farthest from the centroid, the point farthest from it, and the point
    farthest from the line through both.  None when the points are (nearly) collinear.

    Parameters
    ----------
    points : (P, 3) float
        Points on the plane (project them first).
    """
    p = np.asarray(points, dtype=np.float64)
    a = p[np.argmax(np.linalg.norm(p - p.mean(axis=0), axis=1))]
    b = p[np.argmax(np.linalg.norm(p - a, axis=1))]
    ab = (b - a) / max(np.linalg.norm(b - a), 1e-300)
    off = (p - a) - np.outer((p - a) @ ab, ab)
    c = p[np.argmax(np.linalg.norm(off, axis=1))]
    if np.linalg.norm(np.cross(b - a, c - a)) <= 1e-6 * max(np.linalg.norm(b - a), 1e-300) ** 2:
        return None
    return np.stack([a, b, c])


def read_planes(path: str | os.PathLike) -> PlaneSet:
    """Read and validate a planes.json file.

    Raises
    ------
    PlanesSchemaError
        With the file name and the JSON path of the first problem found.
    """
    path = Path(path)
    doc = read_json(path, PlanesSchemaError)
    try:
        return PlaneSet.from_dict(doc, base_dir=path.parent)
    except (PlanesSchemaError, LimitError) as exc:
        raise type(exc)(f"{path}: {exc}") from None
    except RecursionError:
        raise PlanesSchemaError(f"{path}: nested too deeply") from None


def write_planes(planes: PlaneSet, path: str | os.PathLike, *, points_inline_max: int = 2000) -> None:
    """Write a planes.json file atomically.

    Member points go inline when every plane has at most ``points_inline_max``
    of them, otherwise into ``<stem>_points.npz`` beside the JSON.
    """
    path = Path(path)
    big = any(p.points is not None and len(p.points) > points_inline_max for p in planes)
    npz_name = f"{path.stem}_points.npz" if big else None
    doc, arrays = planes.to_dict(points_file=npz_name)
    if arrays:
        atomic_write(path.parent / npz_name, lambda f: np.savez_compressed(f, **arrays))
    atomic_write(path, lambda f: f.write(dumps_planes(doc).encode("utf-8")))


_NUM_LIST = re.compile(r"\[\s*(-?[0-9][-+0-9.eE]*(?:,\s*-?[0-9][-+0-9.eE]*)*)\s*\]")


def dumps_planes(doc: dict) -> str:
    """JSON text of a planes document: indented, with each coordinate list on one line."""
    text = json.dumps(doc, indent=1)
    return _NUM_LIST.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text) + "\n"
