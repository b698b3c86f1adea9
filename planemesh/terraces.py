"""Planes found on points where face normals are unusable: the terraced walls and floors of far-range depth.

:func:`planemesh.detect_planes` grows regions over faces whose smoothed normals agree with the region's plane.
On a sensor frame at range that finds only islands: a wall 5 m from a Kinect is a staircase of 7 cm terraces
whose depth flickers between levels, and its face normals point along the terrace edges.  Where a depth
quantisation law was read from the data (:mod:`planemesh.noise`, :func:`sensor_frame`), the faces that growing
left are searched again on their vertices alone, seeded where the depth noise exceeds the vertex spacing:

1. A seed face (in order of depth, far first: the near geometry had its chance with normals) gives a
   neighbourhood of at least ``neighbourhood`` faces over shared edges.  Its plane is a linear regression of
   inverse depth on the image coordinates (:class:`_InverseDepth`: a disparity sensor's error is in ``1/z``),
   Tukey-weighted at ``τ_v``, each vertex's tolerance (the voxel plus 2.5 sigma of the depth noise at its
   depth); it is kept when ``min_inliers`` of the neighbourhood are within their tolerance of it.
2. The region is the connected set of faces, among those left, whose vertices are all within their ``τ_v``
   of the plane, grown from the seed; it is refitted (area-weighted) and grown again, twice.
3. It is kept when it has ``min_area`` and is neither a strip (narrower than its tolerance: a strip's plane
   turns about its long axis), bent (:func:`_bent`) nor curved (the smooth-mesh quadric test), at its noise.
4. Regions (from growing or from here) that are one surface merge: normals within ``merge_angle_deg`` and
   each one's vertices, at the median, within their tolerance of the other's plane.  A real step (a door frame
   3 cm proud of a near wall, a table top over the floor) is further from the other plane than the tolerance
   at its depth, and stays apart.
"""

from __future__ import annotations

import math

import numpy as np

from .fitting import fit_plane_lstsq
from .noise import angular_pitch, depth_quantisation, normals_lost, vertex_tolerance
from .topology import gather_rows

__all__ = ["point_planes", "merge_one_surface", "camera_up", "walls_up", "bent_or_curved", "sensor_frame"]


def _neighbourhood(seed, adj, allowed, size) -> np.ndarray:
    """At least ``size`` faces around ``seed`` over shared edges, among ``allowed`` ones, breadth first."""
    seen = np.zeros(adj.shape[0], dtype=bool)
    seen[seed] = True
    out = [np.array([seed])]
    frontier = out[0]
    total = 1
    while frontier.size and total < size:
        nb = gather_rows(adj, frontier)[0]
        nb = np.unique(nb[allowed[nb] & ~seen[nb]])
        seen[nb] = True
        out.append(nb)
        total += nb.size
        frontier = nb
    return np.concatenate(out)


class _InverseDepth:
    """The frame in inverse depth: each vertex as ``(x/z, y/z)`` and ``w = 1/z``, with its tolerance in ``w``.

    A plane ``a x + b y + c z = 1`` is ``w = a x/z + b y/z + c``: linear in the image coordinates, so a plane is
    a linear regression of ``w`` with its error in ``w`` alone, which is where a disparity sensor's error is
    (its depth steps are even steps of ``1/z``).  A 3D least-squares plane of a small neighbourhood at range is
    not: its terraces are as deep as it is wide, and the fit tilts towards the rays.
    """

    def __init__(self, vertices: np.ndarray, tol_v: np.ndarray):
        z = vertices[:, 2]
        self.design = np.c_[vertices[:, 0] / z, vertices[:, 1] / z, np.ones(len(z))]
        self.w = 1.0 / z
        self.tol = tol_v / z**2  # a distance along the ray, in w

    def residual(self, ids: np.ndarray, coef: np.ndarray) -> np.ndarray:
        """Residuals of vertices ``ids`` in units of their tolerance."""
        return (self.w[ids] - self.design[ids] @ coef) / self.tol[ids]

    def fit(self, ids: np.ndarray, weights: np.ndarray | None = None, iterations: int = 5) -> np.ndarray | None:
        """``(a, b, c)`` by weighted least squares, then Tukey-biweight reweighting at each vertex's tolerance."""
        if len(ids) < 3:
            return None
        base = np.ones(len(ids)) if weights is None else weights
        a, y, w = self.design[ids], self.w[ids], base.copy()
        coef = None
        for _ in range(iterations):
            if np.count_nonzero(w) < 3:
                break
            sw = np.sqrt(w)
            sol, _res, rank, _sv = np.linalg.lstsq(a * sw[:, None], y * sw, rcond=None)
            if rank < 3:
                return coef
            coef = sol
            r = (y - a @ coef) / self.tol[ids]
            w = base * np.where(np.abs(r) < 1.0, (1.0 - r * r) ** 2, 0.0)
        return coef

    @staticmethod
    def plane(coef: np.ndarray) -> np.ndarray:
        """The 3D plane ``[n, d]`` of ``coef``, its normal away from the camera (the origin is on its negative
        side)."""
        n = np.asarray(coef, dtype=np.float64)
        length = float(np.linalg.norm(n))
        return np.r_[n, -1.0] / length


