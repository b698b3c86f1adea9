import numpy as np
import pytest

from gsplane_cli.planemesh_cmd import main
from planemesh import Plane, PlaneSet, save_mesh, write_planes
from planemesh.metrics import (
    evaluate,
    face_plane_labels,
    mesh_quality,
    planar_metrics,
    planar_reference,
    planes_only_mesh,
    sample_labelled,
    scene_metrics,
    voxel_downsample,
)
from planemesh.synth import grid_plane


def _sheet(n=40, size=2.0):
    return grid_plane(n, n, spacing=size / n)


def test_voxel_downsample_means_per_voxel():
    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.01, 0.01], [0.5, 0.5, 0.5]])
    out = voxel_downsample(pts, 1.0)
    assert len(out) == 1 and np.allclose(out[0], pts.mean(axis=0))
    out = voxel_downsample(pts, 0.1)
    assert len(out) == 2 and np.allclose(np.sort(out[:, 0]), [0.02, 0.5])


def test_identical_meshes_are_perfect():
    v, f = _sheet()
    m = scene_metrics((v, f), (v, f))
    assert m["fscore@5cm"] == 1.0 and m["fscore@2cm"] == 1.0
    assert m["acc"] == pytest.approx(0, abs=1e-12) and m["comp"] == pytest.approx(0, abs=1e-12)


@pytest.mark.parametrize("shift", [0.01, 0.03, 0.08])
def test_shifted_copy_gives_the_shift(shift):
    v, f = _sheet()
    m = scene_metrics((v + [0, 0, shift], f), (v, f))
    # (float rounding can split a voxel layer, moving a voxel mean sideways by a hair)
    assert m["acc"] == pytest.approx(shift, rel=2e-3) and m["comp"] == pytest.approx(shift, rel=2e-3)
    assert m["fscore@5cm"] == (1.0 if shift < 0.05 else 0.0)
    assert m["fscore@2cm"] == (1.0 if shift < 0.02 else 0.0)


def test_vertices_sampling_matches_neuralrecon_protocol():
    v, f = _sheet()
    m = scene_metrics((v, f), (v + [0, 0, 0.01], f), sampling="vertices")
    assert m["acc"] == pytest.approx(0.01, rel=1e-6)
    with pytest.raises(ValueError, match="sampling"):
        scene_metrics((v, f), (v, f), sampling="nope")


def test_planar_metrics_match_and_offset():
    rng = np.random.default_rng(0)
    gt = rng.random((4000, 3)) * [2, 2, 0]
    gt_lab = (gt[:, 0] > 1).astype(np.int64)
    pred = gt + [0, 0, 0.01]
    pred_lab = 1 - gt_lab + 5  # other ids, same partition
    pm = planar_metrics(pred, pred_lab, gt, gt_lab, k=20)
    assert pm["n_gt_planes"] == 2
    assert pm["fidelity_cm"] == pytest.approx(1.0, rel=1e-6) and pm["accuracy_cm"] == pytest.approx(1.0, rel=1e-6)
    assert pm["chamfer_cm"] == pytest.approx(1.0, rel=1e-6)
    # top-k keeps the largest plane only
    assert planar_metrics(pred, pred_lab, gt, gt_lab, k=1)["n_gt_planes"] == 1


def test_mesh_quality_counts():
    v, f = grid_plane(2, 2)
    f2 = np.vstack([f, f[:1], [[0, 0, 1]]])  # duplicate face -> non-manifold edges; repeated index -> degenerate
    q = mesh_quality((v, f2))
    assert q["faces"] == 10 and q["degenerate_faces"] == 1 and q["non_manifold_edges"] >= 1
    assert mesh_quality((v, f))["open_edges"] == 8


def test_mesh_quality_planarity_with_planes():
    v, f = _sheet()
    noisy = v.copy()
    noisy[:, 2] = np.random.default_rng(0).normal(0, 0.002, len(v))
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    q = mesh_quality((noisy, f), planes=planes, tol=0.01)
    assert q["planar_vertices"] == len(v)
    assert q["planar_rms"] == pytest.approx(0.002, rel=0.1)
    assert mesh_quality((v, f), planes=planes)["normal_consistency"] == pytest.approx(1.0)


def test_planes_only_mesh_has_no_shared_vertices():
    v, f = _sheet(10, 1.0)
    v2 = v.copy()
    v2[:, [0, 2]] = v2[:, [2, 0]]  # the same sheet standing in x = 0 sharing the edge x=0,z=0... (y axis)
    vv = np.vstack([v, v2])
    ff = np.vstack([f, f + len(v)])
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0), Plane(id=1, normal=[1, 0, 0], offset=0)])
    lab = face_plane_labels(vv, ff, planes, tol=1e-9)
    assert (lab >= 0).all() and set(lab.tolist()) == {0, 1}
    ov, of, oc, ol = planes_only_mesh(vv, ff, lab)
    for k in (0, 1):
        used_k = np.unique(of[ol == k])
        used_o = np.unique(of[ol != k])
        assert not np.intersect1d(used_k, used_o).size
        assert len({tuple(c) for c in oc[used_k]}) == 1
    assert tuple(oc[of[ol == 0][0, 0]]) != tuple(oc[of[ol == 1][0, 0]])


