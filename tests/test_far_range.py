"""Far-range depth: a room seen as one depth frame with Kinect-type quantisation (steps of about 2.85e-3 z²)
and noise, meshed as sensor frames are; the depth quantisation law read from it, the big planes found on
terraces, labels from the camera's up, and the refined terraces flat."""

from __future__ import annotations

import numpy as np
import pytest

import planemesh
from planemesh.noise import depth_quantisation, vertex_tolerance

W, H, F = 320, 240, 262.5  # a Kinect's field of view at half resolution
# GT planes in camera coordinates (x right, y down, z forward), n·p + d = 0, and their extents
FLOOR = (np.array([0.0, -1.0, 0.0]), 1.3)  # 1.3 m below the sensor
BACK = (np.array([0.0, 0.0, -1.0]), 7.0)  # 7 m away
LEFT = (np.array([1.0, 0.0, 0.0]), 1.8)
RIGHT = (np.array([-1.0, 0.0, 0.0]), 2.2)
CEIL = (np.array([0.0, 1.0, 0.0]), 1.4)
TABLE = (np.array([0.0, -1.0, 0.0]), 0.55)  # a table top 75 cm above the floor, 2-2.8 m away


def _frame(seed=0, a=2.85e-3, noise=0.0015):
    """Vertices, faces and the GT plane of each vertex (0 floor, 1 back, 2 left, 3 right, 4 ceiling, 5 table)."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([(u - W / 2) / F, (v - H / 2) / F, np.ones_like(u)], -1).reshape(-1, 3)
    best = np.full(len(rays), np.inf)
    label = np.full(len(rays), -1)
    for k, (n, d) in enumerate([FLOOR, BACK, LEFT, RIGHT, CEIL]):
        den = rays @ n
        t = np.where(np.abs(den) > 1e-9, -d / np.where(np.abs(den) > 1e-9, den, 1.0), np.inf)
        ok = (t > 0) & (t < best)
        best[ok], label[ok] = t[ok], k
    n, d = TABLE
    t = -d / np.where(np.abs(rays @ n) > 1e-9, rays @ n, np.inf)
    p = rays * t[:, None]
    on = (t > 0) & (np.abs(p[:, 0]) < 0.6) & (p[:, 2] > 2.0) & (p[:, 2] < 2.8) & (t < best)
    best[on], label[on] = t[on], 5
    z = best + rng.normal(0, noise, len(best)) * best  # noise of a few mm, growing with depth
    # smooth drift of a few mm over the frame (a sensor's warp)
    z *= 1 + 0.002 * np.sin(rays[:, 0] * 2.0) * np.cos(rays[:, 1] * 1.5)
    zq = 1.0 / (a * np.round(1.0 / (a * z)))  # quantised in inverse depth: steps of a z²
    pts = rays * zq[:, None]
    idx = np.arange(W * H).reshape(H, W)
    q00, q01, q10, q11 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    zz = zq
    quad = np.stack([zz[q00], zz[q01], zz[q10], zz[q11]], 1)
    keep = quad.max(1) <= 1.05 * quad.min(1)  # the usual organized meshing: no edge over a 5% depth jump
    faces = np.r_[np.c_[q00, q10, q01][keep], np.c_[q01, q10, q11][keep]]
    return pts, faces, label


def _match(planes, n, d):
    for p in planes:
        if abs(p.normal @ n) > np.cos(np.radians(4)) and abs(p.offset * np.sign(p.normal @ n) - d) < 0.1:
            return p
    return None


def test_the_quantisation_law_is_read_from_the_frame_and_nothing_else():
    v, f, _ = _frame()
    q = depth_quantisation(v)
    assert q is not None and abs(q.power - 2.0) < 0.1 and abs(q.a / 2.85e-3 - 1) < 0.1
    tol = vertex_tolerance(v, 0.01, q)
    far = v[:, 2] > 6.5
    assert tol[far].min() > 0.05 and tol[v[:, 2] < 3].max() < 0.025
    # not a sensor frame: a generated room mesh, the frame moved behind the camera, the frame unquantised
    sc = planemesh.synth.room_scene("room", voxel=0.02, seed=0)
    assert depth_quantisation(sc.vertices) is None
    assert depth_quantisation(v - [0, 0, 3.0]) is None
    v2, _, _ = _frame(a=1e-9)
    assert depth_quantisation(v2) is None


@pytest.mark.parametrize("seed", [0, 1])
def test_terraced_far_walls_are_found_labelled_and_refined_flat(seed):
    v, f, label = _frame(seed)
    res = planemesh.detect_planes((v, f))
    assert res.extra["depth_quantisation"]["power"] == pytest.approx(2.0, abs=0.1)
    # up from the camera frame: -y (the floor's normal), the evidence named
    assert res.up @ np.array([0, -1.0, 0]) > 0.99 and "camera" in res.extra["up_from"]
    for name, (n, d) in {"floor": FLOOR, "back wall": BACK, "left wall": LEFT, "right wall": RIGHT}.items():
        p = _match(res.planes, n, d)
        assert p is not None, f"{name} not found"
        if name != "floor":
            assert p.label == "wall", (name, p.label)
    assert _match(res.planes, *FLOOR).label == "floor"
    # without the far-range pass this frame's planes are found too (its walls are plain enough for smoothed
    # normals), but nothing gives up: no floor, no walls
    off = planemesh.detect_planes((v, f), config=planemesh.DetectConfig(far_range=False))
    assert off.up is None and {p.label for p in off.planes} == {"plane"}
    ref = planemesh.refine((v, f), res.planes)
    src = ref.vertex_source >= 0
    left_where_they_were = np.zeros(len(v), bool)  # input vertices kept as they were, on no plane
    left_where_they_were[ref.vertex_source[src & (ref.vertex_plane < 0)]] = True
    # the terraced floor and back wall (a side wall seen at grazing incidence is not asserted: quantisation
    # moves its points along rays almost in its plane, their projections fold, and refine skips those patches)
    for k, (n, d) in enumerate([FLOOR, BACK]):
        p = _match(res.planes, n, d)
        pid = [q.id for q in res.planes].index(p.id)
        # refined: few of each wall's vertices are left where they were ...
        assert left_where_they_were[label == k].mean() < 0.15, (k, left_where_they_were[label == k].mean())
        # ... and its plane's vertices in the output are flat against the true wall, to within a fraction of the
        # 14 cm terraces at 7 m
        dist = np.abs(ref.vertices[ref.vertex_plane == pid] @ n + d)
        assert np.sqrt(np.mean(dist**2)) < 0.03, (k, np.sqrt(np.mean(dist**2)))
    from planemesh.testing import check_refinement

    check_refinement(v, f, res.planes, ref)
