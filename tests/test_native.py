"""The compiled kernels (planemesh.native) against their numpy paths, and the extension's own checks."""

import logging

import numpy as np
import pytest
from checks import check_refinement

from planemesh import Plane, PlaneSet, RefineConfig, StitchedMesh, refine
from planemesh.native import collapse_kernel, kernels_available
from planemesh.refine.concise import ConciseOptions, concise_seams
from planemesh.refine.drift import PlaneSurfaces
from planemesh.synth import room_scene, scene_planes
from planemesh.testing import hausdorff_distance, orientation_conflicts

HAS_KERNELS = kernels_available()


@pytest.fixture(scope="module")
def wavy_room():
    """A room with a voxel of noise and drift of several (the seams are rounded and bumpy)."""
    return room_scene("room", voxel=0.02, noise=0.02, seed=3)


def _refine(scene, monkeypatch, native: bool):
    monkeypatch.setenv("PLANEMESH_NATIVE", "1" if native else "0")
    assert (collapse_kernel() is not None) == (native and HAS_KERNELS)
    return refine((scene.vertices, scene.faces), scene_planes(scene))


@pytest.mark.skipif(not HAS_KERNELS, reason="compiled kernels not installed")
def test_kernel_and_rounds_keep_the_same_guarantees(wavy_room, monkeypatch):
    planes = scene_planes(wavy_room)
    mesh, voxel = (wavy_room.vertices, wavy_room.faces), wavy_room.voxel_size
    # the seams as refined, before the concise-seams stage: a voxel of white noise alone puts input vertices 4 sigma off
    base = refine(mesh, planes, config=RefineConfig(concise_seams=False))
    h_base = hausdorff_distance(mesh, (base.vertices, base.faces), voxel / 2)
    fast = _refine(wavy_room, monkeypatch, True)
    slow = _refine(wavy_room, monkeypatch, False)
    for res in (fast, slow):
        check_refinement(*mesh, planes, res)
        # the concise-seams stage's own bound: within seam_tolerance_factor (1) voxel of the input, on top of the refinement's
        assert hausdorff_distance(mesh, (res.vertices, res.faces), voxel / 2) <= h_base + voxel
    # the kernel goes on until no collapse is allowed; the rounds stop when they barely progress
    assert fast.seam_vertices_removed >= 0.97 * slow.seam_vertices_removed
    assert fast.n_vertices <= 1.02 * slow.n_vertices < base.n_vertices
    q_fast, q_slow = fast.triangle_quality(), slow.triangle_quality()
    assert q_fast["min_angle_p5_deg"] >= q_slow["min_angle_p5_deg"] - 2.0


@pytest.mark.skipif(not HAS_KERNELS, reason="compiled kernels not installed")
def test_kernel_result_does_not_depend_on_the_numbering(wavy_room, monkeypatch):
    monkeypatch.setenv("PLANEMESH_NATIVE", "1")
    planes = scene_planes(wavy_room)
    v, f = wavy_room.vertices, wavy_room.faces
    rng = np.random.default_rng(5)
    perm = rng.permutation(len(v))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(v))
    a = refine((v, f), planes)
    b = refine((v[perm], inv[f][rng.permutation(len(f))]), planes)
    assert a.n_vertices == b.n_vertices and len(a.faces) == len(b.faces)
    key = lambda x: x[np.lexsort(x.T[::-1])]  # noqa: E731
    np.testing.assert_array_equal(key(a.vertices), key(b.vertices))


@pytest.mark.skipif(not HAS_KERNELS, reason="compiled kernels not installed")
def test_kernel_cache_of_allowed_collapses_changes_nothing(wavy_room, monkeypatch):
    """The kernel keeps each vertex's allowed collapses (their distance bound, reused while the absorbed
    error leaves it as it was, and their topology while the target's fan stays) until its fan changes;
    run without that cache it makes the same mesh."""
    import planemesh.native as native

    monkeypatch.setenv("PLANEMESH_NATIVE", "1")
    planes = scene_planes(wavy_room)
    out, calls = [], []
    compiled = native.collapse_kernel()
    for cache in (True, False):

        def kernel(*args, cache=cache):
            calls.append(cache)
            return compiled(*args, use_cache=cache)

        monkeypatch.setattr("planemesh.refine.concise.collapse_kernel", lambda kernel=kernel: kernel)
        out.append(refine((wavy_room.vertices, wavy_room.faces), planes))
    assert out[0].seam_vertices_removed > 0 and True in calls and False in calls
    np.testing.assert_array_equal(out[0].vertices, out[1].vertices)
    np.testing.assert_array_equal(out[0].faces, out[1].faces)


