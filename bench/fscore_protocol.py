"""F-score of meshes against a GT mesh by two protocols, to tell noise from geometry.

    python bench/fscore_protocol.py GT.ply MESH.ply [MESH.ply ...] [--thresholds 0.02,0.01,0.005]

1. The NeuralRecon protocol of ``planemesh evaluate`` (:func:`planemesh.metrics.scene_metrics`):
   surface samples every voxel/2 plus every vertex, each side averaged per 2 cm voxel.  On a noisy
   input the noise spreads a plane's samples over two or three voxel layers, all of them near GT,
   so a noisy plane counts more "good" points than the same plane made flat: flattening lowers the
   precision share of the clutter's points without moving anything away from GT.
2. Uniform area samples (every ``--spacing``, vertices excluded, no voxel averaging): each unit of
   area counts the same whatever the mesh's density or noise.

Prints, per mesh, the number of voxel points of protocol 1 and precision / recall / F of both.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planemesh import load_mesh  # noqa: E402
from planemesh.metrics import scene_metrics, voxel_downsample  # noqa: E402
from planemesh.testing import sample_surface  # noqa: E402


def _prf(d_pred: np.ndarray, d_gt: np.ndarray, t: float) -> tuple[float, float, float]:
    p, r = float((d_pred < t).mean()), float((d_gt < t).mean())
    return p, r, (2 * p * r / (p + r) if p + r > 0 else 0.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("gt")
    ap.add_argument("meshes", nargs="+")
    ap.add_argument("--thresholds", default="0.02,0.01,0.005")
    ap.add_argument("--spacing", type=float, default=0.005, help="area sampling step of protocol 2 (metres)")
    ap.add_argument("--voxel", type=float, default=0.02, help="voxel of protocol 1 (metres)")
    args = ap.parse_args(argv)
    ts = [float(t) for t in args.thresholds.split(",")]
    gt = load_mesh(args.gt)
    g = sample_surface(gt.vertices, gt.faces, args.spacing, with_vertices=False)
    tree_g = cKDTree(g)
    n_gt_vox = len(voxel_downsample(sample_surface(gt.vertices, gt.faces, args.voxel / 2), args.voxel))
    print(f"GT {args.gt}: {n_gt_vox:,} voxel points (protocol 1)")
    header = "| mesh | vertices | voxel points | " + " | ".join(
        f"P / R / F @{100 * t:g}cm voxel | P / R / F @{100 * t:g}cm area" for t in ts
    )
    print(header + " |")
    print("|" + "---|" * (3 + 2 * len(ts)))
    for path in args.meshes:
        m = load_mesh(path)
        vox = scene_metrics(m, gt, thresholds=tuple(ts), voxel=args.voxel)
        p = sample_surface(m.vertices, m.faces, args.spacing, with_vertices=False)
        d_pred, d_gt = tree_g.query(p)[0], cKDTree(p).query(g)[0]
        cells = []
        for t in ts:
            tag = f"{100 * t:g}cm"
            cells.append(f"{vox[f'prec@{tag}']:.4f} / {vox[f'recall@{tag}']:.4f} / {vox[f'fscore@{tag}']:.4f}")
            cells.append("{:.4f} / {:.4f} / {:.4f}".format(*_prf(d_pred, d_gt, t)))
        print(f"| {Path(path).name} | {len(m.vertices):,} | {vox['n_points_pred']:,} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
