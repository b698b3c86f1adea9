"""Planes found on points where face normals are unusable: the terraced walls and floors of far-range depth.

:func:`planemesh.detect_planes` grows regions over faces whose smoothed normals agree with the region's plane.
On a sensor frame at range that finds only islands: a wall 5 m from a Kinect is a staircase of 7 cm terraces
and its face normals point along the terrace edges.  Where a depth quantisation law was read from the data
(:mod:`planemesh.noise`), the faces that growing left are searched again on their vertices alone:

1. A seed face (in order of depth, far first: the near geometry had its chance with normals) gives a
   neighbourhood of at least ``neighbourhood`` faces over shared edges, grown until its depths span three
   quantisation steps (or to 8 times that size); a robust least-squares plane of its vertices (Tukey weights at
   ``τ_v``, each vertex's tolerance: the base tolerance plus half the quantisation step at its depth) is the
   surface's plane: terraces are within half a step of it, spread evenly about it.
2. The region is the connected set of faces, among those left, whose vertices are all within their ``τ_v``
   of the plane, grown from the seed; it is refitted (area-weighted least squares) and grown again, twice.
3. It is kept when it has ``min_area`` and is not curved (the quadric test, with the region's median
   tolerance as its noise).
4. A kept region and any other region (from growing or from here) that are one surface merge: normals within
   ``merge_angle_deg`` and each one's vertices, at the median, within their tolerance of the other's plane.
   A real step (a door frame 3 cm proud of a near wall, a table top over the floor) is further from the other
   plane than the tolerance at its depth, and stays apart.
"""

from __future__ import annotations

import math

import numpy as np

from .fitting import fit_plane_lstsq
from .topology import gather_rows

__all__ = ["point_planes", "merge_one_surface", "camera_up"]


def _neighbourhood(seed, adj, allowed, size, depth, span) -> np.ndarray:
    """Faces around ``seed`` over shared edges, among ``allowed`` ones, breadth first: at least ``size`` of
    them and, up to 8 times that, until their depths span ``span`` (three quantisation steps: a neighbourhood
    on one terrace cannot tell the surface's plane from the terrace's)."""
    seen = np.zeros(adj.shape[0], dtype=bool)
    seen[seed] = True
    out = [np.array([seed])]
    frontier = out[0]
    total = 1
    lo = hi = float(depth[seed])
    while frontier.size and (total < size or (hi - lo < span and total < 8 * size)):
        nb = gather_rows(adj, frontier)[0]
        nb = np.unique(nb[allowed[nb] & ~seen[nb]])
        seen[nb] = True
        out.append(nb)
        total += nb.size
        frontier = nb
        if nb.size:
            lo, hi = min(lo, float(depth[nb].min())), max(hi, float(depth[nb].max()))
    return np.concatenate(out)


def _robust_plane(points: np.ndarray, tol: np.ndarray, iterations: int = 5) -> np.ndarray | None:
    """The plane ``[n, d]`` of ``points``: least squares, then Tukey-biweight reweighting at each point's
    tolerance (points beyond it weigh nothing).  Least squares, not sampled triples: quantisation is
    noise-like about the surface, so the fit over several terraces is the surface's plane, where three points
    (on one terrace, or across two) span any plane the band allows."""
    if len(points) < 3:
        return None
    w = np.ones(len(points))
    p = None
    for _ in range(iterations):
        if w.sum() <= 0 or np.count_nonzero(w) < 3:
            break
        q = fit_plane_lstsq(points, w)
        p = q if p is None or q[:3] @ p[:3] >= 0 else -q
        r = (points @ p[:3] + p[3]) / tol
        w = np.where(np.abs(r) < 1.0, (1.0 - r * r) ** 2, 0.0)
    return p


def _fit(points: np.ndarray, weights: np.ndarray, previous: np.ndarray) -> np.ndarray:
    p = fit_plane_lstsq(points, weights)
    return -p if p[:3] @ previous[:3] < 0 else p


