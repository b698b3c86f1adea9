"""Shipped real scans (../shared/data/real): properties that must hold on noisy sensor meshes."""

import numpy as np
import pytest
from checks import check_refinement
from conftest import real_path

from planemesh import Plane, PlaneSet, load_mesh, refine
from planemesh.fitting import fit_plane_ransac


@pytest.fixture(scope="module")
def kinect():
    return load_mesh(real_path("kinect_table_mug.ply"))


def test_kinect_table_becomes_flat_and_light(kinect):
    plane, inliers = fit_plane_ransac(kinect.vertices, 0.01, seed=0)
    assert inliers.mean() > 0.4  # the table dominates the view
    planes = PlaneSet([Plane(id=0, normal=plane[:3], offset=plane[3], label="table", supportive=True)])
    res = refine(kinect, planes)
    m = check_refinement(kinect.vertices, kinect.faces, planes, res)
    assert m["open_after"] <= m["open_before"]
    assert res.n_planar_vertices_before > 50_000
    assert res.n_planar_vertices < 0.1 * res.n_planar_vertices_before
    assert res.n_vertices < 0.6 * len(kinect.vertices)
    # the table is refined (in tiles of 250 δ): most of its faces went into refined patches
    assert sum(p.n_faces_before for p in res.patches if p.status == "refined") > 150_000
    # the mug is not flattened: vertices well above the table keep their positions
    above = kinect.vertices @ plane[:3] + plane[3]
    far = np.abs(above) > 0.02
    kept = res.vertex_source[res.vertex_source >= 0]
    assert np.isin(np.flatnonzero(far), kept).mean() > 0.99
    # moved vertices moved at most τ
    src = res.vertex_source >= 0
    moved = np.linalg.norm(res.vertices[src] - kinect.vertices[res.vertex_source[src]], axis=1)
    assert moved.max() <= 4 * res.voxel_size + 1e-12


def test_kinect_room_three_planes():
    mesh = load_mesh(real_path("kinect_room_capture0001.ply"))
    rest = np.ones(len(mesh.vertices), bool)
    planes = []
    for k in range(3):
        idx = np.flatnonzero(rest)
        plane, inl = fit_plane_ransac(mesh.vertices[idx], 0.02, seed=k)
        planes.append(Plane(id=k, normal=plane[:3], offset=plane[3]))
        rest[idx[inl]] = False
    ps = PlaneSet(planes)
    res = refine(mesh, ps)
    check_refinement(mesh.vertices, mesh.faces, ps, res)
    assert res.n_patches_refined >= 3
    assert res.n_planar_vertices < 0.15 * res.n_planar_vertices_before
