"""RGB-only captures: plane-sweep stereo depth, priors without depth or normals, scale-free defaults,
COLMAP 4 models and ``gsplane-train colmap`` on real photographs."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from checks import gt_planes_found

from gsplane_cli.gsplane_train_cmd import main as train_main
from gsplane_train.data import load_dataset, scene_depth
from gsplane_train.lift import LiftConfig
from gsplane_train.masks import PriorsConfig
from gsplane_train.priors import compute_priors
from gsplane_train.stereo import StereoConfig, select_sources, stereo_maps
from planemesh.planes import read_planes

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "data" / "scenes" / "tiny_0"
HERZJESU = ROOT.parent / "shared" / "data" / "real" / "herzjesu_p8"


@pytest.fixture(scope="module")
def rgb_only(tmp_path_factory) -> Path:
    """The shipped tiny scene as an ordinary COLMAP run leaves it: images and the sparse model only."""
    out = tmp_path_factory.mktemp("rgb") / "tiny_rgb"
    shutil.copytree(TINY / "images", out / "images")
    shutil.copytree(TINY / "sparse", out / "sparse")
    return out


def test_stereo_depth_agrees_with_the_true_depth():
    ds = load_dataset(TINY)  # it has true depth maps: the stereo must not look at them
    views = [0, 12]
    maps = stereo_maps(ds, views=views)
    for k in views:
        est, gt = maps.depth[k], ds.depth(k)
        both = (est > 0) & (gt > 0)
        assert both.mean() > 0.15, f"view {k}: stereo depth on only {both.mean():.0%} of the pixels"
        rel = np.abs(est[both] - gt[both]) / gt[both]
        assert np.median(rel) < 0.02
        assert (rel > 0.1).mean() < 0.1  # few gross outliers survive the consistency check
        assert len(maps.sources[k]) == StereoConfig().n_sources and k not in maps.sources[k]
    assert not maps.depth[5].any()  # views not asked for stay empty


def test_source_views_share_points_with_parallax():
    ds = load_dataset(TINY)
    src = select_sources(ds.views, ds.points, 0, 3)
    assert len(src) == 3 and 0 not in src
    c0 = ds.views[0].centre
    for s in src:  # a useful baseline: neither the same centre nor the far side of the room
        assert 0.05 < np.linalg.norm(ds.views[s].centre - c0) < 3.0


def test_priors_on_rgb_only_data_find_the_big_planes(rgb_only, tmp_path):
    ds = load_dataset(rgb_only)
    assert all(v.depth_path is None and v.normal_path is None for v in ds.views)
    out = tmp_path / "priors"
    assert train_main(["priors", str(rgb_only), "-o", str(out), "-q", "--no-overlays"]) == 0
    report = json.loads((out / "priors.json").read_text())
    assert {s["normals"] for s in report["per_view"]} == {"stereo"}
    assert not (rgb_only / "depths").exists()  # nothing written into the dataset
    planes = read_planes(out / "planes.json")
    gt = read_planes(TINY / "gt_planes.json")
    gt_lab = np.load(TINY / "points_plane.npy")
    big = [p for p in gt if (gt_lab == p.id).sum() >= 400]  # walls, floor, ceiling
    found = gt_planes_found(big, gt_lab, ds.points, planes)
    assert len(big) >= 4 and found >= 0.8 * len(big), f"{found} of {len(big)} big GT planes found"
    for q in planes:  # no plane made of points off every GT plane
        assert np.median(np.abs(q.points @ q.normal + q.offset)) < 0.02
    # the planes also hold points of the views' planar pixels (stereo), beyond the labelled SfM points
    assert sum(len(q.points) for q in planes) > report["labelled_points"]


def test_a_scaled_copy_gives_the_same_planes(rgb_only):
    ds = load_dataset(rgb_only)
    k = 37.0  # an SfM model in some unit: same photos, every length times k
    scaled = replace(ds, views=[replace(v, t=v.t * k) for v in ds.views], points=ds.points * k)
    assert scene_depth(scaled.points, scaled.views) == pytest.approx(k * scene_depth(ds.points, ds.views))
    fast = StereoConfig(n_depths=32)  # the property does not need the default's precision
    a, b = compute_priors(ds, stereo=fast), compute_priors(scaled, stereo=fast)
    assert len(a.lift.planes) == len(b.lift.planes) >= 4
    for p, q in zip(a.lift.planes, b.lift.planes):
        assert float(p.normal @ q.normal) > np.cos(np.radians(0.5))
        assert q.offset == pytest.approx(k * p.offset, rel=0.02, abs=1e-3 * k)
    assert np.array_equal(a.lift.point_labels, b.lift.point_labels)


def _ulps(x: np.ndarray, rng, n: int = 4) -> np.ndarray:
    """``x`` with every value moved by up to ``n`` ulps (what another CPU's BLAS or SIMD width gives)."""
    return x + rng.integers(-n, n + 1, x.shape) * np.spacing(x)


def _same_planes(a, b):
    assert len(a.lift.planes) == len(b.lift.planes) >= 4
    for p, q in zip(a.lift.planes, b.lift.planes):
        assert float(p.normal @ q.normal) > 1 - 1e-9 and abs(p.offset - q.offset) < 1e-9 * (1 + abs(p.offset))
        assert len(p.points) == len(q.points)
    assert np.array_equal(a.lift.point_labels, b.lift.point_labels)


def test_points_and_poses_a_few_ulps_off_give_the_same_planes(rgb_only):
    """Every decision of the priors and the lifting (segment borders, proposals, masks, the graph, Leiden,
    RANSAC) is the same when the model's points and poses differ in their last bits."""
    ds = load_dataset(rgb_only)
    rng = np.random.default_rng(11)
    moved = replace(ds, views=[replace(v, R=_ulps(v.R, rng), t=_ulps(v.t, rng)) for v in ds.views])
    moved = replace(moved, points=_ulps(ds.points, rng))
    assert not np.array_equal(moved.points, ds.points)
    fast = StereoConfig(n_depths=32)
    _same_planes(compute_priors(ds, stereo=fast), compute_priors(moved, stereo=fast))


def test_a_float_image_a_few_ulps_off_reads_as_the_same_pixels(rgb_only, monkeypatch):
    """A float image of k/255 levels (as a float TIFF or an array holds it) goes to the same 8-bit pixels
    however its last bits fall (truncation would turn k - 1 ulp into k - 1)."""
    import gsplane_train.data as data

    ds = load_dataset(rgb_only)
    ref = ds.image(0)
    rng = np.random.default_rng(2)
    levels = ref.astype(np.float64) / 255.0
    for off in (_ulps(levels, rng), levels - np.spacing(levels), levels + np.spacing(levels)):
        monkeypatch.setattr(data, "read_image", lambda path, off=off: off)
        np.testing.assert_array_equal(ds.image(0), ref)


def test_segments_of_a_normal_map_a_few_ulps_off_are_the_same():
    """The graph-based segmentation sorts and thresholds its edge weights: a normal map whose values moved
    by a few ulps (a plane fit on another CPU) gives the same segments."""
    from gsplane_train.segments import segment_labels

    rng = np.random.default_rng(5)
    h, w = 60, 80
    # piecewise-constant normals, as per-segment plane fits give them: many edges of exactly equal weight,
    # whose order a last-bit difference decides
    n = np.zeros((h, w, 3))
    for y, x in rng.integers(0, [h, w], size=(12, 2)):
        d = rng.normal(size=3)
        n[y:, x:] = d / np.linalg.norm(d)
    img = (n + 1.0) * 127.5
    ref = segment_labels(img, 200.0)
    assert len(np.unique(ref)) > 3
    for _ in range(5):
        np.testing.assert_array_equal(segment_labels(_ulps(img, rng, 8), 200.0), ref)


def test_scene_relative_defaults_resolve_to_the_old_metric_values_at_two_metres():
    p = PriorsConfig().at_scale(2.0)
    assert p.offset_tol == pytest.approx(0.02) and p.depth_noise == pytest.approx(0.002)
    q = LiftConfig().at_scale(2.0)
    assert q.occlusion_tol == pytest.approx(0.03) and q.min_area == pytest.approx(0.05)
    assert LiftConfig(min_area=0.2).at_scale(100.0).min_area == 0.2  # given values are kept


def _umeyama(src: np.ndarray, dst: np.ndarray):
    """Similarity ``dst ~ s R src + t`` (least squares)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.eye(3)
    d[2, 2] = np.sign(np.linalg.det(u @ vt))
    r = u @ d @ vt
    s = np.trace(np.diag(sig) @ d) / (a**2).sum(axis=1).mean()
    return s, r, mu_d - s * r @ mu_s


def _gt_centres() -> dict[str, np.ndarray]:
    out = {}
    for f in sorted((HERZJESU / "gt_dense_cameras").glob("*.camera")):
        rows = [list(map(float, line.split())) for line in f.read_text().split("\n") if line.strip()]
        out[f.name.replace(".camera", "")] = np.array(rows[7])  # K (3 rows), 0 0 0, R (3 rows), centre
    return out


@pytest.mark.slow
def test_colmap_on_real_photos_registers_all_and_matches_the_ground_truth(tmp_path):
    pytest.importorskip("pycolmap")
    if not HERZJESU.exists():
        pytest.skip("real photos not available")
    data = tmp_path / "hj"
    assert train_main(["colmap", str(HERZJESU / "images"), "-o", str(data), "-q", "--max-size", "640"]) == 0
    ds = load_dataset(data)
    assert len(ds) == 8 and len(ds.points) > 1000
    assert max(ds.views[0].camera.width, ds.views[0].camera.height) <= 640
    gt = _gt_centres()
    est = np.array([v.centre for v in ds.views])
    ref = np.array([gt[v.name] for v in ds.views])
    s, r, t = _umeyama(est, ref)
    err = np.linalg.norm((s * est @ r.T + t) - ref, axis=1)
    spread = np.linalg.norm(ref - ref.mean(0), axis=1).max()
    assert err.max() < 0.02 * spread, f"camera centres off by {err.max():.3f} m after alignment"
    # photos to planes: RGB only, stereo depth; the facade and the ground are big planes
    out = tmp_path / "priors"
    assert train_main(["priors", str(data), "-o", str(out), "-q", "--no-overlays"]) == 0
    planes = read_planes(out / "planes.json")
    assert len(planes) >= 2
    # the refused cases: not enough photos, an output that already holds a dataset
    few = tmp_path / "two"
    few.mkdir()
    for name in ("0000.jpg", "0001.jpg"):
        shutil.copy(HERZJESU / "images" / name, few / name)
    assert train_main(["colmap", str(few), "-o", str(tmp_path / "x"), "-q"]) == 2
    assert not (tmp_path / "x").exists()
    assert train_main(["colmap", str(HERZJESU / "images"), "-o", str(data), "-q"]) == 2


@pytest.mark.parametrize("kind", ["text", "binary"])
def test_colmap_4_models_with_rigs_and_frames_read_like_the_classic_text_model(rgb_only, tmp_path, kind):
    """pycolmap 4 writes rigs and frames beside cameras, images and points3D, in text or binary: the
    same views (names, poses, intrinsics) and points as the classic three-file text model."""
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction(str(rgb_only / "sparse" / "0"))
    out = tmp_path / "c4"
    (out / "sparse" / "0").mkdir(parents=True)
    shutil.copytree(rgb_only / "images", out / "images")
    getattr(rec, "write_text" if kind == "text" else "write_binary")(str(out / "sparse" / "0"))
    written = {p.stem for p in (out / "sparse" / "0").iterdir()}
    assert {"rigs", "frames"} <= written, written
    a, b = load_dataset(rgb_only), load_dataset(out)
    assert [v.name for v in a.views] == [v.name for v in b.views]
    for va, vb in zip(a.views, b.views):
        assert np.allclose(va.R, vb.R, atol=1e-9) and np.allclose(va.t, vb.t, atol=1e-9)
        assert (va.camera.width, va.camera.height) == (vb.camera.width, vb.camera.height)
        assert np.allclose([va.camera.fx, va.camera.cx], [vb.camera.fx, vb.camera.cx])
    assert np.allclose(np.sort(a.points, axis=0), np.sort(b.points, axis=0), atol=1e-9)


def test_transforms_json_without_depth_takes_the_rgb_only_path(tmp_path):
    """A nerfstudio-style capture: poses in transforms.json, sparse points in a PLY, no depth or normals."""
    import trimesh

    ds = load_dataset(TINY)
    root = tmp_path / "tj"
    shutil.copytree(TINY / "images", root / "images")
    frames = []
    for v in ds.views:
        c2w = np.eye(4)
        c2w[:3, :3] = v.R.T @ np.diag([1.0, -1.0, -1.0])  # OpenCV -> OpenGL camera axes
        c2w[:3, 3] = v.centre
        frames.append({"file_path": f"images/{v.name}", "transform_matrix": c2w.tolist()})
    c = ds.views[0].camera
    trimesh.PointCloud(ds.points).export(root / "sparse_pc.ply")
    doc = {"fl_x": c.fx, "fl_y": c.fy, "cx": c.cx, "cy": c.cy, "w": c.width, "h": c.height, "frames": frames}
    doc["ply_file_path"] = "sparse_pc.ply"
    (root / "transforms.json").write_text(json.dumps(doc))
    t = load_dataset(root)
    assert t.source == "transforms" and all(v.depth_path is None and v.normal_path is None for v in t.views)
    out = tmp_path / "priors"
    assert train_main(["priors", str(root), "-o", str(out), "-q", "--no-overlays"]) == 0
    report = json.loads((out / "priors.json").read_text())
    assert {s["normals"] for s in report["per_view"]} == {"stereo"}
    gt = read_planes(TINY / "gt_planes.json")
    gt_lab = np.load(TINY / "points_plane.npy")
    big = [p for p in gt if (gt_lab == p.id).sum() >= 400]
    found = gt_planes_found(big, gt_lab, t.points, read_planes(out / "planes.json"))
    assert found >= 0.8 * len(big), f"{found} of {len(big)} big GT planes found"
    # without the points there is nothing to choose stereo sources or a depth range from: a clear error
    doc.pop("ply_file_path")
    (root / "transforms.json").write_text(json.dumps(doc))
    assert train_main(["priors", str(root), "-o", str(tmp_path / "p2"), "-q"]) == 2


def test_fit_on_rgb_only_data_trains_with_the_stereo_depth(rgb_only, tmp_path):
    pytest.importorskip("open3d")
    out = tmp_path / "fit"
    assert train_main(["fit", str(rgb_only), "-o", str(out), "--preset", "smoke", "-q", "--no-refine"]) == 0
    ds = load_dataset(rgb_only)
    depths = sorted((out / "priors" / "depths").glob("*.npy"))
    assert len(depths) == len(ds)
    d = np.load(depths[0])
    assert d.shape == (ds.views[0].camera.height, ds.views[0].camera.width) and (d > 0).mean() > 0.1
    rep = json.loads((out / "fit.json").read_text())
    assert any("stereo depth" in n for n in rep["notes"])
    assert not (rgb_only / "depths").exists()  # nothing written into the dataset
