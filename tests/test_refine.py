import numpy as np
import pytest
from checks import check_refinement, refine_bound, transform_planes
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from planemesh import InvalidMeshError, PatchError, Plane, PlaneSet, RefineConfig, RunOptions, build_topology, refine
from planemesh.refine.regions import planar_face_labels
from planemesh.synth import grid_plane, scene_planes
from planemesh.testing import surface_area


def _run(scene, **kw):
    planes = scene_planes(scene, **kw)
    return planes, refine((scene.vertices, scene.faces), planes)


def _check_scene(scene, planes, res):
    """The invariants of a refinement of a generated scene, with its Hausdorff bound."""
    return check_refinement(
        scene.vertices, scene.faces, planes, res, hausdorff_bound=refine_bound(scene), sample=scene.voxel_size / 2
    )


@pytest.mark.parametrize("with_points", [True, False])
def test_room_invariants(room, with_points):
    planes, res = _run(room, with_points=with_points)
    m = _check_scene(room, planes, res)
    assert res.n_patches_skipped == 0
    assert res.n_planar_vertices <= 0.05 * res.n_planar_vertices_before
    assert res.n_vertices < 0.35 * len(room.vertices)
    # open boundaries (the room has no ceiling) are straightened, never opened
    assert 0 < m["open_after"] <= m["open_before"]


def test_new_faces_face_the_room(room):
    planes, res = _run(room)
    # the new faces on a plane (the concise-seams stage also changes faces of creases and the rest)
    lab = planar_face_labels(res.faces, res.vertex_plane)
    new = (res.face_source < 0) & (lab >= 0)
    tri = res.vertices[res.faces[new]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    plane = lab[new]
    eq = planes.as_array()
    # every GT plane normal of the room points into the room, like the input faces
    assert np.all(np.einsum("ij,ij->i", n, eq[plane, :3]) > 0)


def test_l_shaped_floor_keeps_its_notch(l_shape):
    planes, res = _run(l_shape)
    _check_scene(l_shape, planes, res)
    floor = [p for p in res.patches if p.plane_index == 0 and p.status == "refined"]
    assert len(floor) == 1
    p = floor[0]
    assert abs(p.area_after - p.area_projected_before) <= 0.01 * p.area_projected_before
    # no new floor face inside the block's footprint (x, y > 1)
    new = (res.face_source < 0) & (res.vertex_plane[res.faces[:, 0]] == 0)
    c = res.vertices[res.faces[new]].mean(axis=1)
    assert not np.any((c[:, 0] > 1.0 + l_shape.voxel_size) & (c[:, 1] > 1.0 + l_shape.voxel_size))
    # the visible floor is 3 m² (the block covers 1 m²), less the rounded seams along 8 m
    assert 3.0 - 8 * l_shape.voxel_size < p.area_after < 3.0


def test_floor_hole_around_pillar_is_kept(pillar):
    planes, res = _run(pillar)
    _check_scene(pillar, planes, res)
    floor = [p for p in res.patches if p.plane_index == 0 and p.status == "refined"]
    assert len(floor) == 1
    p = floor[0]
    assert abs(p.area_after - p.area_projected_before) <= 0.01 * p.area_projected_before
    # 4 m² less the 0.16 m² pillar footprint, less the rounded seams along 9.6 m of walls and pillar
    assert 3.84 - 9.6 * pillar.voxel_size < p.area_after < 3.84 + 1e-9
    new = (res.face_source < 0) & (res.vertex_plane[res.faces[:, 0]] == 0)
    c = res.vertices[res.faces[new]].mean(axis=1)
    inside = np.all(np.abs(c[:, :2] - 1.0) < 0.2 - pillar.voxel_size, axis=1)
    assert not inside.any(), "the hole around the pillar was filled"


def test_coplanar_tables_are_not_bridged(two_tables):
    planes, res = _run(two_tables)
    _check_scene(two_tables, planes, res)
    k = [p.label for p in planes].index("tables")
    mine = [p for p in res.patches if p.plane_index == k and p.status == "refined"]
    assert len(mine) == 2
    faces = res.faces[res.vertex_plane[res.faces].min(axis=1) == k]
    topo = build_topology(len(res.vertices), faces)
    n_comp, lab = connected_components(topo.adjacency, directed=False)
    used = np.unique(faces)
    assert len(np.unique(lab[used])) == 2
    # no new face crosses the gap between the tables (x in 1.2 .. 1.8)
    c = res.vertices[faces].mean(axis=1)
    assert not np.any((c[:, 0] > 1.2 + two_tables.voxel_size) & (c[:, 0] < 1.8 - two_tables.voxel_size))


def test_inputs_are_not_mutated(small_scene):
    planes = scene_planes(small_scene)
    v, f = small_scene.vertices.copy(), small_scene.faces.copy()
    pts = [p.points.copy() for p in planes]
    refine((small_scene.vertices, small_scene.faces), planes)
    assert np.array_equal(v, small_scene.vertices) and np.array_equal(f, small_scene.faces)
    assert all(np.array_equal(a, p.points) for a, p in zip(pts, planes))


def _canonical(res):
    """Sorted vertex coordinates and counts, for comparing results up to renumbering."""
    return np.array(sorted(map(tuple, np.round(res.vertices, 6))))


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    quat=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.2),
    shift=st.lists(st.floats(-100, 100), min_size=3, max_size=3),
    scale=st.floats(0.1, 20.0),
)
def test_rigid_motion_and_scale_invariance(small_scene, quat, shift, scale):
    # exact for the refinement; the concise-seams stage after it agrees within 1% (test_concise: its collapses'
    # costs are compared in rounded units, which a rotation's last bits can move across)
    planes = scene_planes(small_scene)
    keep = RefineConfig(concise_seams=False)
    base = refine((small_scene.vertices, small_scene.faces), planes, config=keep)
    rot = Rotation.from_quat(quat)
    t = np.asarray(shift)
    v2 = scale * rot.apply(small_scene.vertices) + t
    res = refine((v2, small_scene.faces), transform_planes(planes, rot, t, scale), config=keep)
    assert res.n_vertices == base.n_vertices and res.n_faces == base.n_faces
    assert res.n_planar_vertices == base.n_planar_vertices
    back = rot.inv().apply((res.vertices - t) / scale)
    d, _ = cKDTree(base.vertices).query(back)
    assert d.max() < 1e-6 * small_scene.extent
    assert surface_area(back, res.faces) == pytest.approx(surface_area(base.vertices, base.faces), rel=1e-9)


