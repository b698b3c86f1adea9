"""From a posed-image dataset to planes.json: per-view planar priors, then lifting (Sec. 3.1).

Only this module knows the order of the stages.  Per view it takes the normals (a user's normal
maps, the dataset's ``normals/``, or normals computed from its depth), the mask proposals (a
user's files or the classical default), runs Algorithm 1, writes the view's PNGs and keeps only
the points' instance labels, so memory does not grow with the number of views times pixels.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from planemesh.io import StagedFolder
from planemesh.planes import write_planes
from planemesh.progress import progress_bar

from .data import Dataset, find_map, scene_depth
from .errors import DatasetError
from .lift import LiftConfig, LiftResult, instance_labels, lift_from_labels
from .masks import (
    PlaneMasks,
    PriorsConfig,
    normals_from_depth,
    overlay,
    planar_masks,
    segment_labels,
)
from .proposals import classical_proposals, load_mask_proposals
from .stereo import StereoConfig, plane_points, segment_planes, stereo_maps

__all__ = ["PriorsResult", "compute_priors", "write_priors"]

log = logging.getLogger(__name__)


@dataclass(eq=False)
class PriorsResult:
    """What :func:`compute_priors` found.

    Attributes
    ----------
    lift
        3D planes and per-point labels.
    view_stats
        per view: name, planes found, planar pixel fraction, normal and mask sources.
    seconds
        wall time of the priors and of the lifting.
    masks
        every view's plane instances, kept only when asked (``keep_masks``).
    stereo_depth
        view index -> the stereo depth map (float32, scene units, 0 = unknown) of each
        view that brought neither depth nor normals; written as ``depths/<stem>.npy``, and ``fit``
        trains with it as those views' depth.
    """

    lift: LiftResult
    view_stats: list[dict]
    seconds: dict
    masks: list[PlaneMasks] = field(default_factory=list)
    stereo_depth: dict = field(default_factory=dict)


def _by_stem(folder: Path, name: str, exts) -> Path | None:
    """The file for image ``name`` in ``folder``: by its stem with sub-folders, else by the bare stem."""
    stem = Path(name).with_suffix("")
    return find_map(folder, str(stem), exts) or find_map(folder, stem.name, exts)


def _from_depth(depth, view, cfg: PriorsConfig) -> np.ndarray:
    return normals_from_depth(depth, view.rays(), window=cfg.normal_window, noise=cfg.depth_noise)


def _view_normals(ds: Dataset, k: int, depth, normals_dir: Path | None, cfg: PriorsConfig):
    view = ds.views[k]
    if normals_dir == "depth":
        if depth is None:
            raise DatasetError(f"{ds.root}: view {view.name} has no depth map to compute normals from")
        return _from_depth(depth, view, cfg), "depth"
    if normals_dir is not None:
        p = _by_stem(normals_dir, view.name, (".npy", ".png"))
        if p is None:
            raise DatasetError(f"{normals_dir}: no normal map for image {view.name} (.npy or .png by its stem)")
        from .data import orient_normals, read_normal_map

        n = read_normal_map(p)
        if n.shape != (view.camera.height, view.camera.width, 3):
            raise DatasetError(
                f"{p}: normal map is {n.shape}, image {view.name} is {view.camera.height}x{view.camera.width}"
            )
        return orient_normals(n, view.rays()), "file"
    n = ds.normals(k)
    if n is not None:
        return n, "dataset"
    if depth is not None:
        return _from_depth(depth, view, cfg), "depth"
    raise DatasetError(  # compute_priors gives such views stereo depth before it gets here
        f"{ds.root}: view {view.name} has neither a normal map nor a depth map; pass --normals DIR "
        "(e.g. Metric3D outputs) or add depths/"
    )


def _needs_stereo(ds: Dataset, normals_dir) -> set[int]:
    """The views that bring neither normals nor depth (an RGB-only capture): they get stereo depth."""
    if normals_dir is not None:
        return set()
    return {k for k, v in enumerate(ds.views) if v.normal_path is None and v.depth_path is None}


def compute_priors(
    ds: Dataset,
    *,
    normals_dir: str | Path | None = None,
    masks_dir: str | Path | None = None,
    priors: PriorsConfig | None = None,
    lift: LiftConfig | None = None,
    progress: bool = False,
    stage_dir: str | Path | None = None,
    keep_masks: bool = False,
    stereo: StereoConfig | None = None,
) -> PriorsResult:
    """Planar priors of every view, lifted to 3D planes.

    Parameters
    ----------
    ds
        the dataset (``data.load_dataset``).
    normals_dir
        normal maps by image stem (``.npy`` or PNG), camera frame; ``"depth"``: always
        computed from the depth maps; default: the dataset's ``normals/``, else from its depth
        maps, else (RGB only) from plane-sweep stereo depth (:mod:`gsplane_train.stereo`).
    masks_dir
        mask proposals by image stem (``.npz``/``.npy``/PNG, see ``load_mask_proposals``);
        default: the classical proposals.
    priors
        Algorithm 1 options.
    lift
        lifting options.
    progress
        show a progress bar.
    stage_dir
        when given, per-view ``plane_masks/`` and ``overlays/`` PNGs are written there.
    keep_masks
        keep every view's :class:`PlaneMasks` in the result (tests, small datasets).
    stereo
        options of the stereo depth of RGB-only views.

    Lengths the configurations leave None follow the scene's own scale (:func:`data.scene_depth`).
    """
    scale = scene_depth(ds.points, ds.views)
    pcfg = (priors or PriorsConfig()).at_scale(scale)
    lcfg = (lift or LiftConfig()).at_scale(scale)
    normals_dir = "depth" if normals_dir == "depth" else (Path(normals_dir) if normals_dir else None)
    masks_dir = Path(masks_dir) if masks_dir else None
    for d, what in ((normals_dir, "--normals"), (masks_dir, "--masks")):
        if isinstance(d, Path) and not d.is_dir():
            raise DatasetError(f"{d}: {what} folder does not exist")
    t0 = time.perf_counter()
    need = _needs_stereo(ds, normals_dir)
    mvs = stereo_maps(ds, views=need, config=stereo, progress=progress) if need else None
    t_stereo = time.perf_counter() - t0
    labels = np.full((len(ds.points), len(ds)), -1, dtype=np.int32)
    stats, kept, held, extra = [], [], [], []
    bar = progress_bar(enabled=progress, total=len(ds), desc="planar priors", unit="view")
    try:
        for k, view in enumerate(ds.views):
            rgb, pm, depth, stat = _view_priors(ds, k, mvs if k in need else None, normals_dir, masks_dir, pcfg)
            labels[:, k] = instance_labels(ds.points, [view], [pm], depths=[depth], config=lcfg)[:, 0]
            if need:
                held.append((pm, None if depth is None else depth.astype(np.float32)))
                if k in need:
                    extra.append(plane_points(view, pm, depth))
            if stage_dir is not None:
                _write_view_pngs(Path(stage_dir), view.name, rgb, pm)
            if keep_masks:
                kept.append(pm)
            stats.append(stat)
            bar.update()
    finally:
        bar.close()
    pts = ds.points
    if extra:
        # the lifting also takes points of the stereo views' planar pixels, back-projected: SfM leaves
        # surfaces with no point (the ground seen at a grazing angle) that the views' masks do cover
        more = np.vstack(extra)
        lab = [instance_labels(more, [v], [pm], depths=[d], config=lcfg)[:, 0] for v, (pm, d) in zip(ds.views, held)]
        pts, labels = np.vstack([pts, more]), np.vstack([labels, np.stack(lab, axis=1)])
        stereo_of = [k for k in range(len(ds)) if k in need]  # the views of ``extra``, in its order
        origin = np.r_[np.full(len(ds.points), -1), np.repeat(stereo_of, [len(e) for e in extra])]
    t1 = time.perf_counter()
    res = lift_from_labels(pts, ds.views, labels, config=lcfg, point_origin=origin if extra else None)
    n = len(ds.points)  # labels of the dataset's own points; the planes keep their stereo members too
    res = replace(res, point_labels=res.point_labels[:n], communities=res.communities[:n])
    t2 = time.perf_counter()
    seconds = {"priors": t1 - t0, "lift": t2 - t1} | ({"stereo": t_stereo} if need else {})
    depth = {} if mvs is None else {k: mvs.depth[k].astype(np.float32) for k in need}
    return PriorsResult(res, stats, seconds, kept, depth)


def _view_priors(ds: Dataset, k: int, mvs, normals_dir, masks_dir, pcfg: PriorsConfig):
    """The image of view ``k``, its plane masks (Algorithm 1), the depth they used, and its statistics;
    ``mvs`` the stereo maps when the view brings neither depth nor normals."""
    view = ds.views[k]
    rgb = ds.image(k)
    depth = ds.depth(k)
    rgb_labels = None
    if mvs is not None:
        rgb_labels = segment_labels(rgb.astype(np.float64) / 255.0, pcfg.felzenszwalb_scale)
        normals, depth = segment_planes(mvs.depth[k], view.rays(), rgb_labels)
        nsrc = "stereo"
    else:
        normals, nsrc = _view_normals(ds, k, depth, normals_dir, pcfg)
    vcfg = replace(pcfg, fill_unknown=True) if nsrc == "stereo" else pcfg
    if masks_dir is not None:
        mp = _by_stem(masks_dir, view.name, (".npz", ".npy", ".png"))
        if mp is None:
            raise DatasetError(f"{masks_dir}: no mask proposals for image {view.name}")
        props, msrc = load_mask_proposals(mp, rgb.shape[:2]), "file"
    else:
        props, msrc = classical_proposals(rgb, normals, config=vcfg, rgb_labels=rgb_labels), "classical"
    rays = view.rays() if depth is not None else None
    pm = planar_masks(normals, props, depth=depth, rays=rays, config=vcfg)
    stat = {
        "view": view.name,
        "planes": pm.n_planes,
        "proposals": pm.n_proposals,
        "planar_fraction": round(float((pm.instance >= 0).mean()), 4),
        "normals": nsrc,
        "masks": msrc,
    }
    return rgb, pm, depth, stat


def _write_view_pngs(stage: Path, name: str, rgb: np.ndarray, pm: PlaneMasks) -> None:
    from planemesh.render import write_png

    stem = str(Path(name).with_suffix(""))
    inst = np.clip(pm.instance.astype(np.int64) + 1, 0, 65535).astype(np.uint16)
    write_png(stage / "plane_masks" / f"{stem}.png", inst)
    write_png(stage / "overlays" / f"{stem}.png", np.concatenate([rgb, overlay(rgb, pm.instance)], axis=1))


def write_priors(
    result: PriorsResult, ds: Dataset, out: str | Path, *, stage: StagedFolder | None = None, commit=None
) -> Path:
    """Write ``planes.json`` (+ points npz), ``point_labels.npy``, ``points.npy``, ``priors.json`` into ``out``.

    Everything is written into ``stage`` (a :class:`planemesh.io.StagedFolder` of ``out``, holding the
    per-view PNGs when :func:`compute_priors` staged them there; a new one by default) and moved into
    ``out`` at the end, file by file, so an interrupted run leaves no partial outputs and nothing else
    in ``out`` is touched.  ``commit``: the function that commits the stage (the command line's,
    which first checks for an interrupt); default ``stage.commit``.
    """
    out = Path(out)
    if stage is None:
        with StagedFolder(out) as own:
            return write_priors(result, ds, out, stage=own)
    lift = result.lift
    write_planes(lift.planes, stage.path / "planes.json")
    np.save(stage.path / "point_labels.npy", lift.point_labels)
    np.save(stage.path / "points.npy", ds.points)
    for k, d in result.stereo_depth.items():
        (stage.path / "depths").mkdir(exist_ok=True)
        np.save(stage.path / "depths" / f"{Path(ds.views[k].name).with_suffix('').name}.npy", d)
    report = {
        "dataset": str(ds.root),
        "source": ds.source,
        "notes": ds.notes,
        "views": len(ds),
        "points": int(len(ds.points)),
        "planes": len(lift.planes),
        "labelled_points": int((lift.point_labels >= 0).sum()),
        "graph_edges": int(lift.n_edges),
        "up": None if lift.up is None else [round(float(x), 6) for x in lift.up],
        "seconds": {k: round(v, 3) for k, v in result.seconds.items()},
        "per_view": result.view_stats,
        "point_labels": "point_labels.npy: plane id per point of points.npy (the dataset's points, in order), -1 none",
        "plane_masks": "plane_masks/<image>.png: 16-bit, 0 = not planar, k = the view's instance k-1",
        "depths": "depths/<image stem>.npy: stereo depth (scene units, 0 = unknown) of the views that brought "
        "neither depth nor normals; fit trains with it as their depth",
    }
    (stage.path / "priors.json").write_text(json.dumps(report, indent=1) + "\n")
    (commit or StagedFolder.commit)(stage)
    return out
