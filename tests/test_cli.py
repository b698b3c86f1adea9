import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gsplane_cli.planemesh_cmd import main
from planemesh import load_mesh, read_planes, save_mesh, write_planes
from planemesh.synth import grid_plane, scene_planes

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample_room.ply"
SAMPLE_PLANES = REPO / "data" / "sample_room.planes.json"


@pytest.fixture
def inputs(tmp_path, small_scene):
    mesh = tmp_path / "in.ply"
    save_mesh(mesh, small_scene.vertices, small_scene.faces)
    planes = tmp_path / "planes.json"
    write_planes(scene_planes(small_scene), planes)
    return mesh, planes


def test_refine_writes_mesh_and_report(tmp_path, inputs, capsys):
    mesh, planes = inputs
    out, rep = tmp_path / "out.ply", tmp_path / "report.json"
    assert main(["refine", str(mesh), str(planes), "-o", str(out), "--report", str(rep)]) == 0
    text = capsys.readouterr().out
    assert "planar vertices" in text and "refined" in text
    res = load_mesh(out)
    assert len(res.vertices) < len(load_mesh(mesh).vertices)
    doc = json.loads(rep.read_text())
    assert doc["summary"]["vertices_after"] == len(res.vertices)
    assert doc["summary"]["patches_refined"] >= 6
    from planemesh.intersections import self_intersecting_faces

    counts = doc["summary"]["self_intersecting_faces"]
    m_in = load_mesh(mesh)
    assert counts["input"] == int(self_intersecting_faces(m_in.vertices, m_in.faces).sum())
    assert counts["output"] == int(self_intersecting_faces(res.vertices, res.faces).sum())


def test_quiet_prints_nothing(tmp_path, inputs, capsys):
    mesh, planes = inputs
    assert main(["refine", str(mesh), str(planes), "-o", str(tmp_path / "o.ply"), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == ""


def test_default_output_name(tmp_path, inputs):
    mesh, planes = inputs
    assert main(["refine", str(mesh), str(planes), "-q"]) == 0
    assert (tmp_path / "in_refined.ply").exists()


def test_options_reach_the_library(tmp_path, inputs):
    mesh, planes = inputs
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    assert main(["refine", str(mesh), str(planes), "-o", str(a), "-q", "--grid-spacing", "0"]) == 0
    assert (
        main(["refine", str(mesh), str(planes), "-o", str(b), "-q", "--grid-spacing", "0.08", "--voxel-size", "0.04"])
        == 0
    )
    assert len(load_mesh(a).vertices) < len(load_mesh(b).vertices)


def test_seam_and_crease_options_reach_the_library(tmp_path, inputs, monkeypatch):
    import planemesh

    seen = []
    real = planemesh.refine

    def spy(mesh, planes, *, config=None, run=None):
        seen.append(config)
        return real(mesh, planes, config=config, run=run)

    monkeypatch.setattr(planemesh, "refine", spy)
    mesh, planes = inputs
    assert main(["refine", str(mesh), str(planes), "-o", str(tmp_path / "a.ply"), "-q"]) == 0
    argv = [
        "refine",
        str(mesh),
        str(planes),
        "-o",
        str(tmp_path / "b.ply"),
        "-q",
        "--no-merge-seams",
        "--no-snap-creases",
    ]
    assert main(argv + ["--no-snap-flaps", "--no-concise-seams"]) == 0
    fields = ("merge_seams", "snap_creases", "snap_flaps", "concise_seams")
    assert [getattr(seen[0], k) for k in fields] == [True] * 4
    assert [getattr(seen[1], k) for k in fields] == [False] * 4
    # every switch is named after its field, both ways; the old names are gone
    for k in fields:
        flag = k.replace("_", "-")
        assert main(["refine", str(mesh), str(planes), "-o", str(tmp_path / f"{k}.ply"), "-q", f"--{flag}"]) == 0
        assert getattr(seen[-1], k) is True
    for old in ("--thin-seams", "--keep-borders", "--keep-seams", "--soft-creases", "--keep-flaps"):
        with pytest.raises(SystemExit) as exc:
            main(["refine", str(mesh), str(planes), "-o", str(tmp_path / "x.ply"), "-q", old])
        assert exc.value.code == 2


def _bad(capsys, argv, match, tmp_path):
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert match in err[0], err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == before, "an output file was written"


def test_refuses_to_overwrite_inputs(tmp_path, inputs, capsys):
    mesh, planes = inputs
    data = mesh.read_bytes()
    _bad(capsys, ["refine", str(mesh), str(planes), "-o", str(mesh)], "refusing to overwrite", tmp_path)
    _bad(
        capsys,
        ["refine", str(mesh), str(planes), "-o", str(tmp_path / "o.ply"), "--report", str(planes)],
        "refusing to overwrite",
        tmp_path,
    )
    assert mesh.read_bytes() == data


def test_malformed_ply(tmp_path, inputs, capsys):
    _, planes = inputs
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    _bad(capsys, ["refine", str(bad), str(planes), "-o", str(tmp_path / "o.ply")], "bad.ply", tmp_path)


def test_nan_mesh(tmp_path, inputs, capsys):
    _, planes = inputs
    bad = tmp_path / "nan.ply"
    bad.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n"
    )
    _bad(capsys, ["refine", str(bad), str(planes), "-o", str(tmp_path / "o.ply")], "nan.ply: vertices[1]", tmp_path)


def test_empty_mesh(tmp_path, inputs, capsys):
    _, planes = inputs
    bad = tmp_path / "empty.ply"
    bad.write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    )
    _bad(capsys, ["refine", str(bad), str(planes), "-o", str(tmp_path / "o.ply")], "empty.ply", tmp_path)


