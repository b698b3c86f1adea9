import math

import numpy as np
import pytest

from planemesh import detect_planes, load_mesh, read_planes
from planemesh.synth import build_scene, make_cameras, random_room, raycast, render_view


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene")
    b = build_scene(random_room(3, "tiny"), voxel=0.04, n_views=10, out=out, width=80, height=60, seed=3)
    return b, out


def test_deterministic_by_seed():
    a = build_scene(random_room(5, "tiny"), voxel=0.05, n_views=6, width=48, height=36, seed=5)
    b = build_scene(random_room(5, "tiny"), voxel=0.05, n_views=6, width=48, height=36, seed=5)
    c = build_scene(random_room(6, "tiny"), voxel=0.05, n_views=6, width=48, height=36, seed=6)
    assert np.array_equal(a.recon_vertices, b.recon_vertices) and np.array_equal(a.gt_faces, b.gt_faces)
    assert np.array_equal(a.points, b.points)
    assert len(a.recon_vertices) != len(c.recon_vertices) or not np.array_equal(a.recon_vertices, c.recon_vertices)


def test_raycast_hits_the_nearest_surface():
    scene = random_room(0, "tiny")
    cam = make_cameras(scene, 1, width=40, height=30)[0]
    depth, normal, solid, plane = render_view(scene, cam)
    assert np.all(np.isfinite(depth)) and np.all(depth > 0)
    # a ray straight down from 2 m in the room's middle, away from furniture, hits the floor at t = 2
    t, n, s, p = raycast(scene, np.array([0.05, 0.05, 2.0]), np.array([[0.0, 0.0, -1.0]]))
    assert t[0] == pytest.approx(2.0) and n[0].tolist() == [0, 0, 1] and s[0] == -1


def test_gt_planes_are_exact_and_supportive(built):
    b, out = built
    planes = read_planes(out / "gt_planes.json")
    assert len(planes) == len(b.gt_planes) >= 10
    fp = np.load(out / "gt_face_plane.npy")
    gt = load_mesh(out / "gt_mesh.ply")
    assert len(fp) == len(gt.faces)
    eq = planes.as_array()
    on = fp >= 0
    d = np.abs(np.einsum("fkj,fj->fk", gt.vertices[gt.faces[on]], eq[fp[on], :3]) + eq[fp[on], 3:4])
    assert d.max() < 1e-9
    labels = {p.label: p for p in planes}
    assert labels["floor"].supportive
    assert any(p.supportive and p.label.startswith("table") and p.label.endswith("_top") for p in planes)
    assert not any(p.supportive for p in planes if p.label.startswith("wall"))
    # member points are sparse points on their plane
    for p in planes:
        if p.points is not None and len(p.points):
            assert np.abs(p.signed_distance(p.points)).max() < 0.02


