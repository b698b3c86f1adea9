"""gsplane_train: dataset readers, Algorithm 1, lifting, the priors CLI — on generated inputs with known answers."""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("igraph")
pytest.importorskip("skimage")

from checks import gt_planes_found  # noqa: E402

from gsplane_cli.gsplane_train_cmd import main as train_main  # noqa: E402
from gsplane_train.colmap import read_colmap  # noqa: E402
from gsplane_train.data import Camera, View, load_dataset, read_image  # noqa: E402
from gsplane_train.errors import DatasetError, PriorsError  # noqa: E402
from gsplane_train.lift import LiftConfig, cooccurrence_graph, instance_labels, lift_from_labels, lift_planes  # noqa: E402
from gsplane_train.masks import (  # noqa: E402
    PlaneMasks,
    PriorsConfig,
    kmeans2,
    normals_from_depth,
    planar_masks,
)
from gsplane_train.priors import compute_priors  # noqa: E402
from gsplane_train.proposals import classical_proposals, load_mask_proposals  # noqa: E402
from planemesh.planes import read_planes  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "data" / "scenes" / "tiny_0"
TUM = ROOT.parent / "shared" / "data" / "real" / "tum_rgbd_frame"


def _camera_looking_down(z=2.0, size=(80, 60), f=60.0):
    """A camera at height z looking straight down at the plane z = 0 (OpenCV axes)."""
    w, h = size
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # camera z = world -z
    t = -R @ np.array([0.0, 0.0, z])
    return View("v", Camera(w, h, f, f, w / 2, h / 2), R, t)


def _plane_depth(view, n_world, d_world):
    """Depth map of the plane n . x + d = 0 seen from ``view``."""
    rays_c = view.rays().reshape(-1, 3)
    rays_w = rays_c @ view.R  # camera ray in world (z_cam = 1 per unit)
    c = view.centre
    s = -(n_world @ c + d_world) / (rays_w @ n_world)
    return s.reshape(view.camera.height, view.camera.width)


# ------------------------------------------------------------------------------------- readers


def test_colmap_text_reader_matches_the_synthetic_cameras():
    ds = load_dataset(TINY)
    assert ds.source == "colmap-text" and len(ds) == 24 and ds.depth_scale == 1000.0
    meta = json.loads((TINY / "scene.json").read_text())
    assert len(ds.points) == meta["points"]
    # the sparse points project onto pixels whose depth matches (poses, intrinsics, depth scale all right)
    ok = 0
    for k in range(3):
        v = ds.views[k]
        uv, z = v.project(ds.points)
        d = ds.depth(k)
        inside = (
            (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < v.camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < v.camera.height)
        )
        ui, vi = uv[inside, 0].astype(int), uv[inside, 1].astype(int)
        close = np.abs(d[vi, ui] - z[inside]) < 0.02
        assert close.mean() > 0.6
        ok += close.sum()
    assert ok > 500
    n = ds.normals(0)
    assert n.shape == (120, 160, 3) and np.allclose(np.linalg.norm(n, axis=-1)[n.any(axis=-1)], 1, atol=1e-2)


