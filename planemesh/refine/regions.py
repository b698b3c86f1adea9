"""Planar regions: planar faces, connected patches, boundary loops (GSPlane Sec. 3.3).

A face is *planar* when its three (distinct) vertices are assigned to the same
plane.  The planar faces of one plane are split into patches connected through
shared edges, so two table tops at one height, or two regions that touch at a
single vertex, are separate patches and are never bridged.

For each patch the boundary half-edges (edges used by one patch face, taken in
that face's direction) are chained into ordered loops of *original* vertex ids.
A patch is only accepted when this is well defined and safe to replace:

- every edge is used by at most two patch faces (no non-manifold edge),
- neighbouring faces are consistently oriented,
- no vertex has two outgoing boundary half-edges (no pinch),
- every vertex not on a loop has all its mesh faces inside the patch, so it can
  be dropped (its *interior* status).

Otherwise :func:`patch_topology` returns a :class:`PatchProblem` with the
vertices at fault, which the pipeline uses to shrink the patch and retry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..native import patch_counts_kernel, region_pinches_kernel
from ..topology import MeshTopology, edge_components, face_components, orientation_conflict_mask

__all__ = [
    "PatchTopology",
    "PatchProblem",
    "planar_face_labels",
    "exact_face_labels",
    "split_patches",
    "plane_patches",
    "split_by_label",
    "patch_topology",
    "shrink_patch",
    "drop_minor_fans",
    "chain_cycles",
    "pinch_vertices",
]


@dataclass(frozen=True, eq=False)
class PatchTopology:
    """A connected planar patch with its boundary.

    Attributes
    ----------
    plane_index : int
    face_ids : (F,) int64
        Input faces of the patch.
    faces : (F, 3) int64
        Their vertex ids.
    loops : list of (L_i,) int64
        Boundary loops as ordered original vertex ids, in the direction of the
        patch faces' half-edges (last vertex connects to the first).
    boundary_vertex_ids : (B,) int64
        Concatenation of ``loops``.
    interior_vertex_ids : (I,) int64
        Patch vertices whose faces all lie in the patch; they are dropped.
    free_boundary : (B,) bool or None
        Boundary vertices whose faces all lie in the patch: they sit on an open
        boundary of the mesh (a hole, the scan's border), so the patch may drop them
        without touching any other face.
    """

    plane_index: int
    face_ids: np.ndarray
    faces: np.ndarray
    loops: list
    boundary_vertex_ids: np.ndarray
    interior_vertex_ids: np.ndarray
    free_boundary: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class PatchProblem:
    """Why a patch cannot be replaced as it is, and which vertices are at fault."""

    reason: str
    bad_vertex_ids: np.ndarray


def planar_face_labels(faces: np.ndarray, vertex_plane: np.ndarray) -> np.ndarray:
    """(M,) int64 plane index of faces whose three distinct vertices share a plane, else -1."""
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    lab = vertex_plane[faces]
    same = (lab[:, 0] >= 0) & (lab[:, 0] == lab[:, 1]) & (lab[:, 1] == lab[:, 2])
    distinct = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return np.where(same & distinct, lab[:, 0], -1).astype(np.int64)


def exact_face_labels(vertices, faces, vertex_plane, equations, eps: float | None = None) -> np.ndarray:
    """(M,) plane index of faces whose three vertices lie on one plane (within ``eps``; default 1e-9 of
    the mesh's size) among their vertices' labels, else -1: :func:`planar_face_labels`, plus the faces
    along a crease, whose vertices on the line carry the other plane's label."""
    lab = planar_face_labels(faces, vertex_plane)
    eq = np.asarray(equations, dtype=np.float64).reshape(-1, 4)
    todo = np.flatnonzero((lab < 0) & (vertex_plane[faces] >= 0).any(axis=1))
    if todo.size == 0 or len(eq) == 0:
        return lab
    if eps is None:
        eps = 1e-9 * float(np.ptp(vertices, axis=0).max())
    tri = faces[todo]
    distinct = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    p = vertices[tri]  # (T, 3, 3)
    for j in range(3):
        k = vertex_plane[tri[:, j]]
        free = (lab[todo] < 0) & (k >= 0) & distinct
        e = eq[np.maximum(k, 0)]
        d = np.abs(np.einsum("tvi,ti->tv", p, e[:, :3]) + e[:, 3:4])
        hit = free & (d <= eps).all(axis=1)
        lab[todo[hit]] = k[hit]
    return lab


def split_patches(topology: MeshTopology, face_ids: np.ndarray) -> list[np.ndarray]:
    """Split faces into components connected through shared edges.

    Returns a list of (F_i,) int64 arrays of face ids, largest first; ties broken by
    the smallest face id so the order does not depend on input order of components.
    """
    face_ids = np.asarray(face_ids, dtype=np.int64)
    if face_ids.size == 0:
        return []
    _, comp = face_components(topology.face_edges[face_ids], len(topology.edges))
    order = np.argsort(comp, kind="stable")
    bounds = np.flatnonzero(np.diff(comp[order])) + 1
    groups = np.split(face_ids[order], bounds)
    groups.sort(key=lambda g_: (-g_.size, int(g_.min())))
    return groups


def plane_patches(topology: MeshTopology, face_plane: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Every plane's patches at once: ``(plane index, face ids)`` by plane, then as
    :func:`split_patches` orders them (largest first, ties by smallest face id).

    Faces are joined when they share an edge and carry the same plane label (``-1``: none).
    """
    face_plane = np.asarray(face_plane, dtype=np.int64)
    ids = np.flatnonzero(face_plane >= 0)
    return split_by_label(topology, ids, face_plane[ids])


def split_by_label(topology: MeshTopology, face_ids: np.ndarray, labels: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Components of ``face_ids`` connected through shared edges between faces of equal label:
    ``(label, face ids)``, by label, then largest first, ties by smallest face id (each label's
    part as :func:`split_patches` would give it)."""
    ids = np.asarray(face_ids, dtype=np.int64)
    lab = np.asarray(labels, dtype=np.int64)
    if ids.size == 0:
        return []
    _, comp = face_components(topology.face_edges[ids], len(topology.edges), lab)
    size = np.bincount(comp)
    label_of = np.zeros(size.size, dtype=np.int64)
    label_of[comp] = lab
    order = np.lexsort((ids, comp))
    bounds = np.flatnonzero(np.diff(comp[order])) + 1
    members = ids[order]
    first = members[np.r_[0, bounds]]  # sorted within each component: its first is its smallest
    groups = np.split(members, bounds)
    rank = np.lexsort((first, -size, label_of))
    return [(int(label_of[c]), groups[c]) for c in rank.tolist()]


_SMALL_LOOPS = 512  # below this many half-edges a plain walk beats the vectorised ranking


def _cycles_walk(starts: np.ndarray, ends: np.ndarray) -> list[np.ndarray] | None:
    """:func:`chain_cycles` by walking the half-edges in Python: the same cycles, each starting at its
    first half-edge in input order, in the order of those first half-edges."""
    nxt = dict(zip(starts.tolist(), ends.tolist()))
    seen = set()
    out = []
    for s in starts.tolist():
        if s in seen:
            continue
        cyc = [s]
        seen.add(s)
        v = nxt[s]
        while v != s:
            if v not in nxt or v in seen:
                return None
            cyc.append(v)
            seen.add(v)
            v = nxt[v]
        out.append(np.array(cyc, dtype=np.int64))
    return out


def chain_cycles(starts: np.ndarray, ends: np.ndarray) -> list[np.ndarray] | None:
    """Order half-edges ``starts[i] -> ends[i]`` into cycles (vectorised list ranking).

    Every start vertex must be unique.  Returns ordered start vertices per cycle,
    or None when the half-edges do not close into cycles.
    """
    m = starts.size
    if m <= _SMALL_LOOPS:
        return _cycles_walk(starts, ends)
    order = np.argsort(starts)
    pos = np.searchsorted(starts[order], ends)
    pos = np.clip(pos, 0, m - 1)
    if not np.all(starts[order][pos] == ends):
        return None
    nxt = order[pos]
    n_comp, comp = edge_components(m, np.arange(m), nxt)
    root = np.full(n_comp, m, dtype=np.int64)
    np.minimum.at(root, comp, np.arange(m))
    # break each cycle before its root, then rank by pointer jumping
    succ = nxt.copy()
    terminal = nxt == root[comp]
    succ[terminal] = np.flatnonzero(terminal)
    dist = (~terminal).astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(m, 2)))) + 1):
        dist = dist + dist[succ]
        succ = succ[succ]
    key = np.lexsort((-dist, comp))
    bounds = np.flatnonzero(np.diff(comp[key])) + 1
    return [starts[idx] for idx in np.split(key, bounds)]


