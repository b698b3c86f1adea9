import numpy as np

from planemesh import Plane, PlaneSet, RefineConfig, assign_vertices_to_planes, build_topology
from planemesh.synth import grid_plane, scene_planes

EXACT = RefineConfig(grow=False, max_island_vertices=0)


def _assign(v, f, planes, delta, config=EXACT):
    return assign_vertices_to_planes(v, build_topology(len(v), f), planes, voxel_size=delta, config=config)


def test_paper_rule_on_two_coplanar_planes():
    """1.5δ seed radius, 0.5δ exclusion radius, nearest plane wins between them."""
    v, f = grid_plane(10, 1, spacing=0.1)  # vertices at x = 0, 0.1, ..., 1.0 (two rows)
    delta = 0.1
    a_pts = np.array([[0.2, 0.0, 0.0]])
    b_pts = np.array([[0.53, 0.0, 0.0]])
    planes = PlaneSet(
        [Plane(id=0, normal=[0, 0, 1], offset=0, points=a_pts), Plane(id=1, normal=[0, 0, 1], offset=0, points=b_pts)]
    )
    res = _assign(v, f, planes, delta)
    lab = dict(zip(np.round(v[v[:, 1] == 0, 0], 2), res.vertex_plane[v[:, 1] == 0]))
    assert lab[0.0] == -1  # 0.2 away from A's point: outside 1.5δ
    assert lab[0.1] == 0 and lab[0.2] == 0 and lab[0.3] == 0
    assert lab[0.4] == 1  # A at 0.2 (within 1.5δ), B at 0.13: B is nearer, both pass the rule
    assert lab[0.5] == 1 and lab[0.6] == 1
    assert lab[0.7] == -1  # 0.17 from B: outside 1.5δ
    assert lab[1.0] == -1


def test_vertex_near_points_of_two_planes_is_blocked():
    v, f = grid_plane(4, 1, spacing=0.1)
    planes = PlaneSet(
        [
            Plane(id=0, normal=[0, 0, 1], offset=0, points=np.array([[0.18, 0, 0]])),
            Plane(id=1, normal=[0, 0, 1], offset=0, points=np.array([[0.23, 0, 0]])),
        ]
    )
    res = _assign(v, f, planes, 0.1)
    at = (np.round(v[:, 0], 2) == 0.2) & (v[:, 1] == 0)
    assert res.vertex_plane[at].tolist() == [-1]  # within 0.5δ of points of both planes
    assert res.blocked_mask[at].all()


def test_outlier_member_point_far_from_plane_seeds_nothing():
    v, f = grid_plane(4, 4, spacing=0.1)
    v = v.copy()
    v[:, 2] = np.where(v[:, 0] > 0.25, 0.3, 0.0)  # right part lifted 0.3 above the plane
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0, points=np.array([[0.1, 0.1, 0], [0.4, 0.1, 0.3]]))])
    res = _assign(v, f, planes, 0.1)
    assert np.all(res.vertex_plane[v[:, 2] > 0.1] == -1)
    assert np.any(res.vertex_plane[v[:, 2] == 0] == 0)


def test_growth_recovers_plane_from_sparse_points(room):
    """2% member points seed a fraction of the floor; growth over the mesh reaches nearly all of it."""
    planes = scene_planes(room, point_fraction=0.02, which=[0], seed=1)
    topo = build_topology(len(room.vertices), room.faces)
    seeds_only = assign_vertices_to_planes(room.vertices, topo, planes, voxel_size=room.voxel_size, config=EXACT)
    grown = assign_vertices_to_planes(room.vertices, topo, planes, voxel_size=room.voxel_size)
    gt = room.vertex_gt_plane == 0
    seeded = (seeds_only.vertex_plane == 0)[gt].mean()
    recall = (grown.vertex_plane == 0)[gt].mean()
    assert seeded < 0.5 < 0.98 < recall
    # nothing far from the floor joins it
    assigned = grown.vertex_plane == 0
    assert np.abs(room.clean_vertices[assigned, 2]).max() <= grown.tolerance[0] + 3 * room.noise


