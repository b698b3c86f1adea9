"""``planemesh`` command line: thin front end over the planemesh API.

Exit codes: 0 success, 2 bad input (one line on stderr naming the file and the
field; no output file is written), 1 unexpected failure.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2


class _BadInput(Exception):
    pass


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="planemesh",
        description="Clean, flat, light planar regions on any triangle mesh (GSPlane mesh layout refinement).",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    r = sub.add_parser(
        "refine",
        help="re-triangulate the planar regions of a mesh",
        description="Assign vertices to the planes of planes.json, replace each planar patch by a "
        "flat constrained-Delaunay triangulation stitched back by vertex id, write the mesh.",
    )
    r.add_argument("mesh", help="input mesh (PLY, OBJ, OFF, GLB, STL)")
    r.add_argument("planes", help="planes.json (format gsplane.planes v1)")
    r.add_argument("-o", "--output", help="output mesh (default: <mesh>_refined<suffix>)")
    r.add_argument(
        "--voxel",
        type=_positive,
        metavar="D",
        help="voxel size δ of the assignment rule (default: planes.json voxel_size, else the median edge length)",
    )
    r.add_argument(
        "--grid-spacing",
        type=_non_negative,
        metavar="S",
        help="interior grid spacing; 0 = no interior points (default: per patch, max(10δ, sqrt(area)/8))",
    )
    r.add_argument(
        "--max-distance",
        type=_positive,
        metavar="T",
        help="largest vertex-to-plane distance for assignment (default: from the noise)",
    )
    r.add_argument("--report", metavar="JSON", help="write a per-patch report")
    r.add_argument("--png", metavar="PNG", help="write a before/after picture (planes coloured, wireframe)")
    r.add_argument("--strict", action="store_true", help="fail if any patch cannot be refined")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    r.add_argument("-v", "--verbose", action="store_true", help="log details; show tracebacks")
    return parser


def _check_outputs(inputs: list[Path], outputs: list[Path]) -> None:
    from planemesh.io import same_file

    for out in outputs:
        for inp in inputs:
            if same_file(out, inp):
                raise _BadInput(f"{out}: refusing to overwrite an input file")
        if out.exists() and out.is_dir():
            raise _BadInput(f"{out}: is a directory")


def _cmd_refine(args) -> int:
    import planemesh
    from planemesh.io import MESH_SUFFIXES, atomic_write

    mesh_path = Path(args.mesh)
    planes_path = Path(args.planes)
    out_path = Path(args.output) if args.output else mesh_path.with_name(f"{mesh_path.stem}_refined{mesh_path.suffix}")
    if out_path.suffix.lower() not in MESH_SUFFIXES:
        raise _BadInput(
            f"{out_path}: unsupported output format {out_path.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}"
        )
    outputs = [out_path] + [Path(p) for p in (args.report, args.png) if p]
    _check_outputs([mesh_path, planes_path], outputs)

    t0 = time.perf_counter()
    planes = planemesh.read_planes(planes_path)
    if len(planes) == 0:
        raise _BadInput(f"{planes_path}: planes: the file lists no planes")
    mesh = planemesh.load_mesh(mesh_path)
    config = planemesh.RefineConfig(
        voxel_size=args.voxel,
        grid_spacing=args.grid_spacing,
        max_distance=args.max_distance,
        strict=args.strict,
        progress=not args.quiet,
    )
    result = planemesh.refine(mesh, planes, config=config)
    colors = None
    if mesh.vertex_colors is not None:
        colors = mesh.vertex_colors[result.attribute_source]
    planemesh.save_mesh(out_path, result.vertices, result.faces, vertex_colors=colors)
    if args.report:
        doc = result.report()
        doc["input"] = {"mesh": str(mesh_path), "planes": str(planes_path)}
        doc["output"] = str(out_path)
        atomic_write(args.report, lambda fh: fh.write(json.dumps(doc, indent=1).encode("utf-8")))
    if args.png:
        from planemesh.render import write_png

        write_png(args.png, result.preview((mesh.vertices, mesh.faces)))
    unmatched = [int(pid) for pid, n in zip(result.plane_ids, result.assigned_counts) if n == 0]
    if unmatched:
        logging.getLogger("planemesh").warning("planes with no vertices assigned: %s", unmatched)
    if not args.quiet:
        s = result.summary()
        red = 100.0 * (1 - s["planar_vertices_after"] / max(s["planar_vertices_before"], 1))
        print(f"{mesh_path} -> {out_path}")
        print(f"  vertices        {s['vertices_before']:>10,} -> {s['vertices_after']:,}")
        print(f"  faces           {s['faces_before']:>10,} -> {s['faces_after']:,}")
        left = s["planar_vertices_unrefined"]
        note = f"; {left:,} left unrefined in skipped or small patches" if left else ""
        print(
            f"  planar vertices {s['planar_vertices_before']:>10,} -> {s['planar_vertices_after']:,} (-{red:.1f}%){note}"
        )
        print(
            f"  patches         {s['patches_refined']} refined, {s['patches_skipped']} skipped"
            f" (voxel {s['voxel_size']:.4g})"
        )
        print(f"  seconds         {time.perf_counter() - t0:.2f}")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        import planemesh

        print(f"planemesh {planemesh.__version__}")
        return EXIT_OK
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    level = (
        logging.INFO
        if getattr(args, "verbose", False)
        else (logging.ERROR if getattr(args, "quiet", False) else logging.WARNING)
    )
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("planemesh: %(levelname)s: %(message)s"))
    lib_log = logging.getLogger("planemesh")
    saved = (lib_log.handlers[:], lib_log.level, lib_log.propagate)
    lib_log.handlers[:] = [handler]
    lib_log.setLevel(level)
    lib_log.propagate = False
    try:
        return _run(args)
    finally:  # leave the process's logging as it was (main() is also called in-process)
        lib_log.handlers[:], lib_log.level, lib_log.propagate = saved[0], saved[1], saved[2]


def _run(args) -> int:
    from planemesh.errors import PlaneMeshError

    try:
        if args.command == "refine":
            return _cmd_refine(args)
    except (_BadInput, PlaneMeshError) as exc:
        if getattr(args, "verbose", False):
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"planemesh {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("planemesh: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # unexpected: short message unless -v
        if getattr(args, "verbose", False):
            raise
        print(
            f"planemesh {args.command}: internal error: {type(exc).__name__}: {exc} (run with -v for details)",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
