"""A light whole mesh: ``simplify_rest`` (``planemesh refine --simplify-rest RATIO``)."""

import numpy as np
import pytest
from checks import check_refinement, refine_bound

from planemesh import RefineConfig, refine
from planemesh.errors import ConfigError
from planemesh.refine.simplify import rest_faces, simplify_rest
from planemesh.synth import scene_planes
from planemesh.testing import (
    degenerate_face_count,
    edge_stats,
    hausdorff_distance,
    orientation_conflicts,
    pinched_vertices,
    topology_summary,
)

pytest.importorskip("pymeshlab")


@pytest.fixture(scope="module")
def refined(room):
    planes = scene_planes(room)
    return planes, refine((room.vertices, room.faces), planes, config=RefineConfig(concise_seams=True))


def _face_set(v, f):
    """Faces as sets of rounded vertex positions (order-free identity across re-indexing)."""
    return {frozenset(map(tuple, np.round(v[t], 12))) for t in f}


def _check_common(room, planes, res, out, ratio):
    rest_before = int(rest_faces(res).sum())
    assert out.n_vertices < res.n_vertices
    assert int(rest_faces(out).sum()) <= max(0.6, 2 * ratio) * rest_before  # the target is ratio
    # every face on a refined plane is still there, with the same corners (planes and seams locked)
    locked = ~rest_faces(res)
    assert _face_set(res.vertices, res.faces[locked]) <= _face_set(out.vertices, out.faces)
    assert out.n_planar_vertices == res.n_planar_vertices
    eq = planes.as_array()
    on = out.vertex_plane >= 0
    k = out.vertex_plane[on]
    assert np.abs(np.einsum("ij,ij->i", out.vertices[on], eq[k, :3]) + eq[k, 3]).max() <= 1e-12
    # no degenerate or flipped faces, the mesh stays near the input
    assert degenerate_face_count(out.vertices, out.faces) <= degenerate_face_count(room.vertices, room.faces)
    assert orientation_conflicts(len(out.vertices), out.faces) == 0
    h = hausdorff_distance((room.vertices, room.faces), (out.vertices, out.faces), room.voxel_size / 2)
    assert h <= 3 * refine_bound(room)
    # provenance: colours come from an input vertex, unchanged faces keep their source
    assert out.attribute_source.min() >= 0 and out.attribute_source.max() < len(room.vertices)
    kept = out.face_source >= 0
    assert np.array_equal(np.sort(room.faces[out.face_source[kept]], axis=1), np.sort(_input_ids(out)[kept], axis=1))


@pytest.mark.parametrize("ratio", [0.3, 0.05])
def test_rest_gets_lighter_and_the_planes_do_not_move(room, refined, ratio):
    planes, res = refined
    out = simplify_rest(res, ratio)
    _check_common(room, planes, res, out, ratio)
    # borders of the rest may get shorter (a small hole may close), but no hole opens, no handle or pinch appears
    a, b = topology_summary(len(out.vertices), out.faces), topology_summary(len(res.vertices), res.faces)
    assert a["components"] == b["components"] and a["boundary_loops"] <= b["boundary_loops"]
    assert a["euler"] + a["boundary_loops"] == b["euler"] + b["boundary_loops"]  # the genus
    assert a["non_manifold"] <= b["non_manifold"] and a["non_manifold_vertices"] <= b["non_manifold_vertices"]
    assert edge_stats(len(out.vertices), out.faces)["open"] <= edge_stats(len(res.vertices), res.faces)["open"]


def test_kept_borders_keep_every_open_edge(room, refined):
    planes, res = refined
    out = simplify_rest(res, 0.3, keep_open_borders=True)
    _check_common(room, planes, res, out, 0.3)
    check_refinement(room.vertices, room.faces, planes, out)  # every open edge by vertex identity
    assert edge_stats(len(out.vertices), out.faces)["open"] == edge_stats(len(res.vertices), res.faces)["open"]


def _input_ids(out):
    """Each output face's corners as input vertex ids (where every corner is an unmoved input vertex)."""
    return out.vertex_source[out.faces]


def test_ratio_one_changes_nothing_and_bad_ratios_are_refused(refined):
    _, res = refined
    assert simplify_rest(res, 1.0) is res
    for bad in (0, -0.5, 1.5, float("nan"), "0.3"):
        with pytest.raises(ConfigError, match="ratio"):
            simplify_rest(res, bad)


def test_deterministic(refined):
    _, res = refined
    a, b = simplify_rest(res, 0.2), simplify_rest(res, 0.2)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)


def test_topology_summary_and_pinched_vertices_of_known_meshes():
    bow_tie = np.array([[0, 1, 2], [0, 3, 4]])
    assert pinched_vertices(5, bow_tie).nonzero()[0].tolist() == [0]
    tetra = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [0, 2, 3]])
    assert not pinched_vertices(4, tetra).any()
    assert topology_summary(4, tetra) == {
        "components": 1,
        "boundary_loops": 0,
        "euler": 2,
        "non_manifold": 0,
        "non_manifold_vertices": 0,
    }
    # an annulus of 8 quads: one part, two boundary loops, Euler characteristic 0
    ring = []
    for i in range(8):
        a, b, c, d = i, (i + 1) % 8, 8 + (i + 1) % 8, 8 + i
        ring += [[a, b, c], [a, c, d]]
    s = topology_summary(16, np.array(ring))
    assert (s["components"], s["boundary_loops"], s["euler"], s["non_manifold_vertices"]) == (1, 2, 0, 0)
    # a third face on one edge: a non-manifold edge whose ends are not one fan either
    s = topology_summary(6, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]))
    assert s["non_manifold"] == 1