def test_geometry_only_assignment(room):
    planes = scene_planes(room, with_points=False)
    res = assign_vertices_to_planes(
        room.vertices, build_topology(len(room.vertices), room.faces), planes, voxel_size=room.voxel_size
    )
    for k in range(len(planes)):
        gt = room.vertex_gt_plane == k
        mine = res.vertex_plane == k
        assert mine[gt].mean() > 0.97, planes.planes[k].label
        # precision: assigned vertices are GT-plane vertices or seam vertices next to the plane
        d = np.abs(room.clean_vertices[mine] @ planes.planes[k].normal + planes.planes[k].offset)
        assert np.mean(d <= res.tolerance[k]) > 0.99


def test_two_coplanar_tables_are_one_plane(two_tables):
    planes = scene_planes(two_tables, with_points=False)
    res = assign_vertices_to_planes(
        two_tables.vertices,
        build_topology(len(two_tables.vertices), two_tables.faces),
        planes,
        voxel_size=two_tables.voxel_size,
    )
    k = [p.label for p in planes].index("tables")
    x = two_tables.clean_vertices[res.vertex_plane == k, 0]
    assert (x < 1.5).any() and (x > 1.5).any()


def test_empty_inputs():
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    res = assign_vertices_to_planes(np.zeros((0, 3)), build_topology(0, np.zeros((0, 3), int)), planes, voxel_size=1.0)
    assert res.vertex_plane.shape == (0,) and res.tolerance.shape == (1,)


def _two_sheets(gap: float, bridge: bool):
    """Two coplanar 1 m sheets in z = 0, ``gap`` apart along x, optionally joined by one long sliver."""
    va, fa = grid_plane(10, 10, spacing=0.1)
    vb = va + [1.0 + gap, 0.0, 0.0]
    v = np.vstack([va, vb])
    f = [fa, fa + len(va)]
    if bridge:  # corner (1, 0) of A to corner (0, 0) and (0, 0.1) of B
        f.append(np.array([[110, 121, 122]]))
    return v, np.vstack(f)


def test_slab_band_follows_connectivity_not_just_the_plane():
    """The band of a plane cut down to the cells linked to given vertices drops a coplanar sheet
    the mesh does not join, and keeps it when one long edge (longer than a grid cell) joins it."""
    from planemesh.refine.slabs import SlabIndex

    eq = np.array([0.0, 0.0, 1.0, 0.0])
    for bridge in (False, True):
        v, f = _two_sheets(3.0, bridge)
        topo = build_topology(len(v), f)
        index = SlabIndex(v, topo.edges)
        all_ids, _ = index.band(eq, 0.01)
        assert len(all_ids) == len(v)  # the plain band: both sheets
        ids, dist = index.band(eq, 0.01, near=np.array([0]))
        in_b = ids >= 121
        assert np.all(dist == 0) and (ids < 121).sum() == 121
        assert in_b.any() == bridge
        assert not bridge or in_b.sum() == 121


