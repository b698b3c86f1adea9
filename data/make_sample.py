"""Make the shipped sample: a small noisy room with furniture and its planes.json.

    python data/make_sample.py            # writes data/sample_room.ply, data/sample_room.planes.json

Deterministic (seeded).  Needs scikit-image (pip install -e ".[synthetic]").
"""

from __future__ import annotations

import argparse
from pathlib import Path

from planemesh import save_mesh, write_planes
from planemesh.synth import room_scene, scene_planes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent), help="output folder")
    parser.add_argument("--voxel", type=float, default=0.03)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = Path(args.out)
    scene = room_scene("room", voxel=args.voxel, seed=args.seed)
    save_mesh(out / "sample_room.ply", scene.vertices, scene.faces)
    planes = scene_planes(scene, point_fraction=0.05, seed=args.seed)
    write_planes(planes, out / "sample_room.planes.json")
    print(f"{out / 'sample_room.ply'}: {len(scene.vertices)} vertices, {len(scene.faces)} faces, {len(planes)} planes")


if __name__ == "__main__":
    main()