def test_evaluate_refined_is_flatter(small_scene):
    from planemesh import refine
    from planemesh.synth import scene_planes

    planes = scene_planes(small_scene)
    res = refine((small_scene.vertices, small_scene.faces), planes)
    gt_planes = PlaneSet([Plane(id=p.id, normal=p.normal, offset=p.offset) for p in planes])
    gt = (small_scene.clean_vertices, small_scene.faces)
    after = evaluate((res.vertices, res.faces), gt, gt_planes=gt_planes, pred_planes=planes)
    before = evaluate((small_scene.vertices, small_scene.faces), gt, gt_planes=gt_planes, pred_planes=planes)
    assert after["quality"]["pred"]["planar_rms"] < 0.3 * before["quality"]["pred"]["planar_rms"]
    assert after["quality"]["pred"]["normal_consistency"] > 0.995
    assert after["scene"]["fscore@5cm"] > 0.99
    assert after["planar"]["k20"]["chamfer_cm"] < 2.0


def test_sample_labelled_skips_unlabelled():
    v, f = _sheet(4, 1.0)
    lab = np.full(len(f), -1)
    lab[:4] = 3
    pts, pl = sample_labelled(v, f, lab, 1000)
    assert set(pl.tolist()) == {3} and len(pts) > 50


def test_cli_evaluate_and_export(tmp_path, capsys):
    v, f = _sheet(20, 1.0)
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    save_mesh(a, v + [0, 0, 0.01], f)
    save_mesh(b, v, f)
    planes = tmp_path / "p.json"
    write_planes(PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)]), planes)
    pred_planes = tmp_path / "pp.json"
    write_planes(PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=-0.01)]), pred_planes)
    out = tmp_path / "m.json"
    argv = [
        "evaluate",
        str(a),
        str(b),
        "--gt-planes",
        str(planes),
        "--pred-planes",
        str(pred_planes),
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "F 1.000" in text and "planar k20" in text
    import json

    doc = json.loads(out.read_text())
    # random samples on both sides: GT->pred distances are the 1 cm offset plus a little lateral slack
    assert doc["planar"]["k20"]["fidelity_cm"] == pytest.approx(1.0, rel=0.1)
    po = tmp_path / "po.ply"
    assert main(["export-planes", str(b), str(planes), "-o", str(po), "-q"]) == 0
    assert po.exists()
    assert main(["export-planes", str(a), str(planes), "-o", str(tmp_path / "none.ply"), "-q"]) == 2


def test_area_weighted_planar_rms_ignores_vertex_density():
    v, f = _sheet(10, 1.0)
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)])
    ref = planar_reference(v, f, np.zeros(len(f), int), planes, margin=0.0)
    q = mesh_quality((v + [0, 0, 0.003], f), gt_planar=ref)
    assert q["planar_rms"] == pytest.approx(0.003) and q["planar_rms_area"] == pytest.approx(0.003)
    # one noisy vertex in a dense sheet weighs little by area, much by vertex count in a sparse one
    dense_v, dense_f = _sheet(40, 1.0)
    bumped = dense_v.copy()
    bumped[0, 2] = 0.005
    qd = mesh_quality((bumped, dense_f), gt_planar=ref)
    assert qd["planar_rms_area"] < qd["planar_rms"] * 2


def test_planar_reference_margin_holds_on_a_small_dense_mesh():
    # a 20 cm floor meeting a wall, 2 mm triangles: the densely sampled neighbourhood must not shrink
    # the margin (the k nearest samples of a small mesh all lie well inside it)
    fv, ff = grid_plane(100, 100, spacing=0.002)
    wv = np.c_[np.zeros(len(fv)), fv[:, 1], fv[:, 0]]  # the same grid turned into the plane x = 0
    v = np.vstack([fv, wv])
    f = np.vstack([ff, ff + len(fv)])
    labels = np.r_[np.zeros(len(ff), int), np.ones(len(ff), int)]
    planes = PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0), Plane(id=1, normal=[1, 0, 0], offset=0)])
    pts, lab, _ = planar_reference(v, f, labels, planes, n_samples=20_000, margin=0.02)
    assert len(pts) > 1000
    floor, wall = pts[lab == 0], pts[lab == 1]
    assert floor[:, 0].min() >= 0.02 * 0.75  # within a quarter of the margin (thinned samples)
    assert wall[:, 2].min() >= 0.02 * 0.75
    assert floor[:, 0].min() < 0.025  # and not much more than asked for