@pytest.mark.skipif(not HAS_KERNELS, reason="compiled kernels not installed")
def test_kernel_threads_make_the_same_collapses(monkeypatch):
    """The kernel's evaluations in 1, 2 and 5 threads (the patch queue's workers): the same mesh, on a wavy
    room whose concise seams depend on the re-evaluations into each collapse's fan (a helper thread that missed
    the current collapse would change it)."""
    from planemesh import RunOptions

    monkeypatch.setenv("PLANEMESH_NATIVE", "1")
    scene = room_scene("room", voxel=0.02, noise=0.02, seed=4)
    planes = scene_planes(scene)
    out = [refine((scene.vertices, scene.faces), planes, run=RunOptions(workers=k)) for k in (1, 2, 5)]
    assert out[0].seam_vertices_removed > 100
    for other in out[1:]:
        assert other.seam_vertices_removed == out[0].seam_vertices_removed
        np.testing.assert_array_equal(other.vertices, out[0].vertices)
        np.testing.assert_array_equal(other.faces, out[0].faces)


@pytest.mark.skipif(not HAS_KERNELS, reason="compiled kernels not installed")
def test_the_wrappers_refuse_arrays_the_kernel_would_misread():
    """The extension checks each array before the call: element kind and size, C order, writable where the
    kernel writes, None only where the C side takes none."""
    from planemesh.native import _kernels

    label = np.zeros(4, dtype=np.int64)
    a, b = np.array([0, 1]), np.array([1, 2])
    assert _kernels.edge_components(4, 2, a, b, label) == 2
    np.testing.assert_array_equal(label, [0, 0, 0, 1])
    read_only = np.zeros(4, dtype=np.int64)
    read_only.flags.writeable = False
    bad = {
        "int32 where int64 is read": (a.astype(np.int32), b, label),
        "float64 where int64 is read": (a.astype(np.float64), b, label),
        "a strided view": (np.arange(4)[::2], b, label),
        "a read-only output": (a, b, read_only),
        "None for an array": (None, b, label),
    }
    for why, (x, y, out) in bad.items():
        with pytest.raises((TypeError, BufferError, ValueError)):
            _kernels.edge_components(4, 2, x, y, out)
            pytest.fail(why)
    faces = np.array([[0, 1, 2]], dtype=np.int64)
    out = np.empty(1, dtype=np.int64)
    mask = np.ones(3, dtype=np.uint8)
    assert _kernels.select_faces(1, 3, faces, mask, 3, None, None, out) == 1  # optional flags may be None
    with pytest.raises(TypeError):
        _kernels.select_faces(1, 3, faces, mask.astype(bool), 3, None, None, out)  # bool is not uint8


def test_without_the_extension_one_warning_names_the_numpy_path(monkeypatch, caplog, small_scene):
    """An install without the compiled part (an sdist built with no compiler) refines on the numpy path, with
    one WARNING however many kernels are asked for."""
    import planemesh.native as native

    monkeypatch.setattr(native, "_kernels", None)
    monkeypatch.setattr(native, "_IMPORT_ERROR", "No module named 'planemesh.native._kernels'")
    monkeypatch.setattr(native, "_WARNED", False)
    monkeypatch.setenv("PLANEMESH_NATIVE", "1")
    with caplog.at_level(logging.WARNING, logger="planemesh.native"):
        res = refine((small_scene.vertices, small_scene.faces), scene_planes(small_scene), config=RefineConfig())
        assert collapse_kernel() is None and native.components_kernel() is None
    check_refinement(small_scene.vertices, small_scene.faces, scene_planes(small_scene), res)
    assert res.seam_vertices_removed > 0
    warned = [r for r in caplog.records if r.levelno == logging.WARNING and r.name == "planemesh.native"]
    assert len(warned) == 1 and "numpy path" in warned[0].getMessage()
    assert "not installed" in native.kernels_status()