def test_face_permutation_and_vertex_renumbering(small_scene, rng):
    planes = scene_planes(small_scene)
    base = refine((small_scene.vertices, small_scene.faces), planes)
    perm_v = rng.permutation(len(small_scene.vertices))
    inv = np.argsort(perm_v)
    faces = inv[small_scene.faces][rng.permutation(len(small_scene.faces))]
    res = refine((small_scene.vertices[perm_v], faces), planes)
    assert res.n_vertices == base.n_vertices and res.n_faces == base.n_faces
    assert np.allclose(_canonical(res), _canonical(base), atol=1e-6)


def test_grid_spacing_zero_gives_fewest_vertices(small_scene):
    planes = scene_planes(small_scene)
    res0 = refine((small_scene.vertices, small_scene.faces), planes, config=RefineConfig(grid_spacing=0))
    res = refine((small_scene.vertices, small_scene.faces), planes, config=RefineConfig(grid_spacing=0.1))
    assert all(p.n_grid_vertices == 0 for p in res0.patches)
    assert res0.n_vertices < res.n_vertices
    check_refinement(small_scene.vertices, small_scene.faces, planes, res0)
    check_refinement(small_scene.vertices, small_scene.faces, planes, res)


def test_provenance(small_scene):
    planes = scene_planes(small_scene)
    res = refine((small_scene.vertices, small_scene.faces), planes)
    kept = res.face_source >= 0
    # kept faces are the input faces, renumbered
    src_faces = small_scene.faces[res.face_source[kept]]
    assert np.array_equal(res.vertex_source[res.faces[kept]], src_faces)
    new_v = res.vertex_source < 0
    assert np.all(res.vertex_plane[new_v] >= 0)
    assert np.all(res.attribute_source >= 0)


def test_empty_mesh_gives_empty_result():
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    res = refine((np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)), planes)
    assert res.vertices.shape == (0, 3) and res.faces.shape == (0, 3)
    assert res.face_source.shape == (0,) and res.patches == []


def test_no_planes_returns_the_mesh():
    v, f = grid_plane(3, 3)
    res = refine((v, f), PlaneSet([]))
    assert np.array_equal(res.vertices, v) and np.array_equal(res.faces, f)


def test_plane_with_no_vertices_is_reported():
    v, f = grid_plane(4, 4, spacing=0.1)
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0), Plane(id=5, normal=[0, 0, 1], offset=-3.0)])
    res = refine((v, f), planes)
    rep = res.report()
    assert rep["planes"][1]["id"] == 5 and rep["planes"][1]["unmatched"]
    assert not rep["planes"][0]["unmatched"]


