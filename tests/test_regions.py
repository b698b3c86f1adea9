import numpy as np

from planemesh import Plane, build_topology
from planemesh.refine import regions, retriangulate
from planemesh.refine.regions import (
    PatchProblem,
    PatchTopology,
    patch_topology,
    planar_face_labels,
    plane_patches,
    split_patches,
)
from planemesh.refine.retriangulate import grid_in_rectangle, retriangulate_patch
from planemesh.synth import grid_plane

FLOOR = Plane(id=0, normal=[0, 0, 1], offset=0.0)


def _cells(nx, ny, drop=()):
    """grid_plane faces with the two triangles of each (i, j) cell in ``drop`` removed."""
    v, f = grid_plane(nx, ny)
    cell = np.r_[np.arange(nx * ny), np.arange(nx * ny)]
    i, j = cell // ny, cell % ny
    keep = np.ones(len(f), bool)
    for a, b in drop:
        keep &= ~((i == a) & (j == b))
    return v, f[keep]


def test_planar_faces_need_three_distinct_vertices_on_one_plane():
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 0, 1]])
    lab = np.array([0, 0, 0, 1])
    assert planar_face_labels(f, lab).tolist() == [0, -1, -1]


def test_loops_of_a_patch_with_a_hole():
    v, f = _cells(6, 6, drop=[(2, 2), (2, 3), (3, 2), (3, 3)])
    topo = build_topology(len(v), f)
    patch = patch_topology(topo, 0, np.arange(len(f)))
    assert isinstance(patch, PatchTopology)
    sizes = sorted(len(lp) for lp in patch.loops)
    assert sizes == [8, 24]
    assert len(patch.interior_vertex_ids) == 49 - 24 - 8 - 1  # 7x7 grid; the hole's centre has no face
    # loops are chains of real edges in the faces' direction
    he = {tuple(e) for e in f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)}
    for lp in patch.loops:
        assert all((int(a), int(b)) in he for a, b in zip(lp, np.roll(lp, -1)))


def test_pinch_is_reported_with_the_vertex():
    v, f = _cells(3, 3, drop=[(0, 0), (1, 1)])  # the notch and the hole meet at vertex (1, 1)
    topo = build_topology(len(v), f)
    out = patch_topology(topo, 0, np.arange(len(f)))
    assert isinstance(out, PatchProblem) and "pinched" in out.reason
    assert out.bad_vertex_ids.tolist() == [1 * 4 + 1]


def test_non_manifold_edge_is_reported():
    v, f = grid_plane(2, 2)
    v = np.vstack([v, [[0.5, 0.5, 1.0]]])
    f = np.vstack([f, [[f[0, 0], f[0, 2], len(v) - 1]]])  # a third face on the cell's diagonal
    topo = build_topology(len(v), f)
    out = patch_topology(topo, 0, np.arange(len(f)))
    assert isinstance(out, PatchProblem) and "non-manifold" in out.reason


def test_interior_vertex_with_outside_face_is_pinned():
    v, f = grid_plane(4, 4)
    centre = 2 * 5 + 2
    v = np.vstack([v, [[2.0, 2.0, 1.0], [2.5, 2.0, 1.0]]])
    extra = np.array([[centre, len(v) - 2, len(v) - 1]])
    allf = np.vstack([f, extra])
    topo = build_topology(len(v), allf)
    out = patch_topology(topo, 0, np.arange(len(f)))
    assert isinstance(out, PatchProblem) and centre in out.bad_vertex_ids


def test_split_patches_separates_vertex_touching_parts():
    v, f = _cells(2, 2, drop=[(0, 1), (1, 0)])  # two cells touching at the centre vertex
    topo = build_topology(len(v), f)
    parts = split_patches(topo, np.arange(len(f)))
    assert sorted(len(p) for p in parts) == [2, 2]


def test_l_shape_keeps_its_notch_and_area():
    v, f = _cells(8, 8, drop=[(i, j) for i in range(4, 8) for j in range(4, 8)])
    topo = build_topology(len(v), f)
    patch = patch_topology(topo, 0, np.arange(len(f)))
    tri = retriangulate_patch(v, patch, FLOOR, spacing=1.0, voxel_size=1.0)
    assert not isinstance(tri, PatchProblem)
    assert tri.area_after == np.float64(48.0) or abs(tri.area_after - 48.0) < 1e-9
    pts = np.vstack([tri.boundary_points, tri.grid_points])
    centroids = pts[tri.faces].mean(axis=1)
    assert not np.any((centroids[:, 0] > 4) & (centroids[:, 1] > 4)), "the notch was filled"
    normals = np.cross(pts[tri.faces[:, 1]] - pts[tri.faces[:, 0]], pts[tri.faces[:, 2]] - pts[tri.faces[:, 0]])
    assert np.all(normals[:, 2] > 0), "new faces must face like the old ones (+z)"
    # Euler count for a disk: T = B + 2G - 2
    assert len(tri.faces) == len(tri.boundary_points) + 2 * len(tri.grid_points) - 2


