"""A batch's summary: ``summary.json`` (one object per scene), ``summary.csv`` (the same rows) and the
table printed at the end of a run."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from ..io import atomic_write
from .scene import FIGURES

__all__ = ["COLUMNS", "write_summary", "table"]

COLUMNS = ("name", "status", "error", "seconds", "worker", *FIGURES, "warnings", "key")


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        return "; ".join(map(str, value))
    return str(value)


def write_summary(out: str | os.PathLike, rows: list[dict]) -> tuple[Path, Path]:
    """``summary.json`` and ``summary.csv`` in ``out``, each written atomically."""
    out = Path(out)
    doc = json.dumps(rows, indent=1).encode("utf-8")
    atomic_write(out / "summary.json", lambda fh: fh.write(doc))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in COLUMNS])
    data = buf.getvalue().encode("utf-8")
    atomic_write(out / "summary.csv", lambda fh: fh.write(data))
    return out / "summary.json", out / "summary.csv"


def _num(v, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def table(rows: list[dict]) -> str:
    """The summary as a plain-text table: one line per scene, the failed ones with their error, then the
    totals."""
    width = max([len("scene")] + [len(r["name"]) for r in rows])
    lines = [
        f"{'scene':<{width}}  {'status':<7} {'seconds':>8} {'vertices':>21} {'planar vertices':>21} "
        f"{'patches':>8} {'F@5cm':>6} {'F@2cm':>6}"
    ]
    for r in rows:
        verts = f"{_num(r.get('vertices_before'), ',')} -> {_num(r.get('vertices_after'), ',')}"
        planar = f"{_num(r.get('planar_vertices_before'), ',')} -> {_num(r.get('planar_vertices_after'), ',')}"
        line = (
            f"{r['name']:<{width}}  {r['status']:<7} {_num(r.get('seconds'), '.1f'):>8} {verts:>21} {planar:>21} "
            f"{_num(r.get('patches_refined'), 'd'):>8} {_num(r.get('fscore@5cm'), '.3f'):>6} "
            f"{_num(r.get('fscore@2cm'), '.3f'):>6}"
        )
        lines.append(line)
        if r["status"] == "failed":
            lines.append(f"{'':<{width}}  error: {r.get('error')}")
    counts = {s: sum(r["status"] == s for r in rows) for s in ("ok", "skipped", "failed")}
    lines.append(f"{len(rows)} scenes: {counts['ok']} ok, {counts['skipped']} skipped, {counts['failed']} failed")
    return "\n".join(lines)
