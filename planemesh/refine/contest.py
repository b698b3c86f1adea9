"""Vertices that several planes reach: each goes to the plane its neighbourhood lies nearest.

The assignment's growth (:mod:`planemesh.refine.assign`, step 3) lets a vertex reached by several planes go
to the nearest.  Measured at the vertex, to each plane's surface (plane + drift), that is the noise's pick
where two surfaces lie within the noise of each other: a wall detected as two planes a few degrees apart
(it bends), whose drift fields each follow the whole wall, gets salt and pepper between them, which the
one-ring opening then drops from both.  :func:`contested` measures instead the distance to each plane
itself, the signed distances averaged over the vertex's neighbourhood: the plane the neighbourhood lies on
wins, and the two regions meet at their crease line.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["contested"]


def contested(vertices, adjacency, scale, reached, free: np.ndarray, equations: np.ndarray, rings: int = 2):
    """``reached`` (per plane: ``(vertex ids, residuals)``) with the residual of each vertex that several planes
    reached (and is ``free``) replaced by its mean signed distance to each one's plane over its ``rings``
    neighbourhood (paths over ``adjacency``, itself included), in units of ``scale`` (N,) where given.

    Parameters
    ----------
    vertices : (N, 3) float64
    adjacency : (N, N) scipy.sparse.csr_matrix
        Vertex adjacency through edges.
    scale : (N,) float64 or None
        The local noise in units of δ (:func:`planemesh.noise.noise_scale`); None: 1.
    reached : list of (ids, residuals)
        What each plane's growth reached: sorted vertex ids and their residuals.
    free : (N,) bool
        The vertices whose plane is still open.
    equations : (K, 4) float64
        The planes, ``[n, d]``.
    """
    n = len(vertices)
    hits = np.zeros(n, dtype=np.int64)
    for ids, _r in reached:
        hits[ids[free[ids]]] += 1
    many = np.flatnonzero(hits >= 2)
    if many.size == 0:
        return reached
    ring = (adjacency + sp.identity(n, format="csr", dtype=bool)).astype(np.float64).tocsr()
    weights = ring[many]
    for _ in range(rings - 1):
        weights = (weights @ ring).tocsr()  # (C, N) each contested vertex's neighbourhood, by paths
    count = np.asarray(weights.sum(axis=1)).ravel()
    out = []
    for k, (ids, r) in enumerate(reached):
        at = np.flatnonzero(hits[ids] >= 2)
        if at.size == 0:
            out.append((ids, r))
            continue
        c = np.searchsorted(many, ids[at])
        sub = weights[c]  # rows are never empty: each holds its own vertex
        d = vertices[sub.indices] @ equations[k, :3] + equations[k, 3]
        if scale is not None:
            d = d / scale[sub.indices]
        r = r.copy()
        r[at] = np.abs(np.add.reduceat(sub.data * d, sub.indptr[:-1])) / count[c]
        out.append((ids, r))
    return out
