"""TSDF extraction settings on a finished fit: re-extract from its checkpoint, refine, score against the GT.

    python bench/extract_sweep.py FIT_OUT DATA GT_SCENE SPEC [SPEC ...]

``FIT_OUT`` is a ``gsplane-train fit --preset cpu-small`` output (checkpoint.pt, priors/, planes.json),
``DATA`` the dataset it was fit on, ``GT_SCENE`` a generated scene folder with ``gt_mesh.ply``.  A SPEC is
``RES:TRUNC:ALPHA:MINCOMP``: the volume's resolution (voxel = extent / RES), the truncation in voxels, the
alpha a pixel needs to be fused and the smallest component kept (share of the largest); the defaults of
``extract_mesh`` are ``256:4:0.3:0.05``.  Training is not re-run, so every SPEC sees the same model.
Prints precision / recall / F-score at 5 cm of the raw TSDF mesh and of the refined one (and F@2cm).
"""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path

import numpy as np

from gsplane_train.config import PRESETS
from gsplane_train.data import load_dataset
from gsplane_train.export import extract_mesh
from gsplane_train.train import Trainer, init_model, read_checkpoint
from planemesh import RunOptions, load_mesh, read_planes, refine
from planemesh.metrics import scene_metrics


def restored_trainer(out: Path, data: Path) -> Trainer:
    """The fit's trainer at its last checkpoint, built as ``gsplane-train fit`` builds it."""
    fit_mod = importlib.import_module("gsplane_train.fit")
    ds = load_dataset(data)
    planes, labels = fit_mod._priors(ds, out, None, fit_mod._Written(out), False)
    ds = fit_mod._with_stereo_depth(ds, out / "priors")
    model = init_model(ds, labels, planes, planar=True, seed=0)
    trainer = Trainer(ds, model, PRESETS["cpu-small"])
    trainer.restore(read_checkpoint(out / "checkpoint.pt"), where=out / "checkpoint.pt")
    return trainer


def main() -> None:
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    out, data, scene = map(Path, sys.argv[1:4])
    trainer = restored_trainer(out, data)
    gt = load_mesh(scene / "gt_mesh.ply")
    planes = read_planes(out / "planes.json")
    means = trainer.model.means().detach().cpu().numpy().astype(np.float64)
    extent = 1.1 * float((np.percentile(means, 99, axis=0) - np.percentile(means, 1, axis=0)).max())
    for spec in sys.argv[4:]:
        res, trunc, alpha, min_comp = spec.split(":")
        t = time.perf_counter()
        v, f = extract_mesh(
            trainer, voxel=extent / int(res), max_resolution=int(res), trunc_voxels=float(trunc),
            min_alpha=float(alpha), min_component=float(min_comp),
        )  # fmt: skip
        raw = scene_metrics((v, f), (gt.vertices, gt.faces))
        r = refine((v, f), planes, run=RunOptions(progress=False))
        ref = scene_metrics((r.vertices, r.faces), (gt.vertices, gt.faces))
        print(
            f"{spec} ({time.perf_counter() - t:.0f} s, {len(v):,} vertices): raw P {raw['prec@5cm']:.3f} "
            f"R {raw['recall@5cm']:.3f} F {raw['fscore@5cm']:.3f} | refined P {ref['prec@5cm']:.3f} "
            f"R {ref['recall@5cm']:.3f} F {ref['fscore@5cm']:.3f} F@2cm {ref['fscore@2cm']:.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
