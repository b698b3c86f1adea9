"""The surface a plane's vertices actually lie on: the plane plus a smooth offset that drifts over it.

A reconstruction seldom sits exactly on the plane a planes.json gives: it is offset from it by a few
millimetres (a plane from Gaussians, SfM points or CAD) and bows away from it smoothly over metres
(per-view depth bias fused into a TSDF).  :class:`DriftField` estimates that offset as a function over
the plane: robust per-cell offsets on a coarse grid in the plane's frame (cells of a sixth of the
region's extent, at least ``min_cell`` long), holes filled from their neighbours, smoothed once, read
back by bilinear interpolation.  The residual ``distance to the plane - drift`` is what is left of the
noise; assignment measures vertices by it, so a wall bowing three voxels away from its plane stays
one wall while a box on a table (relief smaller than a cell) stands out of it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["DriftField", "PlaneSurfaces", "fit_drift"]


@dataclass(frozen=True, eq=False)
class DriftField:
    """A smooth offset over a plane: ``at(points)`` is the offset (along the normal) of the surface near them.

    Attributes
    ----------
    origin, u, v : (3,) float64
        The plane's frame; the grid's cell (0, 0) starts at ``origin + lo[0] u + lo[1] v``.
    lo : (2,) float64
    cell : float
    values : (I, J) float64
        Offset at the cell centres.
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    lo: np.ndarray
    cell: float
    values: np.ndarray

    def at(self, points: np.ndarray) -> np.ndarray:
        """(P,) offsets at (P, 3) points (their projection on the plane; clamped at the grid's edge)."""
        if self.values.size == 1:
            return np.full(len(points), float(self.values.flat[0]))
        rel = points - self.origin
        g = (np.stack([rel @ self.u, rel @ self.v], axis=1) - self.lo) / self.cell - 0.5
        ni, nj = self.values.shape
        gi = np.clip(g[:, 0], 0, ni - 1)
        gj = np.clip(g[:, 1], 0, nj - 1)
        i0 = np.minimum(gi.astype(np.int64), max(ni - 2, 0))
        j0 = np.minimum(gj.astype(np.int64), max(nj - 2, 0))
        i1, j1 = np.minimum(i0 + 1, ni - 1), np.minimum(j0 + 1, nj - 1)
        ti, tj = gi - i0, gj - j0
        val = self.values
        top = val[i0, j0] * (1 - tj) + val[i0, j1] * tj
        bot = val[i1, j0] * (1 - tj) + val[i1, j1] * tj
        return top * (1 - ti) + bot * ti


def _robust_cells(cell_id: np.ndarray, d: np.ndarray, n_cells: int, min_count: int):
    """Per-cell offset: a mean, then the mean of what lies within 2.5 robust sigmas of it (a box on a
    table covering part of a cell does not move the cell).  Returns ``(values, known)``."""
    count = np.bincount(cell_id, minlength=n_cells)
    mean = np.bincount(cell_id, weights=d, minlength=n_cells) / np.maximum(count, 1)
    for _ in range(2):
        dev = np.abs(d - mean[cell_id])
        # a robust spread per cell from the mean absolute deviation (1.25 x MAD for normal noise)
        spread = 1.25 * np.bincount(cell_id, weights=dev, minlength=n_cells) / np.maximum(count, 1)
        keep = dev <= 2.5 * np.maximum(spread[cell_id], 1e-300)
        kc = np.bincount(cell_id[keep], minlength=n_cells)
        mean = np.where(
            kc > 0, np.bincount(cell_id[keep], weights=d[keep], minlength=n_cells) / np.maximum(kc, 1), mean
        )
    return mean, count >= min_count


def _neighbour_sum(a: np.ndarray) -> np.ndarray:
    """Sum over each cell's 3 x 3 neighbourhood (itself included; zero outside the grid)."""
    pad = np.pad(a, 1)
    h, w = a.shape
    return sum(pad[1 + di : 1 + di + h, 1 + dj : 1 + dj + w] for di in (-1, 0, 1) for dj in (-1, 0, 1))