def _region(plane, seed_faces, faces, vertices, tol_v, free, adj) -> np.ndarray:
    """The faces among ``free`` with every vertex within its tolerance of ``plane``, connected over shared edges
    to the inliers among ``seed_faces`` (grown breadth first: the cost is the region's, not the mesh's)."""

    def inliers(ids):
        d = np.abs(vertices[faces[ids]] @ plane[:3] + plane[3])
        return ids[(d <= tol_v[faces[ids]]).all(axis=1)]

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


def point_planes(vertices, faces, adj, free, tol_v, area, min_area, curved, *, neighbourhood: int = 1500,
                 max_failures: int = 60) -> list[tuple[np.ndarray, np.ndarray]]:  # fmt: skip
    """Regions ``(face ids, plane [n, d])`` found on points among the ``free`` faces (the module's steps 1-3).

    ``tol_v`` is the per-vertex tolerance, ``curved(points, plane, noise)`` the curved-region test; ``free`` is
    updated (faces taken are no longer free).
    """
    depth = vertices[faces].mean(axis=1)[:, 2]
    step = 2.0 * (tol_v[faces].mean(axis=1) - tol_v.min())  # the quantisation step at each face's depth
    order = np.argsort(-depth, kind="stable")
    order = order[free[order] & (area[order] > 0)]
    tried = ~free.copy()
    out = []
    failures = 0
    for s in order:
        if tried[s] or not free[s]:
            continue
        if failures >= max_failures:
            break
        near = _neighbourhood(int(s), adj, free, neighbourhood, depth, 3.0 * float(step[s]))
        tried[near] = True
        vids = np.unique(faces[near])
        plane = _robust_plane(vertices[vids], tol_v[vids])
        if plane is None:
            failures += 1
            continue
        region = np.zeros(0, dtype=np.int64)
        for _ in range(3):
            region = _region(plane, near, faces, vertices, tol_v, free, adj)
            if region.size < 3:
                break
            vr = np.unique(faces[region])
            w = np.bincount(faces[region].ravel(), weights=np.repeat(area[region], 3), minlength=len(vertices))[vr]
            plane = _fit(vertices[vr], w, plane)
        a = float(area[region].sum()) if region.size else 0.0
        if region.size < 3 or a < min_area:
            failures += 1
            continue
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


def merge_one_surface(regions, vertices, faces, tol_v, area, merge_angle_deg: float, first_new: int):
    """Merge the regions from ``first_new`` on into any region that is the same surface (step 4), then refit.

    ``regions`` is a list of ``(face ids, plane)``; returns the new list.
    """
    cos_m = math.cos(math.radians(merge_angle_deg))
    regions = list(regions)
    alive = [True] * len(regions)
    tol_med = [float(np.median(tol_v[np.unique(faces[r])])) for r, _ in regions]
    for i in range(first_new, len(regions)):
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
            regions[big] = (merged, _fit(vertices[vr], w, pb))
            tol_med[big] = float(np.median(tol_v[vr]))
            alive[small] = False
            if small == i:
                break
    return [r for r, a in zip(regions, alive) if a]


def camera_up(vote, evidence: str, normals, areas, max_deg: float = 45.0):
    """``(up, evidence)`` for a sensor frame in camera coordinates (y down): the supportive planes' ``vote`` if
    it is within ``max_deg`` of -y, else the normal (turned up) of the largest plane within ``max_deg`` of -y with
    a tenth of the largest plane's area or more, else -y."""
    cam_up = np.array([0.0, -1.0, 0.0])
    cos_m = math.cos(math.radians(max_deg))
    if vote is not None and float(vote @ cam_up) >= cos_m:
        return vote, evidence + ", within 45 degrees of the camera's up"
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    areas = np.asarray(areas, dtype=np.float64)
    if len(areas):
        c = normals @ cam_up
        ok = (np.abs(c) >= cos_m) & (areas >= 0.1 * areas.max())
        if ok.any():
            k = int(np.flatnonzero(ok)[np.argmax(areas[ok])])
            return normals[k] * np.sign(c[k]), "the largest plane within 45 degrees of the camera's up (image -y)"
    return cam_up, "the camera's up (image -y): a sensor frame with no better evidence"