def _region(frame, coef, seed_faces, faces, free, adj) -> np.ndarray:
    """The faces among ``free`` with every vertex within its tolerance of the plane ``coef``, connected over
    shared edges to the inliers among ``seed_faces`` (grown breadth first: the cost is the region's)."""

    def inliers(ids):
        r = frame.residual(faces[ids].ravel(), coef).reshape(-1, 3)
        return ids[(np.abs(r) <= 1.0).all(axis=1)]

    seen = np.zeros(adj.shape[0], dtype=bool)
    seed_faces = seed_faces[free[seed_faces]]
    seen[seed_faces] = True
    frontier = inliers(seed_faces)
    out = [frontier]
    while frontier.size:
        nb = gather_rows(adj, frontier)[0]
        nb = np.unique(nb[free[nb] & ~seen[nb]])
        seen[nb] = True
        frontier = inliers(nb)
        out.append(frontier)
    return np.concatenate(out)


def _thin(points: np.ndarray, plane: np.ndarray, noise: float) -> bool:
    """True when the region is a strip: its spread across, in its plane (a standard deviation), under ``noise``.
    A strip's plane turns freely about its long axis, and at range wide tolerances let a wrong plane grow one
    (a column of terraces along a ray)."""
    n = plane[:3]
    u = np.cross(n, np.eye(3)[int(np.argmin(np.abs(n)))])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    uv = (points - points.mean(axis=0)) @ np.c_[u, v]
    minor = float(np.sqrt(max(np.linalg.eigvalsh(np.cov(uv.T))[0], 0.0)))
    return minor < noise


def _bent(points: np.ndarray, plane: np.ndarray, noise: float) -> bool:
    """True when a quadratic height field over the region explains more than noise: the part of the residual it
    removes exceeds half the noise, and its sagitta is over 2% of the region's width.  At range the noise is
    as large as the bulge of a person or a column across a plane's band, so the ratio test of smooth meshes (a
    quadric 2.5 times better) never fires; a wall's warp stays under both.  (Not a significance test against
    the 3 sigma² / N that noise alone removes: a real Kinect wall at 6 m bends by 3.5% of its width, more than
    strips of a person do, and significantly.)"""
    if len(points) < 12:
        return False
    if len(points) > 20000:
        points = points[np.linspace(0, len(points) - 1, 20000).astype(np.int64)]
    n = plane[:3]
    u = np.cross(n, np.eye(3)[int(np.argmin(np.abs(n)))])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    c = points.mean(axis=0)
    xy = (points - c) @ np.c_[u, v]
    scale = max(float(np.sqrt(np.mean((xy**2).sum(axis=1)))), 1e-12)
    x, y = xy[:, 0] / scale, xy[:, 1] / scale
    h = points @ n + plane[3]
    a = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
    coef, *_ = np.linalg.lstsq(a, h, rcond=None)
    removed2 = float(np.mean(h**2) - np.mean((a @ coef - h) ** 2))
    if removed2 <= (0.5 * noise) ** 2:
        return False
    lam, vec = np.linalg.eigh(np.array([[coef[0], coef[1] / 2], [coef[1] / 2, coef[2]]]))
    width = np.ptp(np.stack([x, y], axis=1) @ vec, axis=0)
    return bool(np.any(np.abs(lam) * width**2 / 4.0 > 0.02 * width * scale))


def bent_or_curved(curved, model, base: float):
    """The not-a-plane test of a sensor frame's regions: ``curved(points, plane, delta)`` (the smooth-mesh
    test), or a strip (:func:`_thin`) or bent (:func:`_bent`) at the points' noise (their median tolerance,
    :func:`~planemesh.noise.vertex_tolerance` at ``base`` under ``model``, and a third of it as a standard
    deviation).  At range a strip of a person or a column, a third of a metre wide, is as flat as the noise: only
    its shape tells."""

    def test(points, plane, delta):
        tol = float(np.median(vertex_tolerance(points, base, model)))
        noise = tol / 3.0
        return curved(points, plane, max(delta, noise)) or _thin(points, plane, tol) or _bent(points, plane, noise)

    return test