def test_connected_band_gives_the_same_assignment(room):
    """Two copies of a room side by side with their planes (coplanar twins): assignment with the
    connectivity-cut bands equals the one that measures whole slabs."""
    from planemesh.refine import assign as assign_mod

    ext = np.ptp(room.vertices, axis=0)
    shift = np.array([ext[0] + 0.5, 0.0, 0.0])
    v = np.vstack([room.vertices, room.vertices + shift])
    f = np.vstack([room.faces, room.faces + len(room.vertices)])
    base = scene_planes(room, point_fraction=0.05, seed=3)
    twins = [
        Plane(id=i, normal=p.normal, offset=p.offset - float(np.asarray(p.normal) @ s), points=p.points + s)
        for i, (p, s) in enumerate((p, s) for s in (0 * shift, shift) for p in base)
    ]
    planes = PlaneSet(twins)
    topo = build_topology(len(v), f)
    cut = assign_vertices_to_planes(v, topo, planes, voxel_size=room.voxel_size)
    band = assign_mod.SlabIndex.band
    try:
        assign_mod.SlabIndex.band = lambda self, eq, r, near=None: band(self, eq, r)
        whole = assign_vertices_to_planes(v, topo, planes, voxel_size=room.voxel_size)
    finally:
        assign_mod.SlabIndex.band = band
    np.testing.assert_array_equal(cut.vertex_plane, whole.vertex_plane)
    # each copy's vertices went to that copy's planes
    k = len(base)
    lab = cut.vertex_plane
    n = len(room.vertices)
    assert np.all(lab[:n][lab[:n] >= 0] < k) and np.all(lab[n:][lab[n:] >= 0] >= k)


def _components_per_label(v, f, label, k):
    from planemesh.topology import subgraph_components

    _, _, n = subgraph_components(build_topology(len(v), f), label == k)
    return n


def test_twin_planes_never_fragment_a_floor():
    """Two near-identical planes for one noisy floor (a detector found it twice), each with member
    points on its own part: the floor is one surface and goes whole to one of them (the one with more
    seeds on it), instead of being dealt out by noise to the nearest of two planes 1 mm apart; two
    floors apart stay with their own planes."""
    rng = np.random.default_rng(0)
    v, f = grid_plane(60, 30, spacing=0.02)
    v = v + rng.normal(0, 0.002, v.shape) * [0, 0, 1]
    left, right = v[v[:, 0] < 0.2], v[v[:, 0] > 0.8]
    tilt = np.array([np.sin(np.radians(0.03)), 0.0, np.cos(np.radians(0.03))])
    planes = PlaneSet(
        [
            Plane(id=0, normal=[0, 0, 1], offset=0.0, points=left[::3]),
            Plane(id=1, normal=tilt, offset=-0.001, points=right[::3]),
        ]
    )
    res = _assign(v, f, planes, 0.02, config=RefineConfig(max_distance=0.008))
    lab = res.vertex_plane
    assert (lab >= 0).mean() > 0.97
    assert set(np.unique(lab[lab >= 0]).tolist()) == {1}  # plane 1 has more seeds on the floor
    assert _components_per_label(v, f, lab, 1) == 1
    assert res.twins[0] == res.twins[1]
    # two floors apart (a wall between two rooms): each to its own twin
    v2 = np.vstack([v, v + [2.0, 0, 0]])
    f2 = np.vstack([f, f + len(v)])
    planes2 = PlaneSet(
        [
            Plane(id=0, normal=[0, 0, 1], offset=0.0, points=v[::5]),
            Plane(id=1, normal=tilt, offset=-0.001, points=(v + [2.0, 0, 0])[::5]),
        ]
    )
    lab2 = _assign(v2, f2, planes2, 0.02, config=RefineConfig(max_distance=0.008)).vertex_plane
    assert (lab2[: len(v)] == 0).mean() > 0.97 and (lab2[len(v) :] == 1).mean() > 0.97


def test_a_hidden_twin_facing_away_does_not_take_the_visible_surface():
    """A table top and, listed with it, the bottom of a box standing on it: the same plane facing
    down, without member points.  The mesh is oriented, so every table vertex stays with the plane
    its faces agree with: one region, the twin gets nothing."""
    rng = np.random.default_rng(1)
    v, f = grid_plane(40, 30, spacing=0.02)
    v = v + rng.normal(0, 0.002, v.shape) * [0, 0, 1]
    planes = PlaneSet(
        [
            Plane(id=0, normal=[0, 0, 1], offset=0.0, points=v[::11]),
            Plane(id=1, normal=[0, 0, -1], offset=0.0),  # the box's bottom: hidden, coplanar, facing away
        ]
    )
    res = _assign(v, f, planes, 0.02, config=RefineConfig(max_distance=0.008))
    assert (res.vertex_plane == 0).mean() > 0.97 and not (res.vertex_plane == 1).any()
    assert _components_per_label(v, f, res.vertex_plane, 0) == 1


