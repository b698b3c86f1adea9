"""A lighter whole mesh on request: decimate the non-planar rest of a refined mesh.

:func:`simplify_rest` runs pymeshlab's quadric edge collapse (Garland-Heckbert, with MeshLab's
planar quadrics and normal and topology checks) on the faces that are not on a refined plane only.
Every face on a refined plane is left out of the selection, and so is every face that touches a
planar vertex no such face holds: MeshLab then never moves a vertex of a face outside the
selection, so the planes, their borders and the seams to the rest stay exactly as refine left
them (checked after the run: a moved planar vertex is an error, not a silent change).

pymeshlab is an optional dependency (``pip install "gsplane[simplify]"``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from ..errors import ConfigError, MissingDependencyError
from ..topology import build_topology, pinched_vertices, topology_summary
from .result import RefineResult

log = logging.getLogger("planemesh")

__all__ = ["simplify_rest", "rest_faces"]


def rest_faces(result: RefineResult) -> np.ndarray:
    """(M',) bool: the faces :func:`simplify_rest` may change.

    Not a face with all three vertices on refined planes, and not a face with a planar vertex that
    no such face holds (so every planar vertex keeps at least one locked face)."""
    fp = result.vertex_plane[result.faces] >= 0
    locked = fp.all(axis=1)
    held = np.zeros(len(result.vertices), dtype=bool)
    held[result.faces[locked].ravel()] = True
    loose = (result.vertex_plane >= 0) & ~held
    locked |= loose[result.faces].any(axis=1)
    return ~locked


def _pymeshlab():
    try:
        import pymeshlab
    except ImportError:  # pragma: no cover - depends on the install
        raise MissingDependencyError("simplify_rest needs pymeshlab: pip install 'gsplane[simplify]'") from None
    return pymeshlab


def simplify_rest(result: RefineResult, ratio: float, *, keep_open_borders: bool = False) -> RefineResult:
    """Decimate the rest of a refined mesh to ``ratio`` of its faces, planes and seams locked.

    Parameters
    ----------
    result : RefineResult
        From :func:`planemesh.refine`; not modified.
    ratio : float
        Fraction of the rest's faces to keep, in (0, 1]; 1 returns ``result`` unchanged.
    keep_open_borders : bool
        Keep the open borders of the rest (the scan's edge, holes) where they are.

    Returns
    -------
    RefineResult
        Same planes and counts before; vertices, faces and their provenance after the decimation.
        A vertex the decimation moved keeps the ``vertex_source`` and ``attribute_source`` (colour) of
        the vertex it was (as refine's snapped vertices do); a face it changed has ``face_source`` -1.
    """
    if not (isinstance(ratio, (int, float)) and 0 < ratio <= 1):
        raise ConfigError(f"simplify_rest: ratio must be in (0, 1], got {ratio!r}")
    sel = rest_faces(result)
    n_sel = int(sel.sum())
    target = int(round(ratio * n_sel))
    if ratio >= 1 or n_sel == 0 or target >= n_sel:
        return result
    # in halving stages, each kept only when it adds no non-manifold edge, pinch or topology change; a stage
    # that does is run again with the surroundings of the defects pinned (their faces locked from then on;
    # 2, 4, 8, 16 rings on the tries after each other), and at last with the open borders kept.  The refined
    # mesh's own non-manifold edges and pinched vertices are pinned with two rings from the start: MeshLab's
    # collapses there broke the guard on every try, and the rings grown around them locked most of the rest
    t0 = time.perf_counter()
    n_stages = max(1, math.ceil(math.log(ratio) / math.log(0.5)))
    before = topology_summary(len(result.vertices), result.faces)
    cur = result
    pinned = _around(cur, np.flatnonzero(_defects(cur.faces, len(cur.vertices))), rings=2)
    for stage in range(1, n_stages + 1):
        goal = max(int(round(n_sel * ratio ** (stage / n_stages))), 1)
        for attempt in range(_ATTEMPTS + 1):
            rest = rest_faces(cur)
            free = rest & ~pinned[cur.faces].any(axis=1)
            locked_rest = int(rest.sum()) - int(free.sum())
            # the last try keeps the open borders where they are (MeshLab then pinches nothing here)
            keep = keep_open_borders or attempt == _ATTEMPTS
            out, old = _decimate(cur, free, max(goal - locked_rest, 1), keep)
            if _same_shape(topology_summary(len(out.vertices), out.faces), before):
                cur, pinned = out, pinned[old]
                break
            pinned |= _around(cur, old[_defects(out.faces, len(out.vertices))], rings=2 << attempt)
        else:
            log.warning(
                "simplify_rest: collapses kept pinching the mesh; stopped at %d of %d stages", stage - 1, n_stages
            )
            break
    return dataclasses.replace(cur, seconds=result.seconds + time.perf_counter() - t0)


_ATTEMPTS = 4


def _same_shape(after: dict, before: dict) -> bool:
    """No new non-manifold edge or pinched vertex, no new hole, no part split off or joined, the genus (from
    χ = 2C - 2g - b) unchanged; a hole may close (a small hole collapsed to nothing)."""
    return (
        after["non_manifold"] <= before["non_manifold"]
        and after["non_manifold_vertices"] <= before["non_manifold_vertices"]
        and after["boundary_loops"] <= before["boundary_loops"]
        and after["components"] == before["components"]
        and after["euler"] + after["boundary_loops"] == before["euler"] + before["boundary_loops"]
    )


def _around(result: RefineResult, seeds: np.ndarray, rings: int = 2) -> np.ndarray:
    """(N,) bool: ``seeds`` (vertex ids) and their ``rings``-ring."""
    near = np.zeros(len(result.vertices), dtype=bool)
    near[seeds] = True
    for _ in range(rings):
        near[result.faces[near[result.faces].any(axis=1)].ravel()] = True
    return near


def _defects(faces: np.ndarray, n: int) -> np.ndarray:
    """(n,) bool: vertices on a non-manifold edge (more than two faces) or pinched (not one fan)."""
    topo = build_topology(n, faces)
    bad = pinched_vertices(n, faces, topology=topo)
    bad[topo.edges[topo.edge_face_count > 2].ravel()] = True
    return bad


def _decimate(result: RefineResult, sel: np.ndarray, target: int, keep_open_borders: bool):
    """MeshLab's quadric edge collapse of the faces ``sel`` to ``target`` of them: (result, old ids)."""
    pml = _pymeshlab()
    v0 = np.ascontiguousarray(result.vertices, dtype=np.float64)
    f0 = np.ascontiguousarray(result.faces, dtype=np.int32)
    ms = pml.MeshSet()
    ms.add_mesh(
        pml.Mesh(
            vertex_matrix=v0,
            face_matrix=f0,
            v_scalar_array=np.arange(len(v0), dtype=np.float64),
            f_scalar_array=np.where(sel, -1.0 - np.arange(len(f0)), 1.0 + np.arange(len(f0))),
        )
    )
    ms.compute_selection_by_condition_per_face(condselect="fq < 0")
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=target,
        selected=True,
        preserveboundary=keep_open_borders,
        preservenormal=True,
        preservetopology=True,
        planarquadric=True,
        optimalplacement=True,
        autoclean=False,
    )
    out = ms.current_mesh()
    return _mapped(result, out.vertex_matrix(), out.face_matrix(), out.vertex_scalar_array(), out.face_scalar_array())


def _mapped(result: RefineResult, v, f, vq, fq) -> tuple[RefineResult, np.ndarray]:
    """The decimated mesh with its provenance, and the vertex of ``result`` each of its vertices was:
    carried through the scalars MeshLab was given (vertex ``vq`` = old id, face ``|fq| - 1``)."""
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    # drop vertices no face uses (the collapsed ones), keeping the order
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    remap = np.cumsum(used) - 1
    v, f, vq = v[used], remap[f], np.asarray(vq)[used]
    old = np.rint(vq).astype(np.int64)
    if len(old) and (old.min() < 0 or old.max() >= len(result.vertices)):
        raise RuntimeError("simplify_rest: pymeshlab lost the vertex provenance")
    moved = np.any(v != result.vertices[old], axis=1)
    planar = result.vertex_plane[old] >= 0
    if np.any(moved & planar):
        raise RuntimeError(f"simplify_rest: {int((moved & planar).sum())} planar vertices moved")
    face_old = np.rint(np.abs(np.asarray(fq))).astype(np.int64) - 1
    same = np.all(old[f] == result.faces[face_old], axis=1) & ~moved[f].any(axis=1)
    mapped = dataclasses.replace(
        result,
        vertices=v,
        faces=f,
        face_source=np.where(same, result.face_source[face_old], -1),
        vertex_source=result.vertex_source[old],
        attribute_source=result.attribute_source[old],
        vertex_plane=np.where(moved, -1, result.vertex_plane[old]),
    )
    return mapped, old
