"""Graded points between plane borders and the grid (``RefineConfig(grid_grading=...)``, ``--grid-grading``)."""

import numpy as np
import pytest
from checks import check_refinement, refine_bound

shapely = pytest.importorskip("shapely")

from planemesh import RefineConfig, refine  # noqa: E402
from planemesh.refine.concise import min_angles  # noqa: E402
from planemesh.refine.grading import graded_points  # noqa: E402
from planemesh.refine.regions import patch_topology  # noqa: E402
from planemesh.refine.retriangulate import triangulate_polygon  # noqa: E402
from planemesh.synth import scene_planes  # noqa: E402
from planemesh.topology import build_topology  # noqa: E402


def _dense_polygon(n_side=120, notch=True, jitter=0.3):
    """A 1 x 1 square (an L when ``notch``) with one boundary vertex every 1/n_side, jittered along
    the border like a voxel seam: the dense border of a refined patch next to a coarse grid."""
    rng = np.random.default_rng(5)
    corners = [(0, 0), (1, 0), (1, 0.5), (0.5, 0.5), (0.5, 1), (0, 1)] if notch else [(0, 0), (1, 0), (1, 1), (0, 1)]
    corners = np.array(corners, dtype=float)
    pts = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0)):
        k = max(int(round(np.linalg.norm(b - a) * n_side)), 1)
        t = (np.arange(k) + np.r_[0.0, rng.uniform(-jitter, jitter, k - 1)]) / k
        pts.append(a + t[:, None] * (b - a))
    xy = np.vstack(pts)
    seg = np.stack([np.arange(len(xy)), (np.arange(len(xy)) + 1) % len(xy)], axis=1)
    return xy, seg, shapely.Polygon(xy)


def test_graded_points_end_the_slivers_of_a_dense_border():
    xy, seg, poly = _dense_polygon()
    spacing = 0.12  # 14 border spacings, as a 10-20 δ grid next to a one-per-voxel border
    plain = triangulate_polygon(xy, seg, poly, spacing=spacing)
    graded = triangulate_polygon(xy, seg, poly, spacing=spacing, grading=1.0)
    angles = {}
    for name, (grid, tris) in (("plain", plain), ("graded", graded)):
        pts = np.vstack([xy, grid])
        a = min_angles(np.c_[pts, np.zeros(len(pts))], tris)
        angles[name] = (np.percentile(a, 5), np.median(a))
        # every triangle counter-clockwise (non-degenerate), the polygon's area exactly covered
        p = pts[tris]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        assert np.all(cross > 0) and 0.5 * cross.sum() == pytest.approx(poly.area, rel=1e-9)
    assert angles["plain"][0] < 5.0  # the fans this is about
    assert angles["graded"][0] >= 20.0 and angles["graded"][1] >= 35.0
    grid = graded[0]
    d = shapely.distance(shapely.points(grid), poly.exterior)
    assert np.all(shapely.contains_xy(poly, grid[:, 0], grid[:, 1])) and d.min() > 0.2 / 120
    # graded, not uniform: a few border spacings in, the points are as sparse as the grid
    far = d > 2 * spacing
    assert len(grid) < 3 * len(xy) and far.sum() > 0
    _, nn = shapely.STRtree(shapely.points(grid)).query_nearest(
        shapely.points(grid[far]), exclusive=True, return_distance=True
    )
    assert np.median(nn) > 0.5 * spacing


def test_graded_points_without_a_dense_border_are_the_grid():
    xy, seg, poly = _dense_polygon(n_side=2, notch=False, jitter=0.0)  # border coarser than the grid
    rect = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    g = graded_points(xy, seg, poly, rect, 0.25, margin=0.4, rate=1.0)
    plain = triangulate_polygon(xy, seg, poly, spacing=0.25, margin=0.4)[0]
    assert len(g) == len(plain) == 16
    assert np.allclose(np.sort(g, axis=0), np.sort(plain, axis=0))


@pytest.mark.parametrize("thin", [False, True])
def test_refine_with_grading_keeps_the_invariants_and_no_slivers(room, thin):
    planes = scene_planes(room)
    base = refine((room.vertices, room.faces), planes, config=RefineConfig(concise_seams=thin))
    res = refine((room.vertices, room.faces), planes, config=RefineConfig(concise_seams=thin, grid_grading=1.0))
    check_refinement(
        room.vertices, room.faces, planes, res, hausdorff_bound=refine_bound(room), sample=room.voxel_size / 2
    )
    q0, q = base.triangle_quality(), res.triangle_quality()
    assert q["min_angle_p5_deg"] >= 10.0 and q["min_angle_median_deg"] >= 25.0
    assert q["min_angle_p5_deg"] > q0["min_angle_p5_deg"]
    # the price: some more vertices, still far fewer than the input's
    assert res.n_vertices < 1.6 * base.n_vertices and res.n_vertices < 0.35 * len(room.vertices)