def patch_topology(
    topology: MeshTopology,
    plane_index: int,
    face_ids: np.ndarray,
    *,
    facing: np.ndarray | None = None,
) -> PatchTopology | PatchProblem:
    """Boundary loops and interior vertices of one edge-connected patch.

    Parameters
    ----------
    topology : MeshTopology
    plane_index : int
    face_ids : (F,) int
    facing : (F,) float, optional
        Sign of each face's normal along the plane normal.  When the patch's faces
        are inconsistently oriented (flipped faces in the input), faces facing
        against the majority are reversed before the boundary is extracted: the
        patch is replaced anyway, and a planar patch has one natural orientation.
    """
    face_ids = np.asarray(face_ids, dtype=np.int64)
    faces = topology.faces[face_ids]
    if face_ids.size <= _SMALL_PATCH:
        out = _small_patch_topology(topology, plane_index, face_ids, faces)
        if out is not None:
            return out
    fe = topology.face_edges[face_ids].ravel()
    bnd, odd, wrong, counted = _patch_edges(faces, fe, len(topology.edges), topology.n_vertices)
    if odd.size:
        return PatchProblem("non-manifold edge inside the patch", np.unique(odd))
    # consistent orientation: the two half-edges of an interior edge run opposite ways
    if wrong.size and facing is not None:
        majority = 1.0 if float(np.sum(np.sign(facing))) >= 0 else -1.0
        flip = np.sign(facing) == -majority
        if flip.any():
            # [a, b, c] -> [a, c, b]: its half-edges (ac, cb, ba) are the old edge slots (2, 1, 0)
            faces = faces.copy()
            faces[flip] = faces[flip][:, [0, 2, 1]]
            fe2 = fe.reshape(-1, 3).copy()
            fe2[flip] = fe2[flip][:, [2, 1, 0]]
            bnd, _, wrong, counted = _patch_edges(faces, fe2.ravel(), len(topology.edges), topology.n_vertices)
    if wrong.size:
        bad = np.unique(topology.edges[wrong])
        return PatchProblem("inconsistent face orientation inside the patch", bad)
    starts, ends = bnd[:, 0], bnd[:, 1]
    if starts.size == 0:
        return PatchProblem("closed patch without boundary", np.zeros(0, dtype=np.int64))
    s_sorted = np.sort(starts)
    dup = s_sorted[1:][s_sorted[1:] == s_sorted[:-1]]
    if dup.size:
        return PatchProblem("pinched boundary (vertex with two boundary fans)", np.unique(dup))
    loops = chain_cycles(starts, ends)
    if loops is None:
        return PatchProblem("boundary does not close into loops", np.unique(bnd))
    short = _short_loops(loops)
    if short is not None:
        return short
    boundary = np.concatenate(loops)
    verts, in_patch = counted if counted is not None else np.unique(faces.ravel(), return_counts=True)
    is_bnd = np.zeros(verts.size, dtype=bool)
    is_bnd[np.searchsorted(verts, boundary)] = True  # the loops' vertices are the patch's
    return _with_interior(topology, plane_index, face_ids, faces, loops, boundary, verts, in_patch, is_bnd)