def test_nan_mesh_is_rejected():
    v, f = grid_plane(2, 2)
    v[0, 0] = np.nan
    with pytest.raises(InvalidMeshError, match=r"vertices\[0\]"):
        refine((v, f), PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)]))


def test_strict_mode_raises_on_a_patch_that_cannot_be_refined():
    v, f = grid_plane(4, 4)
    v = v.copy()
    v[1, :2] = [0.0, 2.5]  # a fold on the border: skipped (with repairs and border straightening off)
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    keep_border = dict(open_boundary_tolerance_factor=0, concise_seams=False)
    res = refine((v, f), planes, config=RefineConfig(repair_iterations=0, max_distance=0.5, **keep_border))
    assert res.n_patches_skipped == 1 and "fold" in res.patches[0].reason
    assert np.array_equal(res.faces, f)
    with pytest.raises(PatchError, match="fold"):
        config = RefineConfig(repair_iterations=0, max_distance=0.5, **keep_border)
        refine((v, f), planes, config=config, run=RunOptions(strict=True))


def test_repair_recovers_a_folded_border():
    v, f = grid_plane(8, 8)
    v = v.copy()
    v[1, :2] = [0.0, 2.5]
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    res = refine((v, f), planes, config=RefineConfig(max_distance=0.5, open_boundary_tolerance_factor=0))
    refined = [p for p in res.patches if p.status == "refined"]
    assert refined and refined[0].repairs >= 1
    check_refinement(v, f, planes, res)
    # with the open border straightened (default), the folded border vertex, which lies on the
    # straight border, simply goes: no repair needed, and the sheet keeps its full area
    res = refine((v, f), planes, config=RefineConfig(max_distance=0.5))
    check_refinement(v, f, planes, res)
    (p,) = res.patches
    assert p.status == "refined" and p.repairs == 0 and abs(p.area_after - 64.0) < 1e-9


def test_triangle_soup_is_welded(small_scene):
    planes = scene_planes(small_scene)
    base = refine((small_scene.vertices, small_scene.faces), planes)
    v = small_scene.vertices[small_scene.faces].reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    res = refine((v, f), planes)
    assert res.n_vertices == base.n_vertices and res.n_planar_vertices == base.n_planar_vertices
    assert res.n_planar_vertices_before == base.n_planar_vertices_before
    assert np.allclose(_canonical(res), _canonical(base), atol=1e-9)
    off = refine((v, f), planes, config=RefineConfig(weld_duplicates=False))
    assert all(p.n_faces_before == 1 for p in off.patches)  # without welding every face is its own patch
    assert off.n_vertices > 2 * res.n_vertices


def test_flipped_input_faces_inside_a_plane_are_healed(small_scene, rng):
    from planemesh.testing import orientation_conflicts

    planes = scene_planes(small_scene)
    keep = RefineConfig(
        concise_seams=False
    )  # the patches' own count (the concise-seams stage refuses to turn faces over)
    base = refine((small_scene.vertices, small_scene.faces), planes, config=keep)
    f = small_scene.faces.copy()
    flip = rng.random(len(f)) < 0.01
    f[flip] = f[flip][:, ::-1]
    assert refine((small_scene.vertices, f), planes, config=keep).n_planar_vertices <= base.n_planar_vertices * 1.02
    res = refine((small_scene.vertices, f), planes)
    assert orientation_conflicts(res.n_vertices, res.faces) < 0.5 * orientation_conflicts(len(small_scene.vertices), f)
    check_refinement(small_scene.vertices, f, planes, res)


def test_chord_that_already_exists_outside_is_not_duplicated():
    """A rhombus patch whose short diagonal a-c is also an edge of a face outside the patch:
    the constrained Delaunay would add a-c again and make it non-manifold."""
    from planemesh.testing import edge_stats

    v = np.array([[-1, 0, 0], [0, -2, 0], [1, 0, 0], [0, 2, 0], [0.1, 0.1, 0], [0, 0, 1.0]], float)
    a, b, c, d, e, x = range(6)
    f = np.array([[a, b, e], [b, c, e], [c, d, e], [d, a, e], [a, c, x]])
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    config = RefineConfig(grid_spacing=0, max_distance=0.5, open_boundary_tolerance_factor=0)
    res = refine((v, f), planes, config=config)
    assert edge_stats(res.n_vertices, res.faces)["non_manifold"] == 0
    check_refinement(v, f, planes, res)
    assert res.patches and all(p.status == "skipped" for p in res.patches)


def test_shipped_tsdf_scene_invariants():
    from pathlib import Path

    from planemesh import detect_planes, load_mesh

    root = Path(__file__).resolve().parents[1] / "data" / "scenes" / "tiny_0"
    mesh = load_mesh(root / "recon_mesh.ply")
    found = detect_planes(mesh)
    res = refine(mesh, found.planes)
    check_refinement(mesh.vertices, mesh.faces, found.planes, res)
    assert res.n_planar_vertices < 0.2 * res.n_planar_vertices_before


