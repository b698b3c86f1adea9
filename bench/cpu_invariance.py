"""Same planes whatever the BLAS kernel and thread count: priors and lifting under several OpenBLAS settings.

    python bench/cpu_invariance.py [--coretypes Haswell,Sandybridge] [--threads 1,2] [--depths 32]

Runs ``compute_priors`` on two copies of the shipped tiny room (``data/scenes/tiny_0``): as it ships (depth
maps, normals from depth) and RGB-only (images and the COLMAP model: stereo depth), each in a fresh process per
setting of ``OPENBLAS_CORETYPE`` (which kernels OpenBLAS runs: other summation orders, with or without FMA)
and ``OPENBLAS_NUM_THREADS``, and prints a digest of each plane set (plane count, normals and offsets to 1e-9,
member counts, every point's label).  Exit code 1 when two settings give different planes.

Only coretypes the CPU can run are valid (an AVX-512 kernel on a CPU without AVX-512 crashes): Haswell
(AVX2 + FMA) and Sandybridge (AVX) run on any x86-64 CPU of the last ten years.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "data" / "scenes" / "tiny_0"

CHILD = r"""
import hashlib, json, sys
import numpy as np
from threadpoolctl import threadpool_info
from gsplane_train.data import load_dataset
from gsplane_train.priors import compute_priors
from gsplane_train.stereo import StereoConfig
ds = load_dataset(sys.argv[1])
res = compute_priors(ds, stereo=StereoConfig(n_depths=int(sys.argv[2])))
h = hashlib.sha256()
rows = []
for p in res.lift.planes:
    rows.append([round(float(x), 9) for x in (*p.normal, p.offset)] + [len(p.points)])
h.update(json.dumps(rows).encode())
h.update(np.ascontiguousarray(res.lift.point_labels, dtype=np.int64).tobytes())
blas = [i.get("architecture") for i in threadpool_info() if i.get("user_api") == "blas"]
print(json.dumps({"planes": len(rows), "digest": h.hexdigest()[:16], "blas": blas}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--coretypes", default="Haswell,Sandybridge")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--depths", type=int, default=32, help="stereo depth planes of the RGB-only copy")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="cpu_invariance_") as tmp:
        rgb = Path(tmp) / "rgb_only"
        rgb.mkdir()
        for sub in ("images", "sparse"):
            shutil.copytree(TINY / sub, rgb / sub)
        bad = 0
        for name, path in (("tiny_0 (depth)", TINY), ("tiny_0 RGB-only (stereo)", rgb)):
            seen = {}
            for core in a.coretypes.split(","):
                for threads in a.threads.split(","):
                    env = dict(
                        os.environ, OPENBLAS_CORETYPE=core, OPENBLAS_NUM_THREADS=threads, OMP_NUM_THREADS=threads
                    )
                    out = subprocess.run(
                        [sys.executable, "-c", CHILD, str(path), str(a.depths)], env=env, capture_output=True, text=True
                    )
                    if out.returncode != 0:
                        print(f"{name}: {core} x {threads} threads failed: {out.stderr.strip()[-300:]}")
                        bad += 1
                        continue
                    rec = json.loads(out.stdout.strip().splitlines()[-1])
                    seen[(core, threads)] = rec["digest"]
                    print(
                        f"{name}: OPENBLAS_CORETYPE={core} threads={threads} (runs {rec['blas']}): "
                        f"{rec['planes']} planes, digest {rec['digest']}"
                    )
            if len(set(seen.values())) > 1:
                bad += 1
                print(f"{name}: DIFFERENT plane sets")
            else:
                print(f"{name}: identical plane sets in {len(seen)} settings")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