def _patch_edges(faces: np.ndarray, fe: np.ndarray, n_edges: int, n_vertices: int):
    """``(bnd, odd, wrong, counted)`` of a patch: its boundary half-edges (B, 2) (on an edge of no other
    patch face, in half-edge order), both ends of its half-edges on edges of three or more patch faces,
    the sorted ids of the edges whose two patch faces run them the same way, and ``(vertices, faces on
    each)`` (sorted; None where not counted).  The compiled kernel counts on arrays over the mesh's edges
    and vertices; without it a large patch counts on the mesh's edge array (linear), a small one on its
    own sorted edges (no array of all edges)."""
    kernel = patch_counts_kernel()
    if kernel is not None:
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        fe = np.ascontiguousarray(fe, dtype=np.int64)
        bnd, odd = np.empty((fe.size, 2), dtype=np.int64), np.empty(2 * fe.size, dtype=np.int64)
        wrong, verts, in_patch = (np.empty(fe.size, dtype=np.int64) for _ in range(3))
        sizes = np.zeros(4, dtype=np.int64)
        status = kernel(len(faces), n_edges, n_vertices, faces, fe, bnd, odd, wrong, verts, in_patch, sizes)
        if status == -1:
            raise ValueError(f"patch_topology: an index outside the mesh's {n_vertices} vertices or {n_edges} edges")
        if status == 0:
            nb, no, nw, nv = sizes.tolist()
            return bnd[:nb].copy(), odd[:no].copy(), wrong[:nw].copy(), (verts[:nv].copy(), in_patch[:nv].copy())
    if fe.size * 8 >= n_edges:
        count = np.bincount(fe, minlength=n_edges)
        he, conflict = orientation_conflict_mask(faces, fe, count, n_edges)
        per_he, wrong = count[fe], np.flatnonzero(conflict)
    else:
        uniq, inv, count = np.unique(fe, return_inverse=True, return_counts=True)
        he, conflict = orientation_conflict_mask(faces, inv, count, uniq.size)
        per_he, wrong = count[inv], uniq[conflict]
    return he[per_he == 1], he[per_he > 2].ravel(), wrong, None