def _floor_with_pinch(n=40):
    """A flat n x n grid with two holes touching at one vertex (a pinch the patch cannot keep)."""
    v, f = grid_plane(n, n)
    cell = np.r_[np.arange(n * n), np.arange(n * n)]
    i, j = cell // n, cell % n
    drop = ((i == n // 2) & (j == n // 2)) | ((i == n // 2 + 1) & (j == n // 2 + 1))
    return v, f[~drop]


def test_a_pinch_is_repaired_in_place_without_tiles():
    """Two holes touching at one vertex: the patch drops the pinch's minor fan instead of going in tiles
    (tile seams are tested in test_hard with a defect that does force tiles)."""
    v, f = _floor_with_pinch()
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    res = refine(
        (v, f),
        planes,
        config=RefineConfig(
            max_distance=0.5, tile_size=8.0, min_tile_faces=100, fill_hole_area_factor=0, concise_seams=False
        ),
    )
    assert [p.status for p in res.patches] == ["refined"]
    assert res.seam_vertices_removed == 0
    check_refinement(v, f, planes, res)
    # flat, the same area (the holes kept, nothing filled or lost)
    assert np.all(res.vertices[:, 2] == 0)
    assert abs(surface_area(res.vertices, res.faces) - surface_area(v, f)) < 1e-9
    assert res.n_vertices < 0.05 * len(v)


def _floor_and_wall(n=20, noise=0.004, seed=0):
    """A floor (z = 0) and a wall (y = 0) of n x n cells of 0.1 m meeting at a shared crease, noisy."""
    vf, ff = grid_plane(n, n, spacing=0.1)
    vw = vf[:, [0, 2, 1]].copy()  # (x, y, 0) -> (x, 0, y)
    fw = ff[:, [0, 2, 1]] + len(vf)  # mirrored: the wall faces +y, into the room
    v = np.vstack([vf, vw])
    f = np.vstack([ff, fw])
    crease_f = np.flatnonzero(vf[:, 1] == 0)
    crease_w = np.flatnonzero(vw[:, 2] == 0) + len(vf)
    remap = np.arange(len(v))
    remap[crease_w] = crease_f[np.argsort(vf[crease_f, 0])][np.argsort(np.argsort(vw[crease_w - len(vf), 0]))]
    f = remap[f]
    v = v + np.random.default_rng(seed).normal(0, noise, v.shape)
    # member points on the noiseless sheets: the crease's points belong to both planes, which blocks it
    floor = Plane(id=0, normal=[0, 0, 1], offset=0.0, points=vf)
    wall = Plane(id=1, normal=[0, 1, 0], offset=0.0, points=vw)
    return v, f, PlaneSet([floor, wall]), crease_f


def test_crease_between_two_planes_is_made_sharp():
    v, f, planes, crease = _floor_and_wall()
    # the snapping stage alone (the concise-seams stage, after it, samples the line more sparsely: below)
    sharp = refine((v, f), planes, config=RefineConfig(voxel_size=0.1, concise_seams=False))
    soft = refine((v, f), planes, config=RefineConfig(voxel_size=0.1, snap_creases=False, concise_seams=False))
    thin = refine((v, f), planes, config=RefineConfig(voxel_size=0.1))
    check_refinement(v, f, planes, sharp)
    check_refinement(v, f, planes, thin)
    eq = planes.as_array()

    def off_line(res):
        at = np.isin(res.vertex_source, crease)
        p = res.vertices[at]
        return np.abs(p @ eq[:, :3].T + eq[:, 3]).max(axis=1), at.sum()

    d_sharp, n_sharp = off_line(sharp)
    d_soft, _ = off_line(soft)
    d_thin, n_thin = off_line(thin)
    assert 2 <= n_thin < n_sharp and np.all(d_thin <= 1e-9)
    # the crease vertices stay (they belong to both planes), and now lie on both
    assert n_sharp >= 15
    assert np.median(d_soft) > 1e-3
    assert np.all(d_sharp <= 1e-9)
    assert np.all(sharp.vertex_plane[np.isin(sharp.vertex_source, crease)] == -1)


def test_boundary_vertex_whose_move_would_flip_a_face_is_pinned():
    # a floor whose border vertex b sits 0.25 up, with a steep face outside that would turn over
    # if b went down onto the floor
    v, f = grid_plane(6, 6)
    v = v.copy()
    b, a, c = 3, 2, 4  # grid vertices (0, 3), (0, 2), (0, 4)
    v[b, 2] = 0.25
    p, q = len(v), len(v) + 1
    v = np.vstack([v, [[-0.05, 2.5, 0.1], [-0.05, 3.5, 0.1]]])
    f = np.vstack([f, [[b, p, a], [b, c, q], [b, q, p]]])
    pts = np.vstack([np.delete(v[:49], b, axis=0), [[0, 3, 0]]])
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0, points=pts)])
    # (p and q, off the floor at its open border, would otherwise be snapped onto it as a flap)
    cfg = dict(voxel_size=0.2, grow=False, max_distance=0.3, open_boundary_tolerance_factor=0, snap_flaps=False)
    cfg["concise_seams"] = False  # b, pinned, would otherwise be collapsed away
    res = refine((v, f), planes, config=RefineConfig(fill_hole_area_factor=0, **cfg))
    (patch,) = [x for x in res.patches if x.status == "refined"]
    assert patch.n_pinned_vertices == 1 and res.n_patches_skipped == 0
    check_refinement(v, f, planes, res)
    # b stays off the floor (then goes part of the way down, as far as no face turns over)
    (at,) = np.flatnonzero(res.vertex_source == b)
    assert res.vertex_plane[at] == -1 and 0 < res.vertices[at, 2] <= 0.25
    kept = res.face_source >= 0
    n_in = np.cross(*(v[f[res.face_source[kept]]][:, 1:] - v[f[res.face_source[kept]]][:, :1]).transpose(1, 0, 2))
    tri = res.vertices[res.faces[kept]]
    n_out = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", n_in, n_out) > 0)
    # the rest of the floor is on it, and its new faces face up
    new = res.faces[~kept]
    tri = res.vertices[new]
    assert np.all(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0)


