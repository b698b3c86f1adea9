"""Forked worker pools for the pure per-plane and per-patch steps.

A pool is forked with a *state* (the read-only mesh, planes, config) that its workers inherit instead
of receiving it by pickle; the work function reads it with :func:`state`.  Ctrl-C reaches the whole
process group: the parent alone handles it and stops the workers.  SIGINT is blocked while they are
forked (held back, not lost, in the parent; dropped in a worker, which ignores it before unblocking it).
"""

from __future__ import annotations

import multiprocessing
import os
import signal

__all__ = ["fork_available", "open_pool", "state", "fork_map", "cost_batches", "cores", "capped_workers"]

_STATE = None  # what a forked worker inherits


def fork_available() -> bool:
    """Whether a pool can be forked here: a fork start method, and not in a daemonic process (a Dask or
    multiprocessing worker may not have children; the work then runs in this process)."""
    return "fork" in multiprocessing.get_all_start_methods() and not multiprocessing.current_process().daemon


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def capped_workers(workers: int) -> int:
    """``workers``, at least 1 and at most twice the cores (a typo like ``--workers 100000`` must not
    fork that many)."""
    return max(1, min(int(workers), 2 * cores()))


def state():
    """The state the pool of this worker was forked with."""
    return _STATE


def _worker_init() -> None:
    """Workers leave Ctrl-C to the parent, which stops them (no tracebacks from every process)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def open_pool(workers: int, shared):
    """A pool of ``workers`` processes (:func:`capped_workers`) forked with ``shared`` as their :func:`state`."""
    global _STATE
    workers = capped_workers(workers)
    _STATE = shared
    block = hasattr(signal, "pthread_sigmask")
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if block else None
    try:
        return multiprocessing.get_context("fork").Pool(workers, initializer=_worker_init)
    finally:
        _STATE = None
        if block:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def cost_batches(order: list[int], costs: list, per_batch: float, items_per_batch: int = 64) -> list[list[int]]:
    """Consecutive runs of ``order`` (costliest first) of about ``per_batch`` cost or ``items_per_batch``
    items each: costly items go alone, cheap ones travel together, so the per-message cost of the pool
    does not dwarf a small item's work."""
    out, cur, total = [], [], 0.0
    for i in order:
        cur.append(i)
        total += costs[i]
        if total >= per_batch or len(cur) >= items_per_batch:
            out.append(cur)
            cur, total = [], 0.0
    if cur:
        out.append(cur)
    return out


def _run_batch(job):
    fn, items = job
    return [fn(item) for item in items]


def fork_map(fn, items: list, workers: int, shared, cost: list | None = None) -> list:
    """``[fn(item) for item in items]`` in ``workers`` forked processes that read ``shared`` through
    :func:`state`; the costliest items go first (``cost``, when given), the cheap ones in batches of about
    a sixteenth of a worker's share (:func:`cost_batches`), the results come in item order.  ``fn`` must be
    a module-level function."""
    cost = list(cost) if cost is not None else [1.0] * len(items)
    order = sorted(range(len(items)), key=lambda i: -cost[i])
    batches = cost_batches(order, cost, sum(cost) / (16 * max(workers, 1)))
    pool = open_pool(min(workers, max(len(batches), 1)), shared)
    try:
        out = [None] * len(items)
        jobs = [(fn, [items[i] for i in b]) for b in batches]
        for idx, res in zip(batches, pool.imap(_run_batch, jobs, chunksize=1)):
            for i, r in zip(idx, res):
                out[i] = r
        pool.close()
        return out
    finally:
        pool.terminate()
        pool.join()