def test_vertex_on_the_plane_next_to_its_region_joins_it_whatever_its_normal():
    """An L-shaped crease (floor meeting a wall): the smoothed normals of the last floor rows lean
    towards the wall.  With a 5° normal test the growth stops two rows before the crease; the row
    after it, on the floor plane and next to the floor's region, still joins the floor."""
    g, f = grid_plane(40, 10, spacing=0.05)
    u, y = g[:, 0], g[:, 1]
    v = np.where((u <= 1.0)[:, None], np.c_[1.0 - u, y, 0 * u], np.c_[0 * u, y, u - 1.0])
    floor_pts, wall_pts = v[u <= 0.7 + 1e-9][::3], v[u >= 1.3 - 1e-9][::3]
    planes = PlaneSet(
        [
            Plane(id=0, normal=[0, 0, 1], offset=0, points=floor_pts),
            Plane(id=1, normal=[1, 0, 0], offset=0, points=wall_pts),
        ]
    )
    res = _assign(v, f, planes, 0.05, RefineConfig(normal_angle_deg=5))
    lab = res.vertex_plane
    assert np.all(lab[u <= 0.9 + 1e-9] == 0)  # u = 0.9: smoothed normal 5.07° off the floor
    assert np.all(lab[u >= 1.1 - 1e-9] == 1)
    assert not np.any(lab[u < 1.0 - 1e-9] == 1) and not np.any(lab[u > 1.0 + 1e-9] == 0)  # no plane crosses


def _sheet_with_bump(radius, spacing=0.001, n=60, height=0.003):
    v, f = grid_plane(n, n, spacing=spacing)
    v = v.copy()
    centre = v[:, :2].mean(axis=0)
    bump = np.linalg.norm(v[:, :2] - centre, axis=1) <= radius
    v[bump, 2] = height
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0, points=v[~bump][::7])])
    return v, f, planes, bump


def test_islands_are_small_by_area_on_a_dense_mesh():
    """A 3 mm bump of 6 mm radius on a 1 mm grid has over 100 vertices, more than max_island_vertices,
    but its area is within max_island_area_factor τ² (τ = 2 mm): it is noise of the plane and joins it.
    A bump of 20 mm radius is relief and stays; with the area rule off the small one stays too."""
    config = RefineConfig(max_distance=0.002)
    v, f, planes, bump = _sheet_with_bump(0.006)
    assert bump.sum() > 1.5 * config.max_island_vertices
    assert np.all(_assign(v, f, planes, 0.001, config).vertex_plane[bump] == 0)
    off = RefineConfig(max_distance=0.002, max_island_area_factor=0)
    assert np.all(_assign(v, f, planes, 0.001, off).vertex_plane[bump] == -1)
    v, f, planes, bump = _sheet_with_bump(0.02)
    assert np.all(_assign(v, f, planes, 0.001, config).vertex_plane[bump] == -1)


