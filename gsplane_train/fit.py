"""``gsplane-train fit``: priors (if not given), training, TSDF extraction, export, ``planemesh refine``.

Only this function knows the order of the stages.  ``OUT`` receives ``priors/`` (when computed),
``checkpoint.pt`` (resumable), ``mesh.ply``, ``planes.json`` (optimised planes), ``gaussians.ply``
(3DGS format), ``mesh_refined.ply`` and ``fit.json`` (metrics, timings, settings).  The results are
staged and moved into ``OUT`` together at the end; a run that fails removes everything it wrote, and
an interrupted one, or one that fails after its first checkpoint, keeps only what ``--resume`` continues
from (``checkpoint.pt`` and ``priors/``).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from planemesh.io import StagedFolder, save_mesh
from planemesh.planes import read_planes, write_planes

from .config import TrainConfig
from .data import Dataset
from .errors import DatasetError, Interrupted
from .export import export_planes, extract_mesh, write_gaussians_ply
from .train import Trainer, init_model, read_checkpoint

__all__ = ["fit"]

log = logging.getLogger(__name__)


class _Written:
    """What a fit run put into ``OUT`` itself (the folder, priors/, checkpoint.pt), to take it back."""

    def __init__(self, out: Path):
        self.out = out
        self.made_out = not out.exists()
        self.made: list[Path] = []
        self.checkpoint_before = (out / "checkpoint.pt").exists()

    def mark(self, path: Path) -> None:
        if path not in self.made:
            self.made.append(path)

    def undo(self, *, keep: tuple = ()) -> list[Path]:
        """Remove what the run wrote, but ``keep`` (names in OUT); returns what was kept."""
        kept = []
        for p in self.made:
            if p.name in keep and p.exists():
                kept.append(p)
            elif p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            elif p.exists():
                p.unlink()
        if self.made_out and self.out.is_dir() and not any(self.out.iterdir()):
            self.out.rmdir()
        return kept


def _priors(ds, out: Path, priors_dir, written: _Written, progress: bool):
    """The priors' planes and point labels: from ``priors_dir``, from ``OUT/priors`` of an earlier run,
    or computed now (and kept in ``OUT/priors``)."""
    from .priors import compute_priors, write_priors

    pdir = Path(priors_dir) if priors_dir else out / "priors"
    if not (pdir / "planes.json").exists():
        if priors_dir:
            raise DatasetError(f"{pdir}: no planes.json (run gsplane-train priors first)")
        res = compute_priors(ds, progress=progress)
        if not out.exists():
            out.mkdir(parents=True)
        written.mark(pdir)
        write_priors(res, ds, pdir)
    planes = read_planes(pdir / "planes.json")
    try:
        labels = np.load(pdir / "point_labels.npy", allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise DatasetError(f"{pdir / 'point_labels.npy'}: cannot read: {exc}") from None
    if labels.ndim != 1 or len(labels) != len(ds.points) or labels.dtype.kind not in "iu":
        raise DatasetError(
            f"{pdir / 'point_labels.npy'}: {labels.shape} labels for {len(ds.points)} dataset points "
            "(priors made from another dataset?)"
        )
    return planes, labels


def _with_stereo_depth(ds: Dataset, pdir: Path) -> Dataset:
    """``ds`` with the priors' stereo depth (``depths/<stem>.npy``) as the depth of each view that has none:
    an RGB-only capture trains with a depth loss too (without it a few photos overfit: 14 dB held out)."""
    views, n = [], 0
    for v in ds.views:
        p = pdir / "depths" / f"{Path(v.name).with_suffix('').name}.npy"
        if v.depth_path is None and p.is_file():
            v, n = replace(v, depth_path=p), n + 1
        views.append(v)
    if not n:
        return ds
    log.info("training with the priors' stereo depth on %d views", n)
    return replace(ds, views=views, notes=[*ds.notes, f"stereo depth from {pdir / 'depths'} on {n} views"])


def _has_priors(out: Path, priors_dir) -> bool:
    return (Path(priors_dir) if priors_dir else out / "priors").joinpath("planes.json").is_file()


def _priors_seconds(out: Path, priors_dir, now: float, *, fresh: bool) -> float:
    """The priors' time: this run's, or on --resume the one the earlier run recorded in priors.json."""
    if fresh or priors_dir:
        return now
    try:
        rec = json.loads((out / "priors" / "priors.json").read_text()).get("seconds", {})
        return now + float(sum(v for v in rec.values() if isinstance(v, (int, float))))
    except (OSError, ValueError, AttributeError):
        return now


def fit(
    ds: Dataset,
    out: str | Path,
    *,
    config: TrainConfig,
    priors_dir: str | Path | None = None,
    resume: bool = False,
    refine: bool = True,
    progress: bool = False,
    commit=None,
) -> dict:
    """Run the whole training pipeline on a dataset; returns the report written to ``OUT/fit.json``.

    ``commit``: the function that moves the staged results into ``OUT`` (default
    :meth:`planemesh.io.StagedFolder.commit`; the command line's first checks for an interrupt).
    """
    out = Path(out)
    written = _Written(out)
    try:
        return _fit(ds, out, written, config, priors_dir, resume, refine, progress, commit or StagedFolder.commit)
    except KeyboardInterrupt:
        kept = written.undo(keep=("checkpoint.pt", "priors"))
        if any(p.name == "checkpoint.pt" for p in kept) or written.checkpoint_before:
            raise Interrupted(f"{out / 'checkpoint.pt'} kept: --resume continues from it") from None
        raise
    except BaseException:
        # a run that failed after its first checkpoint keeps it (and the priors): --resume goes on from there
        ckpt = out / "checkpoint.pt"
        kept = written.undo(keep=("checkpoint.pt", "priors") if ckpt in written.made and ckpt.exists() else ())
        if kept:
            log.warning("fit failed; kept %s for --resume", ", ".join(str(p) for p in kept))
        raise


def _fit(ds, out, written: _Written, config: TrainConfig, priors_dir, resume, refine, progress, commit) -> dict:
    ckpt = out / "checkpoint.pt"
    state = read_checkpoint(ckpt) if resume else None  # a bad checkpoint fails before any work
    times = {}
    t0 = time.perf_counter()
    planes, labels = None, None
    if config.planar or _has_priors(out, priors_dir):  # the ablation refines with existing priors' planes
        planes, labels = _priors(ds, out, priors_dir, written, progress)
        ds = _with_stereo_depth(ds, Path(priors_dir) if priors_dir else out / "priors")
    times["priors"] = _priors_seconds(out, priors_dir, time.perf_counter() - t0, fresh=state is None)
    model = init_model(ds, labels, planes, planar=config.planar, seed=config.seed, basis_kind=config.basis)
    trainer = Trainer(ds, model, config)
    if state is not None:
        trainer.restore(state, where=ckpt)
        log.info("resumed from %s at step %d", ckpt, trainer.step)
    if not written.checkpoint_before:
        written.mark(ckpt)
    out.mkdir(parents=True, exist_ok=True)
    trainer.train(progress=progress, checkpoint=ckpt)
    times["train"] = trainer.train_seconds  # every run's, across --resume
    with StagedFolder(out) as stage:
        report = _finish(ds, trainer, planes, config, stage.path, refine, progress, times)
        commit(stage)
    return report


def _finish(ds, trainer, planes, config, stage: Path, refine: bool, progress: bool, times: dict) -> dict:
    """Evaluation, mesh extraction, export and refinement, written into ``stage``."""
    metrics = trainer.evaluate()
    train_metrics = trainer.evaluate(trainer.train_ids)
    t2 = time.perf_counter()
    v, f = extract_mesh(trainer)
    if len(f) == 0:
        raise DatasetError(f"{ds.root}: TSDF fusion of the rendered depths gave an empty mesh")
    save_mesh(stage / "mesh.ply", v, f)
    times["extract"] = time.perf_counter() - t2
    voxel = float(np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)))
    opt_planes = export_planes(trainer.model, planes, voxel_size=voxel) if config.planar else None
    if opt_planes is not None and len(opt_planes):
        write_planes(opt_planes, stage / "planes.json")
    write_gaussians_ply(trainer.model, stage / "gaussians.ply")
    refine_report = None
    if refine:
        import planemesh

        t3 = time.perf_counter()
        # GSPlane: the optimised planes; the ablation (no planar representation): the priors' planes
        use = opt_planes if opt_planes is not None and len(opt_planes) else planes
        if use is None or not len(use):
            use = planemesh.detect_planes((v, f)).planes
        result = planemesh.refine((v, f), use, run=planemesh.RunOptions(progress=progress))
        save_mesh(stage / "mesh_refined.ply", result.vertices, result.faces)
        refine_report = {
            "vertices": [int(len(v)), int(len(result.vertices))],
            "faces": [int(len(f)), int(len(result.faces))],
        }
        times["refine"] = time.perf_counter() - t3
    report = {
        "dataset": str(ds.root),
        "notes": list(ds.notes),
        "views": {"train": len(trainer.train_ids), "test": len(trainer.test_ids)},
        "test": metrics,
        "train": train_metrics,
        "gaussians": len(trainer.model),
        "planar_gaussians": trainer.model.n_planar,
        "dgr_converted": int(trainer.strategy.stats.get("converted", 0)),
        "planes": 0 if opt_planes is None else len(opt_planes),
        "mesh": {"vertices": int(len(v)), "faces": int(len(f))},
        "refine": refine_report,
        "seconds": {k: round(x, 2) for k, x in times.items()} | {"total": round(sum(times.values()), 2)},
        "config": asdict(config),
        "history": trainer.history,
    }
    (stage / "fit.json").write_text(json.dumps(report, indent=1) + "\n")
    return report