@pytest.mark.parametrize("native", [True, False])
def test_a_hub_of_thousands_of_faces_stays_and_its_rim_thins(native, monkeypatch):
    # a disk fanned from one hub just above the floor (3,000 faces) whose rim lies on the floor: the rim
    # is an open border on the plane and thins along itself; the hub is neither removed nor walked
    monkeypatch.setenv("PLANEMESH_NATIVE", "1" if native else "0")
    n_rim = 3000
    t = np.linspace(0, 2 * np.pi, n_rim, endpoint=False)
    v = np.r_[[[0.0, 0.0, 0.004]], np.c_[0.1 * np.cos(t), 0.1 * np.sin(t), np.zeros(n_rim)]]
    rim = 1 + np.arange(n_rim)
    f = np.c_[np.zeros(n_rim, dtype=np.int64), rim, np.roll(rim, -1)]
    vp = np.r_[-1, np.zeros(n_rim, dtype=np.int64)]
    stitched = StitchedMesh(v, f, np.arange(n_rim), np.arange(n_rim + 1), vp)
    eq = np.array([[0.0, 0.0, 1.0, 0.0]])
    opts = ConciseOptions(tolerance=0.01, spacing=np.array([0.1]), band=np.array([0.015]))
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0)])
    out, attr, removed, _ = concise_seams(
        stitched, np.arange(n_rim + 1), planes, PlaneSurfaces(eq, np.array([0.015]), [None]), opts
    )
    assert 0 in out.vertex_source  # the hub
    assert removed > 0.8 * n_rim and len(out.faces) == len(out.vertices) - 1
    e = np.linalg.norm(out.vertices[out.faces[:, 1]] - out.vertices[out.faces[:, 2]], axis=1)
    assert e.max() <= 1.5 * 0.1 + 1e-12  # the rim's new edges within the cap
    assert orientation_conflicts(len(out.vertices), out.faces) == 0