@pytest.mark.parametrize(
    "plane, match",
    [
        ({"id": 0, "normal": [0, 0], "offset": 0}, "planes[0].normal: expected 3 finite numbers, got [0, 0]"),
        ({"id": 0, "normal": [0, 0, 0], "offset": 0}, "planes[0].normal: zero-length"),
        ({"id": 0, "basis": [[0, 0, 0], [1, 1, 1], [2, 2, 2]]}, "planes[0].basis: basis points are collinear"),
    ],
)
def test_bad_planes(tmp_path, inputs, capsys, plane, match):
    mesh, _ = inputs
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "gsplane.planes", "version": 1, "planes": [plane]}))
    _bad(capsys, ["refine", str(mesh), str(bad), "-o", str(tmp_path / "o.ply")], f"bad.json: {match}", tmp_path)


def test_no_planes(tmp_path, inputs, capsys):
    mesh, _ = inputs
    empty = tmp_path / "none.json"
    empty.write_text(json.dumps({"format": "gsplane.planes", "version": 1, "planes": []}))
    _bad(capsys, ["refine", str(mesh), str(empty), "-o", str(tmp_path / "o.ply")], "lists no planes", tmp_path)


def test_bad_option_value(tmp_path, inputs, capsys):
    mesh, planes = inputs
    with pytest.raises(SystemExit) as exc:
        main(["refine", str(mesh), str(planes), "--voxel-size", "-1"])
    assert exc.value.code == 2


def test_plane_without_vertices_warns(tmp_path, capsys):
    v, f = grid_plane(6, 6, spacing=0.1)
    mesh = tmp_path / "sheet.obj"
    save_mesh(mesh, v, f)
    planes = tmp_path / "p.json"
    planes.write_text(
        json.dumps(
            {
                "format": "gsplane.planes",
                "version": 1,
                "planes": [{"id": 0, "normal": [0, 0, 1], "offset": 0}, {"id": 9, "normal": [1, 0, 0], "offset": 50}],
            }
        )
    )
    assert main(["refine", str(mesh), str(planes), "-o", str(tmp_path / "o.obj")]) == 0
    assert "no vertices assigned: [9]" in capsys.readouterr().err


def test_installed_entry_point_on_the_shipped_sample(tmp_path):
    out = tmp_path / "sample_refined.ply"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gsplane_cli.planemesh_cmd",
            "refine",
            str(SAMPLE),
            str(SAMPLE_PLANES),
            "-o",
            str(out),
            "-q",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    res = load_mesh(out)
    planes = read_planes(SAMPLE_PLANES)
    assert len(res.vertices) < 0.5 * len(load_mesh(SAMPLE).vertices)
    # the sample's colours-free output still carries every plane flat: count vertices on each plane
    on = np.abs(res.vertices @ planes.as_array()[:, :3].T + planes.as_array()[:, 3]) < 1e-9
    assert on.any(axis=0).all()


