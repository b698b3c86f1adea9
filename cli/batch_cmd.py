"""``planemesh batch``: the planemesh commands over a dataset of scenes, on Dask distributed.

Exit codes: 0 every scene ok (or skipped by ``--resume``), 3 some scenes failed (the summary names
them), 2 a bad manifest or bad settings (nothing run), 130 interrupted (the summary holds the scenes
done; ``--resume`` finishes the rest).
"""

from __future__ import annotations

import sys
from pathlib import Path

from .common import EXIT_OK, add_common_options, at_least_one

__all__ = ["add_batch", "cmd_batch", "EXIT_SOME_FAILED"]

EXIT_SOME_FAILED = 3


def add_batch(sub) -> None:
    b = sub.add_parser(
        "batch",
        help="run detect / refine / support-correct / evaluate on every scene of a dataset (Dask)",
        description="Every scene of MANIFEST through the steps, each scene a Dask task: on a local cluster of "
        "--workers processes, or on any Dask scheduler (--scheduler).  Writes OUTDIR/<name>/ per scene (what "
        "the single commands write: refined.ply, report.json, planes.json, support/, evaluate.json), "
        "OUTDIR/summary.json and OUTDIR/summary.csv.  Workers read and write the files themselves: they need "
        "the file system the paths are on.",
    )
    b.add_argument(
        "manifest",
        help="a CSV with a header (name, mesh required; planes, gt, gt_planes optional; paths relative to it) or "
        "a folder with one sub-folder per scene (one mesh file, optionally planes.json, gt.<ext>, gt_planes.json)",
    )
    b.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    b.add_argument(
        "--steps",
        default="refine",
        help="comma-separated, run in this order whatever the order given: detect, refine, support-correct, "
        "evaluate (a scene without planes is detected first; evaluate needs a gt; default: %(default)s)",
    )
    for step, flag in (("detect", "detect"), ("refine", "refine"), ("support-correct", "support"), ("evaluate",) * 2):
        b.add_argument(
            f"--{flag}-args",
            metavar="FLAGS",
            default="",
            help=f"flags of planemesh {step} for every scene, one quoted string (its outputs are the batch's)",
        )
    b.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler (tcp://host:8786; dask scheduler + dask worker, dask-jobqueue, "
        "dask-kubernetes); default: a local cluster",
    )
    b.add_argument(
        "--workers", type=at_least_one, metavar="N", help="local cluster: N processes of one thread (default: cores)"
    )
    b.add_argument(
        "--resume",
        action="store_true",
        help="skip each scene whose outputs exist and whose inputs (by content) and settings are unchanged",
    )
    b.add_argument("--png", action="store_true", help="also write each scene's pictures (planes.png, refined.png)")
    add_common_options(b)


def cmd_batch(args) -> int:
    import planemesh.batch
    from planemesh.batch.summary import table

    if args.workers and args.scheduler:
        from .common import BadInput

        raise BadInput("--workers: only for the local cluster (the scheduler's workers are its own)")
    step_args = {"detect": args.detect_args, "refine": args.refine_args}
    step_args.update({"support-correct": args.support_args, "evaluate": args.evaluate_args})
    rows = planemesh.batch.run(
        Path(args.manifest),
        Path(args.output),
        steps=args.steps,
        step_args=step_args,
        scheduler=args.scheduler,
        workers=args.workers,
        resume=args.resume,
        png=args.png,
        progress=not args.quiet,
    )
    failed = [r["name"] for r in rows if r["status"] == "failed"]
    if not args.quiet:
        print(table(rows))
        print(f"summary: {Path(args.output) / 'summary.json'}, {Path(args.output) / 'summary.csv'}")
    if failed:
        shown = ", ".join(failed[:10]) + (f" and {len(failed) - 10} more" if len(failed) > 10 else "")
        print(f"planemesh batch: {len(failed)} of {len(rows)} scenes failed: {shown}", file=sys.stderr)
    return EXIT_SOME_FAILED if failed else EXIT_OK
