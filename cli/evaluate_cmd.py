"""``planemesh evaluate``: scene-wise, planar-wise and mesh-quality metrics of a mesh against a GT mesh."""

from __future__ import annotations

from pathlib import Path

from .common import EXIT_OK, BadInput, add_common_options, check_outputs, default_of, positive, write_json

__all__ = ["add_evaluate", "cmd_evaluate"]


def add_evaluate(sub) -> None:
    from planemesh.metrics import evaluate

    e = sub.add_parser(
        "evaluate",
        help="scene-wise, planar-wise and mesh-quality metrics of a mesh against a GT mesh",
        description="Scene-wise Accuracy / Completion / Precision / Recall / F-score (NeuralRecon-PlanarRecon "
        "protocol, 2 cm voxels, at 5 cm and 2 cm), planar-wise Fidelity / Accuracy / Chamfer on the top-k GT planes "
        "(AirPlanes protocol, needs --gt-planes and --pred-planes), mesh quality (counts, planar RMS, normal "
        "consistency, open / non-manifold edges, degenerate faces).",
    )
    e.add_argument("pred", help="predicted mesh")
    e.add_argument("gt", help="ground-truth mesh")
    e.add_argument("--gt-planes", metavar="JSON", help="planes.json of the GT mesh")
    e.add_argument("--pred-planes", metavar="JSON", help="planes.json of the prediction (e.g. the refined mesh's)")
    k_default = list(default_of(evaluate, "k"))
    e.add_argument("--k", type=int, nargs="+", default=k_default, help=f"top-k GT planes (default: {k_default})")
    e.add_argument(
        "--sampling",
        choices=["surface", "vertices"],
        default=default_of(evaluate, "sampling"),
        help="points for scene-wise metrics (default: %(default)s)",
    )
    e.add_argument(
        "--plane-tol",
        type=positive,
        default=default_of(evaluate, "plane_tol"),
        metavar="T",
        help="face-to-plane tolerance (default: %(default)s)",
    )
    e.add_argument("--json", metavar="JSON", help="write all metrics as JSON")
    add_common_options(e)


def cmd_evaluate(args) -> int:
    import planemesh
    from planemesh.metrics import evaluate

    if any(k <= 0 for k in args.k):
        raise BadInput(f"--k: expected positive integers, got {args.k}")
    outputs = [Path(args.json)] if args.json else []
    inputs = [Path(p) for p in (args.pred, args.gt, args.gt_planes, args.pred_planes) if p]
    check_outputs(inputs, outputs)
    gt_planes = planemesh.read_planes(args.gt_planes) if args.gt_planes else None
    pred_planes = planemesh.read_planes(args.pred_planes) if args.pred_planes else None
    pred = planemesh.load_mesh(args.pred)
    gt = planemesh.load_mesh(args.gt)
    res = evaluate(
        pred,
        gt,
        gt_planes=gt_planes,
        pred_planes=pred_planes,
        k=tuple(args.k),
        plane_tol=args.plane_tol,
        sampling=args.sampling,
    )
    res["input"] = {"pred": args.pred, "gt": args.gt, "gt_planes": args.gt_planes, "pred_planes": args.pred_planes}
    if args.json:
        write_json(args.json, res)  # one file, written atomically: nothing else to stage
    if not args.quiet:
        sc = res["scene"]
        print(f"{args.pred} vs {args.gt}")
        print(f"  scene    acc {sc['acc']:.4f}  comp {sc['comp']:.4f}  chamfer {sc['chamfer']:.4f}")
        for t in ("5cm", "2cm"):
            if f"fscore@{t}" in sc:
                print(
                    f"  @{t:<4}    prec {sc[f'prec@{t}']:.3f}  recall {sc[f'recall@{t}']:.3f}  F {sc[f'fscore@{t}']:.3f}"
                )
        for key, pm in res.get("planar", {}).items():
            print(
                f"  planar {key:<4} fidelity {pm['fidelity_cm']:.2f} cm  accuracy {pm['accuracy_cm']:.2f} cm  "
                f"chamfer {pm['chamfer_cm']:.2f} cm ({pm['n_gt_planes']} GT planes)"
            )
        for who in ("pred", "gt"):
            q = res["quality"][who]
            line = (
                f"  {who:<5}    vertices {q['vertices']:,}  faces {q['faces']:,}  open {q['open_edges']:,}  "
                f"non-manifold {q['non_manifold_edges']:,}  degenerate {q['degenerate_faces']:,}  "
                f"self-intersecting {'?' if q['self_intersecting_faces'] is None else format(q['self_intersecting_faces'], ',')}"
            )
            if "planar_rms" in q:
                line += f"  planar rms {q['planar_rms']:.4g}  normals {q['normal_consistency']:.4f}"
            print(line)
    return EXIT_OK