def _fill_and_smooth(grid: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill unknown cells from their known neighbours (growing out ring by ring), then one [1 2 1] blur."""
    g = np.where(known, grid, 0.0)
    w = known.astype(np.float64)
    for _ in range(max(grid.shape)):
        if w.all():
            break
        s = _neighbour_sum(g * (w > 0))
        c = _neighbour_sum((w > 0).astype(np.float64))
        grow = (w == 0) & (c > 0)
        g = np.where(grow, s / np.maximum(c, 1), g)
        w = np.where(grow, 1.0, w)
    for axis in (0, 1):
        if g.shape[axis] >= 3:
            pad = np.pad(g, [(1, 1) if a == axis else (0, 0) for a in (0, 1)], mode="edge")
            sl = [slice(None), slice(None)]

            def part(start, stop, sl=sl, axis=axis, pad=pad):
                sl[axis] = slice(start, stop)
                return pad[tuple(sl)]

            g = 0.25 * part(0, -2) + 0.5 * part(1, -1) + 0.25 * part(2, None)
    return g


def fit_drift(
    points: np.ndarray,
    distances: np.ndarray,
    frame: tuple[np.ndarray, np.ndarray, np.ndarray],
    *,
    min_cell: float,
    cells_across: float = 6.0,
    min_count: int = 8,
) -> DriftField:
    """The smooth offset of ``points`` (P, 3) from their plane, given their signed ``distances`` (P,).

    Parameters
    ----------
    frame : (origin, u, v)
        The plane's frame.
    min_cell : float
        Smallest cell side (drift shorter than about two cells is left to the residual).
    cells_across : float
        Cells along the region's longer side.
    min_count : int
        Points a cell needs to be estimated on its own (else it is filled from its neighbours).
    """
    origin, u, v = frame
    d = np.asarray(distances, dtype=np.float64)
    if len(points) == 0:
        return DriftField(origin, u, v, np.zeros(2), 1.0, np.zeros((1, 1)))
    rel = points - origin
    xy = np.stack([rel @ u, rel @ v], axis=1)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    extent = float((hi - lo).max())
    cell = max(extent / max(cells_across, 1.0), min_cell, 1e-300)
    shape = np.maximum(np.ceil((hi - lo) / cell).astype(np.int64), 1)
    if shape.prod() == 1 or len(d) < 2 * min_count:
        return DriftField(origin, u, v, lo, cell, np.full((1, 1), float(np.median(d))))
    ij = np.minimum(((xy - lo) / cell).astype(np.int64), shape - 1)
    cid = ij[:, 0] * shape[1] + ij[:, 1]
    values, known = _robust_cells(cid, d, int(shape.prod()), min_count)
    if not known.any():
        return DriftField(origin, u, v, lo, cell, np.full((1, 1), float(np.median(d))))
    grid = _fill_and_smooth(values.reshape(shape), known.reshape(shape))
    return DriftField(origin, u, v, lo, cell, grid)


@dataclass(frozen=True, eq=False)
class PlaneSurfaces:
    """Every plane's surface: its equation plus its drift, and the noise tolerance τ around it.

    Attributes
    ----------
    equations : (K, 4) float64
    tolerance : (K,) float64
    fields : list of DriftField or None
        None: the surface is the plane itself.
    scale : callable or None
        ``scale(points)`` (P,) the local noise in units of δ (:func:`planemesh.noise.noise_scale`); distances
        are divided by it.  None: 1 everywhere.
    """

    equations: np.ndarray
    tolerance: np.ndarray
    fields: list
    scale: Callable[[np.ndarray], np.ndarray] | None = None

    def residual(self, points: np.ndarray, ks: np.ndarray) -> np.ndarray:
        """(P,) signed distance of each point to the surface of its plane ``ks`` (P,), in units of the local
        noise where ``scale`` gives it (a far sensor wall's terraces are as near as a near table's noise)."""
        eq = self.equations
        ks = np.asarray(ks, dtype=np.int64)
        r = np.einsum("ij,ij->i", points, eq[ks, :3]) + eq[ks, 3] - self.offset(points, ks)
        return r if self.scale is None else r / self.scale(points)

    def distance(self, points: np.ndarray, ks: np.ndarray) -> np.ndarray:
        """(P,) unsigned :meth:`residual`."""
        return np.abs(self.residual(points, ks))

    def offset(self, points: np.ndarray, ks: np.ndarray) -> np.ndarray:
        """(P,) the drift of plane ``ks`` at each point (0 where it has none)."""
        out = np.zeros(len(points))
        ks = np.asarray(ks, dtype=np.int64)
        for k in np.unique(ks).tolist():
            if self.fields[k] is not None:
                at = ks == k
                out[at] = self.fields[k].at(points[at])
        return out
