"""One scene of a batch: its steps checked once, its content key, and the task a worker runs.

The steps are the ``planemesh`` commands themselves, run in the worker's process through
:func:`gsplane_cli.planemesh_cmd.execute` with the flags a user gives for each (``--refine-args``
and so on), so a batch writes what the single commands write.  A scene's outputs are made in a
staging folder under ``OUTDIR/.staging`` and renamed into ``OUTDIR/<name>`` only when every step
succeeded: a failed scene leaves nothing, a worker that dies leaves only a staging folder that the
batch removes at its end.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shlex
import shutil
import time
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

from ..errors import PlaneMeshError
from .manifest import Scene

__all__ = [
    "STEPS",
    "FIGURES",
    "Plan",
    "BatchError",
    "make_plan",
    "file_digest",
    "scene_key",
    "finished_row",
    "run_scene",
]
__all__ += ["empty_row", "STAGING", "ROW_FILE"]

STEPS = ("detect", "refine", "support-correct", "evaluate")
STAGING = ".staging"
ROW_FILE = "batch.json"  # the scene's summary row, next to its outputs: what --resume reads
# the options a batch sets itself in each step (its outputs), by argparse destination
_OWNED = {
    "detect": ("output", "png"),
    "refine": ("output", "report", "png", "save_planes"),
    "support-correct": ("output",),
    "evaluate": ("json", "gt_planes", "pred_planes"),
}
# placeholders that make a step's flags parse on their own (positionals and required options)
_PLACEHOLDERS = {
    "detect": ["in.ply", "-o", "\0"],
    "refine": ["in.ply", "planes.json", "-o", "\0.ply"],
    "support-correct": ["in.ply", "planes.json", "-o", "\0"],
    "evaluate": ["pred.ply", "gt.ply"],
}


class BatchError(PlaneMeshError, ValueError):
    """A batch's settings are wrong (steps, step flags, output folder): nothing was run."""


@dataclass(frozen=True)
class Plan:
    """What every scene runs: the steps in data-flow order and each step's own flags."""

    steps: tuple[str, ...]
    args: tuple[tuple[str, tuple[str, ...]], ...] = ()
    png: bool = False
    version: str = ""

    def flags(self, step: str) -> list[str]:
        return list(dict(self.args).get(step, ()))


def make_plan(steps, step_args: dict | None = None, *, png: bool = False) -> Plan:
    """Check the steps and their flags once, before any scene runs (:class:`BatchError`).

    ``steps``: names of :data:`STEPS` (a list, or one comma-separated string), run in data-flow order.
    ``step_args``: per step, its command's flags as one shell-quoted string or a list of words; the flags
    that name outputs are the batch's own and refused.
    """
    from .. import __version__

    names = [s.strip() for s in steps.split(",")] if isinstance(steps, str) else [str(s).strip() for s in steps]
    names = [s for s in names if s]
    if not names:
        raise BatchError(f"--steps: expected some of {', '.join(STEPS)}, got none")
    for s in names:
        if s not in STEPS:
            raise BatchError(f"--steps: unknown step {s!r} (known: {', '.join(STEPS)})")
        if names.count(s) > 1:
            raise BatchError(f"--steps: {s!r} given twice")
    ordered = tuple(s for s in STEPS if s in names)
    parsed = []
    for step, words in (step_args or {}).items():
        if step not in STEPS:
            raise BatchError(f"step flags: unknown step {step!r} (known: {', '.join(STEPS)})")
        words = _words(step, words)
        if words and step not in ordered:
            raise BatchError(f"--{_flag(step)}-args: given, but {step} is not one of --steps {','.join(ordered)}")
        _check_flags(step, words)
        if words:
            parsed.append((step, tuple(words)))
    return Plan(ordered, tuple(sorted(parsed)), bool(png), __version__)


def _flag(step: str) -> str:
    return "support" if step == "support-correct" else step


def _words(step: str, words) -> list[str]:
    if words is None:
        return []
    if isinstance(words, str):
        try:
            return shlex.split(words)
        except ValueError as exc:
            raise BatchError(f"--{_flag(step)}-args: {exc}") from None
    return [str(w) for w in words]


