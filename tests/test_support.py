"""Supportive Plane Correction: completed planes, detached and sealed objects, editing, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import real_path, scene

from gsplane_cli.planemesh_cmd import main
from planemesh import load_mesh, save_mesh, write_planes
from planemesh.intersections import new_self_intersections
from planemesh.refine.regions import patch_topology, split_patches
from planemesh.support import NoSupportivePlaneError, SupportConfig, support_correct
from planemesh.synth import grid_plane, scene_planes
from planemesh.testing import degenerate_face_count, edge_stats, orientation_conflicts
from planemesh.topology import build_topology

VOXEL = 0.02


@pytest.fixture(scope="module")
def table():
    return scene("table", VOXEL)


@pytest.fixture(scope="module")
def corrected(table):
    return support_correct((table.vertices, table.faces), scene_planes(table))


def _table_index(table):
    return [lab for lab, *_ in table.planes].index("table")


def _top_patches(result, k):
    topo = build_topology(len(result.vertices), result.faces)
    return topo, split_patches(topo, np.flatnonzero(result.face_plane == k))


def test_table_top_is_one_patch_without_holes(table, corrected):
    k = _table_index(table)
    topo, patches = _top_patches(corrected, k)
    assert len(patches) == 1
    pt = patch_topology(topo, k, patches[0])
    assert not hasattr(pt, "reason"), pt
    assert len(pt.loops) == 1
    # every vertex of the top lies exactly on its plane
    plane = corrected.planes[k]
    on = np.unique(corrected.faces[patches[0]])
    assert np.abs(plane.signed_distance(corrected.vertices[on])).max() < 1e-12


def test_completed_area_matches_the_gt_top(table, corrected):
    x0, y0, x1, y1, _ = table.extra["table_top"]
    gt = (x1 - x0) * (y1 - y0)
    rep = next(r for r in corrected.plane_reports if r.label == "table")
    assert rep.area_after > rep.area_before
    # marching cubes rounds the top's edges over about a voxel, and the table's sides stay stitched to
    # the completed top there: the completed area may fall short of the GT by at most perimeter x voxel
    perimeter = 2 * ((x1 - x0) + (y1 - y0))
    assert gt - perimeter * VOXEL <= rep.area_after <= gt * 1.001


def test_objects_are_separate_closed_and_sit_on_the_plane(table, corrected):
    k = _table_index(table)
    on_table = [o for o in corrected.objects if o.plane_id == corrected.planes[k].id]
    assert len(on_table) == 3  # box, cup, box at the edge
    assert len(corrected.objects) == 5  # + the table itself and the cabinet, on the floor
    size = table.extent
    fo = corrected.face_object
    for obj in corrected.objects:
        mine = np.unique(corrected.faces[fo == obj.index])
        others = np.unique(corrected.faces[fo != obj.index])
        assert np.intersect1d(mine, others).size == 0, f"object {obj.index} shares vertices"
        assert obj.closed, obj
        v, f = corrected.object_mesh(obj.index)
        assert edge_stats(len(v), f)["open"] == 0
        assert orientation_conflicts(len(v), f) == 0
        h = v @ obj.up + obj.offset
        assert h.min() >= -1e-9 * size
        assert (np.abs(h) <= 1e-9 * size).sum() >= 3  # the cap lies on the plane
    mf = pytest.importorskip("manifold3d")
    for obj in corrected.objects:
        v, f = corrected.object_mesh(obj.index)
        m = mf.Manifold(mf.Mesh(v.astype(np.float32), f.astype(np.uint32)))
        assert m.status() == mf.Error.NoError and m.volume() > 0


def test_scene_stays_clean(table, corrected):
    before = edge_stats(len(table.vertices), table.faces)
    after = edge_stats(len(corrected.vertices), corrected.faces)
    assert after["non_manifold"] == 0
    assert after["open"] <= before["open"]  # no crack: completion and caps only close things
    assert degenerate_face_count(corrected.vertices, corrected.faces) == 0
    assert orientation_conflicts(len(corrected.vertices), corrected.faces) == 0


def test_no_face_crosses_another(table, corrected):
    """Completion, caps and bottoms pass no face through another (an object meets the scene only where it
    stood: vertices at one place count as one), and each cap sits a hair above the completed plane."""
    pairs = new_self_intersections(table.vertices, table.faces, corrected.vertices, corrected.faces, weld=True)
    # allowed: a cap over its own object's flat bottom, and a face hanging from a completed plane along an
    # edge (the side of the table top) touching the completed faces there
    fo = corrected.face_object[pairs]
    pairs = pairs[~((fo[:, 0] >= 0) & (fo[:, 0] == fo[:, 1]))]
    for plane in corrected.planes:
        on = np.abs(plane.signed_distance(corrected.vertices)) <= 1e-12 * table.extent
        c = on[corrected.faces[pairs.ravel()]].sum(axis=1).reshape(-1, 2)
        pairs = pairs[~(((c[:, 0] == 3) & (c[:, 1] >= 2)) | ((c[:, 1] == 3) & (c[:, 0] >= 2)))]
    assert len(pairs) == 0, pairs[:5]


def test_remove_and_move_objects(table, corrected):
    k = _table_index(table)
    obj = next(o for o in corrected.objects if o.plane_id == corrected.planes[k].id)
    removed = corrected.remove_object(obj.index)
    assert not np.any(removed.face_object == obj.index)
    topo, patches = _top_patches(removed, k)
    assert len(patches) == 1 and len(patch_topology(topo, k, patches[0]).loops) == 1
    assert (
        edge_stats(len(removed.vertices), removed.faces)["open"]
        == edge_stats(len(corrected.vertices), corrected.faces)["open"]
    )
    with pytest.raises(IndexError):
        removed.remove_object(obj.index)

    moved = corrected.move_object(obj.index, (0.05, -0.03, 0.4))  # the normal part is dropped
    v0, _ = corrected.object_mesh(obj.index)
    v1, _ = moved.object_mesh(obj.index)
    shift = (v1 - v0).mean(axis=0)
    assert np.allclose(shift, (0.05, -0.03, 0.0), atol=1e-12)
    h = v1 @ obj.up + obj.offset
    assert abs(h.min()) <= 1e-9 * table.extent
    rest = corrected.face_object != obj.index
    assert np.array_equal(
        moved.vertices[np.unique(moved.faces[rest])], corrected.vertices[np.unique(corrected.faces[rest])]
    )


def test_extents_are_nested(table, corrected):
    k = _table_index(table)
    got = {}
    for extent in ("region", "rectangle"):
        res = support_correct((table.vertices, table.faces), scene_planes(table), config=SupportConfig(extent=extent))
        got[extent] = next(r for r in res.plane_reports if r.label == "table").area_after
        topo, patches = _top_patches(res, k)
        assert len(patches) == 1 and len(patch_topology(topo, k, patches[0]).loops) == 1
    hull = next(r for r in corrected.plane_reports if r.label == "table")
    # the box at the edge was welded to the table's side: its footprint restores the edge in every mode
    assert hull.area_before < got["region"] <= hull.area_after + 1e-12 <= got["rectangle"] + 2e-12


def test_auto_mode_without_objects_is_an_error():
    v, f = grid_plane(20, 20, spacing=0.05)
    from planemesh.planes import Plane, PlaneSet

    planes = PlaneSet([Plane(id=0, normal=(0, 0, 1), offset=0.0, supportive=True)], voxel_size=0.05)
    with pytest.raises(NoSupportivePlaneError):
        support_correct((v, f), planes)


def test_cli_writes_scene_objects_and_report(tmp_path, table, capsys):
    import trimesh

    mesh, planes = tmp_path / "in.ply", tmp_path / "planes.json"
    save_mesh(mesh, table.vertices, table.faces)
    write_planes(scene_planes(table), planes)
    out = tmp_path / "out"
    assert main(["support-correct", str(mesh), str(planes), "-o", str(out), "-q"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert len(rep["objects"]) == 5
    assert sorted(p.name for p in (out / "objects").iterdir()) == [f"object_{i}.ply" for i in range(5)]
    glb = trimesh.load(out / "scene.glb", force="scene")
    names = set(glb.graph.nodes_geometry)
    assert {"object_0", "rest", "plane_0_floor"} <= names  # the table top rides with the table (object on the floor)
    merged = load_mesh(out / "scene.ply")
    assert len(merged.faces) == sum(len(g.faces) for g in glb.geometry.values())
    assert not list(tmp_path.glob(".out.*"))  # no temporary folder left behind


@pytest.mark.parametrize(
    "args, match",
    [
        (["--planes", "42"], "plane id 42"),
        (["--planes", "x,y"], "--planes"),
    ],
)
def test_cli_bad_plane_ids(tmp_path, table, capsys, args, match):
    mesh, planes = tmp_path / "in.ply", tmp_path / "planes.json"
    save_mesh(mesh, table.vertices, table.faces)
    write_planes(scene_planes(table), planes)
    out = tmp_path / "out"
    assert main(["support-correct", str(mesh), str(planes), "-o", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]
    assert not out.exists()


def test_cli_no_supportive_plane(tmp_path, capsys):
    v, f = grid_plane(20, 20, spacing=0.05)
    mesh = tmp_path / "flat.ply"
    save_mesh(mesh, v, f)
    out = tmp_path / "out"
    assert main(["support-correct", str(mesh), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no supportive plane" in err[0] and "flat.ply" in err[0]
    assert not out.exists()


def test_real_mug_comes_off_with_a_bottom(tmp_path):
    path = real_path("kinect_table_mug.ply")
    mesh = load_mesh(path)
    from planemesh import detect_planes

    planes = detect_planes(mesh).planes
    res = support_correct(mesh, planes)
    mug = max(res.objects, key=lambda o: int((res.face_object == o.index).sum()))
    v, f = res.object_mesh(mug.index)
    h = v @ mug.up + mug.offset
    assert len(f) > 10_000 and h.max() > 0.05  # the mug: ~11 cm tall
    assert mug.n_caps >= 1 and mug.footprint_area > 0.004  # a bottom of mug size (~10 cm across)
    others = np.unique(res.faces[res.face_object != mug.index])
    ids = np.unique(res.faces[res.face_object == mug.index])
    assert np.intersect1d(ids, others).size == 0
    rep = res.plane_reports[0]
    assert rep.area_after > rep.area_before  # completed under the mug and its shadow
