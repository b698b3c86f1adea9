import math

import numpy as np
import pytest
from conftest import real_path

from planemesh import DetectConfig, detect_planes, load_mesh, read_planes, refine, write_planes
from planemesh.fitting import fit_plane_ransac
from planemesh.noise import depth_quantisation
from planemesh.synth import grid_plane


def _gt_visible_area(scene, k):
    on = (scene.vertex_gt_plane[scene.faces] == k).all(axis=1)
    tri = scene.clean_vertices[scene.faces[on]]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()


def _match(planes, normal, offset, angle_deg=3.0, dist=0.02, point=None):
    for p in planes:
        c = abs(float(p.normal @ normal))
        if c < math.cos(math.radians(angle_deg)):
            continue
        s = np.sign(p.normal @ normal)
        if abs(s * p.offset - offset) <= dist:
            return p
    return None


def test_room_planes_are_found(room):
    found = detect_planes((room.vertices, room.faces))
    big = [k for k in range(len(room.planes)) if _gt_visible_area(room, k) > 0.25]
    assert len(big) >= 6
    hits = [_match(found.planes, room.planes[k][1], room.planes[k][2]) for k in big]
    assert sum(h is not None for h in hits) >= 0.9 * len(big)
    labels = {room.planes[k][0]: h for k, h in zip(big, hits)}
    assert labels["floor"].supportive and labels["floor"].label == "floor"
    assert labels["table"].supportive and labels["table"].normal[2] > 0.99
    assert not any(labels[w].supportive for w in labels if w.startswith("wall"))
    assert all(labels[w].label == "wall" for w in labels if w.startswith("wall"))
    assert found.up is not None and found.up[2] > 0.99


def test_detected_planes_round_trip_and_refine(tmp_path, l_shape):
    found = detect_planes((l_shape.vertices, l_shape.faces))
    path = tmp_path / "planes.json"
    write_planes(found.planes, path)
    back = read_planes(path)
    assert len(back) == len(found.planes)
    assert all(p.basis is not None and p.points is not None and len(p.points) > 0 for p in back)
    res = refine((l_shape.vertices, l_shape.faces), back)
    assert res.n_patches_refined >= 5
    assert res.n_planar_vertices < 0.15 * res.n_planar_vertices_before


def test_curved_surface_is_not_a_plane():
    # a half cylinder of radius 0.3: no flat part larger than the minimum area
    t = np.linspace(0, np.pi, 120)
    z = np.linspace(0, 1.0, 60)
    tt, zz = np.meshgrid(t, z, indexing="ij")
    v = np.stack([0.3 * np.cos(tt).ravel(), 0.3 * np.sin(tt).ravel(), zz.ravel()], axis=1)
    _, f = grid_plane(119, 59)
    found = detect_planes((v, f))
    assert len(found.planes) == 0


def test_empty_and_flat():
    assert len(detect_planes((np.zeros((0, 3)), np.zeros((0, 3), int))).planes) == 0
    v, f = grid_plane(20, 20, spacing=0.05)
    found = detect_planes((v, f))
    assert len(found.planes) == 1 and abs(found.planes[0].normal[2]) > 0.9999
    assert found.regions[0].face_ids.size == len(f)


def test_up_option_orients_horizontal_planes(room):
    found = detect_planes((room.vertices, room.faces), config=DetectConfig(up=(0, 0, 1)))
    floor = [p for p in found.planes if p.label == "floor"]
    assert len(floor) == 1 and floor[0].normal[2] > 0.99 and abs(floor[0].offset) < 0.02


def test_kinect_table_found_mug_is_not_a_plane():
    mesh = load_mesh(real_path("kinect_table_mug.ply"))
    found = detect_planes(mesh)
    ref, inl = fit_plane_ransac(mesh.vertices, 0.01, seed=0)
    table = _match(found.planes, ref[:3], ref[3], angle_deg=3.0, dist=0.01)
    assert table is not None and table.supportive
    # the mug: vertices 2-15 cm above the table, near the table's centre of mass
    h = mesh.vertices @ table.normal + table.offset
    region = found.regions[table.id]
    on_table = np.unique(mesh.faces[region.face_ids])
    centre = mesh.vertices[on_table].mean(axis=0)
    mug = (np.abs(h) > 0.02) & (np.abs(h) < 0.15) & (np.linalg.norm(mesh.vertices - centre, axis=1) < 0.3)
    assert mug.sum() > 1000
    for p, r in zip(found.planes, found.regions):
        verts = np.unique(mesh.faces[r.face_ids])
        assert mug[verts].mean() < 0.2, f"plane {p.id} is mostly mug"


@pytest.mark.parametrize("name", ["kinect_room_capture0001.ply"])
def test_kinect_room_gives_sensible_planes(name):
    mesh = load_mesh(real_path(name))
    found = detect_planes(mesh)
    assert len(found.planes) >= 3
    # each region as flat as the sensor allows: its RMS under 1 cm, or under twice the depth noise read from the
    # frame at its depth (the back wall, 2.5 m away, is found whole: RMS 1.5 cm, noise 1 cm there)
    noise = depth_quantisation(mesh.vertices)
    for r in found.regions:
        z = float(np.median(mesh.vertices[np.unique(mesh.faces[r.face_ids]), 2]))
        assert r.rms < max(0.01, 2.0 * float(noise.noise(z))), (r.rms, z)
    assert sum(r.area for r in found.regions) > 0.5
    assert found.regions[0].area > 0.3


def _floor_cut_by_a_ridge(step: float):
    """A 1.2 x 0.6 m floor (2 cm grid, 1 mm noise) cut in two by a one-column ridge that region
    growing refuses; the right half is raised by ``step``."""
    rng = np.random.default_rng(0)
    v, f = grid_plane(60, 30, spacing=0.02)
    v = v.copy()
    v[:, 2] += rng.normal(0, 0.001, len(v))
    col = np.round(v[:, 0] / 0.02).astype(int)
    v[col == 30, 2] += 0.15
    v[col > 30, 2] += step
    return v, f, col


def test_floor_cut_in_two_is_one_plane_but_a_step_is_two():
    """Regions that do not touch but are one surface, close to each other, merge into one plane
    (left apart they would compete for the same vertices in refine); a 2 cm step does not merge."""
    for step, n_expected in ((0.0, 1), (0.02, 2)):
        v, f, col = _floor_cut_by_a_ridge(step)
        # unsmoothed normals: the regions stop at the ridge, two grid steps apart
        res = detect_planes((v, f), config=DetectConfig(min_area=0.05, normal_smoothing=0))
        tri_col = col[f].min(axis=1)
        left = res.face_plane[tri_col < 25]  # a few rings off the ridge, whose smoothed normals tilt
        right = res.face_plane[tri_col > 35]
        assert (left >= 0).mean() > 0.95 and (right >= 0).mean() > 0.95
        left, right = left[left >= 0], right[right >= 0]
        kinds = {int(np.bincount(left).argmax()), int(np.bincount(right).argmax())}
        assert len(kinds) == n_expected, (step, kinds, len(res.planes))
        for k in kinds:
            assert abs(abs(res.planes.planes[k].normal[2]) - 1) < 1e-3
