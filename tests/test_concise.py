"""Concise seams (``RefineConfig(concise_seams=True)``, the default; ``planemesh refine --no-concise-seams`` turns it off)."""

import numpy as np
import pytest
from checks import check_refinement, refine_bound, transform_planes
from scipy.spatial.transform import Rotation

from planemesh import Plane, PlaneSet, RefineConfig, refine
from planemesh.refine.concise import min_angles, point_triangle_distance
from planemesh.synth import scene_planes

THIN = RefineConfig(concise_seams=True)


def test_point_triangle_distance_matches_dense_sampling():
    rng = np.random.default_rng(3)
    a, b, c, p = (rng.normal(size=(40, 3)) for _ in range(4))
    d = point_triangle_distance(p, a, b, c)
    s = np.linspace(0, 1, 161)
    uu, vv = np.meshgrid(s, s)
    keep = uu + vv <= 1
    uu, vv = uu[keep], vv[keep]
    for i in range(len(p)):
        q = a[i] + np.outer(uu, b[i] - a[i]) + np.outer(vv, c[i] - a[i])
        brute = np.linalg.norm(q - p[i], axis=1).min()
        assert d[i] <= brute + 1e-12 and d[i] >= brute - 0.02 * np.linalg.norm(b[i] - a[i])


def test_min_angles_of_known_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], dtype=float)
    ang = min_angles(v, np.array([[0, 1, 2], [0, 1, 3]]))
    assert ang[0] == pytest.approx(45.0) and ang[1] == 0.0
    # degenerate: two vertices coincide, all three coincide; an obtuse and an equilateral triangle
    w = np.array([[0, 0, 0], [1, 0, 0], [-1, 0.1, 0], [0.5, np.sqrt(3) / 2, 0]], dtype=float)
    ang = min_angles(w, np.array([[0, 0, 1], [1, 1, 1], [0, 1, 2], [0, 1, 3]]))
    assert ang[0] == 0.0 and ang[1] == 0.0
    assert ang[2] == pytest.approx(np.degrees(np.arctan2(0.1, 2.01)))  # at vertex 2, opposite the shortest edge
    assert ang[3] == pytest.approx(60.0)


def test_concise_seams_keep_the_invariants_and_drop_vertices(room):
    planes = scene_planes(room)
    base = refine((room.vertices, room.faces), planes, config=RefineConfig(concise_seams=False))
    res = refine((room.vertices, room.faces), planes, config=THIN)
    check_refinement(
        room.vertices, room.faces, planes, res, hausdorff_bound=refine_bound(room), sample=room.voxel_size / 2
    )
    assert res.n_vertices < 0.95 * base.n_vertices  # 0.91 measured
    assert res.n_planar_vertices < base.n_planar_vertices
    q = res.triangle_quality()
    assert q["refined_faces"] > 0 and q["min_angle_median_deg"] > 5


def test_crease_rows_go_onto_the_planes_line():
    # a floor and a wall meeting at a rounded, noisy crease (a quarter circle of radius 2 voxels)
    rng = np.random.default_rng(0)
    voxel = 0.02
    n_along, n_floor, n_arc, n_wall = 40, 30, 6, 30
    r = 2 * voxel
    prof = [(x, 0.0) for x in np.linspace(0.6 + r, r, n_floor, endpoint=False)]
    prof += [(r - r * np.sin(t), r - r * np.cos(t)) for t in np.linspace(0, np.pi / 2, n_arc, endpoint=False)]
    prof += [(0.0, z) for z in np.linspace(r, 0.6 + r, n_wall)]
    prof = np.array(prof)
    ys = np.linspace(0, 0.8, n_along)
    v = np.array([[x, y, z] for y in ys for x, z in prof])
    v += rng.normal(scale=0.1 * voxel, size=v.shape)
    m = len(prof)
    f = []
    for i in range(n_along - 1):
        for j in range(m - 1):
            a, b, c, d = i * m + j, i * m + j + 1, (i + 1) * m + j, (i + 1) * m + j + 1
            f += [[a, c, b], [b, c, d]]
    f = np.array(f)
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0), Plane(id=1, normal=[1, 0, 0], offset=0.0)])
    cfg = RefineConfig(voxel_size=voxel, concise_seams=True)
    base = refine((v, f), planes, config=RefineConfig(voxel_size=voxel, concise_seams=False))
    res = refine((v, f), planes, config=cfg)
    check_refinement(v, f, planes, res)
    on_line = (np.abs(res.vertices[:, 0]) < 1e-9) & (np.abs(res.vertices[:, 2]) < 1e-9)
    assert on_line.sum() >= 2  # the crease is the planes' line, sampled along it ...
    assert on_line.sum() < n_along / 2  # ... far more sparsely than one vertex per row
    assert res.n_vertices < base.n_vertices


