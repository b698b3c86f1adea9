"""gsplane_train: planar priors from posed images, planar Gaussian splatting, and planes for planemesh.

Data flows through the modules in this order: :mod:`~gsplane_train.data` (views, maps, points;
readers :mod:`~gsplane_train.colmap` and :mod:`~gsplane_train.transforms`) ->
:mod:`~gsplane_train.masks` (per-view plane masks, Algorithm 1) -> :mod:`~gsplane_train.lift`
(3D planes: co-occurrence graph, Leiden, RANSAC), both run by :mod:`~gsplane_train.priors` ->
:mod:`~gsplane_train.model` (planar Gaussians on three basis points) trained by
:mod:`~gsplane_train.train` (renderer :mod:`~gsplane_train.render`, densification and DGR
:mod:`~gsplane_train.strategy`, options :mod:`~gsplane_train.config`) ->
:mod:`~gsplane_train.export` (TSDF mesh, planes.json, 3DGS .ply), the whole run by
:mod:`~gsplane_train.fit`.

The names below load their module on first use, so ``import gsplane_train`` needs neither torch
nor open3d::

    from gsplane_train import load_dataset, compute_priors, fit, PRESETS
    ds = load_dataset("data/scenes/tiny_0")
    report = fit(ds, "fit_tiny", config=PRESETS["cpu-small"])
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Camera": "data",
    "View": "data",
    "Dataset": "data",
    "load_dataset": "data",
    "PriorsConfig": "masks",
    "PlaneMasks": "masks",
    "planar_masks": "masks",
    "LiftConfig": "lift",
    "LiftResult": "lift",
    "lift_planes": "lift",
    "PriorsResult": "priors",
    "compute_priors": "priors",
    "write_priors": "priors",
    "Schedule": "config",
    "TrainConfig": "config",
    "PRESETS": "config",
    "fit": "fit",
    "DatasetError": "errors",
    "PriorsError": "errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'gsplane_train' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
