"""Depth-sensor frames: how much of the geometry near the largest planes detect + refine leave where it was.

    python bench/far_range.py [MESH ...]      # default: the real Kinect frames in ../shared/data/real

The measure: sequential RANSAC at 1 cm on the input (3,000 triples per plane, seeded) gives its 4 largest
planes; the input vertices within 3 cm of any of them are the near-plane vertices; after ``detect_planes`` and
``refine`` with its planes, the share of them still in the output at the same coordinates (on no plane: left
where they were).  The same with the noise-aware RANSAC of :func:`near_planes` beside it.  Run with the
far-range handling (``DetectConfig.far_range`` and ``RefineConfig.far_range``, the defaults) and without it,
side by side, with the planes found, the up direction and its evidence, and the seconds of each step.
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
from planemesh.noise import depth_quantisation, vertex_tolerance  # noqa: E402

REAL = ROOT.parent / "shared" / "data" / "real"
DEFAULT = ["kinect_five_people.ply", "kinect_table_mug.ply", "kinect_room_capture0001.ply"]


def ransac_planes(v: np.ndarray, k: int = 4, thr=0.01, iters: int = 3000, seed: int = 0) -> list:
    """The ``k`` largest planes by sequential RANSAC: ``thr`` a distance, or one per vertex (N,)."""
    rng = np.random.default_rng(seed)
    thr = np.broadcast_to(np.asarray(thr, dtype=np.float64), (len(v),))
    left = np.arange(len(v))
    out = []
    for _ in range(k):
        p, t = v[left], thr[left]
        best, count = None, -1
        for _ in range(iters):
            s = p[rng.choice(len(p), 3, replace=False)]
            n = np.cross(s[1] - s[0], s[2] - s[0])
            ln = np.linalg.norm(n)
            if ln < 1e-12:
                continue
            n /= ln
            c = int((np.abs(p @ n - n @ s[0]) < t).sum())
            if c > count:
                best, count = np.r_[n, -n @ s[0]], c
        out.append(best)
        left = left[np.abs(p @ best[:3] + best[3]) >= t]
    return out


def near_planes(v: np.ndarray, noise_aware: bool) -> np.ndarray:
    """(N,) the input vertices near the 4 largest planes: RANSAC at 1 cm, vertices within 3 cm (the plain
    measure); or, ``noise_aware``, RANSAC at 1 cm plus the depth noise read from the frame (2.5 sigma at each
    vertex's depth, :func:`planemesh.noise.vertex_tolerance`) and vertices within 2 cm more than that.  At
    range the plain measure's largest "planes" are depth levels: every pixel of one quantisation step, across
    people and furniture alike, lies within 1 cm of a plane of constant depth."""
    thr = 0.01
    if noise_aware:
        thr = vertex_tolerance(v, 0.01, depth_quantisation(v))
    near = np.zeros(len(v), bool)
    for p in ransac_planes(v, thr=thr):
        near |= np.abs(v @ p[:3] + p[3]) < np.asarray(thr) + 0.02
    return near


def left_where_they_were(v, f, far_range: bool) -> dict:
    t0 = time.perf_counter()
    det = planemesh.detect_planes((v, f), config=planemesh.DetectConfig(far_range=far_range))
    t1 = time.perf_counter()
    res = planemesh.refine((v, f), det.planes, config=planemesh.RefineConfig(far_range=far_range))
    t2 = time.perf_counter()
    row = np.dtype((np.void, 24))
    kept = np.isin(np.ascontiguousarray(v).view(row).ravel(), np.ascontiguousarray(res.vertices).view(row).ravel())
    out = {
        "planes": len(det.planes),
        "up": det.up,
        "up_from": det.extra.get("up_from"),
        "detect_s": t1 - t0,
        "refine_s": t2 - t1,
        "vertices_out": len(res.vertices),
    }
    for name, aware in (("plain", False), ("noise", True)):
        near = near_planes(v, aware)
        out[name] = (float((near & kept).sum() / max(near.sum(), 1)), int(near.sum()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", default=[str(REAL / m) for m in DEFAULT])
    args = ap.parse_args()
    print("| frame | far-range handling | near-plane vertices left (plain) | (noise-aware) | planes | up (evidence) "
          "| detect s | refine s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for path in args.meshes:
        m = load_mesh(path)
        for on in (False, True):
            r = left_where_they_were(m.vertices, m.faces, on)
            up = "-" if r["up"] is None else "(" + ", ".join(f"{x:+.2f}" for x in r["up"]) + f") {r['up_from']}"
            (pl, pn), (nl, nn) = r["plain"], r["noise"]
            print(f"| {Path(path).stem} | {'on' if on else 'off'} | {pl:.1%} of {pn:,} | {nl:.1%} of {nn:,} "
                  f"| {r['planes']} | {up} | {r['detect_s']:.1f} | {r['refine_s']:.1f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
