"""``planemesh`` command line: thin front end over the planemesh API.

Exit codes: 0 success, 2 bad input (one line on stderr naming the file and the
field; no output file is written), 1 unexpected failure, 130 interrupted.
Defaults are read from the library's config dataclasses, never restated here.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path

from .batch_cmd import add_batch, cmd_batch
from .common import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    BadInput,
    Parser,
    RaisingParser,
    add_common_options,
    at_least_one,
    check_outputs,
    commit,
    default_of,
    entrypoint,
    fraction,
    non_negative,
    positive,
    run_command,
    write_json,
)
from .evaluate_cmd import add_evaluate, cmd_evaluate
from .view_cmd import add_view, cmd_view

__all__ = ["main", "build_parser", "execute"]


def _add_refine(sub) -> None:
    from planemesh import RefineConfig

    r = sub.add_parser(
        "refine",
        help="re-triangulate the planar regions of a mesh",
        description="Assign vertices to the planes of planes.json (or to planes detected on the mesh), "
        "replace each planar patch by a flat constrained-Delaunay triangulation stitched back by vertex id, "
        "write the mesh.",
    )
    r.add_argument("mesh", help="input mesh (PLY, OBJ, OFF, GLB, STL)")
    r.add_argument(
        "planes",
        nargs="?",
        help="planes.json (format gsplane.planes v1); without it planes are detected first (planemesh detect defaults)",
    )
    r.add_argument("-o", "--output", help="output mesh (default: <mesh>_refined<suffix>)")
    r.add_argument(
        "--voxel-size",
        type=positive,
        metavar="D",
        help="voxel size δ of the assignment rule (default: planes.json voxel_size, else the median edge length)",
    )
    r.add_argument(
        "--grid-spacing",
        type=non_negative,
        metavar="S",
        help="interior grid spacing; 0 = no interior points (default: per patch max(10δ, sqrt(area)/8))",
    )
    r.add_argument(
        "--grid-grading",
        type=non_negative,
        metavar="R",
        default=default_of(RefineConfig, "grid_grading"),
        help="graded points between plane borders and the grid, cells near a border down to its spacing + R x the "
        "distance (never below 2δ): no fans of slivers, some more vertices (default: %(default)s; 0 = the plain grid, "
        "the paper's)",
    )
    r.add_argument(
        "--open-boundary-tolerance-factor",
        type=non_negative,
        metavar="F",
        default=default_of(RefineConfig, "open_boundary_tolerance_factor"),
        help="straighten open (hole, border) boundaries of planes within F x δ; 0 keeps every boundary vertex "
        "(default: %(default)s)",
    )
    r.add_argument(
        "--max-distance",
        type=positive,
        metavar="T",
        help="largest vertex-to-plane distance for assignment (default: from the noise)",
    )
    r.add_argument(
        "--workers",
        type=at_least_one,
        metavar="N",
        help="processes for the patches (default: one per core, at most 8, for meshes of 1M faces or more)",
    )
    _add_switch(
        r,
        "concise_seams",
        "remove the vertices where planes meet each other or the rest by constrained collapses (creases onto the "
        "planes' line, borders within one voxel of the input; --no-concise-seams keeps every one, and runs faster)",
    )
    _add_switch(
        r,
        "merge_seams",
        "merge the seams where refined patches of one plane meet (tiles, repaired parts)",
    )
    r.add_argument(
        "--simplify-rest",
        type=fraction,
        metavar="RATIO",
        help="also decimate the non-planar rest to RATIO of its faces (MeshLab quadric edge collapse; planes and "
        "their seams locked; needs pymeshlab: pip install 'gsplane[simplify]')",
    )
    r.add_argument(
        "--keep-open-borders",
        action="store_true",
        help="with --simplify-rest: leave the open borders of the rest (the scan's edge, holes) as they are",
    )
    _add_switch(r, "snap_creases", "move the vertices between two planes onto the planes' common line")
    _add_switch(
        r, "snap_flaps", "move the small curled flaps along open borders next to a plane (a scan's ragged edge) onto it"
    )
    r.add_argument("--report", metavar="JSON", help="write a per-patch report")
    r.add_argument("--png", metavar="PNG", help="write a before/after picture (planes coloured, wireframe)")
    r.add_argument("--save-planes", metavar="JSON", help="with detection: also write the detected planes.json")
    r.add_argument("--strict", action="store_true", help="fail if any patch cannot be refined")
    add_common_options(r)


def _add_switch(parser, field: str, help: str) -> None:
    """``--FIELD`` / ``--no-FIELD`` for the boolean ``RefineConfig`` field ``field``, its default from the
    dataclass."""
    from planemesh import RefineConfig

    default = default_of(RefineConfig, field)
    parser.add_argument(
        "--" + field.replace("_", "-"),
        action=argparse.BooleanOptionalAction,
        default=default,
        help=f"{help} (default: {'on' if default else 'off'})",
    )


def _add_detect(sub) -> None:
    from planemesh import DetectConfig

    d = sub.add_parser(
        "detect",
        help="find the planes of a mesh and write planes.json",
        description="Region growing over mesh faces (smoothed normals + distance to the fitted plane), merging "
        "of coplanar neighbours, minimum area; marks supportive planes (objects standing on them).",
    )
    d.add_argument("mesh", help="input mesh (PLY, OBJ, OFF, GLB, STL)")
    d.add_argument("-o", "--output", help="planes.json to write (default: <mesh>.planes.json)")
    d.add_argument(
        "--angle-deg",
        type=positive,
        default=default_of(DetectConfig, "angle_deg"),
        metavar="DEG",
        help="largest normal deviation in a plane (default: %(default)s)",
    )
    d.add_argument(
        "--max-distance", type=positive, metavar="T", help="largest vertex distance to its plane (3 x median edge)"
    )
    d.add_argument(
        "--min-area",
        type=non_negative,
        metavar="A",
        help="smallest plane area kept, in square mesh units (default: "
        f"{default_of(DetectConfig, 'min_area_fraction'):g} x the squared scene size, whatever the units)",
    )
    d.add_argument(
        "--up",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="gravity-up direction (default: inferred from planes with objects on them)",
    )
    d.add_argument("--png", metavar="PNG", help="write a picture of the planes found")
    add_common_options(d)


def _add_support_correct(sub) -> None:
    from planemesh.support import SupportConfig
    from planemesh.support.types import EXTENTS

    s = sub.add_parser(
        "support-correct",
        help="complete supportive planes (tables, floors), detach the objects on them and seal them",
        description="Supportive Plane Correction (GSPlane Sec. 3.4): refine, then for each supportive plane fill the "
        "voids under the objects standing on it, grow its outline to the chosen extent across open edges and object "
        "contacts, detach each object into its own mesh and seal its contact loop with a cap on the plane.  Writes "
        "OUTDIR/scene.glb (named nodes), scene.ply, objects/object_K.ply and report.json.",
    )
    s.add_argument("mesh", help="input mesh (PLY, OBJ, OFF, GLB, STL)")
    s.add_argument("planes", nargs="?", help="planes.json; without it planes are detected first")
    s.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    s.add_argument(
        "--planes",
        dest="plane_ids",
        default="auto",
        metavar="IDS|auto",
        help="comma-separated plane ids to correct, or auto (planes marked supportive, horizontal, facing up, "
        "with objects standing on them; default)",
    )
    s.add_argument(
        "--extent",
        choices=list(EXTENTS),
        default=default_of(SupportConfig, "extent"),
        help="outline of a completed plane: the patch's outer loop, its convex hull or its minimum enclosing "
        "rectangle; it only grows across open edges and object contacts (default: %(default)s)",
    )
    s.add_argument("--grid-spacing", type=non_negative, metavar="S", help="grid spacing of the completed planes")
    s.add_argument("--voxel-size", type=positive, metavar="D", help="voxel size δ (as for refine)")
    s.add_argument(
        "--up", type=float, nargs=3, metavar=("X", "Y", "Z"), help="gravity up for auto mode (default: inferred)"
    )
    add_common_options(s)


def _add_export_planes(sub) -> None:
    x = sub.add_parser(
        "export-planes",
        help="write the planes-only mesh (one colour per plane), as the planar protocol needs",
        description="Faces whose three vertices lie within --tol of a plane, split per plane (no face spans two "
        "planes, no vertex is shared between planes), each plane in its own colour.",
    )
    x.add_argument("mesh", help="input mesh")
    x.add_argument("planes", help="planes.json")
    x.add_argument("-o", "--output", required=True, help="output mesh (PLY keeps the colours)")
    x.add_argument("--tol", type=positive, default=1e-6, metavar="T", help="face-to-plane tolerance (1e-6)")
    add_common_options(x)


def build_parser(parser_class=Parser) -> argparse.ArgumentParser:
    parser = parser_class(
        prog="planemesh",
        description="Clean, flat, light planar regions on any triangle mesh (GSPlane mesh layout refinement).",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (_add_refine, _add_detect, add_evaluate, _add_support_correct, _add_export_planes, add_batch, add_view):
        add(sub)
    return parser


def _mesh_output(path: Path) -> Path:
    from planemesh.io import MESH_SUFFIXES

    if path.suffix.lower() not in MESH_SUFFIXES:
        raise BadInput(f"{path}: unsupported output format {path.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    return path


def _up_direction(up) -> tuple | None:
    """``--up`` as a tuple (None when not given); a zero or non-finite direction is bad input."""
    if up is None:
        return None
    if not (all(math.isfinite(x) for x in up) and any(up)):
        raise BadInput(f"--up: expected a finite non-zero direction, got {up}")
    return tuple(up)


def _mesh_and_planes(mesh_path: Path, planes_path: Path | None, *, quiet: bool):
    """Read the planes (checked first: a cheap file) and the mesh; detect planes when there is no file."""
    import planemesh

    if planes_path is not None:
        planes = planemesh.read_planes(planes_path)
        if len(planes) == 0:
            raise BadInput(f"{planes_path}: planes: the file lists no planes")
    mesh = planemesh.load_mesh(mesh_path)
    if planes_path is None:
        planes = planemesh.detect_planes(mesh, run=planemesh.RunOptions(progress=not quiet)).planes
        if len(planes) == 0:
            raise BadInput(f"{mesh_path}: no planes detected (try planemesh detect with a smaller --min-area)")
    return mesh, planes


def _cmd_refine(args) -> int:
    import planemesh
    from planemesh.io import OutputSet

    mesh_path = Path(args.mesh)
    planes_path = Path(args.planes) if args.planes else None
    out_path = _mesh_output(
        Path(args.output) if args.output else mesh_path.with_name(f"{mesh_path.stem}_refined{mesh_path.suffix}")
    )
    if args.save_planes and planes_path is not None:
        raise BadInput("--save-planes: only with plane detection (no planes.json given)")
    if args.keep_open_borders and not args.simplify_rest:
        raise BadInput("--keep-open-borders: only with --simplify-rest")
    outputs = [out_path] + [Path(p) for p in (args.report, args.png, args.save_planes) if p]
    check_outputs([mesh_path] + ([planes_path] if planes_path else []), outputs)

    t0 = time.perf_counter()
    with OutputSet() as outs:
        staged = {p: outs.path(p) for p in outputs}
        mesh, planes = _mesh_and_planes(mesh_path, planes_path, quiet=args.quiet)
        if planes_path is None and not args.quiet:
            print(f"detected {len(planes)} planes ({sum(p.supportive for p in planes)} supportive)")
        config = planemesh.RefineConfig(
            voxel_size=args.voxel_size,
            grid_spacing=args.grid_spacing,
            grid_grading=args.grid_grading,
            max_distance=args.max_distance,
            open_boundary_tolerance_factor=args.open_boundary_tolerance_factor,
            merge_seams=args.merge_seams,
            concise_seams=args.concise_seams,
            snap_creases=args.snap_creases,
            snap_flaps=args.snap_flaps,
        )
        run = planemesh.RunOptions(workers=args.workers, strict=args.strict, progress=not args.quiet)
        result = planemesh.refine(mesh, planes, config=config, run=run)
        if args.simplify_rest:
            from planemesh.refine.simplify import simplify_rest

            result = simplify_rest(result, args.simplify_rest, keep_open_borders=args.keep_open_borders)
        colors = None if mesh.vertex_colors is None else mesh.vertex_colors[result.attribute_source]
        planemesh.save_mesh(staged[out_path], result.vertices, result.faces, vertex_colors=colors)
        if args.save_planes:
            planemesh.write_planes(planes, staged[Path(args.save_planes)])
        if args.report:
            from planemesh.intersections import self_intersecting_count

            doc = result.report()
            doc["summary"]["self_intersecting_faces"] = {
                "input": self_intersecting_count(mesh.vertices, mesh.faces),
                "output": self_intersecting_count(result.vertices, result.faces),
            }
            doc["input"] = {"mesh": str(mesh_path), "planes": str(planes_path) if planes_path else "detected"}
            doc["output"] = str(out_path)
            write_json(staged[Path(args.report)], doc)
        if args.png:
            from planemesh.render import write_png

            write_png(staged[Path(args.png)], result.preview((mesh.vertices, mesh.faces)))
        commit(outs)
    unmatched = [int(pid) for pid, n in zip(result.plane_ids, result.assigned_counts) if n == 0]
    if unmatched:
        logging.getLogger("planemesh").warning("planes with no vertices assigned: %s", unmatched)
    if not args.quiet:
        _print_refine_summary(result, mesh_path, out_path, t0)
    return EXIT_OK


def _depth_law(q: dict) -> str:
    """A depth sensor model (``DepthQuantisation.as_dict``) in words: its steps and its noise."""
    noise = f", noise {q['noise_steps']:.2f} steps" if q.get("noise_steps") else ""
    return f"steps of {q['a']:.3g} z^{q['power']:.2f}{noise}"


def _print_refine_summary(result, mesh_path, out_path, t0) -> None:
    s = result.summary()
    red = 100.0 * (1 - s["planar_vertices_after"] / max(s["planar_vertices_before"], 1))
    left = s["planar_vertices_unrefined"]
    note = f"; {left:,} left unrefined in skipped or small patches" if left else ""
    print(f"{mesh_path} -> {out_path}")
    print(f"  vertices        {s['vertices_before']:>10,} -> {s['vertices_after']:,}")
    print(f"  faces           {s['faces_before']:>10,} -> {s['faces_after']:,}")
    print(f"  planar vertices {s['planar_vertices_before']:>10,} -> {s['planar_vertices_after']:,} (-{red:.1f}%){note}")
    print(
        f"  patches         {s['patches_refined']} refined, {s['patches_skipped']} skipped (voxel {s['voxel_size']:.4g})"
    )
    if s.get("depth_frame"):
        print(
            f"  depth frame     {_depth_law(s['depth_frame'])}: tolerances follow the depth, vertices moved along their rays"
        )
    print(f"  seconds         {time.perf_counter() - t0:.2f}")


def _cmd_detect(args) -> int:
    import planemesh
    from planemesh.io import OutputSet

    mesh_path = Path(args.mesh)
    out_path = Path(args.output) if args.output else mesh_path.with_name(f"{mesh_path.stem}.planes.json")
    if not args.output and out_path.exists():
        raise BadInput(f"{out_path}: exists (the default output); pass -o to write it there anyway, or elsewhere")
    outputs = [out_path] + ([Path(args.png)] if args.png else [])
    check_outputs([mesh_path], outputs)
    up = _up_direction(args.up)
    t0 = time.perf_counter()
    with OutputSet() as outs:
        staged = {p: outs.path(p) for p in outputs}
        mesh = planemesh.load_mesh(mesh_path)
        config = planemesh.DetectConfig(
            angle_deg=args.angle_deg,
            max_distance=args.max_distance,
            min_area=args.min_area,
            up=up,
        )
        found = planemesh.detect_planes(mesh, config=config, run=planemesh.RunOptions(progress=not args.quiet))
        planemesh.write_planes(found.planes, staged[out_path])
        if args.png:
            from planemesh.render import plane_colors, render_meshes, write_png

            img = render_meshes([(mesh.vertices, mesh.faces)], face_colors=[plane_colors(found.face_plane)])
            write_png(staged[Path(args.png)], img)
        commit(outs)
    if not args.quiet:
        print(f"{mesh_path} -> {out_path}: {len(found.planes)} planes in {time.perf_counter() - t0:.2f} s")
        if found.up is not None:
            print(f"  up ({', '.join(f'{x:+.3f}' for x in found.up)}) from {found.extra.get('up_from', 'the planes')}")
        if found.extra.get("depth_quantisation"):
            print(
                f"  a depth frame: {_depth_law(found.extra['depth_quantisation'])} (noisy geometry searched on points)"
            )
        for p, reg in zip(found.planes, found.regions):
            flag = "  supportive" if p.supportive else ""
            n = ", ".join(f"{x:+.3f}" for x in p.normal)
            print(f"  {p.id:>3} {p.label:<10} normal ({n}) offset {p.offset:+.4f} area {reg.area:.3f}{flag}")
    return EXIT_OK


def _parse_ids(text: str):
    if text.strip().lower() == "auto":
        return "auto"
    try:
        ids = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise BadInput(f"--planes: expected comma-separated integer plane ids or auto, got {text!r}") from None
    if not ids:
        raise BadInput(f"--planes: expected comma-separated integer plane ids or auto, got {text!r}")
    return ids


def _cmd_support_correct(args) -> int:
    import planemesh
    from planemesh.support import SupportConfig, support_correct

    mesh_path = Path(args.mesh)
    planes_path = Path(args.planes) if args.planes else None
    outdir = Path(args.output)
    if outdir.exists() and not outdir.is_dir():
        raise BadInput(f"{outdir}: exists and is not a folder")
    out_root = outdir.resolve()
    for inp in [mesh_path] + ([planes_path] if planes_path else []):
        rp = inp.resolve()
        if (rp.parent == out_root and rp.name in ("scene.glb", "scene.ply", "report.json")) or (
            rp.parent == out_root / "objects"
        ):
            raise BadInput(f"{inp}: refusing to overwrite an input file (choose another OUTDIR)")
    ids = _parse_ids(args.plane_ids)
    up = _up_direction(args.up)
    t0 = time.perf_counter()
    mesh, planes = _mesh_and_planes(mesh_path, planes_path, quiet=args.quiet)
    config = SupportConfig(
        extent=args.extent,
        refine=planemesh.RefineConfig(
            voxel_size=args.voxel_size, grid_spacing=args.grid_spacing, concise_seams=False, far_range=False
        ),
        up=up,
    )
    where = planes_path or mesh_path
    try:
        result = support_correct(
            mesh, planes, plane_ids=ids, config=config, run=planemesh.RunOptions(progress=not args.quiet)
        )
    except planemesh.PlaneMeshError as exc:
        raise BadInput(f"{where}: {exc}") from None
    result.write(outdir, commit=commit)
    if not args.quiet:
        print(f"{mesh_path} -> {outdir}/ in {time.perf_counter() - t0:.2f} s")
        for r in result.plane_reports:
            print(
                f"  plane {r.plane_id:>3} {r.label or '':<10} area {r.area_before:.4g} -> {r.area_after:.4g}"
                f"  objects {', '.join(map(str, r.objects)) or '-'}"
            )
        for o in result.objects:
            state = "closed" if o.closed else ("sealed" if not o.unsealed else "open: " + "; ".join(o.unsealed))
            print(f"  object_{o.index:<3} on plane {o.plane_id:>3}  footprint {o.footprint_area:.4g}  {state}")
    return EXIT_OK


def _cmd_export_planes(args) -> int:
    import planemesh
    from planemesh.metrics import face_plane_labels, planes_only_mesh

    out = _mesh_output(Path(args.output))
    check_outputs([Path(args.mesh), Path(args.planes)], [out])
    planes = planemesh.read_planes(args.planes)
    mesh = planemesh.load_mesh(args.mesh)
    labels = face_plane_labels(mesh.vertices, mesh.faces, planes, tol=args.tol)
    v, f, colors, _ = planes_only_mesh(mesh.vertices, mesh.faces, labels)
    if len(f) == 0:
        raise BadInput(f"{args.mesh}: no face lies within {args.tol:g} of any plane of {args.planes}")
    planemesh.save_mesh(out, v, f, vertex_colors=colors)  # one file, written atomically
    if not args.quiet:
        n = len(set(labels[labels >= 0].tolist()))
        print(f"{args.mesh} -> {out}: {len(f):,} faces on {n} planes")
    return EXIT_OK


_COMMANDS = {
    "refine": _cmd_refine,
    "detect": _cmd_detect,
    "evaluate": cmd_evaluate,
    "export-planes": _cmd_export_planes,
    "support-correct": _cmd_support_correct,
    "batch": cmd_batch,
    "view": cmd_view,
}


def execute(argv: list[str]) -> int:
    """Run one ``planemesh`` command in this process as the command line runs it, but raising instead of
    printing: :class:`~gsplane_cli.common.BadInput` (a bad flag too) or a ``PlaneMeshError`` for bad input,
    anything else as it comes.  :mod:`planemesh.batch` runs its steps through it; logging is the caller's."""
    args = build_parser(RaisingParser).parse_args(argv)
    if args.command in (None, "batch", "view"):
        steps = ", ".join(c for c in _COMMANDS if c not in ("batch", "view"))
        raise BadInput(f"expected one of {steps}, got {args.command}")
    return _COMMANDS[args.command](args)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        import planemesh
        from planemesh.native import kernels_status

        print(f"planemesh {planemesh.__version__}; {kernels_status()}")
        return EXIT_OK
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    return run_command("planemesh", args, _COMMANDS, ("planemesh",))


def run() -> None:
    """The ``planemesh`` console script."""
    entrypoint(main)


if __name__ == "__main__":
    run()