def test_png_preview(tmp_path, inputs):
    mesh, planes = inputs
    png = tmp_path / "preview.png"
    assert main(["refine", str(mesh), str(planes), "-o", str(tmp_path / "o.ply"), "-q", "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_detect_writes_planes(tmp_path, small_scene, capsys):
    mesh = tmp_path / "room.ply"
    save_mesh(mesh, small_scene.vertices, small_scene.faces)
    out = tmp_path / "found.json"
    assert main(["detect", str(mesh), "-o", str(out), "--up", "0", "0", "1", "--png", str(tmp_path / "p.png")]) == 0
    text = capsys.readouterr().out
    assert "floor" in text and "supportive" in text
    planes = read_planes(out)
    assert len(planes) >= 5 and any(p.supportive for p in planes)
    assert (tmp_path / "p.png").exists()


def test_detect_bad_up(tmp_path, inputs, capsys):
    mesh, _ = inputs
    _bad(capsys, ["detect", str(mesh), "-o", str(tmp_path / "x.json"), "--up", "0", "0", "0"], "--up", tmp_path)


def test_refine_without_planes_detects_first(tmp_path, inputs, capsys):
    mesh, _ = inputs
    out, saved = tmp_path / "o.ply", tmp_path / "detected.json"
    assert main(["refine", str(mesh), "-o", str(out), "--save-planes", str(saved)]) == 0
    assert "detected" in capsys.readouterr().out
    assert len(read_planes(saved)) >= 5
    assert len(load_mesh(out).vertices) < 0.5 * len(load_mesh(mesh).vertices)


def test_refine_without_planes_on_a_curved_mesh(tmp_path, capsys):
    t = np.linspace(0, np.pi, 60)
    z = np.linspace(0, 1.0, 30)
    tt, zz = np.meshgrid(t, z, indexing="ij")
    v = np.stack([0.3 * np.cos(tt).ravel(), 0.3 * np.sin(tt).ravel(), zz.ravel()], axis=1)
    _, f = grid_plane(59, 29)
    mesh = tmp_path / "tube.ply"
    save_mesh(mesh, v, f)
    _bad(capsys, ["refine", str(mesh), "-o", str(tmp_path / "o.ply")], "no planes detected", tmp_path)


def test_no_concise_seams_option_and_triangle_quality_in_the_report(tmp_path, inputs):
    mesh, planes = inputs
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    ra, rb = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["refine", str(mesh), str(planes), "-o", str(a), "--report", str(ra), "-q", "--no-concise-seams"]) == 0
    assert main(["refine", str(mesh), str(planes), "-o", str(b), "--report", str(rb), "-q"]) == 0
    sa, sb = json.loads(ra.read_text())["summary"], json.loads(rb.read_text())["summary"]
    assert sb["vertices_after"] == len(load_mesh(b).vertices) < sa["vertices_after"]
    for s in (sa, sb):
        assert s["refined_faces"] > 0 and 0 <= s["min_angle_p5_deg"] <= s["min_angle_median_deg"] <= 60
    c, rc = tmp_path / "c.ply", tmp_path / "c.json"
    args = ["refine", str(mesh), str(planes), "-o", str(c), "--report", str(rc), "-q"]
    assert main([*args, "--grid-grading", "1"]) == 0
    sc = json.loads(rc.read_text())["summary"]
    assert sc["min_angle_p5_deg"] > sb["min_angle_p5_deg"] and sc["min_angle_median_deg"] > sb["min_angle_median_deg"]
    with pytest.raises(SystemExit) as exc:
        main([*args, "--grid-grading", "-1"])
    assert exc.value.code == 2


def test_simplify_rest_option(tmp_path, inputs, capsys):
    pytest.importorskip("pymeshlab")
    mesh, planes = inputs
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    rb = tmp_path / "b.json"
    assert main(["refine", str(mesh), str(planes), "-o", str(a), "-q"]) == 0
    args = ["refine", str(mesh), str(planes), "-o", str(b), "-q", "--simplify-rest", "0.2"]
    assert main(args + ["--report", str(rb)]) == 0
    va, vb = len(load_mesh(a).vertices), len(load_mesh(b).vertices)
    assert vb < va and json.loads(rb.read_text())["summary"]["vertices_after"] == vb
    for bad in ("0", "1.5", "x"):
        with pytest.raises(SystemExit) as exc:
            main(["refine", str(mesh), str(planes), "-o", str(tmp_path / "c.ply"), "--simplify-rest", bad])
        assert exc.value.code == 2 and "--simplify-rest" in capsys.readouterr().err
    assert not (tmp_path / "c.ply").exists()
    _bad(
        capsys,
        ["refine", str(mesh), str(planes), "-o", str(tmp_path / "c.ply"), "--keep-open-borders"],
        "--keep-open-borders",
        tmp_path,
    )


def test_version_says_whether_the_compiled_kernels_are_in_use(capsys, monkeypatch):
    import planemesh.native as native

    assert main(["--version"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("planemesh ") and "compiled kernels:" in line
    assert ("in use" in line) == native.kernels_available()
    monkeypatch.setenv("PLANEMESH_NATIVE", "0")
    assert main(["--version"]) == 0
    assert "numpy path" in capsys.readouterr().out
