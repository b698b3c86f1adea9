"""Open boundaries of planar patches: straightened within a tolerance, pinholes closed, never a crack."""

from __future__ import annotations

import numpy as np
import pytest
from checks import check_refinement

from planemesh import Plane, PlaneSet, RefineConfig, RunOptions, refine
from planemesh.refine import polyline
from planemesh.refine.retriangulate import simplify_open_boundary
from planemesh.synth import grid_plane, scene_planes
from planemesh.testing import edge_stats, hausdorff_distance, surface_area

FLOOR = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0)])


def test_douglas_peucker_keeps_fixed_and_far_vertices():
    # one loop: a square of side 4 with points every 0.5 along its sides, one bump of 0.3 on the bottom side
    side = np.arange(0, 4, 0.5)
    xy = np.concatenate(
        [
            np.stack([side, np.zeros_like(side)], 1),
            np.stack([np.full_like(side, 4), side], 1),
            np.stack([4 - side, np.full_like(side, 4)], 1),
            np.stack([np.zeros_like(side), 4 - side], 1),
        ]
    )
    xy[2, 1] = -0.3  # (1, -0.3)
    free = np.ones(len(xy), dtype=bool)
    free[12] = False  # (4, 2): fixed although collinear
    keep = simplify_open_boundary(xy, np.array([len(xy)]), free, 0.1)
    kept = {tuple(np.round(p, 6)) for p in xy[keep]}
    assert {(0, 0), (4, 0), (4, 4), (0, 4)} <= kept  # corners
    assert (1.0, -0.3) in kept  # beyond the tolerance
    assert (4.0, 2.0) in kept  # not free
    assert len(kept) <= 8
    # within a larger tolerance the bump goes; a fixed vertex never does
    keep = simplify_open_boundary(xy, np.array([len(xy)]), free, 0.5)
    assert keep[12] and not keep[2]


def test_a_loop_keeps_at_least_three_vertices():
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    xy = np.stack([np.cos(t), 0.01 * np.sin(t)], 1)  # a sliver within the tolerance of its long axis
    keep = simplify_open_boundary(xy, np.array([12]), np.ones(12, bool), 0.1)
    assert keep.sum() == 3


def test_jagged_open_border_is_straightened_without_cracks(rng):
    v, f = grid_plane(30, 20, spacing=0.02)
    v = v.copy()
    border = (v[:, 0] < 1e-9) | (v[:, 0] > 0.6 - 1e-9) | (v[:, 1] < 1e-9) | (v[:, 1] > 0.4 - 1e-9)
    v[:, 2] = rng.normal(0, 0.002, len(v))  # noise across the plane
    # jitter the border in the plane, inwards, by up to a quarter of an edge
    inward = np.where(v[border, :2] < 0.3, 1.0, -1.0)
    v[np.flatnonzero(border), :2] += inward * rng.uniform(0, 0.005, (border.sum(), 2))
    res_keep = refine((v, f), FLOOR, config=RefineConfig(voxel_size=0.02, open_boundary_tolerance_factor=0))
    res = refine((v, f), FLOOR, config=RefineConfig(voxel_size=0.02))
    check_refinement(v, f, FLOOR, res)
    assert res.n_vertices < 0.2 * res_keep.n_vertices
    assert edge_stats(res.n_vertices, res.faces)["open"] < 0.2 * edge_stats(len(v), f)["open"]
    # the border moved by at most the tolerance (0.5 δ) plus the noise it was projected off
    h = hausdorff_distance((v, f), (res.vertices, res.faces), 0.002)
    assert h <= 0.5 * 0.02 + 4 * 0.002 + 0.002
    assert surface_area(res.vertices, res.faces) == pytest.approx(
        surface_area(res_keep.vertices, res_keep.faces), rel=0.02
    )


def _without_cells(nx, ny, cells):
    v, f = grid_plane(nx, ny)
    n_cells = nx * ny
    # grid_plane's faces: cell c gives faces c and n_cells + c; cell (i, j) is i * ny + j
    drop = np.zeros(len(f), dtype=bool)
    for i, j in cells:
        drop[[i * ny + j, n_cells + i * ny + j]] = True
    return v, f[~drop]


def test_pinholes_close_and_real_holes_stay():
    # δ = 1 (the cells' edge); pinholes close when under 25 δ² and every point within δ of their border
    pin = [(3, 3)]  # one missing cell: area 1
    slit = [(8, j) for j in range(2, 14)]  # 1 x 12 cells: area 12, every point within δ/2 of its border
    wide = [(i, j) for i in range(2, 6) for j in range(12, 16)]  # 4 x 4: area 16, but its centre 2δ from it
    hole = [(i, j) for i in range(11, 17) for j in range(11, 17)]  # 6 x 6: area 36
    v, f = _without_cells(20, 20, pin + slit + wide + hole)
    res = refine((v, f), FLOOR, config=RefineConfig(grid_spacing=0, max_distance=0.5))
    check_refinement(v, f, FLOOR, res)
    # the border (80) and the two real holes (16, 24) stay open, straightened to their corners
    st = edge_stats(res.n_vertices, res.faces)
    assert st["open"] == 12
    assert surface_area(res.vertices, res.faces) == pytest.approx(400 - 16 - 36)
    # (the concise-seams stage off: it may cut a corner of the pinhole within δ)
    cfg = RefineConfig(grid_spacing=0, max_distance=0.5, fill_hole_area_factor=0, concise_seams=False)
    off = refine((v, f), FLOOR, config=cfg)
    assert surface_area(off.vertices, off.faces) == pytest.approx(400 - 1 - 12 - 16 - 36)
    assert edge_stats(off.n_vertices, off.faces)["open"] == 20


