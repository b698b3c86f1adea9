"""``gsplane-train`` command line: thin front end over the gsplane_train API.

Exit codes as ``planemesh``: 0 success, 2 bad input (one line on stderr naming the file and the
field; no partial output), 1 unexpected failure.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from cli.planemesh_cmd import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, _BadInput, _positive

__all__ = ["main", "build_parser"]


def _fraction(text: str) -> float:
    v = _positive(text)
    if v >= 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}")
    return v


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gsplane-train",
        description="GSPlane training: planar priors from posed images, planar Gaussian splatting.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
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
        "depth maps (default: the dataset's normals/, else from depth)",
    )
    p.add_argument(
        "--masks", metavar="DIR", help="mask proposals by image stem (.npz masks/labels, .npy, PNG label map)"
    )
    p.add_argument("--alpha", type=_fraction, default=0.98, help="cosine similarity threshold α (default 0.98)")
    p.add_argument("--sigma", type=_count, default=200, help="min pixels for the K-means split σ (default 200)")
    p.add_argument("--depth-scale", type=_positive, help="PNG depth units per metre (default: scene.json, else 1000)")
    p.add_argument("--min-area", type=_positive, default=0.05, help="smallest plane kept, m² (default 0.05)")
    p.add_argument("--no-overlays", action="store_true", help="do not write the per-view PNGs")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    p.add_argument("-v", "--verbose", action="store_true", help="log details; show tracebacks")
    return parser


def _cmd_priors(args) -> int:
    import tempfile

    from gsplane_train.data import load_dataset
    from gsplane_train.lift import LiftConfig
    from gsplane_train.pipeline import compute_priors, write_priors
    from gsplane_train.priors import PriorsConfig

    data, out = Path(args.data), Path(args.output)
    if out.exists() and not out.is_dir():
        raise _BadInput(f"{out}: exists and is not a folder")
    if out.resolve() == data.resolve():
        raise _BadInput(f"{out}: refusing to write into the dataset folder itself")
    ds = load_dataset(data, depth_scale=args.depth_scale)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        res = compute_priors(
            ds,
            normals_dir=args.normals,
            masks_dir=args.masks,
            priors=PriorsConfig(alpha=args.alpha, sigma=args.sigma),
            lift=LiftConfig(min_area=args.min_area),
            progress=not args.quiet,
            stage_dir=None if args.no_overlays else stage,
        )
        write_priors(res, ds, out, stage_dir=stage)
    finally:
        import shutil

        shutil.rmtree(stage, ignore_errors=True)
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


_COMMANDS = {"priors": _cmd_priors}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    level = logging.INFO if args.verbose else (logging.ERROR if args.quiet else logging.WARNING)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("gsplane-train: %(levelname)s: %(message)s"))
    loggers = [logging.getLogger(n) for n in ("gsplane_train", "planemesh")]
    saved = [(lg.handlers[:], lg.level, lg.propagate) for lg in loggers]
    for lg in loggers:
        lg.handlers[:] = [handler]
        lg.setLevel(level)
        lg.propagate = False
    try:
        return _run(args)
    finally:
        for lg, (h, lv, pr) in zip(loggers, saved):
            lg.handlers[:], lg.level, lg.propagate = h, lv, pr


def _run(args) -> int:
    from planemesh.errors import PlaneMeshError

    try:
        return _COMMANDS[args.command](args)
    except (_BadInput, PlaneMeshError) as exc:
        if args.verbose:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"gsplane-train {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("gsplane-train: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # unexpected: short message unless -v
        if args.verbose:
            raise
        print(
            f"gsplane-train {args.command}: internal error: {type(exc).__name__}: {exc} (run with -v for details)",
            file=sys.stderr,
        )
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