def test_hole_is_kept_and_orientation_follows_the_patch():
    v, f = _cells(6, 6, drop=[(2, 2), (2, 3), (3, 2), (3, 3)])
    f = f[:, ::-1].copy()  # faces pointing down
    topo = build_topology(len(v), f)
    patch = patch_topology(topo, 0, np.arange(len(f)))
    tri = retriangulate_patch(v, patch, FLOOR, spacing=0, voxel_size=1.0)
    assert not isinstance(tri, PatchProblem)
    assert len(tri.grid_points) == 0
    assert abs(tri.area_after - 32.0) < 1e-9
    pts = tri.boundary_points
    normals = np.cross(pts[tri.faces[:, 1]] - pts[tri.faces[:, 0]], pts[tri.faces[:, 2]] - pts[tri.faces[:, 0]])
    assert np.all(normals[:, 2] < 0)
    assert len(tri.faces) == len(pts) + 2 * 1 - 2


def test_grid_does_not_depend_on_rectangle_corner_order():
    rect = np.array([[0, 0], [3, 1], [2.5, 2.5], [-0.5, 1.5]], float)
    a = grid_in_rectangle(rect, 0.4)
    for shift in range(1, 4):
        for r in (np.roll(rect, shift, axis=0), np.roll(rect[::-1], shift, axis=0)):
            b = grid_in_rectangle(r, 0.4)
            assert len(a) == len(b)
            d = np.linalg.norm(a[:, None] - b[None], axis=2).min(axis=1)
            assert d.max() < 1e-12


def test_fold_is_detected():
    v, f = grid_plane(4, 4)
    v = v.copy()
    # fold the boundary: drag border vertex (0, 1) past its neighbour (0, 2) along the border
    v[1, :2] = [0.0, 2.5]
    topo = build_topology(len(v), f)
    patch = patch_topology(topo, 0, np.arange(len(f)))
    out = retriangulate_patch(v, patch, FLOOR, spacing=0, voxel_size=1.0)
    assert isinstance(out, PatchProblem)


def test_plane_patches_match_split_patches_plane_by_plane(rng):
    # two planes over a grid, in scattered blobs: the one-pass split must give each plane's
    # components in split_patches' order
    v, f = grid_plane(30, 30)
    topo = build_topology(len(v), f)
    lab = np.where(rng.random(len(f)) < 0.55, rng.integers(0, 3, len(f)), -1)
    got = plane_patches(topo, lab)
    want = [(k, c) for k in range(3) for c in split_patches(topo, np.flatnonzero(lab == k))]
    assert len(got) == len(want) > 20
    for (kg, cg), (kw, cw) in zip(got, want):
        assert kg == kw and np.array_equal(np.sort(cg), np.sort(cw))


