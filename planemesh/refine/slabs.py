"""A coarse grid over the mesh vertices, to find those near a plane without measuring every one."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..topology import edge_components

__all__ = ["SlabIndex"]


class SlabIndex:
    """Vertices bucketed in a coarse grid, to find those within a distance of a plane without
    measuring all of them: only cells whose centre is within that distance plus half a cell
    diagonal are opened, then their vertices are measured exactly.

    With ``edges``, a band can also be cut down to the cells connected (through band cells) to
    given vertices: a path of mesh edges between vertices of the band only steps between
    neighbouring band cells, or between the cells of an edge longer than a cell (those cell pairs
    are linked explicitly), so vertices of the other cells cannot be reached from them.  Coplanar
    planes apart from each other (tables at one height, the floors of a building's rooms) then
    each measure their own part of the slab, not all of it.
    """

    def __init__(self, vertices: np.ndarray, edges: np.ndarray | None = None, cells: int = 64):
        self.vertices = vertices
        lo = vertices.min(axis=0)
        size = float(np.ptp(vertices, axis=0).max()) / cells or 1.0
        ijk = np.floor((vertices - lo) / size).astype(np.int64)
        dims = ijk.max(axis=0) + 1
        key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        self.order = np.argsort(key, kind="stable")
        ks = key[self.order]
        first = np.r_[True, ks[1:] != ks[:-1]]
        self.starts = np.flatnonzero(first)
        self.cell_of = np.empty(len(key), dtype=np.int64)  # each vertex's occupied cell
        self.cell_of[self.order] = np.cumsum(first) - 1
        self.counts = np.diff(np.r_[self.starts, ks.size])
        cell = ks[self.starts]
        cijk = np.stack([cell // (dims[1] * dims[2]), (cell // dims[2]) % dims[1], cell % dims[2]], axis=1)
        self.centres = lo + (cijk + 0.5) * size
        self.reach = 0.5 * np.sqrt(3.0) * size
        self.cijk = cijk
        self.links = None
        if edges is not None:
            self.links = self._long_edge_links(cell, ijk, key, edges)

    @staticmethod
    def _long_edge_links(cell, ijk, key, edges) -> np.ndarray:
        """(P, 2) pairs of occupied cells joined by an edge but not neighbours (edges longer than a cell)."""
        if len(edges) == 0:
            return np.zeros((0, 2), dtype=np.int64)
        a, b = edges[:, 0], edges[:, 1]
        far = np.zeros(len(edges), dtype=bool)
        for axis in range(3):  # 1-D gathers of small ints: cheap over all edges
            c = ijk[:, axis].astype(np.int16)
            far |= np.abs(c[a] - c[b]) > 1
        return np.searchsorted(cell, key[edges[far]]).reshape(-1, 2)

    def _cells(self, equation: np.ndarray, r: float, near: np.ndarray | None) -> np.ndarray:
        dc = self.centres @ equation[:3] + equation[3]
        cells = np.flatnonzero(np.abs(dc) <= r + self.reach)
        if near is None or self.links is None or cells.size < 2:
            return cells
        # components of the band cells (26-connected in the grid, plus the long-edge links)
        c = self.cijk[cells]
        lo = c.min(axis=0)
        grid = np.zeros(tuple(c.max(axis=0) - lo + 1), dtype=bool)
        at = tuple((c - lo).T)
        grid[at] = True
        lab, n = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
        comp = lab[at] - 1
        if len(self.links):
            local = np.full(len(self.centres), -1, dtype=np.int64)
            local[cells] = comp
            la, lb = local[self.links[:, 0]], local[self.links[:, 1]]
            both = (la >= 0) & (lb >= 0) & (la != lb)
            if both.any():
                comp = edge_components(n, la[both], lb[both])[1][comp]
        held = np.zeros(n, dtype=bool)
        mine = np.zeros(len(self.centres), dtype=bool)
        mine[self.cell_of[near]] = True
        held[comp[mine[cells]]] = True
        return cells[held[comp]]

    def band(self, equation: np.ndarray, r: float, near: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(ids, signed distances)`` of the vertices within ``r`` of the plane ``equation``;
        with ``near`` (vertex ids), only those in cells the band connects to theirs."""
        cells = self._cells(equation, r, near)
        counts = self.counts[cells]
        at = np.repeat(self.starts[cells] - np.cumsum(counts) + counts, counts) + np.arange(int(counts.sum()))
        ids = np.sort(self.order[at])
        dist = self.vertices[ids] @ equation[:3] + equation[3]
        keep = np.abs(dist) <= r
        return ids[keep], dist[keep]
