"""Closed loops of 2D points, loop after loop in one array: starts, signed areas, and the
straightening of their runs of free vertices (Douglas-Peucker) that the re-triangulation uses on
open mesh borders."""

from __future__ import annotations

import math

import numpy as np

from ..native import douglas_peucker_kernel

__all__ = ["loop_starts", "loop_areas", "simplify_open_boundary"]


def loop_starts(sizes: np.ndarray) -> np.ndarray:
    """First index of each loop in a concatenation of loops of ``sizes`` vertices."""
    starts = np.zeros(len(sizes), dtype=np.int64)
    np.cumsum(sizes[:-1], out=starts[1:])
    return starts


def loop_areas(xy: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Signed (shoelace) area of each loop of a concatenation of loops of ``sizes`` vertices."""
    if len(sizes) == 0:
        return np.zeros(0)
    starts = loop_starts(sizes)
    nxt = np.arange(1, len(xy) + 1)
    nxt[starts + np.asarray(sizes) - 1] = starts
    term = xy[:, 0] * xy[nxt, 1] - xy[nxt, 0] * xy[:, 1]
    return 0.5 * np.add.reduceat(term, starts)


def simplify_open_boundary(xy: np.ndarray, sizes: np.ndarray, free: np.ndarray, tolerance: float) -> np.ndarray:
    """Which loop vertices to keep when runs of free vertices are straightened (Douglas-Peucker).

    Parameters
    ----------
    xy : (B, 2) float64
        Loop vertices, loop after loop.
    sizes : (L,) int
        Vertices per loop.
    free : (B,) bool
        Vertices that may go (on an open boundary of the mesh); the others stay.
    tolerance : float
        Largest distance of a dropped vertex to the chord that replaces it.

    Returns
    -------
    (B,) bool
        Every loop keeps at least 3 vertices; a loop of only free vertices is anchored
        at its first vertex and the vertex farthest from it.
    """
    keep = ~np.asarray(free, dtype=bool)
    sizes = np.asarray(sizes, dtype=np.int64)
    starts = loop_starts(sizes)
    loop_of = np.repeat(np.arange(len(sizes)), sizes)
    n_kept = np.add.reduceat(keep.astype(np.int64), starts) if len(sizes) else np.zeros(0, dtype=np.int64)
    whole = (sizes <= 3) | (n_kept == sizes)
    keep |= whole[loop_of]
    # loops of only free vertices: anchored at their first vertex and the vertex farthest from it
    for lp in np.flatnonzero((n_kept == 0) & ~whole).tolist():
        s0, n = int(starts[lp]), int(sizes[lp])
        keep[s0] = True
        keep[s0 + int(np.argmax(np.linalg.norm(xy[s0 : s0 + n] - xy[s0], axis=1)))] = True
    work = ~whole
    # one interval per pair of consecutive anchors of a loop, in loop positions; the last wraps
    anchor = np.flatnonzero(keep & work[loop_of])
    if anchor.size:
        lp = loop_of[anchor]
        pos = anchor - starts[lp]
        last = np.r_[lp[1:] != lp[:-1], True]
        nxt = np.r_[pos[1:], 0]
        first_pos = pos[np.r_[True, lp[1:] != lp[:-1]]]
        nxt[last] = first_pos + sizes[lp[last]]
        if not _native_douglas_peucker(xy, keep, starts[lp], sizes[lp], pos, nxt, tolerance):
            if int((nxt - pos).sum()) <= _SMALL_RUNS:
                _douglas_peucker_small(
                    xy, keep, starts[lp].tolist(), sizes[lp].tolist(), pos.tolist(), nxt.tolist(), tolerance
                )
            else:
                _douglas_peucker(xy, keep, starts[lp], sizes[lp], pos, nxt, tolerance)
    # a sliver within the tolerance of its chord: keep its farthest point too
    n_kept = np.add.reduceat(keep.astype(np.int64), starts) if len(sizes) else n_kept
    for lp in np.flatnonzero(n_kept < 3).tolist():
        s0, n = int(starts[lp]), int(sizes[lp])
        pts, k = xy[s0 : s0 + n], keep[s0 : s0 + n]
        a, b = np.flatnonzero(k)[[0, -1]]
        d = pts[b] - pts[a]
        rel = pts - pts[a]
        off = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])
        off[k] = -1
        k[int(np.argmax(off))] = True
    return keep


def _native_douglas_peucker(xy, keep, s0, n, lo, hi, tolerance) -> bool:
    """:func:`_douglas_peucker` in the compiled kernel (the same vertices kept, the same arithmetic);
    False where it did not run."""
    kernel = douglas_peucker_kernel()
    if kernel is None or keep.dtype != bool or not keep.flags["C_CONTIGUOUS"]:
        return False
    runs = [np.ascontiguousarray(a, dtype=np.int64) for a in (s0, n, lo, hi)]
    flags = keep.view(np.uint8)  # a view: the kernel marks the kept vertices in place
    return kernel(len(lo), np.ascontiguousarray(xy, dtype=np.float64), *runs, float(tolerance), flags) == 0


_SMALL_RUNS = 256  # up to this many run vertices in all, plain Python beats numpy's per-call cost


def _douglas_peucker_small(xy, keep, s0, n, lo, hi, tolerance):
    """:func:`_douglas_peucker` in plain Python for a few vertices: the same vertices kept (the same
    arithmetic, vertex by vertex)."""
    rows = sorted({s + k % m for s, m, a, b in zip(s0, n, lo, hi) for k in range(a, b + 1)})
    pt = dict(zip(rows, xy[rows].tolist()))
    stack = list(zip(s0, n, lo, hi))
    while stack:
        s, m, a, b = stack.pop()
        if b - a < 2:
            continue
        px, py = pt[s + a % m]
        qx, qy = pt[s + b % m]
        dx, dy = qx - px, qy - py
        L2 = dx * dx + dy * dy
        best, at = -1.0, -1
        for k in range(a + 1, b):
            rx, ry = pt[s + k % m]
            rx, ry = rx - px, ry - py
            t = min(max((rx * dx + ry * dy) / L2, 0.0), 1.0) if L2 > 0 else 0.0
            ex, ey = rx - t * dx, ry - t * dy
            dist = math.sqrt(ex * ex + ey * ey)
            if dist > best:
                best, at = dist, k
        if best > tolerance:
            keep[s + at % m] = True
            stack.append((s, m, a, at))
            stack.append((s, m, at, b))


def _douglas_peucker(xy, keep, s0, n, lo, hi, tolerance):
    """Douglas-Peucker on many runs at once, marking the vertices it keeps in ``keep``.

    Run ``r`` goes from loop position ``lo[r]`` to ``hi[r]`` (``hi`` may pass the loop's end and
    wrap) of the loop of ``n[r]`` vertices starting at ``s0[r]``; both ends are kept.  Every
    round splits all runs whose farthest inner vertex lies beyond the tolerance at that vertex
    (the first one, among equals), as the recursive algorithm does.
    """
    while lo.size:
        inner = hi - lo - 1
        live = inner > 0
        lo, hi, s0, n, inner = lo[live], hi[live], s0[live], n[live], inner[live]
        if lo.size == 0:
            break
        run = np.repeat(np.arange(lo.size), inner)
        first = np.cumsum(inner) - inner
        at = lo[run] + 1 + (np.arange(run.size) - first[run])
        p = xy[s0 + lo % n]
        d = xy[s0 + hi % n] - p
        rel = xy[s0[run] + at % n[run]] - p[run]
        L2 = np.einsum("ij,ij->i", d, d)
        t = np.where(L2[run] > 0, np.clip(np.einsum("ij,ij->i", rel, d[run]) / np.where(L2 > 0, L2, 1.0)[run], 0, 1), 0)
        dist = np.linalg.norm(rel - t[:, None] * d[run], axis=1)
        peak = np.maximum.reduceat(dist, first)
        split = peak > tolerance
        # first position of each run's maximum
        idx = np.flatnonzero(dist == peak[run])
        _, first_peak = np.unique(run[idx], return_index=True)
        m = at[idx[first_peak][split]]
        keep[s0[split] + m % n[split]] = True
        lo = np.r_[lo[split], m]
        hi = np.r_[m, hi[split]]
        s0 = np.r_[s0[split], s0[split]]
        n = np.r_[n[split], n[split]]
