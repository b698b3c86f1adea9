"""Mesh connectivity computed once and shared by every stage.

All functions are vectorised numpy/scipy; nothing loops over vertices or faces in Python.  The heaviest run
in the compiled kernels of :mod:`planemesh.native` where they are built (the same results, bit for bit).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .native import (
    components_kernel,
    csr32,
    face_components_kernel,
    face_normals_kernel,
    native_mesh_edges,
    native_normal_sums,
    orientation_kernel,
    subset_components_kernel,
)

__all__ = [
    "MeshTopology",
    "build_topology",
    "face_normals",
    "grow_rings",
    "faces_near",
    "vertex_faces",
    "expand_rows",
    "group_reduce",
    "ring_min",
    "triangle_normals",
    "vertex_normals",
    "median_edge_length",
    "subgraph_components",
    "exact_duplicate_map",
    "gather_rows",
    "consistently_oriented",
    "face_adjacency_pairs",
    "edge_components",
    "face_components",
    "compact_vertices",
    "orientation_conflict_mask",
    "half_edges",
    "edge_keys",
    "topology_summary",
    "pinched_vertices",
]


@dataclass(frozen=True, eq=False)
class MeshTopology:
    """Connectivity of a triangle mesh.

    Attributes
    ----------
    n_vertices : int
    faces : (M, 3) int64
    edges : (E, 2) int64
        Unique undirected edges, ``edges[:, 0] < edges[:, 1]``.
    face_edges : (M, 3) int64
        Edge id of the half-edges ``(f0,f1), (f1,f2), (f2,f0)`` of each face.
    edge_face_count : (E,) int64
        Number of faces using each edge (1 = open boundary, > 2 = non-manifold).
    vertex_face_count : (N,) int64
    adjacency : (N, N) scipy.sparse.csr_matrix of bool
        Vertex adjacency through edges.
    """

    n_vertices: int
    faces: np.ndarray
    edges: np.ndarray
    face_edges: np.ndarray
    edge_face_count: np.ndarray
    vertex_face_count: np.ndarray
    adjacency: sp.csr_matrix

    @functools.cached_property
    def open_vertex_mask(self) -> np.ndarray:
        """(N,) bool, read-only: vertices on an open boundary edge of the mesh (worked out once)."""
        mask = np.zeros(self.n_vertices, dtype=bool)
        mask[self.edges[self.edge_face_count == 1].ravel()] = True
        mask.flags.writeable = False
        return mask


def half_edges(faces: np.ndarray) -> np.ndarray:
    """(3M, 2) directed half-edges ``(f0,f1), (f1,f2), (f2,f0)`` face by face."""
    faces = np.asarray(faces)
    out = np.empty((len(faces), 3, 2), dtype=faces.dtype)
    out[:, :, 0] = faces
    out[:, :2, 1] = faces[:, 1:]
    out[:, 2, 1] = faces[:, 0]
    return out.reshape(-1, 2)


def edge_keys(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(3M,) undirected edge key ``min * N + max`` of each half-edge, in :func:`half_edges` order."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = np.int64(max(n_vertices, 1))
    key = np.empty((len(faces), 3), dtype=np.int64)
    for j, (x, y) in enumerate(((0, 1), (1, 2), (2, 0))):
        a, b = faces[:, x], faces[:, y]
        col = key[:, j]
        np.minimum(a, b, out=col)
        col *= n
        col += np.maximum(a, b)
    return key.ravel()


def build_topology(n_vertices: int, faces: np.ndarray) -> MeshTopology:
    """Build :class:`MeshTopology` for ``faces`` over ``n_vertices`` vertices."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    built = native_mesh_edges(n_vertices, faces)
    if built is None:
        built = _numpy_edges(n_vertices, faces)
    edges, face_edges, edge_face_count, (indptr, indices) = built
    vertex_face_count = np.bincount(faces.ravel(), minlength=n_vertices).astype(np.int64)
    shape = (n_vertices, n_vertices)
    adj = sp.csr_matrix((np.ones(indices.size, dtype=bool), indices, indptr), shape=shape)
    adj.has_sorted_indices = True
    return MeshTopology(n_vertices, faces, edges, face_edges, edge_face_count, vertex_face_count, adj)


