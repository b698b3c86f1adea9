"""Supportive Plane Correction of a whole scene: refine, then correct the chosen planes from the highest down."""

from __future__ import annotations

import logging
import math

import numpy as np

from ..config import RefineConfig, RunOptions
from ..errors import PlanesSchemaError
from ..intersections import faces_as_in, guard_pairs
from ..io import as_mesh_arrays
from ..planes import PlaneSet
from ..refine.pipeline import refine
from ..refine.regions import planar_face_labels
from ..topology import compact_vertices, face_normals
from .completion import CorrectionState, correct_plane
from .objects import PlaneSide
from .types import NoSupportivePlaneError, SupportConfig, SupportResult

__all__ = ["support_correct"]

log = logging.getLogger(__name__)


def _plane_up(state: CorrectionState, k: int, plane) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Up normal (towards the faces' outside), offset along it, and the plane's faces."""
    fl = planar_face_labels(state.faces, state.vertex_plane)
    pf = np.flatnonzero((fl == k) & (state.face_object < 0))
    if pf.size == 0:
        return None
    s = float(face_normals(state.vertices, state.faces[pf]).sum(axis=0) @ plane.normal)
    sign = 1.0 if s >= 0 else -1.0
    return sign * plane.normal, sign * plane.offset, pf


def _chosen_planes(planes: PlaneSet, plane_ids) -> tuple[list[int], bool]:
    """Plane indices to correct and whether that is the automatic choice."""
    auto = plane_ids is None or (isinstance(plane_ids, str) and plane_ids == "auto")
    ids = planes.ids
    if auto:
        marked = [k for k, p in enumerate(planes) if p.supportive]
        return marked or list(range(len(planes))), True
    chosen = []
    for pid in plane_ids:
        hit = np.flatnonzero(ids == int(pid))
        if hit.size == 0:
            raise PlanesSchemaError(f"plane id {pid}: not in planes (ids: {', '.join(map(str, ids.tolist()))})")
        chosen.append(int(hit[0]))
    return chosen, False


def _correct_all(start: CorrectionState, planes, chosen, *, auto, config, rconf, delta) -> CorrectionState:
    """Correct the chosen planes on a copy of ``start``, from the highest down along the mean up."""
    state = start.copy()
    ups = {}
    for k in chosen:
        got = _plane_up(state, k, planes[k])
        if got is None:
            if not auto:
                raise NoSupportivePlaneError(f"plane id {int(planes.ids[k])}: no mesh faces were assigned to it")
            continue
        ups[k] = got
    if not ups:
        raise NoSupportivePlaneError("no supportive plane found: no chosen plane has faces in the mesh")
    mean_up = np.sum([ups[k][0] * state.area(ups[k][2]) for k in ups], axis=0)
    mean_up = mean_up / (np.linalg.norm(mean_up) or 1.0)
    order = sorted(ups, key=lambda k: float(ups[k][1]) * float(np.sign(ups[k][0] @ mean_up) or 1.0))
    for k in order:
        got = _plane_up(state, k, planes[k])
        if got is None:
            continue
        before = state.copy()
        correct_plane(state, PlaneSide.of(k, planes[k], got[0], got[1]), got[2], config, rconf, delta)
        crossing = _crossing(before, state, planes[k])
        if len(crossing):
            # the completion, a cap or a bottom would pass through other faces: the plane stays as it was
            log.warning(
                "plane %d: left as it was: its completion and caps would make %d face pairs cross",
                planes[k].id,
                len(crossing),
            )
            report = state.reports[-1]
            for entry in report.patches:
                if entry.status == "completed":
                    entry.status = "skipped: its completion and caps would cross other faces"
            report.area_after, report.objects = report.area_before, []
            before.reports.append(report)
            state = before
    return state


def _crossing(before: CorrectionState, state: CorrectionState, plane) -> np.ndarray:
    """The face pairs of ``state`` that intersect and were not a pair of ``before`` (vertices at one place count
    as one: an object meets the scene where it stood), less the contacts of a face in the corrected plane with a
    face that has an edge in it (the side of a table top stitched to the completed top touches it along that
    edge from one side, and crosses nothing) and the pairs within one object (its cap over its own flat
    bottom)."""
    changed = ~faces_as_in(before.vertices, before.faces, state.vertices, state.faces)
    pairs = guard_pairs(state.vertices, state.faces, faces_of_interest=changed, weld=True) if changed.any() else []
    if not len(pairs):
        return pairs
    v = state.vertices
    eps = 1e-12 * max(float(np.ptp(v, axis=0).max()), 1e-300)
    on = np.abs(plane.signed_distance(v)) <= eps
    count = on[state.faces[pairs.ravel()]].sum(axis=1).reshape(-1, 2)
    touch = ((count[:, 0] == 3) & (count[:, 1] >= 2)) | ((count[:, 1] == 3) & (count[:, 0] >= 2))
    fo = state.face_object[pairs]
    inside = (fo[:, 0] >= 0) & (fo[:, 0] == fo[:, 1])  # a cap doubling its object's flat bottom (objects.py)
    return pairs[~touch & ~inside]


def _not_supportive(state: CorrectionState, config: SupportConfig) -> list:
    """Auto mode: the reports of planes with objects that are not horizontal facing up (a wall with a
    picture on it); raises when no plane qualifies."""
    with_objects = [r for r in state.reports if r.objects]
    if not with_objects:
        raise NoSupportivePlaneError("no supportive plane found: no plane has objects standing on it")
    up = None if config.up is None else np.asarray(config.up, float) / np.linalg.norm(config.up)
    if up is None:
        votes = np.sum([np.asarray(r.up) * r.area_before for r in with_objects], axis=0)
        up = votes / np.linalg.norm(votes)
    cos_h = math.cos(math.radians(config.horizontal_deg))
    bad = [r for r in with_objects if np.asarray(r.up) @ up < cos_h]
    if len(bad) == len(with_objects):
        raise NoSupportivePlaneError("no supportive plane found: no horizontal plane facing up has objects on it")
    return bad


def support_correct(
    mesh,
    planes: PlaneSet,
    *,
    plane_ids=None,
    config: SupportConfig | None = None,
    run: RunOptions | None = None,
) -> SupportResult:
    """Supportive Plane Correction of a mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh, MeshData or (vertices, faces)
    planes : PlaneSet
    plane_ids : list of int, "auto" or None
        Planes to correct.  None or "auto": the planes marked ``supportive``, or, when
        none is marked, every plane; in auto mode only roughly horizontal planes
        facing up with objects standing on them are kept.
    config : SupportConfig, optional
    run : RunOptions, optional
        How the refinement run first is run (processes, progress).

    Raises
    ------
    PlanesSchemaError
        A plane id that is not in ``planes``.
    NoSupportivePlaneError
        Auto mode found no supportive plane with objects on it.
    """
    config = config or SupportConfig()
    rconf = config.refine or RefineConfig(concise_seams=False, far_range=False)
    if not isinstance(planes, PlaneSet):
        raise PlanesSchemaError(f"planes: expected a PlaneSet, got {type(planes).__name__}")
    chosen, auto = _chosen_planes(planes, plane_ids)
    vertices, faces = as_mesh_arrays(mesh)
    rr = refine((vertices, faces), planes, config=rconf, run=run)
    delta = rr.voxel_size
    lab = rr.vertex_plane.copy()
    # vertices of patches refine left alone keep their assignment
    src = rr.vertex_source
    left = (lab < 0) & (src >= 0)
    lab[left] = rr.input_vertex_plane[src[left]]
    start = CorrectionState(rr.vertices.copy(), rr.faces.copy(), lab, np.full(len(rr.faces), -1, np.int64), [], [])
    for k in chosen:
        on = rr.input_vertex_plane == k
        start.input_residuals[k] = planes[k].signed_distance(vertices[on]) if on.any() else np.zeros(0)
    options = {"config": config, "rconf": rconf, "delta": delta}
    state = _correct_all(start, planes, chosen, auto=auto, **options)
    if auto:
        bad = _not_supportive(state, config)
        if bad:
            # not supportive (a wall with a picture on it): correct again from the refined scene without them
            keep_ids = [r.plane_id for r in state.reports if r.objects and all(r is not b for b in bad)]
            state = _correct_all(start, planes, _chosen_planes(planes, keep_ids)[0], auto=False, **options)
        else:
            state.reports = [r for r in state.reports if r.objects]
    vertices, faces, used = compact_vertices(state.vertices, state.faces)
    return SupportResult(
        vertices=vertices,
        faces=faces,
        face_object=state.face_object,
        vertex_plane=state.vertex_plane[used],
        planes=planes,
        objects=state.objects,
        plane_reports=state.reports,
        refine_summary=rr.summary(),
        voxel_size=delta,
    )
