"""``gsplane-train`` command line: thin front end over the gsplane_train API.

Exit codes as ``planemesh``: 0 success, 2 bad input (one line on stderr naming the file and the
field; no partial output), 1 unexpected failure, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    BadInput,
    Parser,
    add_common_options,
    at_least_one,
    commit,
    count,
    default_of,
    entrypoint,
    fraction,
    non_negative,
    positive,
    run_command,
)

__all__ = ["main", "build_parser"]


def _add_priors(sub) -> None:
    from gsplane_train.masks import PriorsConfig

    p = sub.add_parser(
        "priors",
        help="per-view plane masks (Alg. 1) lifted to 3D planes: planes.json + point labels",
        description="Find planes in every image (normal maps + mask proposals, the paper's Algorithm 1), lift them "
        "over the scene's points (co-occurrence graph, Leiden, RANSAC) and write OUT/planes.json, "
        "OUT/point_labels.npy, OUT/plane_masks/ and OUT/overlays/ (PNG).",
    )
    p.add_argument("data", help="dataset: COLMAP folder (sparse/0 + images/), transforms.json, or a synthetic scene")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument(
        "--normals",
        metavar="DIR|depth",
        help="normal maps by image stem (.npy or PNG, camera frame, OpenCV axes); 'depth': compute them from the "
        "depth maps (default: the dataset's normals/, else from depth, else from plane-sweep stereo on the images)",
    )
    p.add_argument(
        "--masks", metavar="DIR", help="mask proposals by image stem (.npz masks/labels, .npy, PNG label map)"
    )
    p.add_argument(
        "--alpha",
        type=fraction,
        default=default_of(PriorsConfig, "alpha"),
        help="cosine similarity threshold α (default: %(default)s)",
    )
    p.add_argument(
        "--sigma",
        type=count,
        default=default_of(PriorsConfig, "sigma"),
        help="min pixels for the K-means split σ (default: %(default)s)",
    )
    p.add_argument("--depth-scale", type=positive, help="PNG depth units per metre (default: scene.json, else 1000)")
    p.add_argument(
        "--min-area",
        type=positive,
        help="smallest plane kept, in squared scene units (default: 1/80 of the squared median view depth, "
        "0.05 m² in a room seen from 2 m, whatever the model's unit)",
    )
    p.add_argument("--no-overlays", action="store_true", help="do not write the per-view PNGs")
    add_common_options(p)


def _add_fit(sub) -> None:
    from gsplane_train.config import PRESET_NOTES, PRESETS

    f = sub.add_parser(
        "fit",
        help="train planar-constrained Gaussian splatting and extract a refined mesh",
        description="Priors (unless --priors DIR is given), training with the structured planar representation and "
        "the Dynamic Gaussian Re-classifier, TSDF mesh extraction, export and planemesh refine. Writes OUT/mesh.ply, "
        "OUT/planes.json, OUT/gaussians.ply, OUT/mesh_refined.ply, OUT/fit.json and a resumable OUT/checkpoint.pt.",
    )
    f.add_argument("data", help="dataset: COLMAP folder, transforms.json, or a synthetic scene")
    f.add_argument("-o", "--output", required=True, help="output folder")
    f.add_argument(
        "--preset",
        choices=list(PRESETS),
        default="cpu-small",
        help="; ".join(f"{name}: {PRESET_NOTES.get(name, '')}" for name in PRESETS) + " (default: %(default)s)",
    )
    f.add_argument("--priors", metavar="DIR", help="use planes.json + point_labels.npy from gsplane-train priors")
    f.add_argument("--iterations", type=at_least_one, help="override the preset's iteration count (schedule scaled)")
    f.add_argument(
        "--basis",
        choices=["3dgs", "2dgs"],
        help="Gaussian basis: 3dgs (3D Gaussians) or 2dgs (2D Gaussian surfels: ray-surfel depth, planar surfels take "
        "their plane's normal, depth-distortion and normal-consistency losses) (default: the preset's, 3dgs)",
    )
    f.add_argument("--backend", choices=["torch", "gsplat"], help="renderer (default: the preset's)")
    f.add_argument("--device", help="torch device (default: the preset's; cuda needs a GPU)")
    f.add_argument("--no-planar", action="store_true", help="ablation: every Gaussian free, no DGR")
    f.add_argument("--no-dgr", action="store_true", help="planar representation without the re-classifier")
    f.add_argument(
        "--depth-weight", type=non_negative, help="weight of the depth loss where depth maps exist (0 = off)"
    )
    f.add_argument(
        "--background",
        choices=["mean", "black", "white"],
        help="colour behind the Gaussians: the training images' mean colour (default), or 3DGS's black / white",
    )
    f.add_argument("--depth-scale", type=positive, help="PNG depth units per metre (default: scene.json, else 1000)")
    f.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    f.add_argument("--no-refine", action="store_true", help="stop after the mesh, planes and Gaussians")
    add_common_options(f)


def _add_colmap(sub) -> None:
    from gsplane_train.sfm import SfmConfig

    c = sub.add_parser(
        "colmap",
        help="photos in, a posed dataset out (pycolmap structure from motion on the CPU)",
        description="Register a folder of photos with pycolmap (SIFT, exhaustive or sequential matching, incremental "
        "mapping, undistortion to PINHOLE) and write DATA/images/, DATA/sparse/0/ and DATA/colmap.json, the input "
        'of gsplane-train priors and fit. Needs the colmap extra: pip install "gsplane[colmap]".',
    )
    c.add_argument("images", help="folder of photos (.jpg, .png, ...; not recursive)")
    c.add_argument("-o", "--output", required=True, help="dataset folder to write")
    c.add_argument(
        "--max-size",
        type=count,
        default=default_of(SfmConfig, "max_size"),
        help="downscale the photos to this longest side in pixels, 0 = keep (default: %(default)s)",
    )
    c.add_argument(
        "--matcher",
        choices=["auto", "exhaustive", "sequential"],
        default="auto",
        help=f"auto: exhaustive up to {default_of(SfmConfig, 'exhaustive_up_to')} photos, else sequential by name "
        "(default: %(default)s)",
    )
    c.add_argument("--camera-model", default=default_of(SfmConfig, "camera_model"), help="COLMAP camera model")
    c.add_argument("--per-image-camera", action="store_true", help="one camera per photo (mixed devices or zoom)")
    add_common_options(c)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="gsplane-train",
        description="GSPlane training: planar priors from posed images, planar Gaussian splatting.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_colmap(sub)
    _add_priors(sub)
    _add_fit(sub)
    return parser


def _cmd_priors(args) -> int:
    from gsplane_train.data import load_dataset
    from gsplane_train.lift import LiftConfig
    from gsplane_train.masks import PriorsConfig
    from gsplane_train.priors import compute_priors, write_priors
    from planemesh.io import StagedFolder

    data, out = Path(args.data), Path(args.output)
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out}: exists and is not a folder")
    _refuse_inputs_inside(out, {"dataset": data, "--masks": args.masks, "--normals": args.normals})
    ds = load_dataset(data, depth_scale=args.depth_scale)
    with StagedFolder(out) as stage:
        res = compute_priors(
            ds,
            normals_dir=args.normals,
            masks_dir=args.masks,
            priors=PriorsConfig(alpha=args.alpha, sigma=args.sigma),
            lift=LiftConfig(min_area=args.min_area),
            progress=not args.quiet,
            stage_dir=None if args.no_overlays else stage.path,
        )
        write_priors(res, ds, out, stage=stage, commit=commit)
    if not args.quiet:
        lift = res.lift
        for note in ds.notes:
            print(f"note: {note}")
        print(
            f"{data}: {len(ds)} views, {len(ds.points):,} points -> {len(lift.planes)} planes, "
            f"{int((lift.point_labels >= 0).sum()):,} points labelled "
            f"(priors {res.seconds['priors']:.1f} s, lifting {res.seconds['lift']:.1f} s); wrote {out}/planes.json"
        )
    return EXIT_OK


def _refuse_inputs_inside(out: Path, inputs: dict) -> None:
    """Refuse an output folder that is, or holds, one of the inputs (it would be written over)."""
    o = out.resolve()
    for what, path in inputs.items():
        if path is None or not Path(path).exists():
            continue
        p = Path(path).resolve()
        if p == o:
            raise BadInput(f"{out}: refusing to write into the {what} folder itself")
        if o in p.parents:
            raise BadInput(f"{out}: output folder holds the {what} {path}; choose another -o")


def _device(name: str, preset: str) -> str:
    import torch

    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise BadInput(f"--device: unknown torch device {name!r} (cpu, cuda, cuda:0, ...)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise BadInput(f"--preset {preset}: device {name} needs a CUDA GPU; use --device cpu --backend torch")
    if dev.type not in ("cpu", "cuda"):
        raise BadInput(f"--device: {name!r} is not supported (cpu or cuda)")
    return name


def _fit_config(args):
    from dataclasses import replace

    from gsplane_train.config import PRESETS

    cfg = PRESETS[args.preset]
    if args.iterations is not None and args.iterations != cfg.iterations:
        cfg = cfg.with_iterations(args.iterations)
    over = {
        "basis": args.basis,
        "backend": args.backend,
        "device": args.device,
        "depth_weight": args.depth_weight,
        "background": args.background,
    }
    cfg = replace(cfg, **{k: v for k, v in over.items() if v is not None})
    if args.no_planar:
        cfg = replace(cfg, planar=False, dgr=False)
    if args.no_dgr:
        cfg = replace(cfg, dgr=False)
    _device(cfg.device, args.preset)
    if cfg.backend == "gsplat":
        from gsplane_train.render import available_backends

        if "gsplat" not in available_backends():
            raise BadInput("--backend gsplat: gsplat with CUDA is not available (pip install gsplat on a GPU machine)")
    return cfg


def _cmd_fit(args) -> int:
    from gsplane_train.data import load_dataset
    from gsplane_train.fit import fit

    data, out = Path(args.data), Path(args.output)
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out}: exists and is not a folder")
    _refuse_inputs_inside(out, {"dataset": data, "priors": args.priors})
    cfg = _fit_config(args)
    if args.priors is not None and not (Path(args.priors) / "planes.json").is_file():
        raise BadInput(f"{args.priors}: --priors: no planes.json there (run gsplane-train priors first)")
    if args.resume and not (out / "checkpoint.pt").is_file():
        raise BadInput(f"{out / 'checkpoint.pt'}: --resume: no checkpoint to resume from")
    ds = load_dataset(data, depth_scale=args.depth_scale)
    rep = fit(
        ds,
        out,
        config=cfg,
        priors_dir=args.priors,
        resume=args.resume,
        refine=not args.no_refine,
        progress=not args.quiet,
        commit=commit,
    )
    if not args.quiet:
        t = rep["test"]
        print(
            f"{data}: {rep['gaussians']:,} Gaussians ({rep['planar_gaussians']:,} planar, {rep['dgr_converted']} turned "
            f"free by DGR), held-out PSNR {t['psnr']:.2f} dB SSIM {t['ssim']:.3f} on {t['views']} views; "
            f"mesh {rep['mesh']['vertices']:,} vertices; wrote {out}"
        )
    return EXIT_OK


def _cmd_colmap(args) -> int:
    from gsplane_train.sfm import SfmConfig, run_colmap

    images, out = Path(args.images), Path(args.output)
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out}: exists and is not a folder")
    if out.resolve() == images.resolve():
        raise BadInput(f"{out}: refusing to write the dataset into the photos' folder itself")
    for part in ("sparse", "images"):
        if (out / part).exists():
            raise BadInput(f"{out}: already holds {part}/ (an earlier dataset?); choose an empty -o")
    cfg = SfmConfig(
        max_size=args.max_size,
        matcher=args.matcher,
        camera_model=args.camera_model,
        single_camera=not args.per_image_camera,
    )
    res = run_colmap(images, out, config=cfg, progress=not args.quiet)
    if not args.quiet:
        r = res.report
        print(
            f"{images}: {r['registered']} of {r['photos']} photos registered, {r['points']:,} points, "
            f"reprojection error {r['mean_reprojection_error_px']:.2f} px, {r['seconds']['total']:.0f} s; wrote {out}"
        )
    return EXIT_OK


_COMMANDS = {"colmap": _cmd_colmap, "priors": _cmd_priors, "fit": _cmd_fit}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    return run_command("gsplane-train", args, _COMMANDS, ("gsplane_train", "planemesh"))


def run() -> None:
    """The ``gsplane-train`` console script."""
    entrypoint(main)


if __name__ == "__main__":
    run()