def _short_loops(loops) -> PatchProblem | None:
    """A boundary loop of fewer than three vertices (two faces meeting at two vertices without sharing
    their edge, on a noisy mesh) bounds no polygon."""
    short = [lp for lp in loops if len(lp) < 3]
    if not short:
        return None
    return PatchProblem("boundary loop of fewer than 3 vertices", np.unique(np.concatenate(short)))


def _with_interior(topology, plane_index, face_ids, faces, loops, boundary, verts, in_patch, is_bnd):
    """The patch from its loops and its (sorted) vertices with their face counts in the patch, or
    the problem of an interior vertex that other faces share."""
    alone = in_patch == topology.vertex_face_count[verts]
    pinned = ~is_bnd & ~alone
    if np.any(pinned):
        return PatchProblem("interior vertex shared with faces outside the patch", verts[pinned])
    free = alone[np.searchsorted(verts, boundary)]
    return PatchTopology(plane_index, face_ids, faces, loops, boundary, verts[~is_bnd], free)


_SMALL_PATCH = 48  # up to this many faces, plain Python beats numpy's per-call cost


def _small_patch_topology(topology, plane_index, face_ids, faces) -> PatchTopology | PatchProblem | None:
    """:func:`patch_topology` for a few faces, in plain Python: the same result, or None where the
    general path must decide (a non-manifold edge, or faces to re-orient)."""
    fl = faces.tolist()
    fe = topology.face_edges[face_ids].tolist()
    first: dict = {}  # edge id -> its first half-edge, or None once a consistent twin was seen
    for (a, b, c), (e0, e1, e2) in zip(fl, fe):
        for e, h in ((e0, (a, b)), (e1, (b, c)), (e2, (c, a))):
            if e not in first:
                first[e] = h
            elif first[e] is None or first[e] != (h[1], h[0]):
                return None  # a third face, or two faces the same way round
            else:
                first[e] = None
    starts, ends = [], []
    for (a, b, c), (e0, e1, e2) in zip(fl, fe):
        for e, s_, t_ in ((e0, a, b), (e1, b, c), (e2, c, a)):
            if first[e] is not None:
                starts.append(s_)
                ends.append(t_)
    if not starts:
        return PatchProblem("closed patch without boundary", np.zeros(0, dtype=np.int64))
    if len(set(starts)) < len(starts):
        seen, dup = set(), set()
        for x in starts:
            (dup if x in seen else seen).add(x)
        return PatchProblem("pinched boundary (vertex with two boundary fans)", np.array(sorted(dup), dtype=np.int64))
    loops = _cycles_walk(np.array(starts, dtype=np.int64), np.array(ends, dtype=np.int64))
    if loops is None:
        bnd = np.array([starts, ends], dtype=np.int64)
        return PatchProblem("boundary does not close into loops", np.unique(bnd))
    short = _short_loops(loops)
    if short is not None:
        return short
    boundary = np.concatenate(loops)
    counts: dict = {}
    for tri in fl:
        for x in tri:
            counts[x] = counts.get(x, 0) + 1
    verts = np.array(sorted(counts), dtype=np.int64)
    in_patch = np.array([counts[x] for x in verts.tolist()], dtype=np.int64)
    on_loop = set(boundary.tolist())
    is_bnd = np.array([x in on_loop for x in verts.tolist()], dtype=bool)
    return _with_interior(topology, plane_index, face_ids, faces, loops, boundary, verts, in_patch, is_bnd)


def shrink_patch(
    topology: MeshTopology, face_ids: np.ndarray, bad_vertex_ids: np.ndarray, rings: int = 1
) -> np.ndarray:
    """Faces of the patch left after removing those within ``rings`` face rings of the bad vertices."""
    face_ids = np.asarray(face_ids, dtype=np.int64)
    faces = topology.faces[face_ids]
    bad = np.zeros(topology.n_vertices, dtype=bool)
    bad[np.asarray(bad_vertex_ids, dtype=np.int64)] = True
    drop = np.zeros(face_ids.size, dtype=bool)
    for _ in range(max(rings, 1)):
        drop |= bad[faces].any(axis=1)
        bad[faces[drop].ravel()] = True
    return face_ids[~drop]