def _write_binary_model(src, dst: Path):
    """COLMAP binary files of a text model (the layout of COLMAP's read_write_model)."""
    sparse = dst / "sparse" / "0"
    sparse.mkdir(parents=True)
    cam = [ln.split() for ln in (src / "cameras.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    with open(sparse / "cameras.bin", "wb") as f:
        f.write(struct.pack("<Q", len(cam)))
        for c in cam:
            f.write(struct.pack("<iiQQ", int(c[0]), 1, int(c[2]), int(c[3])))
            f.write(struct.pack("<4d", *map(float, c[4:8])))
    lines = [ln for ln in (src / "images.txt").read_text().splitlines() if not ln.startswith("#")]
    with open(sparse / "images.bin", "wb") as f:
        f.write(struct.pack("<Q", len(lines) // 2))
        for k in range(0, len(lines), 2):
            a = lines[k].split()
            f.write(struct.pack("<i7di", int(a[0]), *map(float, a[1:8]), int(a[8])))
            f.write(a[9].encode() + b"\x00")
            f.write(struct.pack("<Q", 0))
    pts = [ln.split() for ln in (src / "points3D.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    with open(sparse / "points3D.bin", "wb") as f:
        f.write(struct.pack("<Q", len(pts)))
        for p in pts:
            f.write(struct.pack("<QdddBBBdQ", int(p[0]), *map(float, p[1:4]), *map(int, p[4:7]), 0.5, 0))


def test_colmap_binary_reader_agrees_with_text(tmp_path):
    _write_binary_model(TINY / "sparse" / "0", tmp_path)
    shutil.copytree(TINY / "images", tmp_path / "images")
    a, b = read_colmap(TINY), read_colmap(tmp_path)
    assert b.source == "colmap-binary" and len(a) == len(b)
    assert np.allclose(a.points, b.points, atol=1e-6)
    for va, vb in zip(a.views, b.views):
        assert va.name == vb.name and np.allclose(va.R, vb.R) and np.allclose(va.t, vb.t)
        assert va.camera == vb.camera


def test_transforms_json_reader_converts_opengl_poses(tmp_path):
    ds = load_dataset(TINY)
    shutil.copytree(TINY / "images", tmp_path / "images")
    shutil.copytree(TINY / "depths", tmp_path / "depths")
    frames = []
    for v in ds.views[:6]:
        c2w = np.eye(4)
        c2w[:3, :3] = v.R.T @ np.diag([1.0, -1.0, -1.0])  # OpenCV -> OpenGL camera axes
        c2w[:3, 3] = v.centre
        frames.append({"file_path": f"images/{Path(v.name).stem}", "transform_matrix": c2w.tolist()})
    c = ds.views[0].camera
    doc = {"fl_x": c.fx, "fl_y": c.fy, "cx": c.cx, "cy": c.cy, "w": c.width, "h": c.height, "frames": frames}
    (tmp_path / "transforms.json").write_text(json.dumps(doc))
    t = load_dataset(tmp_path)
    assert t.source == "transforms" and len(t) == 6
    for va, vb in zip(ds.views, t.views):
        assert np.allclose(va.R, vb.R, atol=1e-9) and np.allclose(va.t, vb.t, atol=1e-9)
    # no point cloud: back-projected from the depth maps, and said so; the points lie on the GT surfaces
    assert any("back-projected" in n for n in t.notes) and len(t.points) > 1000
    uv, z = t.views[0].project(t.points)
    assert np.isfinite(z).all()


def test_missing_points_are_triangulated_from_observations(tmp_path):
    shutil.copytree(TINY / "images", tmp_path / "images")
    sparse = tmp_path / "sparse" / "0"
    sparse.mkdir(parents=True)
    shutil.copy(TINY / "sparse" / "0" / "cameras.txt", sparse)
    shutil.copy(TINY / "sparse" / "0" / "images.txt", sparse)
    (sparse / "points3D.txt").write_text("# no points\n")
    ds = read_colmap(tmp_path)
    ref = read_colmap(TINY)
    assert any("triangulated" in n for n in ds.notes)
    assert len(ds.points) == len(ref.points)
    # the DLT points land on the stored SfM points (2 mm noise; the 2D observations are rounded)
    assert np.median(np.linalg.norm(ds.points - ref.points, axis=1)) < 0.01


def test_dataset_error_paths(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        load_dataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match="no COLMAP model"):
        load_dataset(tmp_path)
    # missing image
    sparse = tmp_path / "a" / "sparse" / "0"
    sparse.mkdir(parents=True)
    for f in ("cameras.txt", "images.txt"):
        shutil.copy(TINY / "sparse" / "0" / f, sparse)
    (sparse / "points3D.txt").write_text("")
    with pytest.raises(DatasetError, match=r"0000\.png: image listed in the model is missing"):
        read_colmap(tmp_path / "a")
    # mismatched intrinsics: a camera of another aspect ratio
    shutil.copytree(TINY / "images", tmp_path / "a" / "images")
    (sparse / "cameras.txt").write_text("1 PINHOLE 200 50 100 100 100 25\n")
    with pytest.raises(DatasetError, match="intrinsics do not match"):
        read_colmap(tmp_path / "a")
    # empty point cloud: no points, no shared observations, no depth maps
    shutil.copy(TINY / "sparse" / "0" / "cameras.txt", sparse)
    lines = (TINY / "sparse" / "0" / "images.txt").read_text().splitlines()
    body = [ln for ln in lines if not ln.startswith("#")]
    (sparse / "images.txt").write_text("\n".join(body[k] + "\n" for k in range(0, len(body), 2)))
    with pytest.raises(DatasetError, match="empty point cloud"):
        read_colmap(tmp_path / "a")
    # a fisheye camera is refused
    (sparse / "cameras.txt").write_text("1 OPENCV_FISHEYE 160 120 100 100 80 60 0 0 0 0\n")
    with pytest.raises(DatasetError, match="fisheye"):
        read_colmap(tmp_path / "a")


# ------------------------------------------------------------------------------------- normals


def test_normals_from_depth_of_a_tilted_plane():
    view = _camera_looking_down(z=2.0, size=(80, 60))
    n_w = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0])
    depth = _plane_depth(view, n_w, 0.0)
    n = normals_from_depth(depth, view.rays(), window=5)
    valid = n.any(axis=-1)
    assert valid.mean() > 0.9
    expect = view.R @ n_w
    expect = expect if expect @ np.array([0, 0, 1.0]) < 0 else -expect  # facing the camera
    assert np.degrees(np.arccos(np.clip(n[valid] @ expect, -1, 1))).max() < 0.5


def test_normals_from_depth_are_invalid_across_depth_jumps():
    view = _camera_looking_down(z=2.0, size=(80, 60))
    depth = np.full((60, 80), 2.0)
    depth[:, 40:] = 1.2  # a box top 80 cm above the floor
    n = normals_from_depth(depth, view.rays(), window=5)
    assert not n[:, 38:42].any()
    assert n[:, :35].any(axis=-1).all() and n[:, 45:].any(axis=-1).all()
    with pytest.raises(PriorsError, match="does not match"):
        normals_from_depth(depth, view.rays()[:10])


# ------------------------------------------------------------------------------------- Algorithm 1


def _two_planes_image(h=60, w=80):
    """Left half: a plane facing the camera; right half: one tilted 30 degrees. Camera-frame normals."""
    n = np.zeros((h, w, 3))
    n[:, : w // 2] = [0, 0, -1]
    a = np.radians(30)
    n[:, w // 2 :] = [np.sin(a), 0, -np.cos(a)]
    return n


def test_alg1_accepts_planar_masks_and_splits_a_two_plane_mask_by_kmeans():
    n = _two_planes_image()
    whole = [(0, 0, np.ones((60, 80), dtype=bool))]
    pm = planar_masks(n, whole)
    assert pm.n_planes == 2  # the rule fails on the whole mask (50% agree), K-means(2) splits it
    left, right = pm.instance[:, :40], pm.instance[:, 40:]
    assert len(np.unique(left)) == 1 and len(np.unique(right)) == 1 and left[0, 0] != right[0, 0] >= 0
    # below sigma the failed mask is not split: nothing is planar
    pm_small = planar_masks(n, whole, config=PriorsConfig(sigma=10**6))
    assert pm_small.n_planes == 0


def test_alg1_rejects_a_curved_mask_and_keeps_the_largest_region():
    h, w = 60, 80
    x = np.linspace(-1.2, 1.2, w)
    n = np.zeros((h, w, 3))
    n[..., 0] = np.sin(x)[None]
    n[..., 2] = -np.cos(x)[None]  # a cylinder: normals sweep ±69 degrees
    pm = planar_masks(n, [(0, 0, np.ones((h, w), dtype=bool))])
    assert pm.n_planes == 0
    # a flat mask with two islands: only the largest connected region is kept
    flat = np.zeros((h, w, 3))
    flat[..., 2] = -1
    m = np.zeros((h, w), dtype=bool)
    m[5:30, 5:40] = True
    m[40:50, 60:70] = True
    pm = planar_masks(flat, [(0, 0, m)])
    assert pm.n_planes == 1 and (pm.instance >= 0).sum() == 25 * 35


def test_alg1_merges_overlapping_agreeing_proposals_and_keeps_them_exclusive():
    n = _two_planes_image()
    a = np.zeros((60, 80), dtype=bool)
    a[:, :30] = True
    b = np.zeros((60, 80), dtype=bool)
    b[:, 20:40] = True  # overlaps a, same plane
    c = np.zeros((60, 80), dtype=bool)
    c[:, 35:80] = True  # overlaps b, mostly the tilted plane
    props = [(0, 0, a), (0, 0, b), (0, 0, c)]
    pm = planar_masks(n, props)
    assert pm.n_planes == 2
    assert len(np.unique(pm.instance[:, :40])) == 1 and pm.instance[0, 0] >= 0
    # exclusive: every pixel in at most one instance, each pixel with its best-fitting plane
    assert np.all(pm.instance[:, 40:] == pm.instance[0, 79])


def test_alg1_with_depth_separates_parallel_planes_in_one_proposal():
    view = _camera_looking_down(z=2.0, size=(80, 60))
    depth = np.full((60, 80), 2.0)
    depth[10:40, 20:60] = 1.25  # a table top 75 cm above the floor, same normal
    n = normals_from_depth(depth, view.rays(), window=5)
    whole = [(0, 0, np.ones((60, 80), dtype=bool))]
    without = planar_masks(n, whole)
    assert np.isnan(without.offsets).all()  # normals alone give no offsets
    pm = planar_masks(n, whole, depth=depth, rays=view.rays())
    assert pm.n_planes == 2
    top, floor = pm.instance[25, 40], pm.instance[55, 5]
    assert top >= 0 and floor >= 0 and top != floor
    assert np.allclose(sorted(pm.offsets), [1.25, 2.0], atol=0.01)  # n = (0, 0, -1): d = depth


def test_kmeans2_is_deterministic_and_separates_two_blobs():
    rng = np.random.default_rng(0)
    x = np.vstack([rng.normal(0, 0.1, (50, 2)), rng.normal(3, 0.1, (70, 2))])
    lab = kmeans2(x)
    assert len(set(lab[:50])) == 1 and len(set(lab[50:])) == 1 and lab[0] != lab[-1]
    assert np.array_equal(lab, kmeans2(x))


def test_mask_proposal_files(tmp_path):
    masks = np.zeros((3, 60, 80), dtype=bool)
    masks[0, :10] = masks[1, 20:40, :40] = masks[2, 50:] = True
    np.savez(tmp_path / "a.npz", masks=masks)
    props = load_mask_proposals(tmp_path / "a.npz", (60, 80))
    assert [int(p[2].sum()) for p in props] == [800, 800, 800]
    lab = np.zeros((60, 80), dtype=np.uint16)
    lab[:10] = 1
    lab[30:] = 2
    from planemesh.render import write_png

    write_png(tmp_path / "b.png", lab)
    props = load_mask_proposals(tmp_path / "b.png", (60, 80))
    assert sorted(int(p[2].sum()) for p in props) == [800, 2400]
    with pytest.raises(PriorsError, match="masks are 80x60, the image is 40x30"):
        load_mask_proposals(tmp_path / "a.npz", (30, 40))
    np.savez(tmp_path / "c.npz", other=masks)
    with pytest.raises(PriorsError, match="masks, segmentation or labels"):
        load_mask_proposals(tmp_path / "c.npz", (60, 80))


# ------------------------------------------------------------------------------------- lifting


def _floor_and_wall_views():
    """Points on the floor z = 0 and the wall x = 0; views with exact per-view instance maps."""
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(0.2, 3, 1500), rng.uniform(0, 3, 1500), np.zeros(1500)]
    wall = np.c_[np.zeros(1200), rng.uniform(0, 3, 1200), rng.uniform(0.2, 2.5, 1200)]
    pts = np.vstack([floor, wall])
    truth = np.r_[np.zeros(1500, int), np.ones(1200, int)]
    views, masks, depths = [], [], []
    for k in range(8):
        eye = np.array([3.5, 0.5 + 0.3 * k, 1.6])
        target = np.array([0.3, 1.5, 0.6])
        z = target - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        cam = Camera(64, 48, 40, 40, 32, 24)
        v = View(f"{k}", cam, R, -R @ eye)
        # instance map: rasterise which plane each pixel ray hits first
        rays = v.rays().reshape(-1, 3) @ R
        s_floor = np.where(rays[:, 2] < 0, -eye[2] / rays[:, 2], np.inf)
        s_wall = np.where(rays[:, 0] < 0, -eye[0] / rays[:, 0], np.inf)
        inst = np.where(s_floor < s_wall, 0, 1).reshape(48, 64).astype(np.int32)
        inst[np.isinf(np.minimum(s_floor, s_wall)).reshape(48, 64)] = -1
        if k % 2:  # the local instance numbering differs per view
            inst = np.where(inst >= 0, 1 - inst, -1)
        views.append(v)
        masks.append(PlaneMasks(inst, np.zeros((2, 3)), np.zeros(2)))
        depths.append(np.minimum(s_floor, s_wall).reshape(48, 64))
    return pts, truth, views, masks, depths


def test_cooccurrence_graph_is_sparse_and_weights_count_views():
    pts, truth, views, masks, depths = _floor_and_wall_views()
    labels = instance_labels(pts, views, masks)
    edges, w = cooccurrence_graph(pts, labels, config=LiftConfig(knn=8, pairs_per_view=2))
    assert len(edges) < 40 * len(pts)  # sparse: O(N (k + pairs * views)), never N^2
    assert (edges[:, 0] < edges[:, 1]).all()
    # exact weights: recount a few by brute force
    for i, j in edges[:: max(1, len(edges) // 50)]:
        a, b = labels[i], labels[j]
        assert ((a == b) & (a >= 0)).sum() == w[(edges[:, 0] == i) & (edges[:, 1] == j)][0]
    # edges never join the two planes (points there fall in different instances in every view)
    assert (truth[edges[:, 0]] == truth[edges[:, 1]]).mean() > 0.99


def test_lift_recovers_floor_and_wall_with_labels():
    pts, truth, views, masks, depths = _floor_and_wall_views()
    res = lift_planes(pts, views, masks, config=LiftConfig(min_area=0.1))
    assert len(res.planes) == 2
    normals = sorted(tuple(np.round(np.abs(p.normal), 3)) for p in res.planes)
    assert normals == [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0)]
    for p in res.planes:
        assert abs(p.offset) < 0.01
        assert p.basis is not None and len(p.points) > 1000
        # oriented towards the cameras (which are at x = 3.5, z = 1.6)
        assert p.normal @ views[0].centre + p.offset > 0
    lab = res.point_labels
    seen = (instance_labels(pts, views, masks) >= 0).any(axis=1)
    for t in (0, 1):
        ids, counts = np.unique(lab[(truth == t) & seen], return_counts=True)
        assert counts.max() / counts.sum() > 0.95 and ids[np.argmax(counts)] >= 0
    floor = next(p for p in res.planes if abs(p.normal[2]) > 0.9)
    assert floor.supportive and floor.label == "floor"


def test_lift_drops_occluded_points_by_depth_and_by_kmeans():
    pts, truth, views, masks, depths = _floor_and_wall_views()
    # points hidden behind the wall (x < 0) project into the wall instance but are occluded
    rng = np.random.default_rng(1)
    hidden = np.c_[rng.uniform(-4, -3, 300), rng.uniform(0, 3, 300), rng.uniform(0.5, 2, 300)]
    allp = np.vstack([pts, hidden])
    with_depth = instance_labels(allp, views, masks, depths=depths)
    assert (with_depth[len(pts) :] >= 0).sum() == 0
    by_kmeans = instance_labels(allp, views, masks)
    # K-means on depth: the hidden cluster (3 m behind the wall, a clear depth gap) is dropped in most views
    assert (by_kmeans[len(pts) :] >= 0).mean() < 0.2
    # and the floor seen at a grazing angle keeps its far half (no gap, no split)
    floor_seen = (with_depth[:1500] >= 0).sum()
    assert (by_kmeans[:1500] >= 0).sum() >= 0.95 * floor_seen


def test_lift_error_paths():
    _pts, _truth, views, masks, _depths = _floor_and_wall_views()
    with pytest.raises(DatasetError, match="empty point cloud"):
        lift_planes(np.zeros((0, 3)), views, masks)
    with pytest.raises(DatasetError, match="2 plane-mask maps for 8 views"):
        lift_planes(np.zeros((5, 3)), views, masks[:2])


# ------------------------------------------------------------------------------------- end to end


def test_priors_on_the_shipped_scene_recover_the_big_gt_planes():
    ds = load_dataset(TINY)
    res = compute_priors(ds, keep_masks=True)
    gt = read_planes(TINY / "gt_planes.json")
    gt_lab = np.load(TINY / "points_plane.npy")
    pred = list(res.lift.planes)
    big = [p for p in gt if (gt_lab == p.id).sum() >= 200]  # walls, floor, ceiling, table top, cabinet sides
    assert len(big) >= 6
    assert gt_planes_found(big, gt_lab, ds.points, pred) == len(big)
    # planes' member points lie on their planes; labels agree with the GT labels of the points
    for q in pred:
        assert np.median(np.abs(q.points @ q.normal + q.offset)) < 0.01
    lab = res.lift.point_labels
    on = (gt_lab >= 0) & (lab >= 0)
    assert on.sum() > 0.8 * (gt_lab >= 0).sum()
    # per-view masks cover most planar pixels (the GT normals give exact planes)
    assert np.mean([(m.instance >= 0).mean() for m in res.masks]) > 0.7


def test_priors_cli_writes_outputs_and_refine_reads_them(tmp_path):
    out = tmp_path / "priors"
    assert train_main(["priors", str(TINY), "-o", str(out), "-q"]) == 0
    for f in ("planes.json", "point_labels.npy", "points.npy", "priors.json"):
        assert (out / f).exists(), f
    pngs = sorted((out / "overlays").glob("*.png"))
    assert len(pngs) == 24
    ov = read_image(pngs[0])
    assert ov.shape == (120, 320, 3)
    inst = read_image(out / "plane_masks" / "0000.png")
    assert inst.dtype == np.uint16 and inst.max() >= 3
    planes = read_planes(out / "planes.json")
    lab = np.load(out / "point_labels.npy")
    assert len(lab) == len(np.load(out / "points.npy")) and lab.max() == len(planes) - 1
    from gsplane_cli.planemesh_cmd import main as pm_main

    assert (
        pm_main(["refine", str(TINY / "recon_mesh.ply"), str(out / "planes.json"), "-o", str(tmp_path / "r.ply"), "-q"])
        == 0
    )


def test_priors_cli_bad_input(tmp_path, capsys):
    assert train_main(["priors", str(tmp_path / "missing"), "-o", str(tmp_path / "o"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing: no such file" in err[0]
    assert not (tmp_path / "o").exists()
    assert train_main(["priors", str(TINY), "-o", str(tmp_path / "o"), "--masks", str(tmp_path / "nomasks"), "-q"]) == 2
    assert "--masks folder does not exist" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    assert list(tmp_path.iterdir()) == []  # no staging folder left behind


@pytest.mark.skipif(not TUM.exists(), reason="real samples not beside the repository")
def test_tum_rgbd_frame_main_planes():
    """The real RGB-D frame: floor, desk top and the partition found from depth normals + classical masks."""
    cam = Camera(640, 480, 525.0, 525.0, 319.5, 239.5)
    view = View("tum", cam, np.eye(3), np.zeros(3))
    depth = read_image(TUM / "TUM_depth.png") / 5000.0
    rgb = read_image(TUM / "TUM_color.png")
    n = normals_from_depth(depth, view.rays())
    pm = planar_masks(n, classical_proposals(rgb, n), depth=depth, rays=view.rays())
    sizes = np.bincount(pm.instance[pm.instance >= 0])
    big = np.argsort(-sizes)[:6]
    # camera pitched down: up in the camera frame is about -y; the floor and desk face up
    up = pm.normals[big[0]]
    assert up[1] < -0.8  # the largest plane is the floor, facing up
    horizontal = [k for k in big if pm.normals[k] @ up > 0.98]
    vertical = [k for k in big if abs(pm.normals[k] @ up) < 0.2]
    assert len(horizontal) >= 2 and len(vertical) >= 1
    floor_k = big[0]
    desk = [k for k in horizontal if abs(pm.offsets[k] - pm.offsets[floor_k]) > 0.5]
    assert desk, "a horizontal plane well above the floor (the desk top)"
    # the desk top is in the image's middle band, the floor below it
    ys_desk = np.nonzero(pm.instance == desk[0])[0]
    ys_floor = np.nonzero(pm.instance == floor_k)[0]
    assert np.median(ys_desk) < np.median(ys_floor)
    assert (pm.instance >= 0).mean() > 0.3


def test_a_narrow_strip_on_a_wall_goes_into_the_wall_and_a_tilted_plane_does_not():
    from gsplane_train.lift import _merge_planes
    from planemesh.fitting import fit_plane_lstsq

    rng = np.random.default_rng(4)
    thr = 0.01
    wall = np.c_[rng.uniform(0, 4, 3000), rng.uniform(0, 3, 3000), rng.normal(0, 0.003, 3000)]
    # a pillar's strip of the same wall, 2 cm wide: its own fit tilts about the strip's axis
    strip = np.c_[rng.uniform(5.0, 5.02, 300), rng.uniform(0, 3, 300), rng.normal(0, 0.003, 300)]
    # a real plane 10 degrees off the wall, meeting it along x = 6: its points leave the wall's plane
    t = np.radians(10)
    u = rng.uniform(0, 1.5, 300)
    tilted = np.c_[6 + u * np.cos(t), rng.uniform(0, 3, 300), u * np.sin(t) + rng.normal(0, 0.003, 300)]
    pts = np.vstack([wall, strip, tilted])
    ids = np.split(np.arange(len(pts)), [3000, 3300])
    cand = [[fit_plane_lstsq(pts[m]), m] for m in ids]
    # the strip's own fit, as RANSAC on a few noisy SfM points along it gives: 8 degrees off about its axis
    a = np.radians(8)
    n = np.array([np.sin(a), 0.0, np.cos(a)])
    cand[1][0] = np.r_[n, -n @ strip.mean(axis=0)]
    out = _merge_planes(cand, pts, thr, LiftConfig())
    assert len(out) == 2
    sizes = sorted(len(m) for _, m in out)
    assert sizes[1] >= 3300 - 10 and sizes[0] <= 300
    assert abs(out[0][0][2]) > np.cos(np.radians(0.5))  # the merged wall keeps the wall's normal
    # with absorbing off, the strip stays a plane of its own
    assert len(_merge_planes(cand, pts, thr, LiftConfig(absorb_angle_deg=0.0))) == 3


def test_stereo_members_do_not_tilt_a_plane_and_a_one_view_ghost_is_no_plane():
    from gsplane_train.lift import _checked_with_stereo

    pts, truth, views, masks, depths = _floor_and_wall_views()
    cfg = LiftConfig(min_area=0.1).resolved(pts, views)
    rng = np.random.default_rng(1)
    # stereo points of the wall on a segment plane 4 degrees off (what a per-segment fit gives on a small surface)
    a = np.radians(4.0)
    yz = np.c_[rng.uniform(0, 3, 3000), rng.uniform(0.2, 2.5, 3000)]
    tilted = np.c_[np.sin(a) * (yz[:, 1] - 1.3), yz]
    every = np.r_[pts, tilted]
    origin = np.r_[np.full(len(pts), -1), rng.integers(0, 8, len(tilted))]
    mem = np.r_[np.flatnonzero(truth == 1), len(pts) + np.arange(len(tilted))]
    n = np.array([np.cos(a), 0.0, -np.sin(a)])
    eq = np.r_[n, -n @ every[mem].mean(axis=0)]
    fit = _checked_with_stereo(eq, mem, every, origin, 0.01, cfg)
    assert abs(fit[0]) > np.cos(np.radians(0.3)) and abs(fit[3]) < 0.005  # the SfM wall: x = 0
    assert fit[:3] @ eq[:3] > 0  # oriented as before
    # too few SfM members to refit: the equation stays
    few = np.r_[np.flatnonzero(truth == 1)[: cfg.min_points // 2 - 1], len(pts) + np.arange(len(tilted))]
    assert np.array_equal(_checked_with_stereo(eq, few, every, origin, 0.01, cfg), eq)
    # a plane of stereo points only: from one view it goes, from four views it stays
    ghost = len(pts) + np.arange(len(tilted))
    one = origin.copy()
    one[ghost] = 3
    assert _checked_with_stereo(eq, ghost, every, one, 0.01, cfg) is None
    four = origin.copy()
    four[ghost] = np.arange(len(ghost)) % 4
    assert _checked_with_stereo(eq, ghost, every, four, 0.01, cfg) is not None


def test_lift_with_point_origin_drops_a_ghost_plane_of_one_view():
    pts, truth, views, masks, depths = _floor_and_wall_views()
    labels = instance_labels(pts, views, masks)
    rng = np.random.default_rng(2)
    # a wrong segment plane of view 0 only: a horizontal square floating at 1.2 m, in its own instance
    ghost = np.c_[rng.uniform(1, 2, 600), rng.uniform(1, 2, 600), np.full(600, 1.2)]
    glab = np.full((600, len(views)), -1, dtype=labels.dtype)
    glab[:, 0] = 7
    every, lab = np.r_[pts, ghost], np.r_[labels, glab]
    cfg = LiftConfig(min_area=0.1)
    assert len(lift_from_labels(every, views, lab, config=cfg).planes) == 3
    origin = np.r_[np.full(len(pts), -1), np.zeros(600, dtype=np.int64)]
    res = lift_from_labels(every, views, lab, config=cfg, point_origin=origin)
    assert len(res.planes) == 2 and all(abs(p.normal[2]) < 0.01 or abs(p.offset) < 0.01 for p in res.planes)


def test_a_patch_of_a_ball_is_no_plane_but_a_noisy_plane_is():
    from gsplane_train.lift import _bowl_ratio, _checked_with_stereo

    rng = np.random.default_rng(3)
    # SfM points on a ball of 30 cm radius, a 20 cm cap, with 2 mm noise: within 1 cm of a plane
    th, ph = rng.uniform(0, 2 * np.pi, 200), rng.uniform(0, np.arcsin(0.1 / 0.3), 200)
    cap = 0.3 * np.c_[np.sin(ph) * np.cos(th), np.sin(ph) * np.sin(th), np.cos(ph)] + rng.normal(0, 0.002, (200, 3))
    flat = np.c_[rng.uniform(-0.1, 0.1, (200, 2)), rng.normal(0, 0.002, 200)]
    up = np.array([0, 0, 1.0])
    assert _bowl_ratio(cap, up) > 2.5 and _bowl_ratio(flat, up) < 1.2
    cfg = LiftConfig(min_area=0.01, ransac_threshold=0.01)
    origin = np.full(200, -1)
    mem = np.arange(200)
    assert _checked_with_stereo(np.r_[up, -0.3], mem, cap, origin, 0.01, cfg) is None
    assert _checked_with_stereo(np.r_[up, 0.0], mem, flat, origin, 0.01, cfg) is not None