def test_concise_seams_are_the_same_on_a_rotated_copy(small_scene):
    planes = scene_planes(small_scene)
    base = refine((small_scene.vertices, small_scene.faces), planes, config=THIN)
    rot = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    t = np.array([1.5, -2.0, 0.25])
    v2 = rot.apply(small_scene.vertices) + t
    moved = transform_planes(planes, rot, t)  # member points move with the mesh
    res = refine((v2, small_scene.faces), moved, config=THIN)
    assert abs(res.n_vertices - base.n_vertices) <= 0.01 * base.n_vertices
    check_refinement(v2, small_scene.faces, moved, res)


def test_delaunay_flips_remove_slivers_without_moving_anything():
    from planemesh.refine.flips import flip_to_delaunay
    from planemesh.testing import orientation_conflicts, surface_area

    # a row of points on y=0 and a row on y=1 with a shifted spacing, fanned badly: every face of the strip
    # uses the first point of the top row (a fan of slivers)
    bottom = np.stack([np.linspace(0, 4, 21), np.zeros(21), np.zeros(21)], axis=1)
    top = np.stack([np.linspace(0, 4, 5), np.ones(5), np.zeros(5)], axis=1)
    v = np.vstack([bottom, top])
    f = np.array([[i, i + 1, 21] for i in range(20)] + [[20, 22 + j, 21 + j] for j in range(4)])
    # orient all faces counter-clockwise seen from +z
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    f[n < 0] = f[n < 0][:, ::-1]
    before = min_angles(v, f)
    out, n_flipped = flip_to_delaunay(v, f, np.zeros(len(f), dtype=np.int64))
    after = min_angles(v, out)
    assert n_flipped > 0 and np.median(after) > 2 * np.median(before)
    assert surface_area(v, out) == pytest.approx(surface_area(v, f), rel=1e-12)
    assert orientation_conflicts(len(v), out) == 0
    assert (np.cross(v[out[:, 1]] - v[out[:, 0]], v[out[:, 2]] - v[out[:, 0]])[:, 2] > 0).all()
    # faces of another plane, or not flat (-1), are never touched
    out2, n2 = flip_to_delaunay(v, f, np.full(len(f), -1))
    assert n2 == 0 and np.array_equal(out2, f)
    lab = np.arange(len(f))  # every face its own plane: no shared plane, no flip
    assert flip_to_delaunay(v, f, lab)[1] == 0


def test_delaunay_flips_keep_candidates_across_rounds_as_a_fresh_search_would():
    """The flips carry each round's candidates over to the next, searching again only around the faces
    that flipped: the same faces as rounds that each search the whole mesh (one round per call), on a
    jittered grid with random diagonals that takes several rounds, two planes side by side."""
    from planemesh.refine.flips import flip_to_delaunay

    rng = np.random.default_rng(7)
    n = 30
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    v[:, :2] += rng.uniform(-0.3, 0.3, (n * n, 2))
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            f += [[a, b, c], [a, c, d]] if rng.random() < 0.5 else [[a, b, d], [b, c, d]]
    f = np.array(f)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]
    f[cross < 0] = f[cross < 0][:, ::-1]
    # stretched in x so that many diagonals are bad, and the right half on another plane label
    v[:, 0] *= 3.0
    flat = np.where(v[f].mean(axis=1)[:, 0] < 1.5 * n, 0, 1)
    out, total = flip_to_delaunay(v, f, flat)
    ref, ref_total, rounds = f.copy(), 0, 0
    while True:
        ref, k = flip_to_delaunay(v, ref, flat, max_rounds=1)
        ref_total += k
        rounds += 1
        if k == 0:
            break
    assert rounds >= 4 and total == ref_total > 100
    np.testing.assert_array_equal(out, ref)
