"""The exact self-intersection test (planemesh.intersections): known configurations, the compiled kernel
against the rational reference, invariance to units and position."""

import numpy as np
import pytest

from planemesh import intersections
from planemesh.intersections import reference_pairs, self_intersecting_faces, self_intersecting_pairs
from planemesh.native import kernels_available
from planemesh.synth import grid_plane

TRI = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])


def _pairs(v, f, **kw):
    return self_intersecting_pairs(np.asarray(v, float), np.asarray(f), **kw).tolist()


def test_known_configurations():
    # a triangle piercing another, no common vertex
    v = np.r_[TRI, [[0.2, 0.2, -0.5], [0.2, 0.2, 0.5], [0.3, 0.9, 0.0]]]
    assert _pairs(v, [[0, 1, 2], [3, 4, 5]]) == [[0, 1]]
    # the same, lifted clear of it
    assert _pairs(v + np.array([[0, 0, 0]] * 3 + [[0, 0, 2]] * 3), [[0, 1, 2], [3, 4, 5]]) == []
    # touching at one point (a corner on the other's face) counts
    v = np.r_[TRI, [[0.2, 0.2, 0.0], [0.2, 0.2, 1.0], [0.5, 0.9, 1.0]]]
    assert _pairs(v, [[0, 1, 2], [3, 4, 5]]) == [[0, 1]]
    # coplanar overlap, no common vertex
    v = np.r_[TRI, TRI * 0.5 + [0.1, 0.1, 0]]
    assert _pairs(v, [[0, 1, 2], [3, 4, 5]]) == [[0, 1]]


def test_common_vertices_explain_what_they_share():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, 0.5, 1.0], [0.2, 0.1, 0.0], [-1, -1, 0]])
    # an ordinary pair of neighbours (common edge, opposite sides, coplanar): nothing
    assert _pairs(v, [[0, 1, 2], [2, 1, 3]]) == []
    # common edge, coplanar, the same side: a fold onto itself
    assert _pairs(v, [[0, 1, 2], [1, 0, 5]]) == [[0, 1]]
    # common edge, not coplanar: only the edge
    assert _pairs(v, [[0, 1, 2], [1, 0, 4]]) == []
    # one common vertex, the other triangle elsewhere: only the vertex
    assert _pairs(v, [[0, 1, 2], [0, 6, 4]]) == []
    # one common vertex, coplanar, overlapping sectors
    assert _pairs(v, [[0, 1, 2], [0, 3, 5]]) == [[0, 1]]
    # a duplicate face (either way round)
    assert _pairs(v, [[0, 1, 2], [2, 1, 0]]) == [[0, 1]]
    # a degenerate face (repeated vertex, or three collinear corners) intersects nothing
    w = np.r_[v, [[0.5, 0, 0]]]
    assert _pairs(w, [[0, 1, 2], [0, 0, 3], [0, 1, 7]]) == []


def test_a_clean_grid_has_none_and_a_fold_is_found():
    v, f = grid_plane(12, 9, spacing=0.1)
    assert _pairs(v, f) == []
    folded = v.copy()
    inner = np.flatnonzero((np.abs(v[:, 0] - 0.5) < 1e-9) & (np.abs(v[:, 1] - 0.4) < 1e-9))[0]
    folded[inner, 0] += 0.25  # drag one vertex across its neighbours: faces fold over each other in the plane
    hit = self_intersecting_faces(folded, f)
    assert hit.sum() >= 2
    centres = folded[f[hit]].mean(axis=1)
    assert (np.linalg.norm(centres - folded[inner], axis=1) < 0.4).all()  # only around the dragged vertex


def test_only_pairs_with_a_face_of_interest():
    v = np.r_[TRI, [[0.2, 0.2, -0.5], [0.2, 0.2, 0.5], [0.3, 0.9, 0.0]], TRI + [5, 0, 0]]
    f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    assert _pairs(v, f, faces_of_interest=np.array([2])) == []
    assert _pairs(v, f, faces_of_interest=np.array([False, True, False])) == [[0, 1]]


def _random_case(rng, kind):
    n = int(rng.integers(4, 14))
    if kind == 0:  # random triangles in a unit box
        v = rng.random((n, 3))
    elif kind == 1:  # exactly coplanar, on a coarse grid: collinear corners, touching, overlapping
        v = np.c_[rng.integers(0, 4, (n, 2)) / 4.0, np.zeros(n)]
    elif kind == 2:  # on a tilted plane, rounded to doubles (nearly, not exactly, coplanar)
        uv = rng.integers(0, 5, (n, 2)) / 4.0
        v = np.c_[uv, 0.3 * uv[:, 0] + 0.7 * uv[:, 1]]
    else:  # integer coordinates in 3D: many exact degeneracies
        v = rng.integers(0, 3, (n, 3)).astype(float)
    return v, rng.integers(0, n, (int(rng.integers(2, 12)), 3))


@pytest.mark.skipif(not kernels_available(), reason="compiled kernels not installed")
def test_the_kernel_agrees_with_rational_arithmetic():
    """The compiled test (floating-point filter, expansion arithmetic, the grid of boxes) against the same rules
    in fractions, on random and degenerate configurations (every pair as candidate)."""
    rng = np.random.default_rng(0)
    found = 0
    for trial in range(400):
        v, f = _random_case(rng, trial % 4)
        got = self_intersecting_pairs(v, f)
        np.testing.assert_array_equal(got, reference_pairs(v, f))
        found += len(got)
    assert found > 200  # the cases do intersect, often