def test_colmap_text_model(built):
    b, out = built
    sparse = out / "sparse" / "0"
    cams = [ln for ln in (sparse / "cameras.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(cams) == 1 and cams[0].split()[1] == "PINHOLE"
    lines = [ln for ln in (sparse / "images.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == 2 * 10
    head = lines[0].split()
    q = np.array(head[1:5], float)
    assert math.isclose(np.linalg.norm(q), 1.0, rel_tol=1e-9) and head[9] == "0000.png"
    pts = [ln.split() for ln in (sparse / "points3D.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(pts) == len(b.points) > 100
    assert all(len(p) >= 8 + 4 for p in pts[:50])  # at least two observations each
    # projecting a point with its first observing image's pose lands on the recorded 2D location
    obs = lines[1].split()
    x, y, pid = float(obs[0]), float(obs[1]), int(obs[2])
    cam = b.cameras[0]
    pc = cam.R @ b.points[pid - 1] + cam.t
    assert abs(cam.fx * pc[0] / pc[2] + cam.cx - x) < 1e-2 and abs(cam.fy * pc[1] / pc[2] + cam.cy - y) < 1e-2


def test_images_depths_normals(built):
    b, out = built
    assert len(list((out / "images").glob("*.png"))) == 10
    assert len(list((out / "depths").glob("*.png"))) == 10
    n = np.load(out / "normals" / "0000.npy").astype(np.float64)
    assert n.shape == (60, 80, 3)
    assert np.allclose(np.linalg.norm(n, axis=2), 1, atol=2e-3)
    assert (n[..., 2] < 0.05).mean() > 0.95  # facing the camera (z forward)


def test_reconstruction_is_close_to_gt_and_has_planes(built):
    from planemesh.metrics import scene_metrics

    b, _ = built
    m = scene_metrics((b.recon_vertices, b.recon_faces), (b.gt_vertices, b.gt_faces))
    assert m["fscore@5cm"] > 0.85 and m["comp"] < 0.04  # 10 coarse views, 4 cm voxels
    # the reconstruction is noisy: its planes are not exact
    assert m["acc"] > 1e-3
    found = detect_planes((b.recon_vertices, b.recon_faces))
    assert len(found.planes) >= 5 and found.up is not None and found.up[2] > 0.98


SHIPPED = __import__("pathlib").Path(__file__).resolve().parents[1] / "data" / "scenes" / "tiny_0"


def test_shipped_scene_detect_refine_evaluate():
    from planemesh import Plane, PlaneSet, refine
    from planemesh.metrics import evaluate

    gt_planes = read_planes(SHIPPED / "gt_planes.json")
    recon = load_mesh(SHIPPED / "recon_mesh.ply")
    gt = load_mesh(SHIPPED / "gt_mesh.ply")
    fp = np.load(SHIPPED / "gt_face_plane.npy")
    tri = gt.vertices[gt.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    plane_area = np.bincount(fp[fp >= 0], weights=area[fp >= 0], minlength=len(gt_planes))
    found = detect_planes(recon)
    big = [k for k in range(len(gt_planes)) if plane_area[k] > 0.25]
    hits = 0
    for k in big:
        g = gt_planes[k]
        hits += any(
            abs(q.normal @ g.normal) >= math.cos(math.radians(3))
            and abs(np.sign(q.normal @ g.normal) * q.offset - g.offset) <= 0.02
            for q in found.planes
        )
    assert hits >= 0.9 * len(big) and len(big) >= 8
    res = refine(recon, found.planes)
    gtp = PlaneSet([Plane(id=p.id, normal=p.normal, offset=p.offset) for p in gt_planes])
    after = evaluate((res.vertices, res.faces), gt, gt_planes=gtp, pred_planes=found.planes, k=(20,))
    before = evaluate(recon, gt, gt_planes=gtp, pred_planes=found.planes, k=(20,))
    qa, qb = after["quality"]["pred"], before["quality"]["pred"]
    # against the GT planes, refined planes are as good as their fit to the noisy input
    assert qa["planar_rms"] < qb["planar_rms"]
    assert qa["normal_consistency"] > qb["normal_consistency"] and qa["normal_consistency"] > 0.995
    # against the planes it was refined with, the refined mesh is flat
    from planemesh.metrics import mesh_quality, planar_reference
    from planemesh.refine.regions import planar_face_labels

    ref = planar_reference(
        recon.vertices,
        recon.faces,
        planar_face_labels(recon.faces, res.input_vertex_plane),
        found.planes,
        max_distance=0.01,
    )
    own_after = mesh_quality((res.vertices, res.faces), gt_planar=ref, radius=0.01)
    own_before = mesh_quality(recon, gt_planar=ref, radius=0.01)
    assert own_after["planar_rms"] < 0.3 * own_before["planar_rms"]
    assert after["scene"]["fscore@5cm"] >= before["scene"]["fscore@5cm"] - 0.01
    assert qa["open_edges"] <= qb["open_edges"] and qa["non_manifold_edges"] <= qb["non_manifold_edges"]
