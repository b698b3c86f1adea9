"""Twin planes: the planes of a planes file that are one surface within their tolerances.

A floor found twice, a box's bottom listed with the table it stands on, or a planes file that lists the same
wall a thousand times over a few millimetres: the assignment lets twins share a surface instead of cutting it
between them (:mod:`planemesh.refine.assign`, step 4).  Two seeded planes are twins when their normals agree
within ``angle_deg`` (either way round) and each one's seeds lie at the same height over the other's plane as
that plane's own seeds, within the smaller tolerance; the groups are the connected components of that relation.

Only the components matter, so a pair whose planes are already joined through others is never measured: the
pairs go in order of their planes' offset difference, the nearest first, in vectorised batches, and a stack
of many coincident planes costs about one test per plane instead of one per pair.
"""

from __future__ import annotations

import math

import numpy as np

from ..topology import edge_components
from .drift import PlaneSurfaces

__all__ = ["twin_groups"]

_BATCH = 4096  # pairs measured at once: (batch, samples) heights in memory


def _near_parallel(eq: np.ndarray, cos_min: float, rows: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """All pairs ``i < j`` of planes whose normals agree within the angle of ``cos_min``, either way round
    (row blocks: the (K, K) matrix of a large planes file is never held at once)."""
    k = len(eq)
    ii, jj = [], []
    for lo in range(0, k, rows):
        cos = np.abs(eq[lo : lo + rows, :3] @ eq[:, :3].T)
        i, j = np.nonzero(cos >= cos_min)
        i = i + lo
        keep = i < j
        ii.append(i[keep])
        jj.append(j[keep])
    return np.concatenate(ii), np.concatenate(jj)


def _find(parent: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Roots of ``x`` in the union-find ``parent`` (vectorised; paths are not compressed)."""
    r = parent[x]
    while True:
        nxt = parent[r]
        if np.array_equal(nxt, r):
            return r
        r = nxt


def twin_groups(vertices, surfaces: PlaneSurfaces, seeds, angle_deg: float, samples: int = 256) -> np.ndarray:
    """(K,) int64 group of each plane: twins share a group (the module docstring), the rest are alone.

    Parameters
    ----------
    vertices : (N, 3) float64
    surfaces : PlaneSurfaces
        The planes' equations and tolerances.
    seeds : list of (S_k,) int64
        Each plane's seed vertices; an unseeded plane is alone.
    angle_deg : float
        Largest angle between twins' normals.
    samples : int
        Seeds per plane its heights are measured on (evenly spread over its seed list).
    """
    eq, tol = surfaces.equations, surfaces.tolerance
    k = len(eq)
    group = np.arange(k, dtype=np.int64)
    seeded = np.flatnonzero([len(s) > 0 for s in seeds])
    if seeded.size < 2:
        return group
    ii, jj = _near_parallel(eq[seeded], math.cos(math.radians(angle_deg)))
    if ii.size == 0:
        return group
    i, j = seeded[ii], seeded[jj]
    # the planes' own offsets along one normal per pair: the nearest pairs are measured first
    sign = np.sign(np.einsum("ij,ij->i", eq[i, :3], eq[j, :3]))
    order = np.lexsort((j, i, np.abs(eq[i, 3] - sign * eq[j, 3])))
    i, j = i[order], j[order]
    pick = np.zeros((k, samples, 3))
    for p in seeded.tolist():
        pick[p] = vertices[seeds[p][np.linspace(0, len(seeds[p]) - 1, samples).astype(np.int64)]]
    own = np.median(np.einsum("psc,pc->ps", pick[seeded], eq[seeded, :3]) + eq[seeded, 3:4], axis=1)
    own_height = np.zeros(k)
    own_height[seeded] = own  # each plane's seeds over its own plane
    parent = np.arange(k)
    a_all, b_all = [], []
    for lo in range(0, len(i), _BATCH):
        bi, bj = i[lo : lo + _BATCH], j[lo : lo + _BATCH]
        apart = _find(parent, bi) != _find(parent, bj)
        bi, bj = bi[apart], bj[apart]
        if bi.size == 0:
            continue
        h_ij = np.median(np.einsum("psc,pc->ps", pick[bi], eq[bj, :3]) + eq[bj, 3:4], axis=1)  # i's seeds on j
        h_ji = np.median(np.einsum("psc,pc->ps", pick[bj], eq[bi, :3]) + eq[bi, 3:4], axis=1)
        lim = np.minimum(tol[bi], tol[bj])
        same = (np.abs(h_ij - own_height[bj]) <= lim) & (np.abs(h_ji - own_height[bi]) <= lim)
        for a, b in zip(bi[same].tolist(), bj[same].tolist()):  # unions in pair order
            ra, rb = int(_find(parent, np.array([a]))[0]), int(_find(parent, np.array([b]))[0])
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
        a_all.append(bi[same])
        b_all.append(bj[same])
    if not a_all or not sum(len(a) for a in a_all):
        return group
    return edge_components(k, np.concatenate(a_all), np.concatenate(b_all))[1]
