"""The planes panel: one row per plane, from the refine report where one is given, else from the meshes."""

from __future__ import annotations

import numpy as np

from ..planes import PlaneSet

__all__ = ["plane_rows", "rows_markdown"]

COLUMNS = ("id", "label", "area before", "area after", "vertices before", "vertices after", "patches", "skipped")


def _areas(layer, k: int) -> float:
    sel = layer.faces[layer.face_plane == k]
    if len(sel) == 0:
        return 0.0
    t = layer.vertices[sel]
    return float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


def plane_rows(planes: PlaneSet | None, report: dict | None, layers=()) -> list[dict]:
    """A row per plane: ``id``, ``label``, ``area before`` / ``area after``, ``vertices before`` / ``after``,
    ``patches`` (refined / all), ``skipped`` (the reasons of its patches left as they were).

    From ``report`` (``planemesh refine --report``): the patches' areas before (3D) and after, the vertices
    assigned and left, the patch counts and reasons.  Without one: the areas of the faces on the plane in the
    first and the last mesh shown (before / after; only before where one mesh is shown), the other fields None.
    """
    if planes is None:
        return []
    rows = []
    by_id = {}
    if report:
        for p in report.get("planes", []):
            by_id[int(p["id"])] = {"plane": p, "patches": []}
        for patch in report.get("patches", []):
            if int(patch.get("plane_id", -1)) in by_id:
                by_id[int(patch["plane_id"])]["patches"].append(patch)
    meshes = [layer for layer in layers if layer.group in ("mesh", "tsdf", "plane")]
    for k, p in enumerate(planes):
        row = dict.fromkeys(COLUMNS)
        row.update({"id": int(p.id), "label": p.label or ""})
        rec = by_id.get(int(p.id))
        if rec is not None:
            patches = rec["patches"]
            row["area before"] = float(sum(x.get("area_before", 0.0) for x in patches))
            row["area after"] = float(sum(x.get("area_after", 0.0) for x in patches))
            row["vertices before"] = rec["plane"].get("assigned_vertices")
            row["vertices after"] = rec["plane"].get("vertices_after")
            refined = sum(x.get("status") == "refined" for x in patches)
            row["patches"] = f"{refined} / {len(patches)}"
            reasons = sorted({x.get("reason") or x.get("status") for x in patches if x.get("status") != "refined"})
            row["skipped"] = "; ".join(r for r in reasons if r)
        elif meshes:
            row["area before"] = _areas(meshes[0], k)
            if len(meshes) > 1:  # one mesh: there is no "after"
                row["area after"] = _areas(meshes[-1], k)
        rows.append(row)
    return rows


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v).replace("|", "/")


def rows_markdown(rows: list[dict], colours: dict[int, str] | None = None) -> str:
    """The rows as a markdown table (a colour swatch before each id where ``colours`` names one)."""
    if not rows:
        return "*no planes (pass --planes planes.json)*"
    head = "| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    lines = []
    for r in rows:
        cells = [_fmt(r[c]) for c in COLUMNS]
        if colours and r["id"] in colours:
            cells[0] = f"<span style='color:{colours[r['id']]}'>■</span> {cells[0]}"
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n".join(lines)