def test_shared_boundary_vertices_are_never_dropped():
    """The patch's border with other faces (a wall standing on the floor) keeps every vertex."""
    v, f = grid_plane(10, 10)
    # a wall strip along y = 10, sharing the floor's row of border vertices
    top = np.flatnonzero(np.isclose(v[:, 1], 10))
    top = top[np.argsort(v[top, 0])]
    up = v[top] + [0, 0, 1]
    w = np.vstack([v, up])
    ids_up = len(v) + np.arange(len(top))
    wall = np.concatenate(
        [np.stack([top[:-1], top[1:], ids_up[1:]], 1), np.stack([top[:-1], ids_up[1:], ids_up[:-1]], 1)]
    )
    faces = np.vstack([f, wall])
    res = refine((w, faces), FLOOR, config=RefineConfig(grid_spacing=0, max_distance=0.5, concise_seams=False))
    check_refinement(w, faces, FLOOR, res)
    assert set(top.tolist()) <= set(res.vertex_source.tolist())
    # the concise-seams stage (default) collapses that row, the wall strip staying within δ (1 here) of where it was
    thin = refine((w, faces), FLOOR, config=RefineConfig(grid_spacing=0, max_distance=0.5))
    check_refinement(w, faces, FLOOR, thin)
    assert thin.n_vertices < res.n_vertices
    assert hausdorff_distance((w, faces), (thin.vertices, thin.faces), 0.05) <= 1.0


def test_workers_do_not_change_the_result(small_scene):
    planes = scene_planes(small_scene)
    one = refine((small_scene.vertices, small_scene.faces), planes, run=RunOptions(workers=1))
    two = refine((small_scene.vertices, small_scene.faces), planes, run=RunOptions(workers=2))
    assert np.array_equal(one.faces, two.faces) and np.array_equal(one.vertices, two.vertices)
    assert [p.status for p in one.patches] == [p.status for p in two.patches]


def _reference_simplify(xy, sizes, free, tol):
    """Plain recursive Douglas-Peucker, loop by loop, as the rule is documented."""
    keep = ~free.copy()
    s0 = 0
    for n in sizes:
        pts, k = xy[s0 : s0 + n], keep[s0 : s0 + n]
        if n <= 3 or k.all():
            k[:] = True
        else:
            if not k.any():
                k[0] = True
                k[int(np.argmax(np.linalg.norm(pts - pts[0], axis=1)))] = True

            def rec(i, j, pts=pts, n=n, k=k):
                if j - i < 2:
                    return
                p, q = pts[i % n], pts[j % n]
                d = q - p
                dist = []
                for m in range(i + 1, j):
                    r = pts[m % n] - p
                    t = min(max(float(r @ d) / float(d @ d), 0.0), 1.0) if float(d @ d) > 0 else 0.0
                    dist.append(float(np.linalg.norm(r - t * d)))
                m = int(np.argmax(dist))
                if dist[m] > tol:
                    k[(i + 1 + m) % n] = True
                    rec(i, i + 1 + m, pts, n, k)
                    rec(i + 1 + m, j, pts, n, k)

            anchors = np.flatnonzero(k).tolist()
            for a, b in zip(anchors, anchors[1:] + [anchors[0] + n]):
                rec(a, b)
            if k.sum() < 3:
                a, b = np.flatnonzero(k)[[0, -1]]
                d = pts[b] - pts[a]
                rel = pts - pts[a]
                off = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])
                off[k] = -1
                k[int(np.argmax(off))] = True
        s0 += n
    return keep


@pytest.mark.parametrize(
    "small_runs, native", [(-1, "0"), (10**9, "0"), (-1, "1")], ids=["numpy rounds", "plain python", "compiled"]
)
def test_batched_douglas_peucker_matches_the_recursive_rule(rng, monkeypatch, small_runs, native):
    # every implementation: the numpy rounds for long runs, the plain-Python one for a few vertices, the
    # compiled kernel (where there is a compiler; else the numpy rounds again)
    monkeypatch.setenv("PLANEMESH_NATIVE", native)
    monkeypatch.setattr(polyline, "_SMALL_RUNS", small_runs)
    dropped = 0
    for trial in range(30):
        sizes = rng.integers(3, 40, rng.integers(1, 6))
        parts = []
        for n in sizes:
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            r = 1.0 + 0.15 * rng.standard_normal(n)
            parts.append(np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1) + rng.uniform(-5, 5, 2))
        xy = np.vstack(parts)
        free = rng.random(len(xy)) < rng.choice([0.5, 0.9, 1.0])
        tol = float(rng.choice([0.02, 0.1, 0.3]))
        got = simplify_open_boundary(xy, sizes, free, tol)
        want = _reference_simplify(xy, sizes, free, tol)
        assert np.array_equal(got, want), trial
        dropped += int((~got).sum())
    assert dropped > 100
