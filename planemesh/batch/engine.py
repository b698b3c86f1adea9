"""Running a batch on Dask distributed: a local cluster of processes by default, any scheduler by address.

Tasks carry the scene's paths, never its mesh: a worker reads its inputs and writes its outputs, so the
client and the scheduler hold no mesh data (the workers need the same file system as the client).  A task
that fails returns its scene's row with the error; a worker that dies mid-scene has its task rescheduled
by Dask on another worker (``distributed.scheduler.allowed-failures`` times, after which the scene is
recorded as failed).  Ctrl-C cancels what is left, writes the summary of what is done and re-raises; a
later ``resume=True`` run finishes the rest.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..errors import MissingDependencyError
from ..progress import progress_bar
from .manifest import ManifestError, Scene, read_manifest
from .scene import STAGING, BatchError, empty_row, finished_row, make_plan, run_scene, scene_key
from .summary import write_summary

__all__ = ["run", "local_client"]


def _distributed():
    try:
        import distributed
    except ImportError:
        raise MissingDependencyError("planemesh batch needs Dask distributed: pip install 'gsplane[batch]'") from None
    return distributed


def local_client(workers: int | None = None):
    """A ``Client`` of its own new ``LocalCluster``: ``workers`` processes (default: one per core) of one thread,
    no dashboard; closing the client closes the cluster."""
    from ..refine.forkpool import cores

    distributed = _distributed()
    n = max(1, int(workers or cores()))
    # the worker processes start with Ctrl-C ignored (inherited): the terminal sends it to the whole process
    # group, and the client, not each worker, stops the batch
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        return distributed.Client(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
        )
    finally:
        if main:
            signal.signal(signal.SIGINT, old)


def _connect(scheduler: str):
    distributed = _distributed()
    try:
        return distributed.Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise BatchError(f"--scheduler {scheduler}: cannot connect ({str(exc).splitlines()[0]})") from None


def _check_outdir(out: Path, scenes: list[Scene], manifest) -> None:
    if out.exists() and not out.is_dir():
        raise BatchError(f"{out}: exists and is not a folder")
    root = out.resolve()
    guarded = {root / s.name for s in scenes} | {root / STAGING}
    own = {root / "summary.json", root / "summary.csv"}
    sources = [(s.name, p) for s in scenes for p in s.inputs().values()]
    if manifest is not None:
        sources.append(("manifest", str(manifest)))
    for who, p in sources:
        rp = Path(p).resolve()
        if rp in own or any(g == rp or g in rp.parents for g in guarded):
            raise BatchError(f"{p}: an input of {who} lies where the batch writes its outputs; choose another OUTDIR")


def _keys(scenes: list[Scene], plan) -> list[str]:
    with ThreadPoolExecutor(max_workers=min(4, len(scenes))) as pool:  # hashlib releases the GIL
        return list(pool.map(lambda s: scene_key(s, plan), scenes))


def run(
    manifest,
    out: str | os.PathLike,
    steps=("refine",),
    *,
    step_args: dict | None = None,
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    png: bool = False,
    progress: bool = True,
) -> list[dict]:
    """Run ``steps`` on every scene of ``manifest`` into ``out`` and return the summary rows.

    Parameters
    ----------
    manifest
        A manifest CSV or scene folder (:func:`planemesh.batch.read_manifest`), or a list of
        :class:`planemesh.batch.Scene`.
    out
        The output folder: ``out/<name>/`` per scene, ``out/summary.json`` and ``out/summary.csv``.
    steps
        Names of ``detect``, ``refine``, ``support-correct``, ``evaluate`` (or one comma-separated string),
        run in that order.
    step_args
        Per step, the flags of its command (a shell-quoted string or a list of words), e.g.
        ``{"refine": "--voxel-size 0.02 --no-concise-seams"}``.
    client
        A ``dask.distributed.Client`` to run on (left open); else ``scheduler`` (an address such as
        ``tcp://host:8786``), else a new ``LocalCluster`` of ``workers`` processes.
    resume
        Skip each scene whose outputs exist and whose inputs (by content) and settings are unchanged.
    png
        Also write the steps' pictures (``planes.png``, ``refined.png``).
    progress
        One bar over the scenes (done / failed / running).

    Raises
    ------
    ManifestError, BatchError
        A bad manifest or bad settings, before any scene runs.
    KeyboardInterrupt
        After the summary of the scenes done so far is written.
    """
    scenes = list(manifest) if isinstance(manifest, (list, tuple)) else read_manifest(manifest)
    if not scenes or not all(isinstance(s, Scene) for s in scenes):
        raise ManifestError("manifest: expected a manifest path or a non-empty list of planemesh.batch.Scene")
    plan = make_plan(steps, step_args, png=png)
    out = Path(out)
    _check_outdir(out, scenes, None if isinstance(manifest, (list, tuple)) else manifest)
    _distributed()  # a missing extra is bad input, before any hashing
    connected = _connect(scheduler) if client is None and scheduler else None  # a bad address fails first
    try:
        return _run(scenes, out, plan, client or connected, workers, resume, progress)
    finally:
        if connected is not None:
            connected.close()


def _run(scenes: list[Scene], out: Path, plan, client, workers, resume: bool, progress: bool) -> list[dict]:
    keys = _keys(scenes, plan)
    rows: dict[str, dict] = {}
    if resume:
        for s, k in zip(scenes, keys):
            done = finished_row(out, s, k)
            if done is not None:
                rows[s.name] = {**done, "status": "skipped", "error": None}
    todo = [(s, k) for s, k in zip(scenes, keys) if s.name not in rows]
    out.mkdir(parents=True, exist_ok=True)
    local = local_client(workers) if todo and client is None else None
    try:
        if todo:
            _run_on_dask(todo, out, plan, rows, client or local, progress, len(scenes))
    except KeyboardInterrupt:
        if local is not None:  # its workers are stopped: what they left half-written can go
            local.close()
            local = None
            shutil.rmtree(out / STAGING, ignore_errors=True)
        for s, k in zip(scenes, keys):  # scenes that were committed while the run was stopping
            late = None if s.name in rows else finished_row(out, s, k)
            if late is not None:
                rows[s.name] = late
        write_summary(out, [rows[s.name] for s in scenes if s.name in rows])
        raise KeyboardInterrupt(
            f"{len(rows)} of {len(scenes)} scenes done (in {out / 'summary.json'}); run again with --resume "
            "to finish the rest"
        ) from None
    finally:
        if local is not None:
            local.close()  # and the local cluster it made
    ordered = [rows[s.name] for s in scenes]
    write_summary(out, ordered)
    return ordered


def _run_on_dask(todo, out: Path, plan, rows: dict, client, progress, n_total) -> None:
    """Run the ``todo`` scenes, putting each finished scene's row into ``rows`` as it comes."""
    distributed = _distributed()
    n_skipped = len(rows)
    tag = uuid.uuid4().hex[:8]
    futures = {}
    bar = progress_bar(enabled=progress, total=n_total, desc="scenes", unit="scene")
    bar.update(n_skipped)
    finished = False
    try:
        for s, k in todo:
            f = client.submit(run_scene, s, str(out), plan, k, key=f"planemesh-{s.name}-{tag}", pure=False)
            futures[f] = s
        pending = set(futures)
        failed = 0
        while pending:
            try:
                done, pending = distributed.wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for f in done:
                s = futures[f]
                rows[s.name] = _row_of(f, s)
                failed += rows[s.name]["status"] == "failed"
                bar.update(1)
            running = _running(client, pending)
            bar.set_postfix_str(f"done {len(rows) - failed}, failed {failed}, running {running}")
        finished = True
    finally:
        bar.close()
        if not finished:
            client.cancel(list(futures), force=True)
    # every task has ended: what dead workers left half-written can go
    shutil.rmtree(out / STAGING, ignore_errors=True)


def _row_of(future, scene: Scene) -> dict:
    """A finished task's row; a task Dask gave up on (its workers died) is a failed scene."""
    if future.status == "finished":
        return future.result()
    try:
        exc = future.exception()
    except Exception as e:  # cancelled
        exc = e
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return empty_row(scene.name, "failed", f"task: {type(exc).__name__}: {text}".rstrip(": "))


def _running(client, pending) -> int:
    """How many of ``pending`` are being processed by a worker now (0 where the scheduler cannot say)."""
    try:
        busy = {k for keys in client.processing().values() for k in keys}
    except Exception:  # a scheduler restart or a closed connection: the counts are cosmetic
        return 0
    return sum(f.key in busy for f in pending)
