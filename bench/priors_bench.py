"""Benchmark of gsplane-train priors on generated scenes: plane recall, spurious planes, mask coverage, time.

    python bench/priors_bench.py                       # small scenes, seeds 0 1 2, normals from depth
    python bench/priors_bench.py --speed               # plus the speed case: 100 views at 320x240
    python bench/priors_bench.py --rgb-only            # the RGB-only export: no depths, no normals (stereo)

Recall: GT planes larger than --min-gt-area (0.5 m², the protocol's) with a predicted plane
within 3 degrees and 2 cm (median distance of the GT plane's surface points to the predicted
plane).  Spurious: predicted planes whose member points lie within 2 cm (median) of no GT plane
that is within 3 degrees.  Coverage: GT planar pixels (ray-cast plane ids) inside some plane
instance, over all views.  Normals are computed from the depth maps (``--normals depth``), not
taken from the scenes' exact normal maps, and proposals are the classical default.  With
``--rgb-only`` the scenes are written without depth and normal maps (COLMAP text, images and the
sparse points, as an ordinary COLMAP run gives) and the priors take the default path for such data:
plane-sweep stereo depth, normals from it.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gsplane_train.data import load_dataset  # noqa: E402
from gsplane_train.priors import compute_priors  # noqa: E402
from planemesh.synth import build_scene, plane_table, random_room, render_view  # noqa: E402


def _score(built, ds, res, min_area):
    gv, gf, gfp = built.gt_vertices, built.gt_faces, built.gt_face_plane
    tri = gv[gf]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pred = list(res.lift.planes)
    found, big = 0, 0
    for g in built.gt_planes:
        m = gfp == g.id
        if area[m].sum() < min_area:
            continue
        big += 1
        surf = tri[m].mean(axis=1)
        for q in pred:
            ang = np.degrees(np.arccos(min(1.0, abs(float(g.normal @ q.normal)))))
            if ang < 3 and np.median(np.abs(surf @ q.normal + q.offset)) < 0.02:
                found += 1
                break
    spurious = 0
    for q in pred:
        ok = False
        for g in built.gt_planes:
            ang = np.degrees(np.arccos(min(1.0, abs(float(g.normal @ q.normal)))))
            if ang < 3 and np.median(np.abs(q.points @ g.normal + g.offset)) < 0.02:
                ok = True
                break
        spurious += not ok
    planes = plane_table(built.scene)
    gt_px = cov_px = 0
    for cam, pm in zip(built.cameras, res.masks):
        plane_ids = render_view(built.scene, cam, planes)[3]
        gt = plane_ids >= 0
        gt_px += int(gt.sum())
        cov_px += int((gt & (pm.instance >= 0)).sum())
    return found, big, spurious, len(pred), cov_px / max(gt_px, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="small")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--views", type=int, default=40)
    ap.add_argument("--min-gt-area", type=float, default=0.5)
    ap.add_argument("--speed", action="store_true", help="also time 100 views at 320x240 with ~100k points")
    ap.add_argument("--runs", type=int, default=3, help="runs of the speed case (median reported)")
    ap.add_argument("--rgb-only", action="store_true", help="scenes without depth or normal maps (stereo depth)")
    ap.add_argument("--width", type=int, default=320, help="image width of the scenes (height 3/4 of it)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="priors_bench_"))
    rows = []
    for seed in args.seeds:
        scene = random_room(seed, args.size)
        out = tmp / f"{args.size}_{seed}"
        built = build_scene(
            scene, voxel=0.03, n_views=args.views, out=out, width=args.width, height=args.width * 3 // 4, seed=seed,
            maps=not args.rgb_only,
        )  # fmt: skip
        ds = load_dataset(out)
        t0 = time.perf_counter()
        res = compute_priors(ds, normals_dir=None if args.rgb_only else "depth", keep_masks=True)
        dt = time.perf_counter() - t0
        found, big, spurious, n_pred, cover = _score(built, ds, res, args.min_gt_area)
        rows.append((seed, found, big, spurious, n_pred, cover, dt))
        print(
            f"{args.size}_{seed}: recall {found}/{big} GT planes > {args.min_gt_area} m², "
            f"spurious {spurious}/{n_pred}, mask coverage {cover:.1%}, {dt:.1f} s ({len(ds)} views, {len(ds.points):,} points)"
        )
    f, b = sum(r[1] for r in rows), sum(r[2] for r in rows)
    s, n = sum(r[3] for r in rows), sum(r[4] for r in rows)
    print(
        f"all: recall {f}/{b} = {f / max(b, 1):.1%}, spurious {s}/{n} = {s / max(n, 1):.1%}, "
        f"mean coverage {np.mean([r[5] for r in rows]):.1%}"
    )
    if args.speed:
        out = tmp / "speed"
        build_scene(
            random_room(0, "small"),
            voxel=0.03,
            n_views=100,
            out=out,
            width=320,
            height=240,
            points_per_view=1000,
            seed=0,
        )
        ds = load_dataset(out)
        times = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            r = compute_priors(ds, normals_dir="depth")
            times.append((time.perf_counter() - t0, r.seconds["priors"], r.seconds["lift"]))
        med = statistics.median(t[0] for t in times)
        print(
            f"speed: {len(ds)} views 320x240, {len(ds.points):,} points: median {med:.1f} s of {args.runs} "
            f"(priors {statistics.median(t[1] for t in times):.1f} s, lifting {statistics.median(t[2] for t in times):.1f} s)"
        )


if __name__ == "__main__":
    main()
