"""``planemesh batch`` on a dataset against a sequential shell loop of ``planemesh refine``.

    python bench/batch_bench.py [--scenes 12] [--runs 3] [--workers 2] [--out DIR]

Generates ``--scenes`` noisy marching-cubes rooms (furnished rooms, tables, L-shapes, pillars; 50k-300k
vertices, noise of a third of a voxel plus smooth drift; planes from sparse noisy samples), then times, in
alternation, run after run:

- **loop**: one ``planemesh refine`` process per scene, one after the other (what a shell loop does);
- **batch**: ``planemesh batch --steps refine --workers N`` (a local Dask cluster of N processes);
- **batch-1**: the same with one worker, for the overhead: (wall - cluster start - the scenes' own seconds in
  the summary) / scenes is the scheduler's cost per scene.

Also times ``--resume`` on the finished batch (nothing to redo).  Prints the medians and the ratio; checks
that the batch's refined meshes equal the loop's, array for array.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import planemesh
from planemesh.synth import room_scene
from planemesh.synth.sdf_scenes import scene_planes

KINDS = (("room", 0.012), ("table", 0.012), ("two_tables", 0.012), ("l_shape", 0.008), ("pillar", 0.008))


def make_dataset(folder: Path, n: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["name,mesh,planes"]
    for i in range(n):
        kind, voxel = KINDS[i % len(KINDS)]
        mesh, planes = folder / f"scene_{i:02d}.ply", folder / f"scene_{i:02d}.planes.json"
        if not mesh.exists():
            sc = room_scene(kind, voxel=voxel, noise=voxel / 3, seed=i)
            planemesh.save_mesh(mesh, sc.vertices, sc.faces)
            planemesh.write_planes(scene_planes(sc, seed=i), planes)
        lines.append(f"scene_{i:02d},{mesh.name},{planes.name}")
    manifest = folder / "scenes.csv"
    manifest.write_text("\n".join(lines) + "\n")
    return manifest


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "gsplane_cli.planemesh_cmd", *map(str, args)]


def _timed(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - t


def loop(folder: Path, n: int, out: Path) -> float:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    t = time.perf_counter()
    for i in range(n):
        name = f"scene_{i:02d}"
        subprocess.run(
            _cli("refine", folder / f"{name}.ply", folder / f"{name}.planes.json", "-o", out / f"{name}.ply", "-q"),
            check=True,
            capture_output=True,
        )
    return time.perf_counter() - t


def cluster_start(workers: int) -> float:
    code = (
        "import time; t=time.perf_counter(); import planemesh.batch as b; "
        f"c=b.local_client({workers}); c.close(); print(time.perf_counter()-t)"
    )
    return float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="/tmp/batch_bench")
    args = ap.parse_args()
    root = Path(args.out)
    manifest = make_dataset(root / "data", args.scenes)
    sizes = [len(planemesh.load_mesh(p).vertices) for p in sorted((root / "data").glob("scene_*.ply"))]
    print(f"{args.scenes} scenes, {min(sizes):,}-{max(sizes):,} vertices ({sum(sizes):,} in all)")
    times: dict[str, list[float]] = {"loop": [], "batch": [], "batch-1": [], "resume": [], "start": []}
    per_scene = []
    for _ in range(args.runs):
        times["loop"].append(loop(root / "data", args.scenes, root / "loop"))
        for key, w in (("batch", args.workers), ("batch-1", 1)):
            out = root / key
            shutil.rmtree(out, ignore_errors=True)
            times[key].append(_timed(_cli("batch", manifest, "-o", out, "--workers", w, "-q")))
        times["resume"].append(_timed(_cli("batch", manifest, "-o", root / "batch", "--resume", "-q")))
        times["start"].append(cluster_start(1))
        rows = json.loads((root / "batch-1" / "summary.json").read_text())
        work = sum(r["seconds"] for r in rows)
        per_scene.append((times["batch-1"][-1] - times["start"][-1] - work) / args.scenes)
    for i in range(args.scenes):
        name = f"scene_{i:02d}"
        a, b = (
            planemesh.load_mesh(root / "loop" / f"{name}.ply"),
            planemesh.load_mesh(root / "batch" / name / "refined.ply"),
        )
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces), name
    med = {k: statistics.median(v) for k, v in times.items()}
    print(
        f"runs: {args.runs} (medians; all runs: {json.dumps({k: [round(x, 2) for x in v] for k, v in times.items()})})"
    )
    print(f"shell loop of planemesh refine     {med['loop']:7.1f} s")
    print(
        f"planemesh batch, {args.workers} workers          {med['batch']:7.1f} s  ({med['loop'] / med['batch']:.2f}x the loop)"
    )
    print(
        f"planemesh batch, 1 worker           {med['batch-1']:7.1f} s  ({med['loop'] / med['batch-1']:.2f}x the loop)"
    )
    print(f"planemesh batch --resume (all done) {med['resume']:7.1f} s")
    print(f"local cluster start + close, 1 worker {med['start']:5.1f} s")
    print(f"scheduler overhead per scene        {statistics.median(per_scene):7.3f} s")
    print("outputs: batch == loop, array for array")


if __name__ == "__main__":
    main()