def _numpy_edges(n_vertices: int, faces: np.ndarray):
    """``(edges, face_edges, edge_face_count, (indptr, indices))``: the sorted unique edges, each
    half-edge's edge, the faces on each edge and the vertex adjacency's CSR rows (sorted)."""
    n = max(n_vertices, 1)
    key = edge_keys(faces, n_vertices)
    # np.unique(return_inverse) without its extra passes: one argsort, one scatter
    order = np.argsort(key)
    ks = key[order]
    first = np.empty(ks.size, dtype=bool)
    if ks.size:
        first[0] = True
        np.not_equal(ks[1:], ks[:-1], out=first[1:])
    uniq = ks[first]
    inverse = np.empty(ks.size, dtype=np.int64)
    inverse[order] = np.cumsum(first) - 1
    edges = np.stack([uniq // n, uniq % n], axis=1)
    edge_face_count = np.bincount(inverse, minlength=len(uniq)).astype(np.int64)
    e = edges[edges[:, 0] != edges[:, 1]]
    # symmetric vertex adjacency: the edges, sorted by (min, max), are the upper triangle in CSR order
    # already; its CSC form (a counting sort in C) is the lower triangle's CSR
    indptr = np.zeros(n_vertices + 1, dtype=np.int64)
    np.cumsum(np.bincount(e[:, 0], minlength=n_vertices), out=indptr[1:])
    shape = (n_vertices, n_vertices)
    upper = sp.csr_matrix((np.ones(len(e), dtype=bool), e[:, 1], indptr), shape=shape)
    lower = upper.tocsc()
    adj = upper + sp.csr_matrix((lower.data, lower.indices, lower.indptr), shape=shape)
    return edges, inverse.reshape(-1, 3), edge_face_count, (adj.indptr, adj.indices)


_NATIVE_NORMALS = 50_000  # from this many faces the compiled rows beat numpy's per-call set-up


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(M, 3) area-weighted face normals (length = 2 x area), not normalised."""
    faces = np.asarray(faces)
    if len(faces) >= _NATIVE_NORMALS and faces.ndim == 2 and faces.shape[1] == 3:
        kernel = face_normals_kernel()
        if kernel is not None:
            v = np.ascontiguousarray(vertices, dtype=np.float64)
            out = np.empty((len(faces), 3))
            if (
                v.ndim == 2
                and v.shape[1] == 3
                and kernel(len(faces), len(v), v, np.ascontiguousarray(faces, dtype=np.int64), out) == 0
            ):
                return out
    # corner by corner and component by component: no (M, 3, 3) gather, no np.cross set-up
    p0 = vertices[faces[:, 0]]
    a = vertices[faces[:, 1]]
    a -= p0
    b = vertices[faces[:, 2]]
    b -= p0
    return _cross(a, b)


def triangle_normals(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """:func:`face_normals` of triangles given by their corners (three (M, 3) arrays); the same values."""
    return _cross(p1 - p0, p2 - p0)


def _cross(a, b):
    out = np.empty_like(a)
    np.multiply(a[:, 1], b[:, 2], out=out[:, 0])
    out[:, 0] -= a[:, 2] * b[:, 1]
    np.multiply(a[:, 2], b[:, 0], out=out[:, 1])
    out[:, 1] -= a[:, 0] * b[:, 2]
    np.multiply(a[:, 0], b[:, 1], out=out[:, 2])
    out[:, 2] -= a[:, 1] * b[:, 0]
    return out


def vertex_normals(
    vertices: np.ndarray, faces: np.ndarray, *, adjacency=None, smooth: int = 0, face_normal: np.ndarray | None = None
) -> np.ndarray:
    """(N, 3) unit vertex normals, area-weighted; optionally averaged over ``smooth`` rings.

    Vertices without faces get a zero normal.  ``face_normal``: :func:`face_normals` of the
    faces, when the caller has them.
    """
    n = len(vertices)
    fn = face_normals(vertices, faces) if face_normal is None else face_normal
    out = native_normal_sums(n, faces, fn, adjacency, smooth)
    if out is None:
        out = np.zeros((n, 3))
        flat = faces.ravel()
        for c in range(3):
            out[:, c] = np.bincount(flat, weights=np.repeat(fn[:, c], 3), minlength=n)
        if smooth and adjacency is not None:
            a = adjacency.astype(np.float64) + sp.identity(n, format="csr")
            for _ in range(smooth):
                out = a @ out
    length = np.linalg.norm(out, axis=1)
    ok = length > 0
    out[ok] /= length[ok, None]
    return out


def median_edge_length(vertices: np.ndarray, edges: np.ndarray) -> float:
    """Median length of the (E, 2) edges; 0.0 for no edges."""
    if len(edges) == 0:
        return 0.0
    return float(np.median(np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)))


def gather_rows(csr: sp.csr_matrix, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column indices of the given rows of a CSR matrix, and the position in ``rows`` each came from."""
    owner, pos = expand_rows(csr.indptr, rows)
    return csr.indices[pos], owner


def edge_components(n: int, a, b) -> tuple[int, np.ndarray]:
    """Connected components of the undirected graph on ``n`` nodes with the edges ``(a[i], b[i])``:
    ``(count, (n,) int64 labels)``, components numbered by their smallest node (as scipy's
    ``connected_components``, which runs where the compiled union-find of :mod:`planemesh.native` does
    not: building its sparse matrix cost more than the search)."""
    n = int(n)
    a = np.ascontiguousarray(a, dtype=np.int64).ravel()
    b = np.ascontiguousarray(b, dtype=np.int64).ravel()
    if a.size != b.size:
        raise ValueError(f"edge_components: {a.size} edge starts, {b.size} ends")
    kernel = components_kernel()
    if kernel is not None:
        labels = np.empty(n, dtype=np.int64)
        count = kernel(n, a.size, a, b, labels)
        if count == -1:
            raise ValueError(f"edge_components: a node index outside 0..{n - 1}")
        if count >= 0:
            return int(count), labels
    g = sp.coo_matrix((np.ones(a.size, dtype=bool), (a, b)), shape=(n, n))
    count, labels = connected_components(g, directed=False)
    return int(count), labels.astype(np.int64)


def face_adjacency_pairs(face_edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (a, b) of positions in the (F, 3) ``face_edges`` whose faces share an edge."""
    fe = np.asarray(face_edges).ravel()
    owner = np.repeat(np.arange(len(face_edges)), 3)
    order = np.argsort(fe, kind="stable")
    fe_s, ow_s = fe[order], owner[order]
    same = fe_s[1:] == fe_s[:-1]
    return ow_s[:-1][same], ow_s[1:][same]


def face_components(face_edges: np.ndarray, n_edges: int, labels=None) -> tuple[int, np.ndarray]:
    """Components of the faces with these (F, 3) edge ids, joined through the edges they share (where their
    ``labels`` agree, when given): each edge joins the faces that use it one after the other in face order,
    the pairs of :func:`face_adjacency_pairs`.  ``(count, (F,) int64 labels)`` numbered by their smallest
    face, as :func:`edge_components` on those pairs gives them (which runs where the compiled kernel does
    not)."""
    fe = np.ascontiguousarray(face_edges, dtype=np.int64).reshape(-1, 3)
    lab = None if labels is None else np.ascontiguousarray(labels, dtype=np.int64).ravel()
    if lab is not None and lab.size != len(fe):
        raise ValueError(f"face_components: {lab.size} labels for {len(fe)} faces")
    kernel = face_components_kernel()
    if kernel is not None:
        out = np.empty(len(fe), dtype=np.int64)
        count = kernel(len(fe), int(n_edges), fe, lab, out)
        if count == -1:
            raise ValueError(f"face_components: an edge id outside 0..{int(n_edges) - 1}")
        if count >= 0:
            return int(count), out
    elif fe.size and (fe.min() < 0 or fe.max() >= n_edges):
        raise ValueError(f"face_components: an edge id outside 0..{int(n_edges) - 1}")
    a, b = face_adjacency_pairs(fe)
    if lab is not None:
        same = lab[a] == lab[b]
        a, b = a[same], b[same]
    return edge_components(len(fe), a, b)


def subgraph_components(
    topology: MeshTopology, mask: np.ndarray, *, values: np.ndarray | None = None, step: float = np.inf
) -> tuple[np.ndarray, np.ndarray, int]:
    """Connected components of the graph induced by the vertices in ``mask``.

    Only the adjacency rows of the masked vertices are read, so the cost follows the
    size of the subgraph, not of the mesh.

    Parameters
    ----------
    topology : MeshTopology
    mask : (N,) bool, or (K,) int64 distinct vertex ids in ascending order (then nothing of size N
        is allocated)
    values, step : (K,) float64 and float, optional
        Only the edges across which ``values`` (one per vertex of the mask) change by at most ``step``
        join (a step in a surface cuts, noise does not).

    Returns
    -------
    ids : (K,) int64
        The vertices in the mask.
    labels : (K,) int64
        Component of each of them.
    n_components : int
    """
    mask = np.asarray(mask)
    ids = np.flatnonzero(mask) if mask.dtype == bool else mask.astype(np.int64, copy=False)
    if ids.size == 0:
        return ids, np.zeros(0, dtype=np.int64), 0
    vals = np.zeros(ids.size) if values is None else np.ascontiguousarray(values, dtype=np.float64)
    kernel = subset_components_kernel()
    rows = csr32(topology.adjacency) if kernel is not None else None
    if rows is not None:  # the compiled union-find over the rows: the same labels
        labels = np.empty(ids.size, dtype=np.int64)
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        n_comp = kernel(topology.n_vertices, ids.size, ids, vals, float(step), *rows, labels)
        if n_comp >= 0:
            return ids, labels, int(n_comp)
    local = topology.__dict__.get("_local")
    if local is None:  # scratch global -> local map, put back to -1 after each use
        local = np.full(topology.n_vertices, -1, dtype=np.int64)
        object.__setattr__(topology, "_local", local)
    local[ids] = np.arange(ids.size)
    try:
        nb, src = gather_rows(topology.adjacency, ids)
        lk = local[nb]
    finally:
        local[ids] = -1
    keep = lk >= 0
    src, lk = src[keep], lk[keep]
    if values is not None:
        keep = np.abs(vals[src] - vals[lk]) <= step
        src, lk = src[keep], lk[keep]
    n_comp, labels = edge_components(ids.size, src, lk)
    return ids, labels, n_comp


def exact_duplicate_map(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """Map each vertex to the first referenced vertex with bitwise-equal coordinates.

    Triangle soups (STL, per-face vertices) and meshes split at UV or normal seams
    (GLB) repeat vertex positions; welding them restores the connectivity that
    patches and boundary loops need.  Only exact duplicates are merged.

    Returns
    -------
    (N,) int64 or None
        None when no referenced vertex is duplicated.
    """
    mask = np.zeros(len(vertices), dtype=bool)
    mask[np.asarray(faces).ravel()] = True
    used = np.flatnonzero(mask)
    if used.size < 2:
        return None
    p = np.ascontiguousarray(vertices[used], dtype=np.float64)
    # cheap pre-check: a hash of the coordinate bits, sorted; only equal hashes can be duplicates
    bits = p.view(np.uint64).reshape(-1, 3)
    with np.errstate(over="ignore"):
        h = bits[:, 0] * np.uint64(0x9E3779B97F4A7C15) ^ bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F) ^ bits[:, 2]
    by_hash = np.argsort(h)
    hs = h[by_hash]
    twin = hs[1:] == hs[:-1]
    if not np.any(twin):
        return None
    # only vertices sharing a hash can be duplicates: sort just those by their coordinates
    maybe = np.zeros(len(h), dtype=bool)
    maybe[1:] |= twin
    maybe[:-1] |= twin
    sub = by_hash[maybe]
    order = sub[np.lexsort((p[sub, 2], p[sub, 1], p[sub, 0]))]
    ps = p[order]
    same = np.all(ps[1:] == ps[:-1], axis=1)
    if not same.any():
        return None
    group = np.r_[0, np.cumsum(~same)]
    first = np.full(group[-1] + 1, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(first, group, used[order])
    out = np.arange(len(vertices), dtype=np.int64)
    out[used[order]] = first[group]
    return out


def compact_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop the vertices no face uses.

    Returns
    -------
    vertices : (N', 3)
        The used vertices, in their input order.
    faces : (M, 3) int64
        ``faces`` renumbered into them.
    used : (N',) int64
        Input id of each kept vertex.
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    mask = np.zeros(len(vertices), dtype=bool)
    mask[faces.ravel()] = True
    used = np.flatnonzero(mask)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return vertices[used], remap[faces], used


def orientation_conflict_mask(faces: np.ndarray, edge_ids: np.ndarray, edge_count: np.ndarray, n_edges: int):
    """Half-edges of ``faces`` and the edges whose two faces run them the same way.

    Parameters
    ----------
    faces : (F, 3) int64
    edge_ids : (3F,) int64
        Edge index of each half-edge, in :func:`half_edges` order (indices into ``n_edges`` edges).
    edge_count : (E,) int64
        Faces of ``faces`` using each edge.
    n_edges : int

    Returns
    -------
    half_edges : (3F, 2) int64
    conflict : (E,) bool
        Manifold edges (two faces) that both faces traverse in the same direction.
    """
    he = half_edges(faces)
    forward = (he[:, 0] < he[:, 1]).astype(np.int64)
    fsum = np.bincount(edge_ids, weights=forward, minlength=n_edges)
    return he, (edge_count == 2) & (fsum != 1)


def consistently_oriented(topology: MeshTopology) -> bool:
    """Whether the mesh's faces agree in orientation (under 1% of its manifold edges disagree)."""
    faces = topology.faces
    manifold = int((topology.edge_face_count == 2).sum())
    kernel = orientation_kernel()
    wrong = -1
    if kernel is not None:
        fe = np.ascontiguousarray(topology.face_edges, dtype=np.int64)
        wrong = kernel(len(faces), len(topology.edges), np.ascontiguousarray(faces), fe, topology.edge_face_count)
    if wrong < 0:
        _, conflict = orientation_conflict_mask(
            faces, topology.face_edges.ravel(), topology.edge_face_count, len(topology.edges)
        )
        wrong = int(conflict.sum())
    return manifold > 0 and wrong <= 0.01 * manifold


def topology_summary(n_vertices: int, faces: np.ndarray) -> dict:
    """Connected components, boundary loops (components of the open-edge graph), Euler characteristic
    V - E + F of the used vertices, non-manifold edges and pinched vertices: what a topology-preserving
    decimation keeps even where it shortens a border (no hole opened, no handle, no pinch)."""
    t = build_topology(n_vertices, faces)
    used = np.unique(t.faces)

    def components(edges):
        lab = edge_components(n_vertices, edges[:, 0], edges[:, 1])[1]
        return len(np.unique(lab[np.unique(edges)])) if len(edges) else 0

    return {
        "components": components(t.edges) if len(used) else 0,
        "boundary_loops": components(t.edges[t.edge_face_count == 1]),
        "euler": int(len(used) - len(t.edges) + len(t.faces)),
        "non_manifold": int((t.edge_face_count > 2).sum()),
        "non_manifold_vertices": int(pinched_vertices(n_vertices, t.faces, topology=t).sum()),
    }


def pinched_vertices(n_vertices: int, faces: np.ndarray, *, topology: MeshTopology | None = None) -> np.ndarray:
    """(N,) bool: vertices whose faces are not one fan (joined through edges at the vertex): bow ties,
    two sheets touching at a point, and the ends of non-manifold edges.  ``topology``: of these faces,
    when the caller has it."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    m = len(faces)
    if m == 0:
        return np.zeros(n_vertices, dtype=bool)
    t = topology if topology is not None else build_topology(n_vertices, faces)
    # corner c = 3 f + j; the two corners an edge's faces share at each end of the edge are joined
    he = half_edges(faces)  # half-edge k = 3 f + j from corner j to corner j+1
    eid = t.face_edges.ravel()
    order = np.argsort(eid, kind="stable")
    e_sorted = eid[order]
    pair = np.flatnonzero(e_sorted[1:] == e_sorted[:-1])  # consecutive half-edges of one edge
    h1, h2 = order[pair], order[pair + 1]

    def corner(h, v):  # the corner of half-edge h's face at vertex v
        f = h // 3
        return 3 * f + np.argmax(faces[f] == v[:, None], axis=1)

    rows = np.concatenate([corner(h1, he[h1, end]) for end in (0, 1)])
    cols = np.concatenate([corner(h2, he[h1, end]) for end in (0, 1)])
    lab = edge_components(3 * m, rows, cols)[1]
    fans = np.unique(np.stack([faces.ravel(), lab], axis=1), axis=0)[:, 0]
    return np.bincount(fans, minlength=n_vertices) > 1


def ring_min(adj, m):
    """Each vertex's smallest value of ``m`` over itself and its neighbours."""
    out = m.copy()
    rows = np.flatnonzero(np.diff(adj.indptr) > 0)
    if rows.size:
        vals = np.minimum.reduceat(m[adj.indices], adj.indptr[:-1][rows])
        out[rows] = np.minimum(out[rows], vals)
    return out


def grow_rings(adj, mask, rings: int):
    """``mask`` (vertices) grown by ``rings`` rings over the sparse adjacency ``adj``."""
    for _ in range(rings):
        # counted in int32: an int8 count wraps at 128 masked neighbours (a hub then did not grow)
        mask = mask | (adj @ mask.astype(np.int32) > 0)
    return mask


def faces_near(faces, seeds, rings: int) -> np.ndarray:
    """(F,) faces with a vertex within ``rings - 1`` rings of ``seeds`` (a vertex mask) over ``faces``."""
    mask = seeds.copy()
    hit = mask[faces].any(axis=1)
    for _ in range(rings - 1):
        mask[faces[hit].ravel()] = True
        hit = mask[faces].any(axis=1)
    return hit


def vertex_faces(n: int, faces: np.ndarray):
    """CSR (indptr, face ids) of the faces around each vertex."""
    flat = faces.ravel()
    order = np.argsort(flat, kind="stable")
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=ptr[1:])
    return ptr, order // 3


def expand_rows(ptr: np.ndarray, rows: np.ndarray):
    """For each of ``rows``, the positions ``ptr[r]..ptr[r+1]``: ``(row index, position)`` pairs."""
    lo, hi = ptr[rows], ptr[rows + 1]
    count = hi - lo
    owner = np.repeat(np.arange(rows.size), count)
    pos = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count) + np.repeat(lo, count)
    return owner, pos


def group_reduce(ufunc, values, owner, m: int, fill: float) -> np.ndarray:
    """(m,) ``ufunc`` over the values of each owner (``owner`` sorted), ``fill`` where it has none."""
    out = np.full(m, fill)
    if owner.size:
        starts = np.flatnonzero(np.concatenate(([True], owner[1:] != owner[:-1])))
        out[owner[starts]] = ufunc.reduceat(values, starts)
    return out