def test_regrade_of_a_pinched_plane_leaves_no_slivers():
    """The re-grading after the concise-seams stage, on a plane with the fans of slivers of a plain grid next
    to a dense border and a hole that pinches it at border vertices (as the concise-seams stage leaves dozens on a
    big plane): the plane is re-graded (no slivers left), its border vertices stay, the area it
    covers does not change and no face flips."""
    from planemesh import Plane, PlaneSet
    from planemesh.refine.seams import regrade_planes
    from planemesh.refine.stitch import StitchedMesh

    xy, seg, poly = _dense_polygon(n_side=80, notch=False, jitter=0.0)
    grid, tris = triangulate_polygon(xy, seg, poly, spacing=0.25)  # plain grid: fans of slivers at the border
    pts = np.vstack([xy, grid])
    count = np.bincount(tris.ravel(), minlength=len(pts))[: len(xy)]
    p = int(np.flatnonzero(count == count.max())[0])  # a border vertex with the most faces
    fan = np.flatnonzero((tris == p).any(axis=1))
    c = pts[tris[fan]].mean(axis=1) - pts[p]
    fan = fan[np.argsort(np.arctan2(c[:, 1], c[:, 0]))]  # around p
    assert len(fan) >= 3
    tris = np.delete(tris, fan[1], axis=0)  # a hole touching the border: p's fan splits in two
    v = np.c_[pts, np.zeros(len(pts))]
    topo = build_topology(len(v), tris)
    assert patch_topology(topo, 0, np.arange(len(tris))).reason.startswith("pinched")
    st = StitchedMesh(v, tris, np.full(len(tris), -1), np.arange(len(v)), np.zeros(len(v), dtype=np.int64))
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0)])
    out, _ = regrade_planes(st, np.arange(len(v)), planes, 1.0 / 80, np.array([0.25]), margin=0.5, rate=1.5)
    assert np.percentile(min_angles(v, tris), 5) < 10.0
    assert np.percentile(min_angles(out.vertices, out.faces), 5) >= 20.0
    assert np.isin(np.arange(len(xy)), out.vertex_source).all()
    q = out.vertices[out.faces]
    cross = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])[:, 2]
    r = v[tris]
    area_in = 0.5 * np.cross(r[:, 1] - r[:, 0], r[:, 2] - r[:, 0])[:, 2].sum()
    assert np.all(cross > 0) and 0.5 * cross.sum() == pytest.approx(area_in, rel=1e-9)


def test_compiled_graded_points_are_numpys(monkeypatch):
    """graded_points in the compiled kernel against the shapely path: the same points in the same order (the
    same bits), on dense jittered borders with and without a notch, rotated and shifted far off the origin,
    with a hole, with borders along the grid's lines (the ties), with and without a smallest cell."""
    cases = []
    for notch in (True, False):
        for jitter in (0.0, 0.3):
            xy, seg, _ = _dense_polygon(n_side=60, notch=notch, jitter=jitter)
            cases.append((xy, seg))
    th = 0.37
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    cases.append((cases[1][0] @ rot.T + [1e4, -3e3], cases[1][1]))
    cases = [(xy, seg, shapely.Polygon(xy)) for xy, seg in cases]
    hole = 0.3 + 0.2 * np.array([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=float)  # clockwise
    xy, seg, _ = cases[2]
    loops = np.vstack([seg, len(xy) + np.array([[0, 1], [1, 2], [2, 3], [3, 0]])])
    cases.append((np.vstack([xy, hole]), loops, shapely.Polygon(xy, [hole])))
    found = 0
    for xy, seg, poly in cases:
        rect = np.asarray(shapely.minimum_rotated_rectangle(shapely.MultiPoint(xy)).exterior.coords)[:4]
        for spacing, min_cell in ((0.12, 0.0), (0.25, 0.02), (0.07, 0.0)):
            got = {}
            for native in ("1", "0"):
                monkeypatch.setenv("PLANEMESH_NATIVE", native)
                got[native] = graded_points(xy, seg, poly, rect, spacing, margin=0.5, rate=1.5, min_cell=min_cell)
            assert got["1"].shape == got["0"].shape
            np.testing.assert_array_equal(got["1"], got["0"])
            found += len(got["1"])
    assert found > 1000


def test_compiled_plain_grid_is_numpys(monkeypatch):
    """The plain grid's points inside the loops and clear of them (retriangulate's containment and kd-tree
    margin) from the compiled pass against shapely + cKDTree: the same points, on the dense borders of the
    graded test (notch, jitter, a hole), at several spacings and margins."""
    from planemesh.refine.retriangulate import _interior_points

    hole = 0.3 + 0.2 * np.array([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=float)
    found = 0
    for notch in (True, False):
        xy, seg, poly = _dense_polygon(n_side=60, notch=notch, jitter=0.3)
        cases = [(xy, seg, poly)]
        if not notch:
            loops = np.vstack([seg, len(xy) + np.array([[0, 1], [1, 2], [2, 3], [3, 0]])])
            cases.append((np.vstack([xy, hole]), loops, shapely.Polygon(xy, [hole])))
        for xy_, seg_, poly_ in cases:
            for spacing, margin in ((0.05, 0.5), (0.1, 0.25), (0.021, 1.0)):
                got = {}
                for native in ("1", "0"):
                    monkeypatch.setenv("PLANEMESH_NATIVE", native)
                    got[native] = _interior_points(xy_, seg_, poly_, spacing, margin, 0.0)
                assert got["1"].shape == got["0"].shape
                np.testing.assert_array_equal(got["1"], got["0"])
                found += len(got["1"])
    assert found > 1000
