"""Faces that pass through another face, by the exact test of planemesh and by MeshLab, for meshes side by side.

    python bench/self_intersections.py MESH.ply [MESH.ply ...]

Per mesh: its faces, the faces planemesh.intersections finds intersecting another face (exact predicates; the
rules in its docstring), the faces MeshLab's ``compute_selection_by_self_intersections_per_face`` selects
(pymeshlab, floating point), how many both, only one of them, select, and the seconds of each.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planemesh import load_mesh  # noqa: E402
from planemesh.intersections import self_intersecting_faces  # noqa: E402


def meshlab_selection(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, float]:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    t = time.perf_counter()
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().face_selection_array().astype(bool), time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="+")
    a = ap.parse_args()
    print("| mesh | faces | planemesh (exact) | MeshLab | both | planemesh only | MeshLab only | s exact / MeshLab |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for path in a.meshes:
        m = load_mesh(path)
        t = time.perf_counter()
        ours = self_intersecting_faces(m.vertices, m.faces)
        t_ours = time.perf_counter() - t
        ml, t_ml = meshlab_selection(m.vertices, m.faces)
        print(
            f"| {Path(path).name} | {len(m.faces):,} | {ours.sum():,} | {ml.sum():,} | {(ours & ml).sum():,} | "
            f"{(ours & ~ml).sum():,} | {(ml & ~ours).sum():,} | {t_ours:.2f} / {t_ml:.2f} |"
        )


if __name__ == "__main__":
    main()
