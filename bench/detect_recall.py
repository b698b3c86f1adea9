"""Detection recall on the benchmark scenes: GT planes larger than 0.25 m² found within 3° and 2 cm.

python bench/detect_recall.py [--cache bench/.cache]      # after bench/run_bench.py made the scenes
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from planemesh import detect_planes, load_mesh, read_planes  # noqa: E402


def recall(scene_dir: Path, min_area=0.25, angle=3.0, dist=0.02):
    gt = read_planes(scene_dir / "gt_planes.json")
    g = load_mesh(scene_dir / "gt_mesh.ply")
    fp = np.load(scene_dir / "gt_face_plane.npy").astype(np.int64)
    tri = g.vertices[g.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    plane_area = np.bincount(fp[fp >= 0], weights=area[fp >= 0], minlength=len(gt))
    t0 = time.perf_counter()
    found = detect_planes(load_mesh(scene_dir / "recon_mesh.ply"))
    seconds = time.perf_counter() - t0
    big = [k for k in range(len(gt)) if plane_area[k] > min_area]
    missed = []
    for k in big:
        p = gt[k]
        ok = any(
            abs(q.normal @ p.normal) >= math.cos(math.radians(angle))
            and abs(np.sign(q.normal @ p.normal) * q.offset - p.offset) <= dist
            for q in found.planes
        )
        if not ok:
            missed.append(f"{p.label} ({plane_area[k]:.2f} m²)")
    return len(big), len(big) - len(missed), missed, seconds, len(found.planes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=str(HERE / ".cache"))
    a = ap.parse_args()
    total = hit = 0
    for d in sorted(Path(a.cache).glob("*_*")):
        if not (d / "gt_planes.json").exists():
            continue
        n, h, missed, s, k = recall(d)
        total, hit = total + n, hit + h
        print(
            f"{d.name}: {h}/{n} GT planes > 0.25 m² found ({k} detected, {s:.1f} s)"
            + (f"; missed {', '.join(missed)}" if missed else "")
        )
    if total:
        print(f"all: {hit}/{total} = {100 * hit / total:.1f}%")


if __name__ == "__main__":
    main()