def sensor_frame(vertices: np.ndarray, used: np.ndarray, edges: np.ndarray, delta: float, enabled: bool = True):
    """``(model, δ, tol_v, noisy)``: the depth quantisation of a sensor frame (None for any other mesh, or when
    not ``enabled``, which keeps ``delta``, a tolerance of ``delta`` everywhere and no noisy vertex), the frame's
    voxel (its spacing across the rays at the median depth: a median edge length there is mostly terrace
    risers), each vertex's tolerance (that voxel plus 2.5 sigma of the depth noise at its depth), and the
    vertices whose depth noise exceeds the spacing at their depth (their normals see terraces)."""
    model = depth_quantisation(vertices[used]) if enabled else None
    pitch = angular_pitch(vertices, edges) if model is not None else 0.0
    if not pitch > 0:
        return model, delta, vertex_tolerance(vertices, delta, model), np.zeros(len(vertices), dtype=bool)
    delta = pitch * float(np.median(vertices[used, 2]))
    return model, delta, vertex_tolerance(vertices, delta, model), normals_lost(vertices, model, pitch)


def point_planes(vertices, faces, adj, free, tol_v, area, min_area, curved, *, seeds=None, neighbourhood: int = 1500,
                 min_inliers: float = 0.7, max_failures: int = 1000) -> list[tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """Regions ``(face ids, plane [n, d])`` found on points among the ``free`` faces (the module's steps 1-3).

    ``tol_v`` is the per-vertex tolerance, ``curved(points, plane, noise)`` the not-a-plane test
    (:func:`bent_or_curved`); ``free`` is updated (faces taken are no longer free).  Only faces where ``seeds``
    (M,) is True seed (all free ones by default); regions grow over every free face.  A seed's neighbourhood must be a plane: ``min_inliers`` of
    its vertices within their tolerance of its fit (a person's front at range fits a plane at some offset,
    but most of it lies off that plane).
    """
    frame = _InverseDepth(vertices, tol_v)
    depth = vertices[faces].mean(axis=1)[:, 2]
    order = np.argsort(-depth, kind="stable")
    order = order[free[order] & (area[order] > 0) & (True if seeds is None else seeds[order])]
    tried = ~free.copy()
    out = []
    failures = 0
    for s in order:
        if tried[s] or not free[s]:
            continue
        if failures >= max_failures:
            break
        near = _neighbourhood(int(s), adj, free, neighbourhood)
        tried[near] = True
        vids = np.unique(faces[near])
        coef = frame.fit(vids)
        if coef is not None and np.mean(np.abs(frame.residual(vids, coef)) <= 1.0) < min_inliers:
            coef = None
        region = np.zeros(0, dtype=np.int64)
        for _ in range(3 if coef is not None else 0):
            region = _region(frame, coef, near, faces, free, adj)
            if region.size < 3:
                break
            vr = np.unique(faces[region])
            w = np.bincount(faces[region].ravel(), weights=np.repeat(area[region], 3), minlength=len(vertices))[vr]
            coef = frame.fit(vr, w) if len(vr) >= 3 else coef
        a = float(area[region].sum()) if region.size else 0.0
        if coef is None or region.size < 3 or a < min_area:
            failures += 1
            continue
        plane = frame.plane(coef)
        vr = np.unique(faces[region])
        if curved(vertices[vr], plane, float(np.median(tol_v[vr])) / 3.0):
            tried[region] = True
            failures += 1
            continue
        free[region] = False
        tried[region] = True
        out.append((region, plane))
        failures = 0
    return out


def _median_distance(vertices, faces, region, plane) -> float:
    vr = np.unique(faces[region])
    return float(np.median(np.abs(vertices[vr] @ plane[:3] + plane[3])))


def merge_one_surface(regions, vertices, faces, tol_v, area, merge_angle_deg: float):
    """Merge the regions that are one surface (step 4), each merged pair refitted.

    ``regions`` is a list of ``(face ids, plane)``; returns the new list.
    """
    cos_m = math.cos(math.radians(merge_angle_deg))
    regions = list(regions)
    alive = [True] * len(regions)
    tol_med = [float(np.median(tol_v[np.unique(faces[r])])) for r, _ in regions]
    for i in range(len(regions)):
        if not alive[i]:
            continue
        for j in range(len(regions)):
            if j == i or not alive[j]:
                continue
            (ri, pi), (rj, pj) = regions[i], regions[j]
            if abs(pi[:3] @ pj[:3]) < cos_m:
                continue
            if _median_distance(vertices, faces, ri, pj) > tol_med[i]:
                continue
            if _median_distance(vertices, faces, rj, pi) > tol_med[j]:
                continue
            big, small = (j, i) if area[rj].sum() >= area[ri].sum() else (i, j)
            rb, pb = regions[big]
            merged = np.concatenate([rb, regions[small][0]])
            vr = np.unique(faces[merged])
            w = np.bincount(faces[merged].ravel(), weights=np.repeat(area[merged], 3), minlength=len(vertices))[vr]
            regions[big] = (merged, fit_plane_lstsq(vertices[vr], w, like=pb))
            tol_med[big] = float(np.median(tol_v[vr]))
            alive[small] = False
            if small == i:
                break
    return [r for r, a in zip(regions, alive) if a]


def walls_up(normals, areas, near, max_deg: float = 45.0, horizontal_deg: float = 10.0, min_share: float = 0.5):
    """``(axis, share)``: within ``max_deg`` of the direction ``near`` (either sign), the axis that the most plane
    area is perpendicular to (walls) or along (floors, ceilings), within ``horizontal_deg``; or None.

    Candidates are the planes' normals and the cross products of pairs 30 degrees apart or more; the winner is
    refined as the main axis of its horizontal planes' normals against its walls'.  It counts only with walls
    of two directions 30 degrees apart (one wall is perpendicular to a whole circle of directions) and
    ``min_share`` of the area.  Every axis of a box-shaped room scores alike: ``near`` (the camera's up) says
    which one is gravity's."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(areas, dtype=np.float64)
    top = np.argsort(-a, kind="stable")[:30]
    n, a = n[top], a[top]
    if len(a) < 2 or not a.sum() > 0:
        return None, 0.0
    sin_h, cos_h, cos_30 = (math.sin(math.radians(horizontal_deg)), math.cos(math.radians(horizontal_deg)),
                            math.cos(math.radians(30.0)))  # fmt: skip
    i, j = np.triu_indices(len(n), 1)
    apart = np.abs(np.einsum("ij,ij->i", n[i], n[j])) < cos_30
    cross = np.cross(n[i[apart]], n[j[apart]])
    cand = np.vstack([n, cross / np.linalg.norm(cross, axis=1, keepdims=True)])
    cand = cand[np.abs(cand @ np.asarray(near, dtype=np.float64)) >= math.cos(math.radians(max_deg))]
    if len(cand) == 0:
        return None, 0.0
    c = np.abs(cand @ n.T)
    walls, flats = c <= sin_h, c >= cos_h
    score = (walls | flats) @ a
    best = int(np.argmax(score))
    w, f = n[walls[best]], n[flats[best]]
    two = len(w) >= 2 and bool((np.abs(w @ w.T) < cos_30).any())
    if not two or score[best] < min_share * a.sum():
        return None, 0.0
    m = (f * a[flats[best], None]).T @ f - (w * a[walls[best], None]).T @ w
    axis = np.linalg.eigh(m)[1][:, -1]
    return axis * (1.0 if axis @ cand[best] >= 0 else -1.0), float(score[best] / a.sum())


def camera_up(vote, evidence: str, normals, areas, max_deg: float = 45.0, horizontal_deg: float = 10.0):
    """``(up, evidence)`` for a sensor frame in camera coordinates (y down): the supportive planes' ``vote`` if
    it is within ``max_deg`` of -y; else the axis that walls are perpendicular to (:func:`walls_up`), turned up,
    if it is within ``max_deg`` of -y; else the normal (turned up) of the largest plane within ``max_deg`` of -y
    with a tenth of the largest plane's area or more; else -y."""
    cam_up = np.array([0.0, -1.0, 0.0])
    cos_m = math.cos(math.radians(max_deg))
    if vote is not None and float(vote @ cam_up) >= cos_m:
        return vote, evidence + f", within {max_deg:g} degrees of the camera's up"
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    areas = np.asarray(areas, dtype=np.float64)
    axis, share = walls_up(normals, areas, cam_up, max_deg, horizontal_deg)
    if axis is not None and abs(float(axis @ cam_up)) >= cos_m:
        axis = axis * np.sign(axis @ cam_up)
        return axis, (f"walls and floors: {share:.0%} of the plane area perpendicular to or along the axis within "
                      f"{max_deg:g} degrees of the camera's up")  # fmt: skip
    if len(areas):
        c = normals @ cam_up
        ok = (np.abs(c) >= cos_m) & (areas >= 0.1 * areas.max())
        if ok.any():
            k = int(np.flatnonzero(ok)[np.argmax(areas[ok])])
            return normals[k] * np.sign(c[k]), "the largest plane within 45 degrees of the camera's up (image -y)"
    return cam_up, "the camera's up (image -y): a sensor frame with no better evidence"
