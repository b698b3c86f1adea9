"""Lifting per-view plane instances to 3D planes over the scene's points (Sec. 3.1, Appendix A).

1. **Projection**: every point is projected into every view; the points falling in a plane
   instance are its members.  Occluded points are dropped: with a depth map by a depth test
   (``|z - D(u, v)| < occlusion_tol + occlusion_rel z``); without one by the paper's K-means(2) on the
   members' depths, keeping the near cluster — only when a real gap separates the two clusters,
   so that a floor seen at a grazing angle (depths spread continuously) keeps its far half.
2. **Co-occurrence graph** without n² memory: candidate edges are a spatial kNN graph plus, per
   view and instance, a few random pairs of its members (a sparse sample of the paper's clique of
   the instance, so that a large plane is one well-connected community rather than a lattice that
   modularity would cut into tiles).  An edge's weight is the number of views in which both ends
   fall in the same instance, counted exactly over all views; an edge whose ends fall in
   different instances in more views than in the same one is dropped.
3. **Leiden** communities (igraph ``community_leiden``, modularity), then a RANSAC plane per
   community (a second and third one when the rest is large), near-duplicates merged (normals
   within ``merge_angle_deg`` and each one's points on the other within the RANSAC threshold:
   the parts of a wall that an occluder splits in every view are one plane; or within
   ``absorb_angle_deg`` and the smaller one's points on the bigger one's plane: a narrow strip of a
   facade fits a normal degrees off), tiny planes dropped
   by area and point count.  With points back-projected from stereo depth (RGB-only data) a plane is
   refit on its SfM members, and dropped when its stereo points come from too few views or its SfM
   members bow like a curved surface (:func:`lift_from_labels`).

Output: a :class:`planemesh.PlaneSet` (normal, offset, basis points, member points, label,
supportive) oriented towards the cameras that saw each plane, and per-point plane labels.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from planemesh.fitting import fit_plane_lstsq, fit_plane_ransac
from planemesh.planes import Plane, PlaneSet, spread_basis

from .data import at_scene_depth, check_scene_lengths, scene_depth
from .errors import DatasetError, MissingDependencyError
from .masks import PlaneMasks, kmeans2

__all__ = [
    "LiftConfig",
    "LiftResult",
    "instance_labels",
    "cooccurrence_graph",
    "lift_planes",
    "lift_from_labels",
    "estimate_up",
]

log = logging.getLogger(__name__)

# scene-relative length defaults as fractions of the scene depth (3 cm, 0.05 m² and 1 cm at 2 m)
OCCLUSION_FRACTION = 0.015
AREA_FRACTION = 1 / 80
RANSAC_FLOOR_FRACTION = 0.005
_SCENE_LENGTHS = {"occlusion_tol": (OCCLUSION_FRACTION, 1), "min_area": (AREA_FRACTION, 2)}


@dataclass(frozen=True)
class LiftConfig:
    """Options of the lifting.

    Attributes
    ----------
    knn
        spatial neighbours per point in the candidate graph.
    pairs_per_view
        same-instance partners per point and view in the candidate graph (pseudo-random: a hash of the
        point, the view and the round, so other points do not move them).
    occlusion_tol
        how far a point may lie off the view's depth map and still count as seen, in
        scene units; None: 1.5% of the scene depth (:func:`data.scene_depth`; 3 cm at 2 m).
    occlusion_rel
        plus this fraction of its depth.
    kmeans_gap
        without depth, K-means(2) on depths drops the far cluster only when the gap
        between the clusters exceeds this fraction of the near cluster's median depth.
    resolution
        Leiden modularity resolution.
    ransac_threshold
        inlier distance (scene units) of the per-community RANSAC; 0 = 1% of the
        median camera-to-point distance, at least 0.5% of the scene depth (1 cm at 2 m).
    merge_angle_deg
        planes closer than this in normal are merge candidates.
    absorb_angle_deg
        a plane closer than this in normal to one with more points goes into it when its
        own points lie on that plane (median within the RANSAC threshold, 90% within twice it): a
        narrow strip of points (a pillar, the edge of a facade) fits a normal several degrees off.
    min_points
        smallest plane kept, in member points.
    min_area
        smallest plane kept, by its members' convex hull, in square scene units; None:
        1/80 of the squared scene depth (0.05 m² at 2 m).
    min_stereo_views
        with points back-projected from stereo depth (``point_origin``), a plane
        whose members are under ``min_sfm_fraction`` dataset (SfM) points must have its stereo
        points from at least this many views (inverse Simpson count of the views they come from):
        a wrong segment plane of one or two views (a textureless ceiling) is no plane.
    min_sfm_fraction
        see ``min_stereo_views``.
    max_bowl_ratio
        with ``point_origin``, a plane whose SfM members a quadric height field fits
        this many times better (RMS) than the plane is a curved surface (a ball, a cylinder), and
        goes: stereo normals are piecewise planar per image segment, so the masks cannot tell.
    seed
        random seed (pair sampling, RANSAC, Leiden).
    """

    knn: int = 10
    pairs_per_view: int = 1
    occlusion_tol: float | None = None
    occlusion_rel: float = 0.02
    kmeans_gap: float = 0.1
    resolution: float = 1.0
    ransac_threshold: float = 0.0
    merge_angle_deg: float = 3.0
    absorb_angle_deg: float = 15.0
    min_points: int = 30
    min_area: float | None = None
    min_stereo_views: float = 3.0
    min_sfm_fraction: float = 0.05
    max_bowl_ratio: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        check_scene_lengths(self, _SCENE_LENGTHS, DatasetError)

    def at_scale(self, depth: float) -> LiftConfig:
        """This configuration with its scene-relative lengths (None) fixed for a scene of median view depth ``depth``."""
        return at_scene_depth(self, depth, _SCENE_LENGTHS)

    def resolved(self, points, views) -> LiftConfig:
        """:meth:`at_scale` at the scene depth of ``points`` seen by ``views`` (itself when nothing is relative)."""
        if all(getattr(self, k) is not None for k in _SCENE_LENGTHS):
            return self
        return self.at_scale(scene_depth(points, views))


@dataclass(frozen=True, eq=False)
class LiftResult:
    """Planes and per-point labels.

    Attributes
    ----------
    planes
        the 3D planes, ids 0..K-1.
    point_labels
        ``[N]`` int64 plane id per point, -1 = not on a plane.
    communities
        ``[N]`` int64 Leiden community per point, -1 = in no instance.
    n_edges
        edges of the co-occurrence graph.
    up
        estimated gravity-up direction (from the cameras), or None.
    """

    planes: PlaneSet
    point_labels: np.ndarray
    communities: np.ndarray
    n_edges: int
    up: np.ndarray | None


def instance_labels(
    points: np.ndarray, views, masks: list[PlaneMasks], *, depths=None, config: LiftConfig | None = None
) -> np.ndarray:
    """``[N, V]`` int32: the instance of view v each point falls in (after occlusion filtering), -1 none."""
    pts = np.asarray(points, dtype=np.float64)
    cfg = (config or LiftConfig()).resolved(pts, views)
    labels = np.full((len(pts), len(views)), -1, dtype=np.int32)
    for v, (view, pm) in enumerate(zip(views, masks)):
        h, w = pm.instance.shape
        uv, z = view.project(pts)
        inside = (z > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        idx = np.flatnonzero(inside)
        if not len(idx):
            continue
        ui = uv[idx, 0].astype(np.int64)
        vi = uv[idx, 1].astype(np.int64)
        inst = pm.instance[vi, ui]
        depth = None if depths is None else depths[v]
        if depth is not None:
            d = depth[vi, ui]
            seen = (d <= 0) | (np.abs(z[idx] - d) < cfg.occlusion_tol + cfg.occlusion_rel * z[idx])
            inst = np.where(seen, inst, -1)
        else:
            for k in np.unique(inst[inst >= 0]):
                sel = np.flatnonzero(inst == k)
                if len(sel) < 4:
                    continue
                zz = z[idx[sel]]
                lab = kmeans2(zz[:, None])
                near = 0 if zz[lab == 0].mean() <= zz[lab == 1].mean() else 1
                zn, zf = zz[lab == near], zz[lab != near]
                if len(zf) and zf.min() - zn.max() > cfg.kmeans_gap * np.median(zn):
                    inst[sel[lab != near]] = -1
        labels[idx, v] = inst
    return labels


def _pair_weights(labels: np.ndarray, edges: np.ndarray, chunk: int = 200_000) -> tuple[np.ndarray, np.ndarray]:
    agree = np.zeros(len(edges), dtype=np.int32)
    disagree = np.zeros(len(edges), dtype=np.int32)
    for s in range(0, len(edges), chunk):
        a = labels[edges[s : s + chunk, 0]]
        b = labels[edges[s : s + chunk, 1]]
        both = (a >= 0) & (b >= 0)
        same = both & (a == b)
        agree[s : s + chunk] = same.sum(axis=1)
        disagree[s : s + chunk] = (both & ~same).sum(axis=1)
    return agree, disagree


def cooccurrence_graph(
    points: np.ndarray, labels: np.ndarray, *, config: LiftConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Sparse co-occurrence graph: ``edges [E, 2]`` (i < j) and ``weights [E]`` (views in the same instance)."""
    cfg = config or LiftConfig()
    n = len(points)
    active = np.flatnonzero((labels >= 0).any(axis=1))
    cand = []
    if len(active) > 1:
        k = min(cfg.knn + 1, len(active))
        _, nb = cKDTree(points[active]).query(points[active], k=k)
        nb = active[np.asarray(nb).reshape(len(active), -1)]
        cand.append(np.stack([np.repeat(active, nb.shape[1]), nb.ravel()], axis=1))
    for v in range(labels.shape[1]):
        col = labels[:, v]
        ids = np.flatnonzero(col >= 0)
        if len(ids) < 2:
            continue
        order = ids[np.argsort(col[ids], kind="stable")]
        inst = col[order]
        starts = np.flatnonzero(np.r_[True, inst[1:] != inst[:-1]])
        ends = np.r_[starts[1:], len(order)]
        for r in range(cfg.pairs_per_view):
            # shuffle inside each instance, pair each member with the next one (a ring); each point's key
            # hashes its own id, view and round, so a point more or less reorders only its own instance's ring
            key = inst + point_keys(order, cfg.seed, v, r)
            perm = order[np.argsort(key, kind="stable")]
            nxt = np.arange(1, len(order) + 1)
            nxt[ends - 1] = starts  # wrap around inside the instance
            cand.append(np.stack([perm, perm[nxt]], axis=1))
    if not cand:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int32)
    e = np.vstack(cand).astype(np.int64)
    e = np.sort(e, axis=1)
    e = e[e[:, 0] != e[:, 1]]
    e = np.unique(e[:, 0] * n + e[:, 1])
    e = np.stack([e // n, e % n], axis=1)
    agree, disagree = _pair_weights(labels, e)
    keep = (agree > 0) & (agree >= disagree)
    return e[keep], agree[keep]


def point_keys(ids: np.ndarray, *streams: int) -> np.ndarray:
    """``[N]`` floats in [0, 1): a fixed pseudo-random value per point id and stream (splitmix64 of both), the
    same whatever other points there are."""
    with np.errstate(over="ignore"):
        z = np.asarray(ids, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)
        for s in streams:
            z = z ^ (np.uint64(s & 0xFFFFFFFF) * np.uint64(0xD1B54A32D192ED03) + np.uint64(0x8CB92BA72F3D8DD7))
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * 2.0**-53


def _leiden(n: int, edges: np.ndarray, weights: np.ndarray, resolution: float, seed: int) -> np.ndarray:
    try:
        import igraph
    except ImportError:
        raise MissingDependencyError('lifting needs python-igraph: pip install "gsplane[train]"') from None
    import random

    igraph.set_random_number_generator(random.Random(seed))
    g = igraph.Graph(n=n, edges=edges, directed=False)
    part = g.community_leiden(
        objective_function="modularity",
        weights=weights.astype(np.float64).tolist(),
        resolution=resolution,
        n_iterations=2,
    )
    return np.asarray(part.membership, dtype=np.int64)


def estimate_up(views) -> np.ndarray | None:
    """Gravity up as the mean of the cameras' -y axes (photos are taken upright); None if they disagree."""
    if not views:
        return None
    ys = np.array([-v.R[1] for v in views])
    m = ys.mean(axis=0)
    if np.linalg.norm(m) < 0.5:
        return None
    return m / np.linalg.norm(m)


def _hull_area(p: np.ndarray, normal: np.ndarray) -> float:
    a = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    q = np.stack([p @ a, p @ b], axis=1)
    if len(q) < 3:
        return 0.0
    try:
        return float(ConvexHull(q).volume)
    except Exception:  # noqa: BLE001 - qhull: degenerate (collinear) sets have no area
        return 0.0


def lift_planes(
    points: np.ndarray,
    views,
    masks: list[PlaneMasks],
    *,
    depths=None,
    config: LiftConfig | None = None,
    voxel_size: float | None = None,
) -> LiftResult:
    """Lift per-view plane instances to 3D planes.

    Parameters
    ----------
    points
        ``[N, 3]`` scene points (SfM points or back-projected depth).
    views
        the posed views (``gsplane_train.data.View``), one per mask.
    masks
        per-view plane instances (``masks.planar_masks``).
    depths
        optional per-view depth maps (``[H, W]`` metres or None) for the occlusion test.
    config
        options.
    voxel_size
        δ written into the planes document, when known.

    Returns
    -------
    LiftResult
        Planes and per-point labels.
    """
    pts = _check_points(points)
    cfg = (config or LiftConfig()).resolved(pts, views)
    if len(views) != len(masks):
        raise DatasetError(f"masks: {len(masks)} plane-mask maps for {len(views)} views")
    labels = instance_labels(pts, views, masks, depths=depths, config=cfg)
    return lift_from_labels(pts, views, labels, config=cfg, voxel_size=voxel_size)


def _check_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise DatasetError(f"points: expected an [N, 3] array, got shape {pts.shape}")
    if len(pts) == 0:
        raise DatasetError("points: empty point cloud, nothing to lift")
    return pts


def lift_from_labels(
    points: np.ndarray,
    views,
    labels: np.ndarray,
    *,
    config: LiftConfig | None = None,
    voxel_size: float | None = None,
    point_origin: np.ndarray | None = None,
) -> LiftResult:
    """Steps 2-3 of the lifting from the ``[N, V]`` point-instance labels of :func:`instance_labels`.

    ``point_origin``: ``[N]`` -1 for the dataset's own (SfM) points, else the view whose stereo depth a
    point was back-projected from.  A plane's equation is then fit on its SfM members where they are
    enough (stereo points sit on per-segment planes, a few degrees off on small surfaces; stereo members
    farther than twice the RANSAC threshold from the refit plane leave it), and a
    plane of mostly stereo points needs them from several views (``min_stereo_views``), and one whose
    SfM members bow like a curved surface goes (``max_bowl_ratio``)."""
    pts = _check_points(points)
    cfg = (config or LiftConfig()).resolved(pts, views)
    if labels.shape != (len(pts), len(views)):
        raise DatasetError(f"labels: expected shape {(len(pts), len(views))}, got {labels.shape}")
    n = len(pts)
    edges, weights = cooccurrence_graph(pts, labels, config=cfg)
    in_any = (labels >= 0).any(axis=1)
    comm = np.full(n, -1, dtype=np.int64)
    if len(edges):
        member = _leiden(n, edges, weights, cfg.resolution, cfg.seed)
        comm[in_any] = member[in_any]
    # RANSAC threshold from the scene scale
    thr = cfg.ransac_threshold
    if thr <= 0:
        centres = np.array([v.centre for v in views])
        dist = np.median(
            np.min(np.linalg.norm(pts[:, None, :] - centres[None, :: max(1, len(views) // 20)], axis=2), axis=1)
        )
        thr = max(RANSAC_FLOOR_FRACTION * scene_depth(pts, views), 0.01 * float(dist))
    cand = []  # (equation, member point ids)
    ids_all, counts = np.unique(comm[comm >= 0], return_counts=True)
    for c in ids_all[counts >= cfg.min_points]:
        rest = np.flatnonzero(comm == c)
        size = len(rest)
        for attempt in range(3):
            if len(rest) < max(cfg.min_points, 0.2 * size):
                break
            # seeded by the community's own first point: another community's split does not move this fit
            eq, inl = fit_plane_ransac(pts[rest], thr, seed=[cfg.seed, int(rest[0]), attempt])
            if inl.sum() < max(cfg.min_points, 0.2 * size):
                break
            cand.append([eq, rest[inl]])
            rest = rest[~inl]
    planes = _merge_planes(cand, pts, thr, cfg)
    # keep planes big enough; orient each towards the cameras that saw it
    kept = []
    centres = np.array([v.centre for v in views])
    for eq, mem in planes:
        if len(mem) < cfg.min_points or _hull_area(pts[mem], eq[:3]) < cfg.min_area:
            continue
        if point_origin is not None:
            eq = _checked_with_stereo(eq, mem, pts, point_origin, thr, cfg)
            if eq is None:
                continue
            # members follow a refit equation: SfM members stay, stereo points must lie on it
            mem = mem[(point_origin[mem] < 0) | (np.abs(pts[mem] @ eq[:3] + eq[3]) < 2 * thr)]
            if len(mem) < cfg.min_points:
                continue
        seen = (labels[mem] >= 0).sum(axis=0)
        w = seen / max(seen.sum(), 1)
        side = float(w @ (centres @ eq[:3] + eq[3]))
        if side < 0:
            eq = -eq
        kept.append((eq, mem))
    kept.sort(key=lambda pm: -len(pm[1]))
    up = estimate_up(views)
    point_labels = np.full(n, -1, dtype=np.int64)
    plane_list = []
    for k, (eq, mem) in enumerate(kept):
        point_labels[mem] = k
        proj = pts[mem] - np.outer(pts[mem] @ eq[:3] + eq[3], eq[:3])
        label, supportive = _label(eq, kept, up)
        plane_list.append(
            Plane(
                id=k,
                normal=eq[:3],
                offset=float(eq[3]),
                basis=spread_basis(proj),
                points=pts[mem],
                label=label,
                supportive=supportive,
            )
        )
    log.info("lift: %d points, %d edges, %d communities, %d planes", n, len(edges), len(ids_all), len(plane_list))
    return LiftResult(PlaneSet(plane_list, voxel_size=voxel_size), point_labels, comm, len(edges), up)


def _checked_with_stereo(eq, mem, pts, origin, thr, cfg):
    """The plane ``eq`` of members ``mem`` refit on its SfM members when they are half ``min_points`` or
    more, or None when its members are mostly stereo points of too few views or its SfM members lie on
    a curved surface (:func:`lift_from_labels`)."""
    sfm = mem[origin[mem] < 0]
    stereo = origin[mem[origin[mem] >= 0]]
    if len(sfm) < cfg.min_sfm_fraction * len(mem) and len(stereo):
        c = np.bincount(stereo).astype(np.float64)
        if c.sum() ** 2 / (c**2).sum() < cfg.min_stereo_views:
            return None
    enough = max(3, cfg.min_points // 2)
    if len(sfm) < enough:
        return eq
    fit, inl = fit_plane_ransac(pts[sfm], thr, seed=cfg.seed)
    if inl.sum() < enough:
        return eq
    if _bowl_ratio(pts[sfm], fit[:3]) > cfg.max_bowl_ratio:
        return None
    return fit if float(fit[:3] @ eq[:3]) >= 0 else -fit


def _bowl_ratio(p: np.ndarray, normal: np.ndarray) -> float:
    """RMS residual of the best plane over that of the best quadric height field ``z = f(x, y)`` over
    the plane (about 1 on a plane with noise; a patch of a ball or a cylinder several times more)."""
    a = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    q = p - p.mean(axis=0)
    x, y, z = q @ a, q @ b, q @ normal
    one = np.ones_like(x)
    rms = []
    for A in (np.c_[x, y, one], np.c_[x * x, x * y, y * y, x, y, one]):
        r = z - A @ np.linalg.lstsq(A, z, rcond=None)[0]
        rms.append(float(np.sqrt(np.mean(r * r))))
    return rms[0] / max(rms[1], 1e-12 * (rms[0] + 1e-300))


def _merge_planes(cand, pts, thr, cfg):
    """Union of near-duplicate planes: normals within ``merge_angle_deg``, each one's points on the other;
    or within ``absorb_angle_deg``, the smaller one's points on the bigger one."""
    k = len(cand)
    if k < 2:
        return [(eq, mem) for eq, mem in cand]
    parent = list(range(k))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    cos_m = math.cos(math.radians(cfg.merge_angle_deg))
    cos_a = math.cos(math.radians(max(cfg.absorb_angle_deg, cfg.merge_angle_deg)))
    for i in range(k):
        for j in range(i + 1, k):
            ei, ej = cand[i][0], cand[j][0]
            cos = abs(ei[:3] @ ej[:3])
            if cos < cos_a:
                continue
            di = np.abs(pts[cand[j][1]] @ ei[:3] + ei[3])  # j's points on i's plane
            dj = np.abs(pts[cand[i][1]] @ ej[:3] + ej[3])
            if cos >= cos_m:
                same = np.median(di) <= thr and np.median(dj) <= thr
            else:  # the smaller one's points on the bigger one's plane
                d = di if len(cand[i][1]) >= len(cand[j][1]) else dj
                same = np.median(d) <= thr and np.percentile(d, 90) <= 2 * thr
            if same:
                parent[find(j)] = find(i)
    groups: dict[int, list[int]] = {}
    for i in range(k):
        groups.setdefault(find(i), []).append(i)
    out = []
    for g in groups.values():
        mem = np.unique(np.concatenate([cand[i][1] for i in g]))
        eq = cand[g[0]][0] if len(g) == 1 else fit_plane_lstsq(pts[mem])
        if len(g) > 1:
            mem = mem[np.abs(pts[mem] @ eq[:3] + eq[3]) < thr]
        out.append((eq, mem))
    return out


def _label(eq, planes, up) -> tuple[str, bool]:
    if up is None:
        return "plane", False
    c = float(eq[:3] @ up)
    cos_h = math.cos(math.radians(20.0))
    if c >= cos_h:
        heights = [-e[3] for e, _m in planes if float(e[:3] @ up) >= cos_h]
        return ("floor" if -eq[3] <= min(heights) + 1e-9 else "horizontal"), True
    if c <= -cos_h:
        return "ceiling", False
    if abs(c) <= math.sin(math.radians(20.0)):
        return "wall", False
    return "plane", False
