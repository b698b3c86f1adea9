"""Plane detection on meshes that come without planes.

Region growing over mesh faces (in the spirit of Rabbani et al. 2006, "Segmentation
of point clouds using smoothness constraint", applied to triangles):

1. Face normals are smoothed over a few vertex rings (per-face normals of
   reconstructed meshes are noisy by tens of degrees).
2. Seeds are taken in order of local flatness (agreement of a face's normal with
   its smoothed normal).  From a seed, a region grows over shared edges to faces
   whose smoothed normal is within ``angle_deg`` of the region's plane and whose
   vertices lie within ``max_distance`` of it; the plane is refitted (area-weighted
   least squares) each time the region has grown by half.
3. Regions smaller than ``min_area`` are dropped (their faces may join later regions).
4. Neighbouring regions that are coplanar (normals within ``merge_angle_deg``,
   mutual distances within ``max_distance``) are merged and refitted robustly
   (least squares, inliers within 2.5 sigma, twice).
5. A plane is *supportive* when objects stand on it: the geometry just around the
   holes of its region rises to one side of it.  Its normal is turned towards
   that side; when no ``up`` is given, up is the area-weighted consensus of these
   normals and supportive planes more than ``horizontal_deg`` from it are dropped.

Returns a PlaneSet (format v1) with member points (region vertices, subsampled),
basis points and labels (floor / ceiling / wall / horizontal / plane).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ._alloc import big_job
from .config import RunOptions
from .errors import ConfigError
from .fitting import fit_plane_lstsq, robust_sigma
from .io import as_mesh_arrays
from .planes import Plane, PlaneSet, spread_basis
from .progress import progress_bar
from .terraces import bent_or_curved, camera_up, merge_one_surface, point_planes, sensor_frame
from .topology import (
    build_topology,
    edge_components,
    exact_duplicate_map,
    face_adjacency_pairs,
    face_normals,
    gather_rows,
    median_edge_length,
    vertex_normals,
)

__all__ = ["DetectConfig", "DetectedPlane", "DetectResult", "detect_planes"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DetectConfig:
    """Options of :func:`detect_planes` (lengths in mesh units, metres assumed for defaults).

    Attributes
    ----------
    angle_deg : float
        Largest angle between a face's smoothed normal and the region's plane.
    max_distance : float or None
        Largest vertex distance to the region's plane.  None: 3 x median edge length.
    min_area : float or None
        Smallest plane area kept, in square mesh units.  None: ``min_area_fraction`` times the squared
        size of the scene (the diagonal of its 1st-99th percentile box), so the result does not depend
        on the mesh's units: 0.05 m² on a 5.6 m room, 50,000 mm² on the same room in millimetres.
    min_area_fraction : float
        See ``min_area``.
    merge_angle_deg : float
        Neighbouring regions closer than this in normal (and within ``max_distance``) merge.
    normal_smoothing : int
        Vertex rings of normal smoothing before growing.
    max_points : int
        Member points written per plane (region vertices, evenly subsampled).
    up : tuple or None
        Gravity-up direction, when known; else inferred from supportive planes.
    horizontal_deg : float
        Supportive planes must be within this angle of up.
    object_height : float or None
        Geometry rising this far above a hole marks an object standing on the plane.
        None: 5 x median edge length.
    far_range : bool
        Read a depth quantisation law from the data (:mod:`planemesh.noise`: a sensor frame in camera
        coordinates) and, where there is one, search the faces growing left on points, with tolerances that
        follow the depth (:mod:`planemesh.terraces`).  Meshes without one are not affected.
    """

    angle_deg: float = 20.0
    max_distance: float | None = None
    min_area: float | None = None
    min_area_fraction: float = 0.0016
    merge_angle_deg: float = 5.0
    normal_smoothing: int = 3
    max_points: int = 4000
    up: tuple | None = None
    horizontal_deg: float = 20.0
    object_height: float | None = None
    far_range: bool = True

    def __post_init__(self) -> None:
        def number(name, lo, hi, *, none=False, open_lo=False):
            value = getattr(self, name)
            if value is None and none:
                return
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if not ok or value < lo or value > hi or (open_lo and value == lo):
                raise ConfigError(
                    f"DetectConfig.{name}: expected a number in {'(' if open_lo else '['}{lo:g}, {hi:g}], got {value!r}"
                )

        for name in ("angle_deg", "merge_angle_deg", "horizontal_deg"):
            number(name, 0.0, 90.0, open_lo=True)
        number("max_distance", 0.0, math.inf, none=True, open_lo=True)
        number("object_height", 0.0, math.inf, none=True, open_lo=True)
        number("min_area", 0.0, math.inf, none=True)
        number("min_area_fraction", 0.0, 1.0)
        if not isinstance(self.far_range, bool):
            raise ConfigError(f"DetectConfig.far_range: expected True or False, got {self.far_range!r}")
        for name, lo in (("normal_smoothing", 0), ("max_points", 3)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < lo:
                raise ConfigError(f"DetectConfig.{name}: expected an integer >= {lo}, got {value!r}")
        if self.up is not None:
            up = np.asarray(self.up, dtype=np.float64) if not isinstance(self.up, str) else np.zeros(0)
            if up.shape != (3,) or not np.all(np.isfinite(up)) or not np.any(up):
                raise ConfigError(f"DetectConfig.up: expected a finite non-zero direction, got {self.up!r}")


@dataclass(frozen=True, eq=False)
class DetectedPlane:
    """One detected plane: equation, the faces of its region, area and RMS residual."""

    equation: np.ndarray
    face_ids: np.ndarray
    area: float
    rms: float
    supportive: bool = False
    label: str = "plane"


@dataclass(frozen=True, eq=False)
class DetectResult:
    """Planes found, as a PlaneSet and with their regions.

    Attributes
    ----------
    planes : PlaneSet
    regions : list of DetectedPlane
        In the PlaneSet's order.
    face_plane : (M,) int64
        Plane index of each face's region, -1 none.
    up : (3,) float64 or None
        The up direction used or inferred.
    voxel_size : float
    """

    planes: PlaneSet
    regions: list
    face_plane: np.ndarray
    up: np.ndarray | None
    voxel_size: float
    extra: dict = field(default_factory=dict)


def _face_adjacency(topology) -> sp.csr_matrix:
    """(M, M) faces sharing an edge."""
    a, b = face_adjacency_pairs(topology.face_edges)
    m = len(topology.faces)
    return sp.coo_matrix((np.ones(2 * a.size, bool), (np.r_[a, b], np.r_[b, a])), shape=(m, m)).tocsr()


def _distinct(ids: np.ndarray, scratch: np.ndarray) -> np.ndarray:
    """``ids`` without repeats (in no particular order), through a scratch array of the full size
    instead of a sort; ``scratch`` is left as it was."""
    pos = np.arange(ids.size)
    scratch[ids] = pos
    out = ids[scratch[ids] == pos]  # the last occurrence of each id
    scratch[ids] = -1
    return out


def _grow(seed, adj, fn, cent, tri, area, free, cos_min, tau, in_region, scratch):
    """Grow one region from ``seed``; returns (face ids, plane).  ``in_region`` (all False) and
    ``scratch`` (all -1) are full-size work arrays, given back as they came."""
    n = fn[seed].copy()
    c = cent[seed].copy()
    plane = np.r_[n, -n @ c]
    region = np.array([seed])
    in_region[seed] = True
    frontier = region
    refit_at = 8
    tau_eff = tau
    while frontier.size:
        nb = gather_rows(adj, frontier)[0]
        nb = np.sort(_distinct(nb[free[nb] & ~in_region[nb]], scratch))
        if nb.size == 0:
            break
        ok = np.abs(fn[nb] @ plane[:3]) >= cos_min
        d = np.abs(tri[nb] @ plane[:3] + plane[3])  # (k, 3) vertex distances
        ok &= d.max(axis=1) <= tau_eff
        new = nb[ok]
        if new.size == 0:
            break
        in_region[new] = True
        region = np.concatenate([region, new])
        frontier = new
        if region.size >= refit_at:
            refit_at = int(region.size * 1.5) + 1
            plane = fit_plane_lstsq(cent[region], area[region], like=plane)
            # noisier surfaces (far from a depth sensor) get a wider band, up to 4x the base
            res = np.abs(tri[region] @ plane[:3] + plane[3])
            tau_eff = float(np.clip(3.0 * robust_sigma(res, about=0.0), tau, 4.0 * tau))
    in_region[region] = False
    return region, plane


def _is_curved(points: np.ndarray, plane: np.ndarray, delta: float) -> bool:
    """True when a quadratic height field explains the region much better than its plane.

    Noise is high-frequency and a quadric cannot fit it; curvature (a cylinder, a
    bowl) is systematic and it can.  Regions flatter than 0.1δ RMS, and regions
    whose quadratic bulge is under 2% of their size, always pass.
    """
    if len(points) < 12:
        return False
    if len(points) > 20000:
        points = points[np.linspace(0, len(points) - 1, 20000).astype(np.int64)]
    n = plane[:3]
    h = points @ n + plane[3]
    r_plane = float(np.sqrt(np.mean(h**2)))
    if r_plane <= 0.1 * delta:
        return False
    u = np.cross(n, np.eye(3)[int(np.argmin(np.abs(n)))])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    c = points.mean(axis=0)
    x, y = (points - c) @ u, (points - c) @ v
    scale = max(float(np.sqrt(np.mean(x**2 + y**2))), 1e-12)
    x, y = x / scale, y / scale
    a = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(a, h, rcond=None)
    r_quad = float(np.sqrt(np.mean((a @ coef - h) ** 2)))
    if r_plane <= 2.5 * r_quad:
        return False
    # sagitta along each principal direction of the quadratic part, against the region's extent
    # that way: a sensor's slight warp (2 mm over 60 cm) is planar enough, a cylinder strip is not
    q = np.array([[coef[0], coef[1] / 2], [coef[1] / 2, coef[2]]])
    lam, vec = np.linalg.eigh(q)
    t = np.stack([x, y], axis=1) @ vec
    width = np.ptp(t, axis=0)
    sag = np.abs(lam) * width**2 / 4.0 * 1.0
    return bool(np.any(sag > 0.02 * width * scale))


def _robust_refit(vertices, faces_region, plane, tau):
    ids = np.unique(faces_region.ravel())
    pts = vertices[ids]
    p = plane
    for _ in range(2):
        d = pts @ p[:3] + p[3]
        sigma = max(robust_sigma(d, about=0.0), 1e-12)
        keep = np.abs(d) <= max(2.5 * sigma, 1e-9)
        if keep.sum() < 3:
            break
        p = fit_plane_lstsq(pts[keep], np.ones(int(keep.sum())), like=p)
    d = pts @ p[:3] + p[3]
    return p, float(np.sqrt(np.mean(d**2)))


@big_job()
def detect_planes(mesh, *, config: DetectConfig | None = None, run: RunOptions | None = None) -> DetectResult:
    """Detect planes on a triangle mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh, MeshData or (vertices (N,3), faces (M,3))
    config : DetectConfig, optional
    run : RunOptions, optional
        Only ``progress`` applies.

    Returns
    -------
    DetectResult
        ``.planes`` is ready for :func:`planemesh.refine` or :func:`planemesh.write_planes`.
    """
    config = config or DetectConfig()
    run = run or RunOptions()
    vertices, faces = as_mesh_arrays(mesh)
    canonical = exact_duplicate_map(vertices, faces) if len(faces) else None
    if canonical is not None:
        faces = canonical[faces]
    topo = build_topology(len(vertices), faces)
    delta = median_edge_length(vertices, topo.edges)
    empty = DetectResult(
        PlaneSet([], voxel_size=delta if delta > 0 else None), [], np.full(len(faces), -1, np.int64), None, delta
    )
    if len(faces) == 0 or not delta > 0:
        return empty
    used = np.unique(faces)
    noise, delta, tol_v, noisy = sensor_frame(vertices, used, topo.edges, delta, config.far_range)
    tau = config.max_distance if config.max_distance is not None else 3.0 * delta
    cos_min = math.cos(math.radians(config.angle_deg))
    vn = vertex_normals(vertices, faces, adjacency=topo.adjacency, smooth=config.normal_smoothing)
    raw = face_normals(vertices, faces)
    area = 0.5 * np.linalg.norm(raw, axis=1)
    fn = vn[faces].sum(axis=1)
    fl = np.linalg.norm(fn, axis=1)
    fn = np.where(fl[:, None] > 0, fn / np.maximum(fl, 1e-300)[:, None], 0.0)
    raw_unit = raw / np.maximum(2 * area, 1e-300)[:, None]
    flatness = np.abs(np.einsum("ij,ij->i", raw_unit, fn))
    tri = vertices[faces]
    cent = tri.mean(axis=1)
    adj = _face_adjacency(topo)
    valid = area > 0
    free = valid.copy()
    # where the depth noise exceeds the spacing (sigma over pitch * z), normals see terraces: a second pass seeds
    # there on points alone (terraces.py), over what growing on normals, tried everywhere first, left
    normals_ok = valid & ~noisy[faces].any(axis=1)
    tried = ~valid
    in_region = np.zeros(len(faces), dtype=bool)  # work arrays of _grow
    scratch = np.full(len(faces), -1, dtype=np.int64)
    seeds = np.argsort(-flatness, kind="stable")
    seeds = seeds[flatness[seeds] >= math.cos(math.radians(config.angle_deg / 2))]
    regions = []
    curved = _is_curved if noise is None else bent_or_curved(_is_curved, noise, delta)
    min_area = resolve_min_area(config, vertices[used])
    bar = progress_bar(enabled=run.progress, total=len(seeds), desc="detect planes", unit="seed")
    pos = 0
    shown = 0
    try:
        while pos < len(seeds):
            s = seeds[pos]
            pos += 1
            if tried[s] or not free[s]:
                continue
            bar.update(pos - shown)
            shown = pos
            region, plane = _grow(s, adj, fn, cent, tri, area, free, cos_min, tau, in_region, scratch)
            tried[region] = True
            a = float(area[region].sum())
            if a >= min_area and region.size >= 3 and not curved(vertices[np.unique(faces[region])], plane, delta):
                free[region] = False
                regions.append((region, plane))
        bar.update(pos - shown)
    finally:
        bar.close()
    if noise is not None:  # a sensor frame: its far geometry on points, with tolerances that follow the depth
        regions += point_planes(vertices, faces, adj, free, tol_v, area, min_area, curved, seeds=~normals_ok)
        regions = merge_one_surface(regions, vertices, faces, tol_v, area, max(config.merge_angle_deg, 15.0))
    regions = _merge_coplanar(regions, adj, vertices, faces, area, config, tau, topo, delta)
    out = []
    face_plane = np.full(len(faces), -1, dtype=np.int64)
    for region, plane in regions:
        plane, rms = _robust_refit(vertices, faces[region], plane, tau)
        out.append(DetectedPlane(plane, np.sort(region), float(area[region].sum()), rms))
    out.sort(key=lambda r: -r.area)
    for k, r in enumerate(out):
        face_plane[r.face_ids] = k
    out, up, evidence = _mark_supportive(out, vertices, faces, topo, face_plane, config, delta, noise is not None)
    planes = PlaneSet([_to_plane(k, r, vertices, faces, config) for k, r in enumerate(out)], voxel_size=delta)
    extra = {"up_from": evidence} | ({"depth_quantisation": noise.as_dict()} if noise is not None else {})
    return DetectResult(planes, out, face_plane, up, delta, extra)


def scene_size(points: np.ndarray) -> float:
    """Size of a scene: the diagonal of the box from the 1st to the 99th percentile of its points
    (robust to a few floaters), 0.0 for no points."""
    if len(points) == 0:
        return 0.0
    lo, hi = np.percentile(points, 1, axis=0), np.percentile(points, 99, axis=0)
    return float(np.linalg.norm(hi - lo))


def resolve_min_area(config: DetectConfig, points: np.ndarray) -> float:
    """The smallest plane area: ``config.min_area``, else its fraction of the squared scene size."""
    if config.min_area is not None:
        return max(float(config.min_area), 0.0)
    return config.min_area_fraction * scene_size(points) ** 2


def _near_twins(regions, vertices, topo, tau, delta, angle_deg: float = 1.0, gap: float = 5.0) -> np.ndarray:
    """(P, 2) pairs of regions that do not touch but are one surface: normals within ``angle_deg``,
    the larger one's plane fits the smaller region about as well as its own plane does (median
    distance at most 1.5 times its own plus the larger region's noise, and under ``tau / 2``), and
    their boundaries come within ``gap * delta`` of each other (a floor cut in two by a strip of
    faces the growth refused).  Left apart, such twins would compete for the same vertices when
    the mesh is refined."""
    eq = np.array([p for _, p in regions])
    cos = np.abs(eq[:, :3] @ eq[:, :3].T)
    ii, jj = np.nonzero(np.triu(cos >= math.cos(math.radians(angle_deg)), 1))
    if ii.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    cache: dict[int, tuple] = {}

    def info(i):
        if i not in cache:
            fe = topo.face_edges[regions[i][0]].ravel()
            uniq, count = np.unique(fe, return_counts=True)
            pts = vertices[np.unique(topo.faces[regions[i][0]])]
            own = float(np.median(np.abs(pts @ eq[i, :3] + eq[i, 3])))
            cache[i] = (pts, own, vertices[np.unique(topo.edges[uniq[count == 1]])])
        return cache[i]

    out = []
    for i, j in zip(ii.tolist(), jj.tolist()):
        (pi, oi, ri), (pj, oj, rj) = info(i), info(j)
        (ps, os_, _), (b, ob) = ((pi, oi, ri), (j, oj)) if len(pi) <= len(pj) else ((pj, oj, rj), (i, oi))
        fit = float(np.median(np.abs(ps @ eq[b, :3] + eq[b, 3])))
        if fit > min(1.5 * os_ + 1.4826 * ob, tau / 2) or not (len(ri) and len(rj)):
            continue
        d, _ = cKDTree(rj).query(ri, k=1, distance_upper_bound=gap * delta)
        if np.isfinite(d).any():
            out.append((i, j))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def _merge_coplanar(regions, adj, vertices, faces, area, config, tau, topo=None, delta=None):
    """Union regions that touch and describe the same plane, and (with ``topo`` and ``delta``) the
    near twins that do not quite touch (:func:`_near_twins`)."""
    if len(regions) < 2:
        return regions
    k = len(regions)
    label = np.full(adj.shape[0], -1, dtype=np.int64)
    for i, (region, _) in enumerate(regions):
        label[region] = i
    coo = adj.tocoo()
    a, b = label[coo.row], label[coo.col]
    touch = (a >= 0) & (b >= 0) & (a < b)
    pairs = np.unique(np.stack([a[touch], b[touch]], axis=1), axis=0) if touch.any() else np.zeros((0, 2), int)
    if topo is not None and delta is not None:
        pairs = np.vstack([pairs, _near_twins(regions, vertices, topo, tau, delta)])
    cos_merge = math.cos(math.radians(config.merge_angle_deg))
    parent = np.arange(k)

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i, j in pairs:
        pi, pj = regions[i][1], regions[j][1]
        if abs(pi[:3] @ pj[:3]) < cos_merge:
            continue
        # each region's centroid must lie on the other's plane
        ci = np.average(vertices[faces[regions[i][0]]].mean(axis=1), axis=0, weights=area[regions[i][0]])
        cj = np.average(vertices[faces[regions[j][0]]].mean(axis=1), axis=0, weights=area[regions[j][0]])
        if abs(ci @ pj[:3] + pj[3]) > tau or abs(cj @ pi[:3] + pi[3]) > tau:
            continue
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[rj] = ri
    groups: dict[int, list[int]] = {}
    for i in range(k):
        groups.setdefault(find(i), []).append(i)
    merged = []
    for members in groups.values():
        region = np.concatenate([regions[i][0] for i in members])
        plane = regions[members[0]][1]
        if len(members) > 1:
            cent = vertices[faces[region]].mean(axis=1)
            plane = fit_plane_lstsq(cent, area[region], like=plane)
        merged.append((region, plane))
    return merged


def _mark_supportive(regions, vertices, faces, topo, face_plane, config, delta, camera_frame=False):
    """Supportive planes: geometry around their holes rises to one side (objects standing on them)."""

    height = config.object_height if config.object_height is not None else 5.0 * delta
    rings = int(np.clip(np.ceil(2 * height / max(delta, 1e-12)), 3, 40))
    vadj = topo.adjacency
    side = np.zeros(len(regions))
    # work arrays, put back after each region: the rings cost what they reach, not the mesh size
    blocked = np.zeros(len(vertices), dtype=bool)  # on the plane's region, or reached already
    scratch = np.full(len(vertices), -1, dtype=np.int64)
    for k, r in enumerate(regions):
        n, d = r.equation[:3], r.equation[3]
        hole_vertices = _hole_vertices(vertices, topo, r.face_ids)
        if hole_vertices.size == 0:
            continue
        on_plane = np.unique(faces[r.face_ids])
        blocked[on_plane] = True
        frontier = hole_vertices
        blocked[frontier] = True
        found = []
        for _ in range(rings):
            nb = gather_rows(vadj, frontier)[0]
            frontier = _distinct(nb[~blocked[nb]], scratch)
            if frontier.size == 0:
                break
            blocked[frontier] = True
            found.append(frontier)
        blocked[on_plane] = False
        blocked[hole_vertices] = False
        # the hole vertices are on the plane's region: only the rings around them count
        ids = np.concatenate(found) if found else np.zeros(0, dtype=np.int64)
        blocked[ids] = False
        if ids.size == 0:
            continue
        h = vertices[ids] @ n + d
        up_mass, down_mass = float((h > height).sum()), float((h < -height).sum())
        if max(up_mass, down_mass) >= 3 and max(up_mass, down_mass) >= 4 * min(up_mass, down_mass):
            side[k] = 1.0 if up_mass > down_mass else -1.0
    up = None if config.up is None else np.asarray(config.up, float) / np.linalg.norm(config.up)
    # orientation: towards the objects on supportive planes, else the way the region's faces look
    facing = np.array([float(face_normals(vertices, faces[r.face_ids]).sum(axis=0) @ r.equation[:3]) for r in regions])
    eqs = [r.equation * (side[k] if side[k] else (1.0 if facing[k] >= 0 else -1.0)) for k, r in enumerate(regions)]
    cand = np.flatnonzero(side != 0)
    evidence = "given (up)" if up is not None else "none"
    if up is None and cand.size:
        # up: the direction shared by the largest area of candidate supportive planes
        normals = np.array([eqs[k][:3] for k in cand])
        areas = np.array([regions[k].area for k in cand])
        close = normals @ normals.T >= math.cos(math.radians(config.horizontal_deg))
        best = int(np.argmax(close.astype(float) @ areas))
        votes = (normals[close[best]] * areas[close[best], None]).sum(axis=0)
        up, evidence = votes / np.linalg.norm(votes), "supportive planes (objects stand on them)"
    if config.up is None and camera_frame:
        up, evidence = camera_up(
            up, evidence, [e[:3] for e in eqs], [r.area for r in regions], horizontal_deg=config.horizontal_deg
        )
    cos_h = math.cos(math.radians(config.horizontal_deg))
    out = []
    lowest = None
    if up is not None:
        horiz = [k for k, r in enumerate(regions) if abs(r.equation[:3] @ up) >= cos_h]
        if horiz:
            # height of a plane along up: -d for a normal along +up
            heights = {k: -(regions[k].equation[3] * np.sign(regions[k].equation[:3] @ up)) for k in horiz}
            lowest = min(heights, key=heights.get)
            highest = max(heights, key=heights.get)
    for k, r in enumerate(regions):
        eq = eqs[k]
        supportive = bool(side[k] != 0)
        label = "plane"
        if up is not None:
            c = float(eq[:3] @ up)
            if supportive and c < cos_h:
                supportive = False
            if abs(c) >= cos_h:
                label = "horizontal"
                if k == lowest and r.area >= 0.1 * max(x.area for x in regions):
                    label = "floor"
                    supportive = True
                    if c < 0:
                        eq = -eq
                elif k == highest and k != lowest and not supportive and c < 0 and facing[k] != 0:
                    label = "ceiling"  # the highest horizontal plane, its faces looking down
            elif abs(c) <= math.sin(math.radians(config.horizontal_deg)):
                label = "wall"
        out.append(DetectedPlane(eq, r.face_ids, r.area, r.rms, supportive, label))
    return out, up, evidence


def _hole_vertices(vertices, topo, face_ids):
    """Vertices on the region's boundary loops other than the outer one (robust to pinches).

    Boundary edges (used by one region face) are grouped into connected chains; the
    chain with the largest extent is the outer boundary, the others are holes.
    """
    fe = topo.face_edges[face_ids].ravel()
    uniq, count = np.unique(fe, return_counts=True)
    bedges = topo.edges[uniq[count == 1]]
    if len(bedges) == 0:
        return np.zeros(0, dtype=np.int64)
    ids, local = np.unique(bedges, return_inverse=True)
    local = local.reshape(-1, 2)
    n_comp, comp = edge_components(ids.size, local[:, 0], local[:, 1])
    if n_comp < 2:
        return np.zeros(0, dtype=np.int64)
    p = vertices[ids]
    lo = np.full((n_comp, 3), np.inf)
    hi = np.full((n_comp, 3), -np.inf)
    np.minimum.at(lo, comp, p)
    np.maximum.at(hi, comp, p)
    outer = int(np.argmax(np.linalg.norm(hi - lo, axis=1)))
    return ids[comp != outer]


def _to_plane(k, r: DetectedPlane, vertices, faces, config) -> Plane:
    ids = np.unique(faces[r.face_ids].ravel())
    n, d = r.equation[:3], r.equation[3]
    pts = vertices[ids]
    if len(pts) > config.max_points:
        pts = pts[np.linspace(0, len(pts) - 1, config.max_points).astype(np.int64)]
    basis = spread_basis(vertices[ids] - np.outer(vertices[ids] @ n + d, n))  # None for sliver regions
    return Plane(id=k, normal=n, offset=d, basis=basis, points=pts, label=r.label, supportive=r.supportive)