def drop_minor_fans(
    topology: MeshTopology, face_ids: np.ndarray, vertex_ids: np.ndarray, vertices: np.ndarray | None = None
) -> np.ndarray:
    """Faces of the patch left after unpinching it: at each of ``vertex_ids`` where the patch's faces
    form several fans (two holes, or a hole and the border, meeting at one vertex), the faces of every
    fan but the largest are left out; nothing else is (a ring of faces around the vertex would be).

    The fans at a vertex are its patch faces connected through the patch edges at that vertex.  Between
    fans of one size, ``vertices`` (where given) decide by place (the fans' bounding boxes, by coordinates),
    so that any numbering of the mesh keeps the same one.
    """
    face_ids = np.asarray(face_ids, dtype=np.int64)
    vertex_ids = np.unique(np.asarray(vertex_ids, dtype=np.int64))
    if face_ids.size == 0 or vertex_ids.size == 0:
        return face_ids
    faces = topology.faces[face_ids]
    at = np.isin(faces, vertex_ids)
    rows, corner = np.nonzero(at)  # each (patch face, corner) at a pinch vertex
    v = faces[rows, corner]
    # the two edges of that face that meet at the vertex: corner c has edges (c-1, c) and (c, c+1)
    fe = topology.face_edges[face_ids[rows]]
    e_in = fe[np.arange(rows.size), (corner + 2) % 3]
    e_out = fe[np.arange(rows.size), corner]
    # faces of one fan at v share one of those edges: union them per (vertex, edge)
    key_v = np.searchsorted(vertex_ids, v)
    n = rows.size
    ek = np.r_[e_in, e_out] * np.int64(vertex_ids.size) + np.r_[key_v, key_v]
    node = np.r_[np.arange(n), np.arange(n)]
    order = np.argsort(ek, kind="stable")
    same = ek[order][1:] == ek[order][:-1]
    a, b = node[order][:-1][same], node[order][1:][same]
    _, fan = edge_components(n, a, b)
    size = np.bincount(fan)
    # per vertex, the largest fan stays
    best = np.full(vertex_ids.size, -1, dtype=np.int64)
    best_size = np.zeros(vertex_ids.size, dtype=np.int64)
    if vertices is None:
        by = np.argsort(-size[fan], kind="stable")
    else:  # ties by the fans' bounding boxes (their low corner, then their high one)
        corners = vertices[faces[rows]]
        box = np.full((fan.max() + 1, 6), np.inf)
        for j in range(3):
            np.minimum.at(box[:, j], fan, corners[:, :, j].min(axis=1))
            np.minimum.at(box[:, 3 + j], fan, -corners[:, :, j].max(axis=1))
        g = box[fan]
        by = np.lexsort(tuple(g[:, j] for j in range(5, -1, -1)) + (-size[fan],))
    for i in by.tolist():
        kv = key_v[i]
        if best[kv] < 0:
            best[kv], best_size[kv] = fan[i], size[fan[i]]
    drop = np.zeros(face_ids.size, dtype=bool)
    drop[rows[fan != best[key_v]]] = True
    return face_ids[~drop]


def pinch_vertices(topology: MeshTopology, label: np.ndarray) -> np.ndarray:
    """Vertices where the planar faces of their own plane form two or more fans (the region's boundary
    touches itself there): sorted ids (the compiled kernel of :mod:`planemesh.native`, else numpy)."""
    faces = topology.faces
    label = np.ascontiguousarray(label, dtype=np.int64)
    if label.shape != (topology.n_vertices,):
        raise ValueError(f"pinch_vertices: {label.size} labels for {topology.n_vertices} vertices")
    kernel = region_pinches_kernel()
    if kernel is not None:
        out = np.empty(topology.n_vertices, dtype=np.int64)
        face_edges = np.ascontiguousarray(topology.face_edges, dtype=np.int64)
        m = kernel(
            topology.n_vertices, len(faces), len(topology.edges), np.ascontiguousarray(faces), face_edges, label, out
        )
        if m >= 0:
            return out[:m].copy()
    lab = label[faces]
    planar = (lab[:, 0] >= 0) & (lab[:, 0] == lab[:, 1]) & (lab[:, 1] == lab[:, 2])
    if not planar.any():
        return np.zeros(0, dtype=np.int64)
    idx = np.flatnonzero(planar)
    fe = topology.face_edges.take(idx, axis=0).ravel()
    count = np.bincount(fe, minlength=len(topology.edges))
    # half-edge j of a face starts at its corner j (half_edges order)
    starts = faces.take(idx, axis=0).ravel()[count[fe] == 1]
    n_starts = np.bincount(starts, minlength=topology.n_vertices)
    return np.flatnonzero(n_starts >= 2)
