"""Depth-sensor frames: how much of the geometry near the largest planes detect + refine leave where it was.

    python bench/far_range.py [MESH ...]      # default: the real Kinect frames in ../shared/data/real

The measure: sequential RANSAC at 1 cm on the input (3,000 triples per plane, seeded) gives its 4 largest
planes; the input vertices within 3 cm of any of them are the near-plane vertices; after ``detect_planes`` and
``refine`` with its planes, the share of them still in the output at the same coordinates (on no plane: left
where they were).  Run with the far-range pass (``DetectConfig.far_range``, the default) and without it, side
by side, with the planes found, the up direction and its evidence, and the seconds of each step.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import planemesh  # noqa: E402
from planemesh.io import load_mesh  # noqa: E402

REAL = ROOT.parent / "shared" / "data" / "real"
DEFAULT = ["kinect_five_people.ply", "kinect_table_mug.ply", "kinect_room_capture0001.ply"]


def ransac_planes(v: np.ndarray, k: int = 4, thr: float = 0.01, iters: int = 3000, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    left = np.arange(len(v))
    out = []
    for _ in range(k):
        p = v[left]
        best, count = None, -1
        for _ in range(iters):
            s = p[rng.choice(len(p), 3, replace=False)]
            n = np.cross(s[1] - s[0], s[2] - s[0])
            ln = np.linalg.norm(n)
            if ln < 1e-12:
                continue
            n /= ln
            c = int((np.abs(p @ n - n @ s[0]) < thr).sum())
            if c > count:
                best, count = np.r_[n, -n @ s[0]], c
        out.append(best)
        left = left[np.abs(p @ best[:3] + best[3]) >= thr]
    return out


def left_where_they_were(v, f, far_range: bool) -> dict:
    t0 = time.perf_counter()
    det = planemesh.detect_planes((v, f), config=planemesh.DetectConfig(far_range=far_range))
    t1 = time.perf_counter()
    res = planemesh.refine((v, f), det.planes)
    t2 = time.perf_counter()
    near = np.zeros(len(v), bool)
    for p in ransac_planes(v):
        near |= np.abs(v @ p[:3] + p[3]) < 0.03
    row = np.dtype((np.void, 24))
    kept = np.isin(np.ascontiguousarray(v).view(row).ravel(), np.ascontiguousarray(res.vertices).view(row).ravel())
    return {
        "left": float((near & kept).sum() / max(near.sum(), 1)),
        "near": int(near.sum()),
        "planes": len(det.planes),
        "up": det.up,
        "up_from": det.extra.get("up_from"),
        "detect_s": t1 - t0,
        "refine_s": t2 - t1,
        "vertices_out": len(res.vertices),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", default=[str(REAL / m) for m in DEFAULT])
    args = ap.parse_args()
    print("| frame | far-range pass | near-plane vertices left | planes | up (evidence) | detect s | refine s |")
    print("|---|---|---|---|---|---|---|")
    for path in args.meshes:
        m = load_mesh(path)
        for on in (False, True):
            r = left_where_they_were(m.vertices, m.faces, on)
            up = "-" if r["up"] is None else "(" + ", ".join(f"{x:+.2f}" for x in r["up"]) + f") {r['up_from']}"
            print(f"| {Path(path).stem} | {'on' if on else 'off'} | {r['left']:.1%} of {r['near']:,} | {r['planes']} "
                  f"| {up} | {r['detect_s']:.1f} | {r['refine_s']:.1f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