def _check_flags(step: str, words: list[str]) -> None:
    """Parse ``words`` with the step's own command-line parser; refuse the flags the batch sets."""
    from gsplane_cli.common import BadInput, RaisingParser
    from gsplane_cli.planemesh_cmd import build_parser

    base = [step, *_PLACEHOLDERS[step]]
    try:
        plain = build_parser(RaisingParser).parse_args(base)
        given = build_parser(RaisingParser).parse_args(base + words)
    except BadInput as exc:
        raise BatchError(f"--{_flag(step)}-args: {exc}") from None
    for dest in _OWNED[step]:
        if getattr(given, dest) != getattr(plain, dest):
            raise BatchError(f"--{_flag(step)}-args: the batch names the outputs itself; remove the {dest} option")


def file_digest(path: str) -> str:
    """The SHA-256 of a file's content, read in 1 MiB blocks (the file is never held whole)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _companions(planes_json: str) -> list[str]:
    """The existing files a planes.json's planes name as ``points_file`` (their points are part of the input)."""
    try:
        with open(planes_json, "rb") as fh:
            doc = json.loads(fh.read(64 << 20))
        names = {
            p["points_file"] for p in doc["planes"] if isinstance(p, dict) and isinstance(p.get("points_file"), str)
        }
    except (OSError, ValueError, KeyError, TypeError):  # unreadable: the scene fails on it, its bytes are hashed
        return []
    base = Path(planes_json).parent
    return [str(base / n) for n in sorted(names) if (base / n).is_file()]