def test_invariant_to_units_and_position():
    """Exact predicates: the same pairs for the mesh in millimetres, moved far off the origin (by powers of two
    and an exactly representable shift, so the copy is the same real geometry)."""
    rng = np.random.default_rng(3)
    for trial in range(60):
        v, f = _random_case(rng, trial % 4)
        v = np.round(v * 2.0**24) / 2.0**24  # on a grid that a shift by 2**20 keeps exact (44 bits)
        ref = self_intersecting_pairs(v, f)
        for s, t in ((1024.0, 0.0), (1 / 64, 0.0), (1.0, 2.0**20), (1.0, -(2.0**20))):
            np.testing.assert_array_equal(self_intersecting_pairs(v * s + t, f), ref)


def test_bad_indices_are_refused():
    with pytest.raises(ValueError, match="faces"):
        self_intersecting_pairs(TRI, np.array([[0, 1, 3]]))


def test_without_the_kernel_the_rational_path_gives_the_same_pairs(monkeypatch):
    rng = np.random.default_rng(4)
    cases = [_random_case(rng, k % 4) for k in range(40)]
    v, f = grid_plane(6, 5, spacing=0.1)
    v = v.copy()
    v[14, 0] += 0.17
    cases.append((v, f))
    ref = [self_intersecting_pairs(v, f) for v, f in cases]
    monkeypatch.setattr(intersections, "self_intersections_kernel", lambda: None)
    for (v, f), r in zip(cases, ref):
        np.testing.assert_array_equal(self_intersecting_pairs(v, f), r)


@pytest.mark.skipif(not kernels_available(), reason="compiled kernels not installed")
def test_a_few_faces_of_interest_give_the_pairs_of_the_whole_test():
    """With few faces of interest the kernel grids only them and looks every face up (the guards' case): the
    pairs are those of the whole test that hold one of them, on a folded grid and on random soups."""
    rng = np.random.default_rng(5)
    v, f = grid_plane(40, 40, spacing=0.1)
    v = v.copy()
    v[:, 2] = 0.02 * rng.standard_normal(len(v))
    v[rng.choice(len(v), 60, replace=False), 0] += 0.15  # folds
    cases = [(v, f)] + [_random_case(rng, k % 4) for k in range(200)]
    for v, f in cases:
        whole = self_intersecting_pairs(v, f)
        for _ in range(3):
            few = rng.choice(len(f), max(1, len(f) // 20), replace=False)
            want = whole[np.isin(whole, few).any(axis=1)]
            np.testing.assert_array_equal(self_intersecting_pairs(v, f, faces_of_interest=few), want)
    assert len(self_intersecting_pairs(*cases[0])) > 20


def _meshlab_faces(v, f):
    ml = pytest.importorskip("pymeshlab")
    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=np.asarray(v, float), face_matrix=np.asarray(f, np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().face_selection_array().astype(bool)


def test_meshlab_selects_the_same_faces_where_no_contact_is_degenerate():
    """MeshLab (pymeshlab's per-face selection) against this test: on soups of random triangles, where no two
    touch, share a vertex or lie in one plane, the same faces."""
    rng = np.random.default_rng(7)
    for _ in range(30):
        n = int(rng.integers(20, 60))
        v = rng.random((3 * n, 3))
        f = np.arange(3 * n).reshape(n, 3)
        np.testing.assert_array_equal(_meshlab_faces(v, f), self_intersecting_faces(v, f))


def test_meshlab_selects_a_subset_on_degenerate_contacts():
    """Where faces touch, share a vertex or an edge, or overlap in one plane, this test counts what MeshLab
    does not: touching (a corner on another face), two faces of one edge folded onto each other, a fan folded in
    its plane and coplanar overlap are intersections here and not in MeshLab, which tests crossing in floating
    point (and skips faces sharing an edge).  On folded grids and exact coplanar soups, MeshLab's faces are a
    subset of these."""
    rng = np.random.default_rng(8)
    extra = 0
    for trial in range(40):
        if trial % 2:
            v, f = grid_plane(10, 10, spacing=0.1)
            v = v.copy()
            v[rng.choice(len(v), 8, replace=False), :2] += rng.normal(0, 0.08, (8, 2))
            v[:, 2] = 0.002 * rng.standard_normal(len(v))
        else:
            v, f = _random_case(rng, 1)  # coplanar on a coarse grid
        ours, theirs = self_intersecting_faces(v, f), _meshlab_faces(v, f)
        assert not (theirs & ~ours).any()
        extra += int((ours & ~theirs).sum())
    assert extra > 0  # the cases do contain such contacts


@pytest.mark.skipif(not kernels_available(), reason="compiled kernels not installed")
def test_any_number_of_threads_finds_the_same_pairs(monkeypatch):
    rng = np.random.default_rng(9)
    v, f = grid_plane(60, 60, spacing=0.1)
    v = v.copy()
    v[:, 2] = 0.03 * rng.standard_normal(len(v))
    v[rng.choice(len(v), 200, replace=False), :2] += 0.12  # folds
    few = rng.choice(len(f), 300, replace=False)
    runs = []
    for n in (1, 2, 3, 7):
        monkeypatch.setattr(intersections, "_threads", lambda n=n: n)
        runs.append((self_intersecting_pairs(v, f), self_intersecting_pairs(v, f, faces_of_interest=few)))
    assert len(runs[0][0]) > 50
    for whole, part in runs[1:]:
        np.testing.assert_array_equal(whole, runs[0][0])
        np.testing.assert_array_equal(part, runs[0][1])
