"""``gsplane-train colmap``: a folder of photos to a posed dataset, with pycolmap on the CPU.

Steps (as nerfstudio's ``ns-process-data images``): the photos are copied, downscaled to a longest
side of ``max_size`` pixels (EXIF orientation applied), into the output's staging folder; SIFT
features (one shared camera by default, ``SIMPLE_RADIAL``); matching, exhaustive for up to
``exhaustive_up_to`` photos and sequential (by file name, with quadratic overlap) beyond; incremental
mapping (seeded, so a run is repeatable); undistortion to ``PINHOLE``.  The output folder then holds
``images/`` (undistorted), ``sparse/0/`` (COLMAP binary model, read by :func:`load_dataset`) and
``colmap.json`` (registration report).  Too few registered photos are an error naming them.

pycolmap is an optional dependency (``pip install "gsplane[colmap]"``).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from planemesh.io import StagedFolder
from planemesh.progress import progress_bar

from .data import IMAGE_EXTENSIONS
from .errors import DatasetError, MissingDependencyError

__all__ = ["SfmConfig", "SfmResult", "run_colmap", "list_photos"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SfmConfig:
    """Options of :func:`run_colmap`.

    Attributes
    ----------
    max_size
        longest image side after downscaling, pixels (0 = keep the photos' size).
    matcher
        ``"auto"`` (exhaustive up to ``exhaustive_up_to`` photos, else sequential),
        ``"exhaustive"`` or ``"sequential"``.
    exhaustive_up_to
        the auto matcher's limit.
    sequential_overlap
        neighbours (by file name) each photo is matched with, sequential matching.
    camera_model
        COLMAP camera model of the photos before undistortion.
    single_camera
        one camera (intrinsics) for all photos; False: one per photo.
    min_registered
        fraction of the photos that must register (at least 3 in any case).
    seed
        random seed of the mapper.
    threads
        worker threads (-1: all cores).
    """

    max_size: int = 1000
    matcher: str = "auto"
    exhaustive_up_to: int = 60
    sequential_overlap: int = 10
    camera_model: str = "SIMPLE_RADIAL"
    single_camera: bool = True
    min_registered: float = 0.5
    seed: int = 0
    threads: int = -1

    def __post_init__(self) -> None:
        if self.matcher not in ("auto", "exhaustive", "sequential"):
            raise DatasetError(f"matcher: expected auto, exhaustive or sequential, got {self.matcher!r}")
        if self.max_size != 0 and self.max_size < 64:
            raise DatasetError(f"max_size: expected 0 or at least 64 pixels, got {self.max_size}")
        if not 0 < self.min_registered <= 1:
            raise DatasetError(f"min_registered: expected a fraction in (0, 1], got {self.min_registered}")


@dataclass(frozen=True)
class SfmResult:
    """What :func:`run_colmap` wrote: the dataset folder and its report (``colmap.json``)."""

    out: Path
    report: dict


def list_photos(folder: Path) -> list[Path]:
    """The photos of ``folder`` (not recursive), by name."""
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a folder of photos")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in IMAGE_EXTENSIONS)


def _pycolmap():
    try:
        import pycolmap
    except ImportError:
        raise MissingDependencyError('gsplane-train colmap needs pycolmap: pip install "gsplane[colmap]"') from None
    return pycolmap


def _downscale(photos: list[Path], dst: Path, max_size: int) -> tuple[int, int]:
    """Copies of the photos in ``dst``, longest side at most ``max_size``; the largest size written."""
    from PIL import Image, ImageOps

    dst.mkdir(parents=True, exist_ok=True)
    big = (0, 0)
    for p in photos:
        try:
            with Image.open(p) as im:
                im = ImageOps.exif_transpose(im).convert("RGB")
                s = 1.0 if not max_size else min(1.0, max_size / max(im.size))
                if s < 1.0:
                    im = im.resize((max(1, round(im.width * s)), max(1, round(im.height * s))), Image.LANCZOS)
                kind = "JPEG" if p.suffix.lower() in (".jpg", ".jpeg") else "PNG"
                name = p.name if kind == "JPEG" else p.with_suffix(".png").name
                im.save(dst / name, kind, **({"quality": 95} if kind == "JPEG" else {}))
                big = max(big, im.size)
        except (OSError, ValueError, Image.DecompressionBombError) as exc:
            raise DatasetError(f"{p}: cannot read photo: {exc}") from None
    return big


def run_colmap(images: str | Path, out: str | Path, *, config: SfmConfig | None = None, progress: bool = False):
    """Register the photos of ``images`` and write a dataset into ``out`` (see the module docstring).

    Nothing is written into ``images``; ``out`` receives its files only when every step succeeded.
    """
    cfg = config or SfmConfig()
    pycolmap = _pycolmap()
    images, out = Path(images), Path(out)
    photos = list_photos(images)
    if len(photos) < 3:
        raise DatasetError(f"{images}: {len(photos)} photos; structure from motion needs at least 3")
    names = {p.with_suffix("").name for p in photos}
    if len(names) != len(photos):
        raise DatasetError(f"{images}: two photos share a name stem (e.g. a.jpg and a.png); rename one")
    if not log.isEnabledFor(logging.DEBUG):
        pycolmap.logging.minloglevel = 2  # warnings of COLMAP's own log off unless debugging
    t0 = time.perf_counter()
    seconds: dict[str, float] = {}

    def lap(name: str) -> None:  # the step's seconds: what the steps before it did not take
        seconds[name] = time.perf_counter() - t0 - sum(seconds.values())

    with StagedFolder(out) as stage:
        work = stage.path / "_work"
        raw = work / "input"
        bar = progress_bar(enabled=progress, total=5, desc="colmap", unit="step")
        try:
            bar.set_postfix_str("downscale")
            size = _downscale(photos, raw, cfg.max_size)
            bar.update()
            lap("downscale")
            db = work / "database.db"
            reader = pycolmap.ImageReaderOptions()
            reader.camera_model = cfg.camera_model
            mode = pycolmap.CameraMode.SINGLE if cfg.single_camera else pycolmap.CameraMode.PER_IMAGE
            extraction = pycolmap.FeatureExtractionOptions()
            extraction.num_threads = cfg.threads
            bar.set_postfix_str("features")
            pycolmap.extract_features(
                db, raw, camera_mode=mode, reader_options=reader, extraction_options=extraction,
                device=pycolmap.Device.cpu,
            )  # fmt: skip
            bar.update()
            lap("features")
            matcher = cfg.matcher
            if matcher == "auto":
                matcher = "exhaustive" if len(photos) <= cfg.exhaustive_up_to else "sequential"
            bar.set_postfix_str(f"{matcher} matching")
            _match(pycolmap, db, matcher, cfg)
            bar.update()
            lap("matching")
            bar.set_postfix_str("mapping")
            opts = pycolmap.IncrementalPipelineOptions()
            opts.random_seed = cfg.seed
            opts.num_threads = cfg.threads
            recs = pycolmap.incremental_mapping(db, raw, work / "sparse", options=opts)
            bar.update()
            lap("mapping")
            rec_id, rec = _largest(recs)
            registered = sorted(rec.images[i].name for i in rec.reg_image_ids()) if rec is not None else []
            need = max(3, int(round(cfg.min_registered * len(photos) + 0.4999)))
            if len(registered) < need:
                missing = sorted({p.name for p in raw.iterdir()} - set(registered))
                raise DatasetError(
                    f"{images}: only {len(registered)} of {len(photos)} photos registered (need {need}); "
                    f"not registered: {', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''} "
                    "(too little overlap or texture between the photos?)"
                )
            bar.set_postfix_str("undistort")
            dense = work / "dense"
            pycolmap.undistort_images(dense, work / "sparse" / str(rec_id), raw, output_type="COLMAP")
            (stage.path / "sparse").mkdir()
            shutil.move(str(dense / "sparse"), str(stage.path / "sparse" / "0"))
            shutil.move(str(dense / "images"), str(stage.path / "images"))
            bar.update()
            lap("undistort")
        finally:
            bar.close()
        unregistered = sorted({p.name for p in raw.iterdir()} - set(registered))
        seconds["total"] = time.perf_counter() - t0
        report = _report(pycolmap, images, photos, registered, unregistered, rec, cfg, size, matcher, seconds)
        shutil.rmtree(work)
        (stage.path / "colmap.json").write_text(json.dumps(report, indent=1) + "\n")
        stage.commit()
    if unregistered:
        log.warning("%d of %d photos did not register: %s", len(unregistered), len(photos), ", ".join(unregistered))
    return SfmResult(out, report)


def _match(pycolmap, db: Path, matcher: str, cfg: SfmConfig) -> None:
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
        return
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = cfg.sequential_overlap
    pairing.quadratic_overlap = True
    pairing.loop_detection = False  # needs a vocabulary tree (a download)
    pycolmap.match_sequential(db, pairing_options=pairing, device=pycolmap.Device.cpu)


def _report(pycolmap, images, photos, registered, unregistered, rec, cfg: SfmConfig, size, matcher, seconds) -> dict:
    return {
        "images": str(images),
        "photos": len(photos),
        "registered": len(registered),
        "unregistered": unregistered,
        "points": int(rec.num_points3D()),
        "mean_reprojection_error_px": round(float(rec.compute_mean_reprojection_error()), 4),
        "max_size": cfg.max_size,
        "image_size": list(size),
        "matcher": matcher,
        "camera_model": cfg.camera_model,
        "pycolmap": getattr(pycolmap, "__version__", "?"),
        "seconds": {k: round(v, 2) for k, v in seconds.items()},
    }


def _largest(recs: dict):
    if not recs:
        return None, None
    rid = max(recs, key=lambda k: (recs[k].num_reg_images(), recs[k].num_points3D()))
    return rid, recs[rid]