def scene_key(scene: Scene, plan: Plan) -> str:
    """The content key of a scene's work: its input files' contents by role (a planes.json with the ``.npz``
    files of its points), the steps, their flags and the planemesh version (not the paths: a moved dataset is
    the same work)."""
    inputs = {}
    for role, p in sorted(scene.inputs().items()):
        inputs[role] = file_digest(p)
        if role in ("planes", "gt_planes"):
            for q in _companions(p):
                inputs[f"{role}:{Path(q).name}"] = file_digest(q)
    doc = {
        "inputs": inputs,
        "steps": list(plan.steps),
        "args": [[s, list(w)] for s, w in plan.args],
        "png": plan.png,
        "version": plan.version,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def finished_row(out: str | os.PathLike, scene: Scene, key: str) -> dict | None:
    """The recorded row of a scene already done with this key and all its outputs present, else None."""
    folder = Path(out) / scene.name
    try:
        row = json.loads((folder / ROW_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(row, dict) or row.get("status") != "ok" or row.get("key") != key:
        return None
    if not all((folder / p).is_file() for p in row.get("outputs", [])):
        return None
    return row


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record) -> None:
        self.lines.append(record.getMessage().splitlines()[0] if record.getMessage() else record.levelname)


def _worker_address() -> str | None:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):  # not in a Dask worker (a direct call)
        return None


def run_scene(scene: Scene, out: str, plan: Plan, key: str) -> dict:
    """Run ``plan``'s steps on one scene into ``out/<name>`` (staged, then renamed into place) and return its
    summary row; a failing step fails the scene (its one-line error in the row) and leaves nothing."""
    from gsplane_cli.common import BadInput

    t0 = time.perf_counter()
    out = Path(out)
    stage = out / STAGING / f"{scene.name}.{uuid.uuid4().hex[:12]}"
    row = empty_row(scene.name, "failed")
    row.update(worker=_worker_address(), key=key)
    logger = logging.getLogger("planemesh")
    held = _Records()
    saved = (logger.handlers[:], logger.level, logger.propagate)
    logger.handlers[:], logger.propagate = [held], False
    logger.setLevel(logging.WARNING)
    step = "setup"
    try:
        stage.mkdir(parents=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for name, argv in _commands(scene, plan, stage):
                step = name  # named in the error of a failing step
                if argv is not None:
                    _execute(argv)
        row.update(_figures(stage))
        row["steps"] = list(plan.steps)
        row["outputs"] = sorted(str(p.relative_to(stage)) for p in stage.rglob("*") if p.is_file())
        row.update(status="ok", warnings=held.lines, seconds=round(time.perf_counter() - t0, 3))
        (stage / ROW_FILE).write_text(json.dumps(row, indent=1), encoding="utf-8")
        _swap_into_place(stage, out / scene.name)
    except (BadInput, PlaneMeshError) as exc:
        row["error"] = f"{step}: {_first_line(exc)}"
    except MemoryError:
        row["error"] = f"{step}: out of memory"
    except Exception as exc:  # an unexpected failure of one scene must not stop the others
        row["error"] = f"{step}: internal error: {type(exc).__name__}: {_first_line(exc)}"
    finally:
        logger.handlers[:], logger.level, logger.propagate = saved
        if row["status"] != "ok":
            shutil.rmtree(stage, ignore_errors=True)
            row.update(warnings=held.lines, seconds=round(time.perf_counter() - t0, 3))
    return row


def empty_row(name: str, status: str, error: str | None = None) -> dict:
    """A summary row with every field, the figures None (a failed scene's, before what it tells is added)."""
    row = {"name": name, "status": status, "error": error, "seconds": None, "worker": None, "key": None}
    row.update(dict.fromkeys(FIGURES))
    row.update(steps=[], outputs=[], warnings=[])
    return row


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _execute(argv: list[str]) -> None:
    from gsplane_cli.planemesh_cmd import execute

    execute(argv)


def _commands(scene: Scene, plan: Plan, stage: Path):
    """``(step, argv)`` of each step in order (argv None: nothing to run for this scene, e.g. evaluate
    without a GT); later steps read what earlier ones wrote into ``stage``."""
    mesh, planes = scene.mesh, scene.planes
    quiet = ["-q"]
    if "detect" in plan.steps:
        argv = ["detect", mesh, "-o", str(stage / "planes.json"), *quiet, *plan.flags("detect")]
        if plan.png:
            argv += ["--png", str(stage / "planes.png")]
        yield "detect", argv
        planes = str(stage / "planes.json")
    refined = None
    if "refine" in plan.steps:
        refined = str(stage / "refined.ply")
        argv = ["refine", mesh, *([planes] if planes else []), "-o", refined, "--report", str(stage / "report.json")]
        if planes is None:  # detected by refine itself, as the single command does; kept for the later steps
            argv += ["--save-planes", str(stage / "planes.json")]
            planes = str(stage / "planes.json")
        if plan.png:
            argv += ["--png", str(stage / "refined.png")]
        yield "refine", argv + quiet + plan.flags("refine")
    if "support-correct" in plan.steps:
        argv = ["support-correct", mesh, *([planes] if planes else []), "-o", str(stage / "support")]
        yield "support-correct", argv + quiet + plan.flags("support-correct")
    if "evaluate" in plan.steps:
        if scene.gt is None:
            yield "evaluate", None
            return
        argv = ["evaluate", refined or mesh, scene.gt, "--json", str(stage / "evaluate.json")]
        if scene.gt_planes:
            argv += ["--gt-planes", scene.gt_planes]
            if planes:
                argv += ["--pred-planes", planes]
        yield "evaluate", argv + quiet + plan.flags("evaluate")


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


FIGURES = (
    "planes",
    "vertices_before",
    "vertices_after",
    "faces_before",
    "faces_after",
    "planar_vertices_before",
    "planar_vertices_after",
    "patches_refined",
    "patches_skipped",
    "objects",
    "fscore@5cm",
    "fscore@2cm",
)


def _figures(stage: Path) -> dict:
    """The scene's key figures, read from what its steps wrote (None where a step did not run)."""
    fig = dict.fromkeys(FIGURES)
    planes = _read(stage / "planes.json")
    report = _read(stage / "report.json")
    summary = report.get("summary", {})
    for k in FIGURES[1:9]:
        fig[k] = summary.get(k)
    if planes:
        fig["planes"] = len(planes.get("planes", []))
    elif report:
        fig["planes"] = len(report.get("planes", []))
    support = _read(stage / "support" / "report.json")
    if support:
        fig["objects"] = len(support.get("objects", []))
    scene = _read(stage / "evaluate.json").get("scene", {})
    for k in ("fscore@5cm", "fscore@2cm"):
        fig[k] = scene.get(k)
    return fig


def _swap_into_place(stage: Path, target: Path) -> None:
    """Rename the finished staging folder to ``target``; an older ``target`` (a redo) is moved aside first and
    removed after."""
    old = None
    if target.exists():
        old = stage.with_name(stage.name + ".old")
        os.replace(target, old)
    os.replace(stage, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