def test_big_job_nests_and_refine_runs_inside_it():
    """The allocator and BLAS settings are scoped: nested uses count down to zero, BLAS runs on one
    thread inside and on as many as before after, and refine (which enters it itself) gives the same
    result inside an outer one."""
    from threadpoolctl import threadpool_info

    from planemesh import _alloc

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    v, f = grid_plane(30, 30, spacing=0.05)
    v = v + np.random.default_rng(0).normal(0, 0.002, v.shape) * [0, 0, 1]
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0)])
    plain = refine((v, f), planes)

    def hugepage_hint():  # read numpy's huge-page hint without changing it
        state = _alloc._set_numpy_hugepage(True)
        _alloc._set_numpy_hugepage(state)
        return state

    before, threads_before = hugepage_hint(), blas_threads()
    with _alloc.big_job():
        assert hugepage_hint() is False
        assert all(n == 1 for n in blas_threads())
        with _alloc.big_job():
            big = np.ones(8_000_000)  # above glibc's largest mmap threshold
            inside = refine((v, f), planes)
        assert _alloc._depth == 1 and big.sum() == 8_000_000
    assert _alloc._depth == 0 and hugepage_hint() == before and blas_threads() == threads_before
    np.testing.assert_array_equal(plain.faces, inside.faces)
    np.testing.assert_array_equal(plain.vertices, inside.vertices)


def test_curled_flap_at_an_open_border_goes_onto_the_plane():
    """A corner of a floor's open border curls up beyond the tolerance (the ragged end of a scan):
    it stays unassigned, and is moved onto the floor, flipping nothing; ``snap_flaps=False`` leaves it."""
    v, f = grid_plane(20, 20, spacing=0.05)
    v = v.copy()
    ij = np.stack(np.meshgrid(np.arange(21), np.arange(21), indexing="ij"), -1).reshape(-1, 2)
    flap = (ij[:, 0] >= 18) & (ij[:, 1] >= 18)  # a 3 x 3 corner on the border
    v[flap, 2] = 0.02 + 0.005 * (ij[flap, 0] - 18)
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0, points=v[~flap])])
    base = dict(voxel_size=0.05, max_distance=0.01, grow=False, concise_seams=False)
    on = refine((v, f), planes, config=RefineConfig(**base))
    off = refine((v, f), planes, config=RefineConfig(snap_flaps=False, **base))
    assert np.all(on.input_vertex_plane[flap] == -1)
    check_refinement(v, f, planes, on)
    for res, height in ((on, 0.0), (off, None)):
        moved = np.isin(res.vertex_source, np.flatnonzero(flap))
        z = res.vertices[moved, 2]
        if height is None:
            assert np.all(z >= 0.02)
        else:
            assert np.all(z == height) and moved.sum() == flap.sum()
        tri = res.vertices[res.faces]
        assert np.all(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0)
