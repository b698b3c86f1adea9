"""The scenes of a batch: a manifest CSV or a folder of scene folders, checked before any work starts.

A CSV has a header; ``name`` and ``mesh`` are required, ``planes``, ``gt`` and ``gt_planes`` optional
(an empty cell is a missing file), and paths are relative to the manifest's folder.  A folder holds one
sub-folder per scene: its one mesh file (any suffix of :data:`planemesh.io.MESH_SUFFIXES`), optionally
``planes.json``, and optionally a ground truth ``gt.<suffix>`` with its ``gt_planes.json``.  Hidden
entries (a leading dot) and batch output folders (holding a ``summary.json``) are ignored.

Everything that can be known without reading a mesh is checked here, and the first fault found is one
:class:`ManifestError` line naming the manifest, the row (or folder) and the field: a missing or unknown
column, an empty manifest, a duplicate name (also one differing only in case: the outputs must not
collide on a case-insensitive file system), a name that is not a safe folder name, a file that does not
exist, a mesh in a format we do not read.  What only reading shows (a corrupt mesh, a planes.json that
breaks the schema) fails that scene alone, in the batch.
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import PlaneMeshError
from ..io import MESH_SUFFIXES

__all__ = ["Scene", "ManifestError", "read_manifest", "COLUMNS", "REQUIRED", "RESERVED_NAMES"]

REQUIRED = ("name", "mesh")
COLUMNS = ("name", "mesh", "planes", "gt", "gt_planes")
# names an output folder must not take: the batch's own files in OUTDIR
RESERVED_NAMES = ("summary.json", "summary.csv")
_SAFE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


class ManifestError(PlaneMeshError, ValueError):
    """The manifest is malformed: nothing was run (exit code 2 from the command line)."""


@dataclass(frozen=True)
class Scene:
    """One scene of a batch: its output folder name and the absolute paths of its inputs."""

    name: str
    mesh: str
    planes: str | None = None
    gt: str | None = None
    gt_planes: str | None = None

    def inputs(self) -> dict:
        """The scene's input files by role (present ones only)."""
        roles = {"mesh": self.mesh, "planes": self.planes, "gt": self.gt, "gt_planes": self.gt_planes}
        return {k: v for k, v in roles.items() if v is not None}


def read_manifest(path: str | os.PathLike) -> list[Scene]:
    """The scenes of a manifest CSV or a scene folder, checked (:class:`ManifestError` on the first fault)."""
    path = Path(path)
    if not path.exists():
        raise ManifestError(f"{path}: manifest: no such file or folder")
    scenes = _from_folder(path) if path.is_dir() else _from_csv(path)
    if not scenes:
        raise ManifestError(f"{path}: manifest: lists no scenes")
    seen: dict[str, str] = {}
    for s, where in scenes:
        folded = s.name.casefold()
        if folded in seen:
            raise ManifestError(f"{path}: {where}: name: {s.name!r} duplicates {seen[folded]!r}")
        seen[folded] = s.name
    return [s for s, _ in scenes]


def _check_name(name: str, manifest: Path, where: str) -> None:
    if not name:
        raise ManifestError(f"{manifest}: {where}: name: empty")
    if not _SAFE.fullmatch(name) or name in (".", "..") or name.lower() in RESERVED_NAMES:
        raise ManifestError(
            f"{manifest}: {where}: name: {name!r} is not a safe folder name "
            "(letters, digits, '.', '_', '-'; starting with a letter or digit; at most 128)"
        )


def _check_file(manifest: Path, where: str, field: str, path: Path, *, mesh: bool) -> str:
    if not path.exists():
        raise ManifestError(f"{manifest}: {where}: {field}: {path}: no such file")
    if not path.is_file():
        raise ManifestError(f"{manifest}: {where}: {field}: {path}: not a file")
    if mesh and path.suffix.lower() not in MESH_SUFFIXES:
        raise ManifestError(
            f"{manifest}: {where}: {field}: {path}: unsupported mesh format {path.suffix!r} "
            f"(one of {', '.join(MESH_SUFFIXES)})"
        )
    return str(path.resolve())


def _from_csv(path: Path) -> list[tuple[Scene, str]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: manifest: cannot read it as UTF-8 text ({exc})") from None
    try:
        rows = list(csv.reader(text.splitlines()))
    except csv.Error as exc:
        raise ManifestError(f"{path}: manifest: not CSV ({exc})") from None
    rows = [r for r in rows if any(c.strip() for c in r)]  # blank lines
    if not rows:
        raise ManifestError(f"{path}: manifest: empty (expected a header naming {', '.join(REQUIRED)})")
    header = [c.strip() for c in rows[0]]
    for col in REQUIRED:
        if col not in header:
            raise ManifestError(f"{path}: header: missing column {col!r} (has {', '.join(header) or 'none'})")
    for col in header:
        if col not in COLUMNS:
            raise ManifestError(f"{path}: header: unknown column {col!r} (known: {', '.join(COLUMNS)})")
        if header.count(col) > 1:
            raise ManifestError(f"{path}: header: column {col!r} given twice")
    base = path.resolve().parent
    out = []
    for n, row in enumerate(rows[1:], start=2):
        where = f"line {n}"
        if len(row) != len(header):
            raise ManifestError(f"{path}: {where}: expected {len(header)} fields, got {len(row)}")
        cells = {k: v.strip() for k, v in zip(header, row)}
        _check_name(cells["name"], path, where)
        files = {}
        for col in COLUMNS[1:]:
            if cells.get(col):
                files[col] = _check_file(path, where, col, base / cells[col], mesh=col in ("mesh", "gt"))
        if "mesh" not in files:
            raise ManifestError(f"{path}: {where}: mesh: empty")
        if "gt_planes" in files and "gt" not in files:
            raise ManifestError(f"{path}: {where}: gt_planes: given without gt (the GT mesh it belongs to)")
        out.append((Scene(cells["name"], **files), where))
    return out


def _from_folder(path: Path) -> list[tuple[Scene, str]]:
    out = []
    subs = [p for p in path.iterdir() if p.is_dir() and not p.name.startswith(".")]
    # a batch's own output folder inside the scene folder is not a scene (its summary.json says what it is)
    for sub in sorted(p for p in subs if not (p / "summary.json").is_file()):
        where = f"folder {sub.name}"
        _check_name(sub.name, path, where)
        files = [p for p in sub.iterdir() if p.is_file() and not p.name.startswith(".")]
        meshes = [p for p in files if p.suffix.lower() in MESH_SUFFIXES and p.stem != "gt"]
        if len(meshes) != 1:
            names = ", ".join(sorted(p.name for p in meshes)) or "none"
            raise ManifestError(f"{path}: {where}: mesh: expected one mesh file, found {names}")
        gts = [p for p in files if p.suffix.lower() in MESH_SUFFIXES and p.stem == "gt"]
        if len(gts) > 1:
            raise ManifestError(f"{path}: {where}: gt: more than one gt mesh ({', '.join(p.name for p in gts)})")
        extra = {}
        for field, p in (("planes", sub / "planes.json"), ("gt_planes", sub / "gt_planes.json")):
            if p.exists():
                extra[field] = _check_file(path, where, field, p, mesh=False)
        if gts:
            extra["gt"] = str(gts[0].resolve())
        elif "gt_planes" in extra:
            raise ManifestError(f"{path}: {where}: gt_planes: given without gt (the GT mesh it belongs to)")
        out.append((Scene(sub.name, str(meshes[0].resolve()), **extra), where))
    return out
