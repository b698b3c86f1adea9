"""``planemesh view``: the colour modes, the legend, the planes panel, object moves and export (no browser),
then the real thing: the server in headless Chromium (software WebGL), screenshot and DOM."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import planemesh
from planemesh.render import plane_colors
from planemesh.synth import room_scene
from planemesh.synth.sdf_scenes import scene_planes

pytest.importorskip("viser")

from planemesh.viewer import read_inputs, scene_of  # noqa: E402
from planemesh.viewer.layers import colours, display_mesh, legend, split_by_label  # noqa: E402
from planemesh.viewer.panel import plane_rows  # noqa: E402
from planemesh.viewer.server import export_glb, move_along  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SAMPLE, SAMPLE_PLANES = REPO / "data" / "sample_room.ply", REPO / "data" / "sample_room.planes.json"
CHROME = shutil.which("chromium-headless-shell")


@pytest.fixture(scope="module")
def refined(tmp_path_factory):
    """The sample room refined, with its report."""
    out = tmp_path_factory.mktemp("view")
    rc = planemesh_main(["refine", str(SAMPLE), str(SAMPLE_PLANES), "-o", str(out / "sample_room_refined.ply"),
                         "--report", str(out / "report.json"), "-q"])  # fmt: skip
    assert rc == 0
    return out / "sample_room_refined.ply", out / "report.json"


def planemesh_main(argv):
    from gsplane_cli.planemesh_cmd import main

    return main(argv)


def test_plane_colours_are_stable_and_the_legend_names_them(refined):
    mesh, _ = refined
    scene = read_inputs([SAMPLE, mesh], planes=SAMPLE_PLANES)
    assert [la.name for la in scene.layers] == ["sample_room.ply", "sample_room_refined.ply"]
    before, after = scene.layers
    # the refined mesh: its planar faces lie on their planes (flat), the input's are found by the assignment rule
    assert after.refined.mean() > 0.05 and not before.refined.any()
    assert (before.face_plane >= 0).mean() > 0.5
    _, labels, rgb = colours(after, "plane id")
    again = colours(after, "plane id")[2]
    assert rgb == again and np.array_equal(labels, after.face_plane)
    for k, c in rgb.items():
        assert c == tuple(int(x) for x in plane_colors(np.array([k]))[0])  # the PNG previews' colours
    entries = legend(scene.planes, [after.face_plane])
    assert [e[0] for e in entries] == [p.id for p in scene.planes]
    for pid, label, hexc in entries:
        k = [p.id for p in scene.planes].index(pid)
        assert hexc == "#{:02x}{:02x}{:02x}".format(*rgb[k]) and label == scene.planes[k].label
    # highlight: the chosen plane yellow, the others grey
    hl = colours(after, "plane id", highlight=2)[2]
    assert hl[2] == (255, 210, 0) and len({hl[k] for k in hl if k != 2}) == 1
    kind, vrgb = colours(after, "normals")
    assert kind == "vertices" and vrgb.shape == (len(after.vertices), 3) and vrgb.dtype == np.uint8
    kind, lab, rgb2 = colours(after, "refined vs kept")
    assert set(np.unique(lab)) <= {0, 1} and rgb2[1] != rgb2[0]


def test_the_planes_panel_rows_are_the_report(refined):
    mesh, report = refined
    scene = read_inputs([mesh], planes=SAMPLE_PLANES, report=report)
    rows = plane_rows(scene.planes, scene.report, scene.layers)
    rep = json.loads(report.read_text())
    assert [r["id"] for r in rows] == [p["id"] for p in rep["planes"]]
    for row, p in zip(rows, rep["planes"]):
        patches = [x for x in rep["patches"] if x["plane_id"] == p["id"]]
        assert row["vertices before"] == p["assigned_vertices"] and row["vertices after"] == p["vertices_after"]
        assert row["area before"] == pytest.approx(sum(x["area_before"] for x in patches))
        assert row["area after"] == pytest.approx(sum(x["area_after"] for x in patches))
        assert row["patches"] == f"{p['patches_refined']} / {p['patches_refined'] + p['patches_skipped']}"
    # without a report: the faces' areas on each plane, input first and refined last (the refined faces flat on
    # the floor: the patch less what the concise seams gave to the faces along the walls)
    bare = plane_rows(scene.planes, None, read_inputs([SAMPLE, mesh], planes=SAMPLE_PLANES).layers)
    floor = bare[0]
    assert floor["area before"] > 0 and floor["area after"] == pytest.approx(rows[0]["area after"], rel=0.05)


def test_display_decimation_keeps_labels_within_budget():
    sc = room_scene("room", voxel=0.03, seed=1)
    labels = np.arange(len(sc.faces)) % 7
    vid, f, kept = display_mesh(sc.vertices, sc.faces, len(sc.faces) // 4)
    assert len(f) <= len(sc.faces) // 4 and len(f) > len(sc.faces) // 20
    assert f.max() < len(vid) and np.all(f[:, 0] != f[:, 1])
    assert kept.max() < len(sc.faces)
    lab = labels[kept]
    parts = split_by_label(sc.vertices[vid], f, lab)
    assert sum(len(pf) for _, pf in parts.values()) == len(f)
    assert display_mesh(sc.vertices, sc.faces, len(sc.faces))[0] is None


def test_objects_move_as_move_object_and_the_export_never_overwrites(tmp_path):
    sc = room_scene("table", voxel=0.03, seed=0)
    result = planemesh.support_correct((sc.vertices, sc.faces), scene_planes(sc))
    scene = scene_of(result)
    objects = [la for la in scene.layers if la.group == "object"]
    assert objects
    for layer in objects[:2]:
        k = int(layer.name.split("_")[1])
        offset = np.array([0.05, -0.02, 0.3])
        moved = result.move_object(k, offset)
        want, _ = moved.object_mesh(k)
        got = layer.vertices + move_along(offset, layer.up)
        assert np.allclose(np.sort(got, axis=0), np.sort(want, axis=0), atol=1e-12)
        assert abs(move_along(offset, layer.up) @ layer.up) < 1e-12
    target = tmp_path / "scene_edited.glb"
    first = export_glb(scene.layers, {objects[0].name: np.array([0.1, 0, 0])}, {objects[-1].name}, target)
    second = export_glb(scene.layers, {}, set(), target)
    assert first == target and second == tmp_path / "scene_edited_2.glb"
    import trimesh

    nodes = set(trimesh.load(first, force="scene").graph.nodes_geometry)
    assert objects[0].name in nodes and objects[-1].name not in nodes and "rest" in nodes


def test_folders_and_bad_input(tmp_path, refined):
    sc = room_scene("table", voxel=0.03, seed=0)
    planemesh.save_mesh(tmp_path / "table.ply", sc.vertices, sc.faces)
    planemesh.write_planes(scene_planes(sc), tmp_path / "table.planes.json")
    rc = planemesh_main(["support-correct", str(tmp_path / "table.ply"), str(tmp_path / "table.planes.json"),
                         "-o", str(tmp_path / "sc"), "-q"])  # fmt: skip
    assert rc == 0
    scene = read_inputs([tmp_path / "sc"], planes=tmp_path / "table.planes.json")
    groups = {la.group for la in scene.layers}
    assert groups == {"plane", "object", "rest"} and scene.support_folder == tmp_path / "sc"
    assert all(la.up is not None for la in scene.layers if la.group == "object")
    # a fit folder: meshes, the Gaussians (those on a plane in its colour) and the cameras
    fit = tmp_path / "fit"
    fit.mkdir()
    shutil.copy(refined[0], fit / "mesh_refined.ply")
    shutil.copy(SAMPLE, fit / "mesh.ply")
    shutil.copy(SAMPLE_PLANES, fit / "planes.json")
    _write_gaussians(fit / "gaussians.ply", planemesh.read_planes(SAMPLE_PLANES))
    (fit / "fit.json").write_text(json.dumps({"dataset": str(REPO / "data" / "scenes" / "tiny_0")}))
    scene = read_inputs([fit])
    assert [la.name for la in scene.layers] == ["fit/mesh_refined.ply", "fit/mesh.ply"]
    (pc,) = scene.points
    floor = tuple(int(c) for c in plane_colors(np.array([0]))[0])
    assert (pc.colors[:50] == floor).all() and not (pc.colors[50:] == floor).all(axis=1).any()
    assert len(scene.cameras) > 0 and scene.cameras[0].image is not None
    # bad input: one line, exit 2, before a port is opened
    (tmp_path / "notes.txt").write_text("x")
    for argv, needle in [
        ([str(tmp_path / "missing.ply")], "no such file"),
        ([str(tmp_path / "notes.txt")], "not a mesh"),
        ([str(SAMPLE), "--planes", str(tmp_path / "notes.txt")], "notes.txt"),
        ([str(tmp_path)], "neither a support-correct folder"),
    ]:
        res = subprocess.run([sys.executable, "-m", "gsplane_cli.planemesh_cmd", "view", *argv, "--port", "0"],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        assert res.returncode == 2 and needle in res.stderr and res.stderr.count("\n") == 1, res.stderr


def _write_gaussians(path: Path, planes) -> None:
    """50 Gaussians on the floor plane, 50 off every plane, in the 3DGS layout."""
    rng = np.random.default_rng(0)
    on = np.c_[rng.uniform(0.5, 2.5, (50, 2)), np.zeros(50)]
    off = rng.uniform(0.3, 1.2, (50, 3)) + np.array([0.7, 0.6, 0.15])
    xyz = np.r_[on, off]
    floor = planes[0]
    assert np.allclose(on @ floor.normal + floor.offset, 0)
    cols = np.zeros((100, 17), dtype="<f4")
    cols[:, :3] = xyz
    cols[:, 6:9] = rng.normal(size=(100, 3))
    fields = "x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 opacity scale_0 scale_1 scale_2 rot_0 rot_1 rot_2 rot_3".split()
    head = "ply\nformat binary_little_endian 1.0\nelement vertex 100\n" + "".join(
        f"property float {n}\n" for n in fields
    )
    path.write_bytes((head + "end_header\n").encode() + cols.tobytes())


class _Server:
    """``planemesh view`` in its own process group on a free port; stopped and killed at the end."""

    def __init__(self, *args):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gsplane_cli.planemesh_cmd", "view", *map(str, args), "--port", "0"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        )  # fmt: skip
        self.t0 = time.monotonic()
        line = self.proc.stdout.readline()
        m = re.search(r"http://\S+:(\d+)", line)
        assert m, (line, self.proc.stderr.read() if self.proc.poll() is not None else "")
        self.url = f"http://127.0.0.1:{m.group(1)}"
        self.ready_s = time.monotonic() - self.t0

    def stop(self) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        return self.proc.returncode


def _chrome(url: str, *args, timeout: float = 120) -> subprocess.CompletedProcess:
    flags = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--window-size=1280,800",
             "--hide-scrollbars"]  # fmt: skip
    proc = subprocess.Popen([CHROME, *flags, *args, url], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, start_new_session=True)  # fmt: skip
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, "")


def test_the_browser_draws_both_meshes_and_lists_them(tmp_path, refined):
    from PIL import Image

    if CHROME is None:  # CI installs it (.ci/run): there a missing browser is a failure, not a skip
        assert not os.environ.get("CI"), "chromium-headless-shell is not installed"
        pytest.skip("chromium-headless-shell not installed (apt-get install chromium-headless-shell)")

    server = _Server(SAMPLE, refined[0], "--planes", SAMPLE_PLANES, "--report", refined[1])
    try:
        shot = tmp_path / "view.png"
        _chrome(server.url, f"--screenshot={shot}", "--virtual-time-budget=8000")
        dom = _chrome(server.url, "--dump-dom", "--virtual-time-budget=8000").stdout
    finally:
        assert server.stop() == 0  # Ctrl-C stops it cleanly
    for name in ("sample_room.ply", "sample_room_refined.ply", "wall_x0"):
        assert name in dom, name
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    h, w, _ = img.shape
    # the background: the commonest colour on the image's border (a corner may sit in a notice's shadow)
    edge = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
    colours, counts = np.unique(edge, axis=0, return_counts=True)
    bg = colours[counts.argmax()]
    assert (bg > 200).all(), f"background {bg} is not viser's light grey-white"
    canvas = img[h // 5 : h - h // 10, w // 6 : w - w // 3]  # the 3D view, clear of the notices and the panel
    drawn = (np.abs(canvas - bg).sum(axis=2) > 30).mean()
    assert drawn < 0.95, f"{drawn:.1%} of the view differs from the background: not a 3D view"
    assert drawn > 0.05, f"only {drawn:.1%} of the view is drawn"