def test_boundary_walk_matches_vectorised_ranking(rng):
    # a patch with many holes, large enough for the vectorised path, against the walk
    # isolated one-cell holes (every third cell, so no two touch), each a 4-vertex loop
    spots = [(3 * i + 1, 3 * j + 1) for i in range(16) for j in range(16)]
    drop = [spots[i] for i in rng.choice(len(spots), 120, replace=False)]
    v, f = _cells(50, 50, drop=drop)
    topo = build_topology(len(v), f)
    faces = topo.faces
    he = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.sort(he, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    bnd = he[cnt[inv.ravel()] == 1]
    assert bnd.shape[0] > regions._SMALL_LOOPS
    walked = regions._cycles_walk(bnd[:, 0], bnd[:, 1])
    ranked = regions.chain_cycles(bnd[:, 0], bnd[:, 1])
    assert len(walked) == len(ranked) > 5
    for a, b in zip(walked, ranked):
        assert np.array_equal(a, b)
    # half-edges that do not close
    assert regions._cycles_walk(np.array([0, 1, 2]), np.array([1, 2, 3])) is None


def test_small_segment_sets_intersect_like_shapely(rng):
    import shapely

    from planemesh.refine.retriangulate import _intersecting_pairs

    for trial in range(40):
        n = int(rng.integers(4, retriangulate._SMALL_SEGMENTS + 1))
        # integer coordinates on a small lattice: many touching, collinear and overlapping pairs
        xy = rng.integers(0, 6, (n, 2)).astype(float)
        seg = np.stack([np.arange(n), (np.arange(n) + 1) % n], axis=1)
        i, j = _intersecting_pairs(xy, seg)
        lines = shapely.linestrings(np.stack([xy[seg[:, 0]], xy[seg[:, 1]]], axis=1))
        a, b = shapely.STRtree(lines).query(lines, predicate="intersects")
        keep = a < b
        assert set(zip(i.tolist(), j.tolist())) == set(zip(a[keep].tolist(), b[keep].tolist())), trial


def _same_outcomes(xs, ys, faces=False) -> set:
    """Assert two lists of patch_topology outcomes agree (the same problem, or the same loops, interior
    vertices, free border and, with ``faces``, faces); returns the kinds seen ("ok" or the reasons)."""
    kinds = set()
    for a, b in zip(xs, ys):
        assert type(a) is type(b)
        if isinstance(a, PatchProblem):
            kinds.add(a.reason)
            assert a.reason == b.reason and np.array_equal(a.bad_vertex_ids, b.bad_vertex_ids)
        else:
            kinds.add("ok")
            assert len(a.loops) == len(b.loops) and all(np.array_equal(x, y) for x, y in zip(a.loops, b.loops))
            if faces:
                np.testing.assert_array_equal(a.faces, b.faces)
            np.testing.assert_array_equal(a.interior_vertex_ids, b.interior_vertex_ids)
            np.testing.assert_array_equal(a.free_boundary, b.free_boundary)
    return kinds


def test_small_patch_path_matches_the_general_one(rng, monkeypatch):
    # holes, pinches, shared vertices and open borders in small pieces of a grid
    v, f = _cells(12, 12, drop=[(3, 3), (4, 4), (8, 2), (6, 9)])
    topo = build_topology(len(v), f)
    cent = v[f].mean(axis=1)[:, :2]
    cases = []
    for _ in range(300):
        lo = rng.uniform(-1, 11, 2)
        ids = np.flatnonzero(np.all((cent >= lo) & (cent <= lo + rng.uniform(1, 4.5, 2)), axis=1))
        if 0 < ids.size <= regions._SMALL_PATCH:
            cases.append(ids)
    outs = {}
    for limit in (regions._SMALL_PATCH, 0):
        monkeypatch.setattr(regions, "_SMALL_PATCH", limit)
        outs[limit] = [patch_topology(topo, 0, ids) for ids in cases]
    kinds = _same_outcomes(*outs.values())
    assert "ok" in kinds and len(kinds) >= 2


def test_compiled_patch_counts_match_the_numpy_path(rng, monkeypatch):
    """patch_topology's general path with the compiled edge and vertex counts against numpy's (its small-
    and large-patch counts): the same loops, interior vertices and free border, or the same problem, on
    pieces of a grid with holes, a pinch, faces flipped (fixed by ``facing``, or not) and a face added
    twice (a non-manifold edge)."""
    v, f = _cells(16, 16, drop=[(3, 3), (4, 4), (8, 2), (6, 9), (12, 12)])
    flipped = rng.random(len(f)) < 0.02
    f = f.copy()
    f[flipped] = f[flipped][:, [0, 2, 1]]
    f = np.vstack([f, f[100:101, [0, 2, 1]]])
    topo = build_topology(len(v), f)
    facing = np.where(np.r_[flipped, True], -1.0, 1.0)
    cent = v[f].mean(axis=1)[:, :2]
    cases = [np.arange(len(f) - 1), np.arange(len(f))]
    for _ in range(200):
        lo = rng.uniform(-1, 15, 2)
        ids = np.flatnonzero(np.all((cent >= lo) & (cent <= lo + rng.uniform(1, 12, 2)), axis=1))
        if ids.size:
            cases.append(ids)
    monkeypatch.setattr(regions, "_SMALL_PATCH", 0)
    outs = {}
    for native in ("1", "0"):
        monkeypatch.setenv("PLANEMESH_NATIVE", native)
        outs[native] = [
            patch_topology(topo, 0, ids, facing=facing[ids] if k % 2 else None) for k, ids in enumerate(cases)
        ]
    kinds = _same_outcomes(outs["1"], outs["0"], faces=True)
    assert "ok" in kinds and "non-manifold edge inside the patch" in kinds
    assert "inconsistent face orientation inside the patch" in kinds


def test_rings_grow_around_a_hub_of_hundreds_of_neighbours():
    """grow_rings reaches a vertex from any number of masked neighbours: 127, 128, 256 and 300 of them (an
    8-bit count wrapped at 128 and left a hub out)."""
    from planemesh.topology import grow_rings

    n = 302
    ring = np.arange(1, n)
    faces = np.stack([np.zeros(n - 1, dtype=np.int64), ring, np.r_[ring[1:], 1]], axis=1)
    topo = build_topology(n, faces)
    for k in (127, 128, 256, 300):
        mask = np.zeros(n, dtype=bool)
        mask[1 : k + 1] = True
        grown = grow_rings(topo.adjacency, mask, 1)
        assert grown[0], k
        assert grown[1 : k + 1].all()
