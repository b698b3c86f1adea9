"""One timed run of one tool, in its own process (for honest peak memory).

    python bench/worker.py planemesh IN.ply OUT.ply --planes P.json [--workers N] [--no-concise-seams] [--simplify-rest R] [--grid-grading R]
    python bench/worker.py fast_simplification IN.ply OUT.ply --faces F
    python bench/worker.py pymeshlab IN.ply OUT.ply --faces F

Prints one JSON line: compute seconds (loading and saving excluded), peak RSS in MB, output counts.
With worker processes (planemesh on large meshes), the peak is this process's plus the largest
child's: an upper bound, since the forked children share the parent's pages.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np

from planemesh import RefineConfig, RunOptions, load_mesh, read_planes, refine, save_mesh


def _peak_mb() -> float:
    """Peak resident memory of this process (VmHWM; ru_maxrss would carry the parent's peak over exec)."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("tool", choices=["planemesh", "fast_simplification", "pymeshlab"])
    ap.add_argument("mesh")
    ap.add_argument("out")
    ap.add_argument("--planes")
    ap.add_argument("--faces", type=int)
    ap.add_argument("--workers", type=int, help="planemesh: worker processes (default: RunOptions' auto)")
    ap.add_argument("--no-concise-seams", action="store_true", help="planemesh: RefineConfig(concise_seams=False)")
    ap.add_argument("--simplify-rest", type=float, help="planemesh: then simplify_rest(result, RATIO)")
    ap.add_argument(
        "--grid-grading",
        type=float,
        default=None,
        help="planemesh: RefineConfig(grid_grading=R) (default: its default)",
    )
    a = ap.parse_args()
    mesh = load_mesh(a.mesh)
    planes = read_planes(a.planes) if a.planes else None
    workers = 1
    t0 = time.perf_counter()
    if a.tool == "planemesh":
        from planemesh.refine.patch_queue import default_workers

        workers = a.workers or default_workers(len(mesh.faces))
        grading = {} if a.grid_grading is None else {"grid_grading": a.grid_grading}
        config = RefineConfig(concise_seams=not a.no_concise_seams, **grading)
        res = refine(mesh, planes, config=config, run=RunOptions(workers=a.workers))
        if a.simplify_rest:
            from planemesh.refine.simplify import simplify_rest

            res = simplify_rest(res, a.simplify_rest)
        v, f = res.vertices, res.faces
    elif a.tool == "fast_simplification":
        import fast_simplification

        v, f = fast_simplification.simplify(mesh.vertices, mesh.faces.astype(np.int32), target_count=a.faces)
    else:
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=a.faces, planarquadric=True, preserveboundary=True)
        m = ms.current_mesh()
        v, f = m.vertex_matrix(), m.face_matrix()
    seconds = time.perf_counter() - t0
    save_mesh(a.out, np.asarray(v, np.float64), np.asarray(f, np.int64))
    peak = _peak_mb() + resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    counts = {"vertices": int(len(np.unique(f))), "faces": int(len(f))}
    print(json.dumps({"seconds": seconds, "peak_mb": peak, "workers": workers, **counts}))


if __name__ == "__main__":
    main()