def _twin_groups_all_pairs(vertices, eq, tol, seeds, angle_deg, samples=256):
    """The twin relation measured on every pair (the reference of twins.twin_groups)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    k = len(eq)
    pick = {p: vertices[s[np.linspace(0, len(s) - 1, samples).astype(np.int64)]] for p, s in enumerate(seeds) if len(s)}
    a, b = [], []
    for i in pick:
        for j in pick:
            if j <= i or abs(eq[i, :3] @ eq[j, :3]) < np.cos(np.radians(angle_deg)):
                continue
            h = lambda pts, q: np.median(pts @ eq[q, :3] + eq[q, 3])  # noqa: E731
            lim = min(tol[i], tol[j])
            if abs(h(pick[i], j) - h(pick[j], j)) <= lim and abs(h(pick[j], i) - h(pick[i], i)) <= lim:
                a.append(i)
                b.append(j)
    return connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(k, k)), directed=False)[1]


def test_twin_groups_are_those_of_every_pair_measured():
    """twin_groups measures only pairs not yet joined, nearest offsets first: the same groups as measuring
    every pair, on stacks of near-coincident planes (some flipped, some tilted, some unseeded) over a noisy
    floor and a wall."""
    from planemesh.refine.drift import PlaneSurfaces
    from planemesh.refine.twins import twin_groups

    rng = np.random.default_rng(8)
    floor = np.c_[rng.random((3000, 2)) * 4, rng.normal(0, 0.004, 3000)]
    wall = np.c_[rng.normal(0, 0.004, 2000), rng.random((2000, 2)) * 3]
    v = np.r_[floor, wall]
    for trial in range(4):
        k = 60
        eq, seeds = [], []
        for _ in range(k):
            on_floor = rng.random() < 0.7
            tilt = rng.normal(0, 0.02 if trial % 2 else 0.005, 3)
            n = (np.array([0.0, 0, 1]) if on_floor else np.array([1.0, 0, 0])) + tilt
            n /= np.linalg.norm(n)
            d = -rng.normal(0, 0.01 * (1 + trial))
            sign = -1.0 if rng.random() < 0.2 else 1.0
            eq.append(sign * np.r_[n, d])
            base = np.arange(3000) if on_floor else 3000 + np.arange(2000)
            near = base[np.abs(v[base] @ n + d) < 0.02]
            seeds.append(near[rng.random(near.size) < 0.5] if rng.random() < 0.9 else np.zeros(0, dtype=np.int64))
        eq = np.array(eq)
        tol = rng.uniform(0.005, 0.02, k)
        surfaces = PlaneSurfaces(eq, tol, [None] * k)
        got = twin_groups(v, surfaces, seeds, 2.0)
        ref = _twin_groups_all_pairs(v, eq, tol, seeds, 2.0)
        # the same partition (labels may be numbered differently)
        assert len(np.unique(got)) == len(np.unique(ref)) < k
        pairs = {(int(g), int(r)) for g, r in zip(got, ref)}
        assert len(pairs) == len(np.unique(got))


def test_a_wall_bent_by_a_few_degrees_is_cut_at_its_crease_not_salted():
    """A noisy wall bent by 3 degrees along x = 0, listed as its two planes: each plane's drift follows the
    whole wall, so both surfaces are within the noise of every vertex of the overlap.  The nearest surface at
    each vertex was the noise's pick, and the opening then dropped that salt and pepper from both (a third of
    the vertices within 0.3 m of the crease were left on no plane); the neighbourhood's distance to each plane
    decides instead, and the two regions meet at the crease."""
    delta = 0.01
    v, f = grid_plane(120, 120, spacing=delta)
    v = v.copy()
    v[:, :2] -= 0.6
    t = np.tan(np.radians(1.5))
    rng = np.random.default_rng(0)
    v[:, 2] = t * np.abs(v[:, 0]) + rng.normal(0, 0.4 * delta, len(v)) + 0.01 * np.sin(3 * v[:, 1])
    planes = [
        Plane(
            id=k, normal=np.array([-s * t, 0.0, 1.0]) / np.hypot(t, 1.0), offset=0.0, points=v[s * v[:, 0] > 0.15][::7]
        )
        for k, s in enumerate((1.0, -1.0))
    ]
    lab = _assign(v, f, PlaneSet(planes), delta, RefineConfig()).vertex_plane
    assert (lab < 0).mean() < 0.03, (lab < 0).mean()
    assert (lab[np.abs(v[:, 0]) < 0.3] < 0).mean() < 0.05
    assert (lab[v[:, 0] > 0.1] == 0).mean() > 0.9 and (lab[v[:, 0] < -0.1] == 1).mean() > 0.9
