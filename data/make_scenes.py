"""Make synthetic benchmark scenes: GT mesh + planes, TSDF reconstruction, posed images (COLMAP text).

    python data/make_scenes.py                                  # the shipped scene, data/scenes/tiny_0
    python data/make_scenes.py --size medium --seed 3 --out /tmp/scenes   # a larger one, on demand
    python data/make_scenes.py --views 64 --name tiny64_0 --out /tmp/bs   # the training benchmark's scene
    python data/make_scenes.py --size hard --twins --no-images --out /tmp/hard  # the hard reconstruction

Sizes (room extent, TSDF voxel, views; reconstruction vertices roughly): tiny (2.6-3.2 m, 3 cm, 24; ~90k),
small (3-4 m, 2 cm, 40; ~300k), medium (4-5.5 m, 1.2 cm, 80; ~1M), large (5-7 m, 8 mm, 140; ~2M),
xl (6-8 m, 6.5 mm, 200), hard (3.5-4.5 m, 1 cm, 60, with the hard noise: white noise of a voxel, a smooth
per-view bias peaking at 2.6 voxels, a 0.3% depth scale error and a smooth world deformation of 1.5 voxels).
``--twins`` also writes gt_planes_twins.json (the hidden faces coplanar with visible ones, facing
away: a box's bottom on the table).  Deterministic by seed.  Needs scikit-image (pip install -e ".[synthetic]").
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from planemesh.synth import NOISE_PRESETS, SCENE_SIZES, build_scene, noise_preset, random_room, scene_preset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=list(SCENE_SIZES), default="tiny")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(Path(__file__).parent / "scenes"), help="parent folder")
    parser.add_argument("--width", type=int, default=None, help="image width (default 160 tiny, 640 hard, else 320)")
    parser.add_argument("--views", type=int, default=None, help="number of views (default: the size's)")
    parser.add_argument("--name", default=None, help="folder name under --out (default: <size>_<seed>)")
    parser.add_argument("--no-images", action="store_true", help="skip RGB/depth/normal images")
    parser.add_argument(
        "--noise", choices=list(NOISE_PRESETS), help="depth noise of the reconstruction (default: hard for --size hard)"
    )
    parser.add_argument("--twins", action="store_true", help="also write gt_planes_twins.json (hidden twin faces)")
    args = parser.parse_args()
    preset = scene_preset(args.size)
    views = args.views or preset["n_views"]
    width = args.width or preset["width"]
    noise = noise_preset(args.noise, preset["voxel"]) if args.noise else preset["noise"]
    out = Path(args.out) / (args.name or f"{args.size}_{args.seed}")
    t0 = time.perf_counter()
    built = build_scene(
        random_room(args.seed, args.size),
        voxel=preset["voxel"],
        n_views=views,
        out=out,
        width=width,
        height=width * 3 // 4,
        images=not args.no_images,
        seed=args.seed,
        noise=noise,
        twins=args.twins,
    )
    m = built.meta
    print(
        f"{out}: GT {m['gt_vertices']:,} vertices, reconstruction {m['recon_vertices']:,} vertices, "
        f"{len(built.gt_planes)} GT planes, {m['points']:,} sparse points, {views} views "
        f"({time.perf_counter() - t0:.1f} s)"
    )


if __name__ == "__main__":
    main()
