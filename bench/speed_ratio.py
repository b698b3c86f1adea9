"""Whole-process speed: ``planemesh refine`` against fast_simplification at the same vertex count.

    python bench/speed_ratio.py MESH PLANES [--runs 3] [-- extra refine options, e.g. --no-concise-seams]

Each run is one fresh process per tool, timed from its start to its exit (interpreter start, imports,
reading the PLY, the work and writing the PLY all included), alternating refine and the peer so that
load on the machine hits both alike.  The peer reads with ``planemesh.load_mesh``, runs
``fast_simplification.simplify`` to the vertex count refine reached and writes with
``planemesh.save_mesh`` (the same binary PLY writer).  Prints the medians and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PEER = """
import sys
import numpy as np
import fast_simplification
from planemesh import load_mesh, save_mesh
m = load_mesh(sys.argv[1])
target = int(sys.argv[3])
v, f = fast_simplification.simplify(
    m.vertices.astype(np.float32), m.faces, target_reduction=1.0 - target / len(m.vertices)
)
save_mesh(sys.argv[2], v.astype(np.float64), f)
print(len(v))
"""


def _timed(cmd: list[str]) -> tuple[float, str]:
    t = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return time.perf_counter() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mesh")
    ap.add_argument("planes")
    ap.add_argument("--runs", type=int, default=3)
    argv = sys.argv[1:]
    # everything after "--" goes to planemesh refine (split here: argparse cannot take a second
    # positional list after the options)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    args = ap.parse_args(argv)
    args.extra = extra
    from planemesh import load_mesh

    with tempfile.TemporaryDirectory(prefix="speed_ratio_") as tmp:
        out_r, out_p = Path(tmp) / "refined.ply", Path(tmp) / "peer.ply"
        refine_cmd = [sys.executable, "-m", "gsplane_cli.planemesh_cmd", "refine", args.mesh, args.planes]
        refine_cmd += ["-o", str(out_r), "-q", *args.extra]
        t_r, t_p, n_p = [], [], 0
        target = None
        for i in range(args.runs):
            t, _ = _timed(refine_cmd)
            t_r.append(t)
            if target is None:
                target = len(load_mesh(out_r).vertices)
            t, printed = _timed([sys.executable, "-c", PEER, args.mesh, str(out_p), str(target)])
            t_p.append(t)
            n_p = int(printed.split()[-1])
            print(f"run {i + 1}: refine {t_r[-1]:.2f} s, fast_simplification {t_p[-1]:.2f} s", flush=True)
    m_r, m_p = statistics.median(t_r), statistics.median(t_p)
    print(f"refine: {target:,} vertices, median {m_r:.2f} s; fast_simplification: {n_p:,} vertices, median {m_p:.2f} s")
    print(f"ratio {m_r / m_p:.2f}x over {args.runs} runs")


if __name__ == "__main__":
    main()
