"""Refine's time against the number and layout of planes: many coincident planes must cost about what as many
scattered ones do.

    python bench/many_planes.py [--planes 2000] [--runs 3]

On the shipped sample room (30k vertices), writes two planes files of N planes without member points: N copies
of the floor 0.1 mm apart (one surface listed N times: every plane a twin of every other) and N planes of random
orientation through random points of the room's box.  Times ``planemesh refine`` on each in a fresh process
(interpreter start to exit), alternating, and prints the medians and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from planemesh import Plane, PlaneSet, load_mesh, write_planes

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "sample_room.ply"


def planes_files(n: int, folder: Path) -> dict[str, Path]:
    mesh = load_mesh(SAMPLE)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    rng = np.random.default_rng(0)
    coincident = [Plane(id=i, normal=[0.0, 0.0, 1.0], offset=-i * 1e-4) for i in range(n)]
    scattered = []
    for i in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        scattered.append(Plane(id=i, normal=d.tolist(), offset=float(-d @ (lo + rng.random(3) * (hi - lo)))))
    out = {}
    for name, planes in (("coincident", coincident), ("scattered", scattered)):
        out[name] = folder / f"{name}_{n}.json"
        write_planes(PlaneSet(planes, voxel_size=0.03), out[name])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planes", type=int, default=2000)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="many_planes_") as tmp:
        files = planes_files(a.planes, Path(tmp))
        times = {name: [] for name in files}
        for _ in range(a.runs):
            for name, path in files.items():
                cmd = [sys.executable, "-m", "gsplane_cli.planemesh_cmd", "refine", str(SAMPLE), str(path)]
                t = time.perf_counter()
                subprocess.run(cmd + ["-o", str(Path(tmp) / f"{name}.ply"), "-q"], check=True)
                times[name].append(time.perf_counter() - t)
        med = {name: statistics.median(t) for name, t in times.items()}
        for name, t in times.items():
            print(f"{a.planes} {name} planes: median {med[name]:.2f} s ({', '.join(f'{x:.2f}' for x in t)})")
        print(f"coincident / scattered: {med['coincident'] / med['scattered']:.2f}x")


if __name__ == "__main__":
    main()
