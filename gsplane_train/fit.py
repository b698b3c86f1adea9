"""``gsplane-train fit``: priors (if not given), training, TSDF extraction, export, ``planemesh refine``.

Only this function knows the order of the stages.  ``OUT`` receives ``priors/`` (when computed),
``checkpoint.pt`` (resumable), ``mesh.ply``, ``planes.json`` (optimised planes), ``gaussians.ply``
(3DGS format), ``mesh_refined.ply`` and ``fit.json`` (metrics, timings, settings); every file is
written atomically.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from planemesh.io import atomic_write, save_mesh
from planemesh.planes import read_planes, write_planes

from .config import TrainConfig
from .data import Dataset
from .errors import DatasetError
from .export import export_planes, extract_mesh, write_gaussians_ply
from .train import Trainer, init_model

__all__ = ["fit"]

log = logging.getLogger(__name__)


def fit(
    ds: Dataset,
    out: str | Path,
    *,
    config: TrainConfig,
    priors_dir: str | Path | None = None,
    resume: bool = False,
    refine: bool = True,
    progress: bool = False,
) -> dict:
    """Run the whole training pipeline on a dataset; returns the report written to ``OUT/fit.json``."""
    from .priors import compute_priors, write_priors

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    times = {}
    t0 = time.perf_counter()
    planes, labels = None, None
    if config.planar or refine:  # the ablation refines with the priors' planes
        pdir = Path(priors_dir) if priors_dir else out / "priors"
        if not (pdir / "planes.json").exists():
            if priors_dir:
                raise DatasetError(f"{pdir}: no planes.json (run gsplane-train priors first)")
            res = compute_priors(ds, progress=progress)
            write_priors(res, ds, pdir)
        planes = read_planes(pdir / "planes.json")
        labels = np.load(pdir / "point_labels.npy")
        if len(labels) != len(ds.points):
            raise DatasetError(
                f"{pdir / 'point_labels.npy'}: {len(labels)} labels for {len(ds.points)} dataset points "
                "(priors made from another dataset?)"
            )
    times["priors"] = time.perf_counter() - t0
    model = init_model(ds, labels, planes, planar=config.planar, seed=config.seed)
    trainer = Trainer(ds, model, config)
    ckpt = out / "checkpoint.pt"
    if resume and ckpt.exists():
        trainer.load(ckpt)
        log.info("resumed from %s at step %d", ckpt, trainer.step)
    t1 = time.perf_counter()
    trainer.train(progress=progress, checkpoint=ckpt)
    times["train"] = time.perf_counter() - t1
    metrics = trainer.evaluate()
    train_metrics = trainer.evaluate(trainer.train_ids)
    t2 = time.perf_counter()
    v, f = extract_mesh(trainer)
    if len(f) == 0:
        raise DatasetError(f"{ds.root}: TSDF fusion of the rendered depths gave an empty mesh")
    save_mesh(out / "mesh.ply", v, f)
    times["extract"] = time.perf_counter() - t2
    voxel = float(np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)))
    opt_planes = export_planes(trainer.model, planes, voxel_size=voxel) if config.planar else None
    if opt_planes is not None and len(opt_planes):
        write_planes(opt_planes, out / "planes.json")
    write_gaussians_ply(trainer.model, out / "gaussians.ply")
    refine_report = None
    if refine:
        import planemesh

        t3 = time.perf_counter()
        mesh = planemesh.load_mesh(out / "mesh.ply")
        # GSPlane: the optimised planes; the ablation (no planar representation): the priors' planes
        use = opt_planes if opt_planes is not None and len(opt_planes) else planes
        if use is None or not len(use):
            use = planemesh.detect_planes(mesh).planes
        result = planemesh.refine(mesh, use, run=planemesh.RunOptions(progress=progress))
        save_mesh(out / "mesh_refined.ply", result.vertices, result.faces)
        refine_report = {
            "vertices": [int(len(mesh.vertices)), int(len(result.vertices))],
            "faces": [int(len(mesh.faces)), int(len(result.faces))],
        }
        times["refine"] = time.perf_counter() - t3
    report = {
        "dataset": str(ds.root),
        "views": {"train": len(trainer.train_ids), "test": len(trainer.test_ids)},
        "test": metrics,
        "train": train_metrics,
        "gaussians": len(trainer.model),
        "planar_gaussians": trainer.model.n_planar,
        "dgr_converted": int(trainer.strategy.stats.get("converted", 0)),
        "planes": 0 if opt_planes is None else len(opt_planes),
        "mesh": {"vertices": int(len(v)), "faces": int(len(f))},
        "refine": refine_report,
        "seconds": {k: round(x, 2) for k, x in times.items()},
        "config": asdict(config),
        "history": trainer.history,
    }
    atomic_write(out / "fit.json", lambda fh: fh.write((json.dumps(report, indent=1) + "\n").encode()))
    return report
