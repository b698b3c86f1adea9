"""Refinement on hard reconstructions: drift of several voxels, coplanar twin planes, tile seams."""

from __future__ import annotations

import numpy as np
from checks import check_refinement

from planemesh import Plane, PlaneSet, RefineConfig, build_topology, refine
from planemesh.synth import grid_plane, room_scene, scene_planes
from planemesh.testing import surface_area


def _refined_patches(res, k: int) -> int:
    return sum(p.status == "refined" and p.plane_index == k for p in res.patches)


def _drifting_wall(delta=0.02, amplitude=3.0, seed=0):
    """A 4 m x 2.5 m wall in z = 0 at a voxel of 2 cm, bowing ``amplitude`` voxels away from its plane
    (a sine of 3 m wavelength along x, another of 4 m along y), with white noise of a third of a voxel."""
    nx, ny = int(4.0 / delta), int(2.5 / delta)
    v, f = grid_plane(nx, ny, spacing=delta)
    rng = np.random.default_rng(seed)
    drift = amplitude * delta * np.sin(2 * np.pi * v[:, 0] / 3.0) * np.cos(2 * np.pi * v[:, 1] / 4.0)
    v = v.copy()
    v[:, 2] = drift + rng.normal(0, delta / 3, len(v))
    points = v[rng.random(len(v)) < 0.02] * [1, 1, 0]  # member points on the plane itself (SfM, CAD)
    return v, f, PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0, points=points)], voxel_size=delta)


def test_a_wall_drifting_three_voxels_refines_into_one_patch():
    v, f, planes = _drifting_wall()
    res = refine((v, f), planes)
    assert _refined_patches(res, 0) == 1
    assert res.assigned_counts[0] >= 0.98 * len(v)
    check_refinement(v, f, planes, res)
    assert res.n_planar_vertices < 0.02 * len(v)
    # against the plane itself (no drift): the band of ±τ cuts the wall into strips
    flat = refine((v, f), planes, config=RefineConfig(follow_drift=False))
    assert flat.assigned_counts[0] < 0.9 * len(v)


def _table_patches(res, k):
    return [p for p in res.patches if p.plane_index == k and p.status == "refined"]


def test_a_table_with_its_boxs_bottom_listed_keeps_one_table_patch():
    """planes.json lists the bottom of the box on the table too: coplanar with the top, facing down,
    without member points.  The table top stays one refined patch; the hidden bottom gets nothing."""
    table = room_scene("table", voxel=0.03)
    planes = scene_planes(table)
    k = [p.label for p in planes].index("table")
    top = planes.planes[k]
    base = refine((table.vertices, table.faces), planes)
    hidden = Plane(id=100, normal=-top.normal, offset=-top.offset, label="box_bottom")
    twins = PlaneSet([*planes.planes, hidden], voxel_size=planes.voxel_size)
    res = refine((table.vertices, table.faces), twins)
    assert len(_table_patches(res, k)) == len(_table_patches(base, k)) == 1
    assert res.assigned_counts[-1] == 0 and _refined_patches(res, len(twins) - 1) == 0
    # the report keeps both planes, each naming the other as its twin
    report = {p["id"]: p for p in res.report()["planes"]}
    assert report[top.id]["twins"] == [100] and report[100]["twins"] == [top.id]
    assert report[100]["unmatched"]
    assert abs(int(res.assigned_counts[k]) - int(base.assigned_counts[k])) <= 0.01 * base.assigned_counts[k]
    check_refinement(table.vertices, table.faces, twins, res)
    # the table found twice (the same plane, a millimetre apart, one with the points): one patch still
    again = Plane(id=101, normal=top.normal, offset=top.offset - 0.001, label="table_again")
    res2 = refine((table.vertices, table.faces), PlaneSet([*planes.planes, again], voxel_size=planes.voxel_size))
    table_like = [p for p in res2.patches if p.status == "refined" and p.plane_index in (k, len(planes))]
    assert len(table_like) == 1
    check_refinement(table.vertices, table.faces, PlaneSet([*planes.planes, again]), res2)


def _floor_with_fin(n=40):
    """A flat n x n grid with a fin standing on one interior vertex: a face the floor's patch cannot
    replace around (an interior vertex shared with a face outside the patch), so the floor goes in tiles."""
    v, f = grid_plane(n, n)
    centre = (n // 2) * (n + 1) + n // 2
    fin = np.array([[v[centre, 0] + 0.5, v[centre, 1], 3.0], [v[centre, 0] - 0.5, v[centre, 1], 3.0]])
    v2 = np.vstack([v, fin])
    f2 = np.vstack([f, [[centre, len(v), len(v) + 1]]])
    return v2, f2


def test_a_forced_tiling_leaves_no_tile_seam_vertices():
    v, f = _floor_with_fin()
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    # (the concise-seams stage off: the count below is of the seams within the plane)
    tiled = dict(max_distance=0.5, tile_size=8.0, min_tile_faces=100, fill_hole_area_factor=0, concise_seams=False)
    kept = refine((v, f), planes, config=RefineConfig(merge_seams=False, **tiled))
    merged = refine((v, f), planes, config=RefineConfig(**tiled))
    assert _refined_patches(kept, 0) > 4  # the fin made the floor go in tiles
    assert merged.seam_vertices_removed > 20
    for res in (kept, merged):
        check_refinement(v, f, planes, res)
        # the floor flat, the same area (nothing filled or lost)
        floor = res.vertex_plane == 0
        assert np.all(res.vertices[floor, 2] == 0)
        assert abs(surface_area(res.vertices, res.faces) - surface_area(v, f)) < 1e-9
    assert merged.n_vertices == kept.n_vertices - merged.seam_vertices_removed
    # a seam vertex is one whose faces are all new faces of the plane, off any open border: none is left
    topo = build_topology(merged.n_vertices, merged.faces)
    new_only = np.ones(merged.n_vertices, dtype=bool)
    new_only[merged.faces[merged.face_source >= 0].ravel()] = False
    seam = (merged.vertex_source >= 0) & new_only & ~topo.open_vertex_mask & (merged.vertex_plane >= 0)
    assert seam.sum() == 0, np.flatnonzero(seam)
