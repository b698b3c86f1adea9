"""How many vertices a mesh keeps near a supportive plane, and how flat the plane's surface is.

    python bench/plane_share.py PLANES.json INPUT.ply [MESH.ply ...] [--within 0.01]

The measure of a light mesh near a supportive plane (the Kinect table): per mesh, the vertices within ``--within`` (1 cm) of the first
supportive plane's equation (the first plane when none is marked) as a share of the first mesh's vertex
count, how many of them lie 5-10 mm off, and the RMS distance to the plane over the faces whose three
vertices are within ``--within``, weighted by area (exact for each triangle: the mean of a linear function's
square over it is (a² + b² + c² + ab + bc + ca) / 6).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planemesh import load_mesh, read_planes  # noqa: E402


def plane_share(vertices, faces, normal, offset, within: float) -> tuple[int, int, float]:
    """(vertices within ``within``, of them more than 5 mm off, area-weighted RMS in the mesh's units)."""
    d = vertices @ normal + offset
    near = np.abs(d) <= within
    on = near[faces].all(axis=1)
    f = faces[on]
    area = 0.5 * np.linalg.norm(
        np.cross(vertices[f[:, 1]] - vertices[f[:, 0]], vertices[f[:, 2]] - vertices[f[:, 0]]), axis=1
    )
    a, b, c = d[f[:, 0]], d[f[:, 1]], d[f[:, 2]]
    mean_sq = (a * a + b * b + c * c + a * b + b * c + c * a) / 6.0
    rms = float(np.sqrt((area * mean_sq).sum() / area.sum())) if area.sum() > 0 else 0.0
    return int(near.sum()), int((near & (np.abs(d) > 0.005)).sum()), rms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("planes")
    ap.add_argument("meshes", nargs="+", help="the input first: the shares are of its vertex count")
    ap.add_argument("--within", type=float, default=0.01)
    args = ap.parse_args(argv)
    planes = list(read_planes(args.planes))
    plane = next((p for p in planes if p.supportive), planes[0])
    n, off = np.asarray(plane.normal, dtype=np.float64), float(plane.offset)
    print(f"plane {plane.id} ({plane.label or 'no label'})")
    print("| mesh | vertices | within | of them 5-10 mm off | RMS, area (mm) |\n|---|---|---|---|---|")
    n_in = None
    for path in args.meshes:
        m = load_mesh(path)
        n_in = n_in or len(m.vertices)
        k, off_k, rms = plane_share(m.vertices, m.faces, n, off, args.within)
        print(
            f"| {Path(path).name} | {len(m.vertices):,} | {k:,} ({100 * k / n_in:.2f}%) | {off_k:,} | {1000 * rms:.3f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