@pytest.mark.parametrize("native", [True, False])
def test_edge_components_number_components_as_scipy_does(native, monkeypatch):
    """The union-find (or its scipy fallback) against scipy's connected_components: the same labels
    (components numbered by their smallest node) on random graphs with isolated nodes, self loops and
    repeated edges; bad indices refused."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from planemesh.native import components_kernel
    from planemesh.topology import edge_components

    monkeypatch.setenv("PLANEMESH_NATIVE", "1" if native else "0")
    assert (components_kernel() is not None) == (native and HAS_KERNELS)
    rng = np.random.default_rng(3)
    for n, m in ((0, 0), (1, 0), (5, 0), (7, 3), (200, 150), (5000, 4000), (5000, 12000)):
        a = rng.integers(0, max(n, 1), m)
        b = np.where(rng.random(m) < 0.1, a, rng.integers(0, max(n, 1), m))  # some self loops
        a, b = np.r_[a, b[: m // 5]], np.r_[b, a[: m // 5]]  # some edges twice, reversed
        count, labels = edge_components(n, a, b)
        ref_count, ref = connected_components(coo_matrix((np.ones(a.size), (a, b)), shape=(n, n)), directed=False)
        assert count == ref_count and labels.dtype == np.int64
        np.testing.assert_array_equal(labels, ref)
    for bad in ([0, 3], [0, -1]):
        with pytest.raises(ValueError):
            edge_components(3, bad, [1, 2])


@pytest.mark.parametrize("native", [True, False])
def test_face_components_join_faces_as_their_edge_pairs_do(native, monkeypatch):
    """Faces joined through shared edges (the kernel keeps the last face seen per edge in an array or, for a
    few faces of a big mesh, a hash table) against face_adjacency_pairs + scipy: the same labels, with
    labels given (an edge used by faces of two labels joins only consecutive faces of one), with edges of
    three and more faces."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from planemesh.topology import face_adjacency_pairs, face_components

    monkeypatch.setenv("PLANEMESH_NATIVE", "1" if native else "0")
    rng = np.random.default_rng(4)
    for k, n_edges in ((0, 10), (1, 3), (40, 30), (40, 10**7), (3000, 4000), (3000, 10**6)):
        fe = rng.integers(0, min(n_edges, 3 * k // 2 + 3), (k, 3))
        for labels in (None, rng.integers(0, 3, k)):
            count, comp = face_components(fe, n_edges, labels)
            a, b = face_adjacency_pairs(fe)
            if labels is not None:
                keep = labels[a] == labels[b]
                a, b = a[keep], b[keep]
            ref_count, ref = connected_components(coo_matrix((np.ones(a.size), (a, b)), shape=(k, k)), directed=False)
            assert count == ref_count
            np.testing.assert_array_equal(comp, ref)
    with pytest.raises(ValueError):
        face_components(np.array([[0, 1, 5]]), 5)


def test_region_pinches_match_the_numpy_count(monkeypatch):
    """pinch_vertices (compiled) against its numpy path: two squares of one plane meeting at a corner (across
    the grid's diagonals) pinch there; a random labelling pinches at many vertices."""
    from planemesh.refine.regions import pinch_vertices
    from planemesh.synth import grid_plane
    from planemesh.topology import build_topology

    v, f = grid_plane(40, 40, spacing=0.1)
    topo = build_topology(len(v), f)
    ij = np.round((v[:, :2] - v[:, :2].min(axis=0)) / 0.1).astype(np.int64)
    i, j = ij[:, 0], ij[:, 1]
    squares = np.where(((i >= 10) & (i <= 20) & (j <= 10)) | ((i <= 10) & (j >= 10) & (j <= 20)), 0, -1)
    rng = np.random.default_rng(2)
    for label in (squares, rng.integers(-1, 2, len(v))):
        found = {}
        for native in ("1", "0"):
            monkeypatch.setenv("PLANEMESH_NATIVE", native)
            found[native] = pinch_vertices(topo, label)
        np.testing.assert_array_equal(found["1"], found["0"])
        assert found["1"].size > 0
    assert ij[pinch_vertices(topo, squares)].tolist() == [[10, 10]]


def test_mesh_edges_build_the_topology_numpy_builds(monkeypatch):
    """build_topology with the compiled counting sort against its numpy path: the same edges, face edges,
    edge face counts and adjacency (rows sorted) on random faces with repeated vertices (degenerate
    faces), repeated and non-manifold edges and unused vertices, on a hub of thousands of faces, and on
    no faces; a face index outside the vertices refused."""
    from planemesh.native import mesh_edges_kernels
    from planemesh.synth import grid_plane
    from planemesh.topology import build_topology

    rng = np.random.default_rng(5)
    cases = [(n, rng.integers(0, n, (m, 3))) for n, m in ((1, 0), (3, 1), (5, 9), (40, 60), (300, 2000))]
    ring = np.arange(1, 5001)
    cases.append((5001, np.stack([np.zeros(5000, int), ring, np.roll(ring, -1)], axis=1)[rng.permutation(5000)]))
    v, f = grid_plane(30, 20, spacing=0.1)
    cases.append((len(v) + 7, f[rng.permutation(len(f))]))
    for n, faces in cases:
        built = {}
        for native in ("1", "0"):
            monkeypatch.setenv("PLANEMESH_NATIVE", native)
            assert (mesh_edges_kernels() is not None) == (native == "1" and HAS_KERNELS)
            built[native] = build_topology(n, faces)
        a, b = built["1"], built["0"]
        for name in ("edges", "face_edges", "edge_face_count", "vertex_face_count"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype == np.int64 and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        assert a.adjacency.has_sorted_indices and (a.adjacency != b.adjacency).nnz == 0
        np.testing.assert_array_equal(a.adjacency.indptr, b.adjacency.indptr)
        np.testing.assert_array_equal(a.adjacency.indices, b.adjacency.indices)
    if HAS_KERNELS:
        monkeypatch.setenv("PLANEMESH_NATIVE", "1")
        with pytest.raises(ValueError):
            build_topology(3, np.array([[0, 1, 3]]))


def test_vertex_normals_and_orientation_match_the_numpy_path(monkeypatch):
    """vertex_normals (smoothed 0-3 rings) and consistently_oriented with the compiled sums against numpy's
    bincount and sparse products: the same bits (the same additions in the same order), on random faces
    with degenerate ones and unused vertices, and on a noisy grid with a few faces flipped."""
    from planemesh.synth import grid_plane
    from planemesh.topology import build_topology, consistently_oriented, vertex_normals

    rng = np.random.default_rng(6)
    v, f = grid_plane(30, 30, spacing=0.1)
    v = v + rng.normal(0, 0.01, v.shape)
    flip = rng.random(len(f)) < 0.02
    f = f.copy()
    f[flip] = f[flip][:, [0, 2, 1]]
    cases = [(v, f), (v, f[~flip])]
    for _ in range(30):
        n = int(rng.integers(1, 60))
        cases.append((rng.normal(size=(n, 3)), rng.integers(0, n, (int(rng.integers(0, 80)), 3))))
    oriented = set()
    for v, f in cases:
        topo = build_topology(len(v), f)
        for smooth in (0, 1, 3):
            got = {}
            for native in ("1", "0"):
                monkeypatch.setenv("PLANEMESH_NATIVE", native)
                got[native] = (
                    vertex_normals(v, f, adjacency=topo.adjacency, smooth=smooth),
                    consistently_oriented(topo),
                )
            np.testing.assert_array_equal(got["1"][0], got["0"][0])
            assert got["1"][1] == got["0"][1]
            oriented.add(got["1"][1])
    assert oriented == {True, False}


def test_subset_components_match_the_numpy_path(monkeypatch):
    """subgraph_components with a value step (the smooth parts of a plane's candidate vertices) and without,
    in the compiled union-find over the adjacency rows against the numpy gather + edge_components: the
    same labels, on a noisy grid with a step, random subsets and steps."""
    from planemesh.synth import grid_plane
    from planemesh.topology import build_topology, subgraph_components

    rng = np.random.default_rng(7)
    v, f = grid_plane(40, 30, spacing=0.1)
    topo = build_topology(len(v), f)
    height = rng.normal(0, 0.01, len(v)) + np.where(v[:, 0] > 2.0, 0.05, 0.0)
    seen = set()
    for _ in range(40):
        ids = np.flatnonzero(rng.random(len(v)) < rng.uniform(0.05, 1.0))
        step = float(rng.choice([0.0, 0.01, 0.03, 1.0]))
        got = {}
        for native in ("1", "0"):
            monkeypatch.setenv("PLANEMESH_NATIVE", native)
            got[native] = subgraph_components(topo, ids, values=height[ids], step=step)
        assert got["1"][2] == got["0"][2]
        np.testing.assert_array_equal(got["1"][1], got["0"][1])
        seen.add(min(got["1"][2], 3))
        for native in ("1", "0"):  # the plain induced subgraph, by ids and by mask
            monkeypatch.setenv("PLANEMESH_NATIVE", native)
            got[native] = (subgraph_components(topo, ids), subgraph_components(topo, np.isin(np.arange(len(v)), ids)))
        for a, b in zip(got["1"], got["0"]):
            assert a[2] == b[2]
            np.testing.assert_array_equal(a[0], b[0])
            np.testing.assert_array_equal(a[1], b[1])
    assert seen >= {1, 3}


def test_face_normals_of_a_large_mesh_match_numpy(monkeypatch):
    """face_normals from the compiled rows (50,000 faces and more) against numpy's: the same bits, on
    coordinates of very different scales; a face index outside the vertices still raises."""
    from planemesh.topology import face_normals

    rng = np.random.default_rng(9)
    v = rng.normal(size=(2000, 3)) * rng.choice([1e-6, 1.0, 1e6], size=(2000, 1))
    f = rng.integers(0, len(v), (60_000, 3))
    got = {}
    for native in ("1", "0"):
        monkeypatch.setenv("PLANEMESH_NATIVE", native)
        got[native] = face_normals(v, f)
    np.testing.assert_array_equal(got["1"], got["0"])
    f[7, 2] = len(v)
    monkeypatch.setenv("PLANEMESH_NATIVE", "1")
    with pytest.raises(IndexError):
        face_normals(v, f)


def test_corner_counts_of_many_faces_match_numpy(monkeypatch):
    """corner_count and faces_with_corners from the compiled loops (50,000 faces and more) against numpy's
    gathers: the same int8 counts and face ids, on a random mask and on a strided view of the faces."""
    from planemesh.refine.guards import corner_count, faces_with_corners

    rng = np.random.default_rng(10)
    mask = rng.random(20_000) < 0.4
    faces = rng.integers(0, mask.size, (150_000, 3))
    skip, also = rng.random(len(faces)) < 0.3, rng.random(len(faces)) < 0.05
    for f in (faces, faces[::2]):
        got = {}
        for native in ("1", "0"):
            monkeypatch.setenv("PLANEMESH_NATIVE", native)
            sel = [
                faces_with_corners(f, mask, k, skip=skip[: len(f)], also=a) for k, a in ((1, also[: len(f)]), (2, None))
            ]
            got[native] = (corner_count(mask, f), *sel)
        assert got["1"][0].dtype == got["0"][0].dtype == np.int8
        for a, b in zip(got["1"], got["0"]):
            np.testing.assert_array_equal(a, b)
