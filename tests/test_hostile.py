"""Hostile and malformed input: no code runs, no input is lost, nothing outside is read, nothing hangs,
no partial file is left.  Where the promise is about exit codes, stderr and files left behind, the
command line runs in a subprocess."""

from __future__ import annotations

import json
import os
import pickle
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planemesh import InvalidMeshError, Plane, PlaneSet, PlanesSchemaError, load_mesh, read_planes, save_mesh
from planemesh.synth import grid_plane

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample_room.ply"
SAMPLE_PLANES = REPO / "data" / "sample_room.planes.json"
TINY = REPO / "data" / "scenes" / "tiny_0"


def cli(*args, tool="planemesh", timeout=120, cwd=None):
    """Run a command line in a subprocess: ``(exit code, stdout, stderr lines)``."""
    module = "gsplane_cli.planemesh_cmd" if tool == "planemesh" else "gsplane_cli.gsplane_train_cmd"
    proc = subprocess.run(
        [sys.executable, "-m", module, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd or REPO,
    )
    return proc.returncode, proc.stdout, [ln for ln in proc.stderr.splitlines() if ln.strip()]


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def refused(rc, err, match=None):
    assert rc == 2, (rc, err)
    assert len(err) == 1, err
    if match:
        assert match in err[0], err[0]


@pytest.fixture
def sheet(tmp_path):
    v, f = grid_plane(12, 12, spacing=0.05)
    v = v + np.random.default_rng(0).normal(0, 1e-3, v.shape) * [0, 0, 1]
    mesh = tmp_path / "sheet.ply"
    save_mesh(mesh, v, f)
    doc = {"format": "gsplane.planes", "version": 1, "planes": [{"id": 0, "normal": [0, 0, 1], "offset": 0.0}]}
    planes = tmp_path / "sheet.planes.json"
    planes.write_text(json.dumps(doc))
    return mesh, planes, doc


# ---------------------------------------------------------------------------------------- security
class _Payload:
    def __reduce__(self):
        return (os.system, ("touch PWNED",))


def test_crafted_checkpoint_runs_no_code(tmp_path):
    torch = pytest.importorskip("torch")
    from gsplane_train.errors import CheckpointError
    from gsplane_train.train import read_checkpoint

    path = tmp_path / "checkpoint.pt"
    torch.save({"model": _Payload(), "optimizer": {}}, path)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with pytest.raises(CheckpointError, match="checkpoint.pt"):
            read_checkpoint(path)
    finally:
        os.chdir(cwd)
    assert not (tmp_path / "PWNED").exists()
    path.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError):
        read_checkpoint(path)


def test_fit_resume_with_a_crafted_checkpoint_is_refused_before_any_work(tmp_path):
    torch = pytest.importorskip("torch")
    out = tmp_path / "fit"
    out.mkdir()
    torch.save({"model": _Payload(), "optimizer": {}}, out / "checkpoint.pt")
    rc, _, err = cli("fit", TINY, "-o", out, "--preset", "smoke", "--resume", "-q", tool="train", cwd=tmp_path)
    refused(rc, err, "checkpoint.pt")
    assert not (tmp_path / "PWNED").exists()
    assert listing(out) == ["checkpoint.pt"]


def test_priors_keep_files_they_did_not_write_and_refuse_inputs_inside_out(tmp_path):
    pytest.importorskip("igraph")
    out = tmp_path / "priors"
    (out / "overlays").mkdir(parents=True)
    (out / "overlays" / "mine.png").write_bytes(b"user file")
    rc, _, err = cli("priors", TINY, "-o", out, "-q", "--no-overlays", tool="train")
    assert rc == 0, err
    assert (out / "overlays" / "mine.png").read_bytes() == b"user file"
    assert (out / "planes.json").is_file()
    rc, _, err = cli("priors", TINY, "-o", TINY, "-q", tool="train")
    refused(rc, err, "dataset")
    masks = tmp_path / "masks"
    masks.mkdir()
    rc, _, err = cli("priors", TINY, "-o", tmp_path, "--masks", masks, "-q", tool="train")
    refused(rc, err, "--masks")


@pytest.mark.parametrize("name", ["/etc/passwd", "../outside.npz", "fifo"])
def test_points_file_stays_in_the_json_folder_and_is_a_regular_file(tmp_path, sheet, name):
    mesh, planes, doc = sheet
    (tmp_path.parent / "outside.npz").write_bytes(b"")
    os.mkfifo(tmp_path / "fifo")
    doc["planes"][0].update(points_file=name, points_key="plane_0")
    planes.write_text(json.dumps(doc))
    rc, _, err = cli("refine", mesh, planes, "-o", tmp_path / "out.ply", "-q", timeout=60)
    refused(rc, err, "points_file")
    assert not (tmp_path / "out.ply").exists()


def test_outputs_onto_special_files_are_refused(tmp_path, sheet):
    mesh, planes, _ = sheet
    fifo = tmp_path / "report.fifo"
    os.mkfifo(fifo)
    rc, _, err = cli("refine", mesh, planes, "-o", tmp_path / "out.ply", "--report", fifo, "-q")
    refused(rc, err, "report.fifo")
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    assert not (tmp_path / "out.ply").exists()


def test_budgets_refuse_work_before_it_starts(tmp_path, sheet):
    mesh, planes, doc = sheet
    np.savez_compressed(tmp_path / "bomb.npz", plane_0=np.zeros((20_000_000, 3)))
    assert (tmp_path / "bomb.npz").stat().st_size < 2_000_000
    doc["planes"][0].update(points_file="bomb.npz", points_key="plane_0")
    bomb = tmp_path / "bomb.json"
    bomb.write_text(json.dumps(doc))
    env_cap = {"PLANEMESH_MAX_POINTS": "1000000"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gsplane_cli.planemesh_cmd",
            "refine",
            str(mesh),
            str(bomb),
            "-o",
            str(tmp_path / "o.ply"),
        ],
        capture_output=True,
        text=True,
        env={**os.environ, **env_cap},
        timeout=60,
    )
    refused(proc.returncode, proc.stderr.splitlines(), "PLANEMESH_MAX_POINTS")
    rc, _, err = cli("refine", mesh, planes, "-o", tmp_path / "o.ply", "--grid-spacing", "0.00001", "-q")
    refused(rc, err, "PLANEMESH_MAX_GRID_POINTS")
    v, f = load_mesh(mesh).vertices, load_mesh(mesh).faces
    big = tmp_path / "millimetres.ply"
    save_mesh(big, v * 1e5, f)
    rc, _, err = cli("evaluate", big, big, "-q")
    refused(rc, err, "PLANEMESH_MAX_SAMPLES")


# ---------------------------------------------------------------------------------------- promises
def test_two_outputs_on_one_path_are_refused(tmp_path, sheet):
    mesh, planes, _ = sheet
    out = tmp_path / "out.ply"
    before = listing(tmp_path)
    for extra in (["--report", out], ["--png", tmp_path / "r.json", "--report", tmp_path / "r.json"]):
        rc, _, err = cli("refine", mesh, planes, "-o", out, *extra, "-q")
        refused(rc, err, "two outputs")
        assert listing(tmp_path) == before


def test_detect_does_not_overwrite_an_existing_default_output(tmp_path):
    mesh = tmp_path / "sample_room.ply"
    mesh.write_bytes(SAMPLE.read_bytes())
    shipped = tmp_path / "sample_room.planes.json"
    shipped.write_bytes(SAMPLE_PLANES.read_bytes())
    rc, _, err = cli("detect", mesh, "-q")
    refused(rc, err, "exists")
    assert shipped.read_bytes() == SAMPLE_PLANES.read_bytes()


def test_a_failing_run_leaves_nothing(tmp_path, sheet):
    mesh, planes, _ = sheet
    blocker = tmp_path / "file"
    blocker.write_text("")
    before = listing(tmp_path)
    # the picture's folder is a file: the PNG fails after the mesh is done
    rc, _, err = cli("refine", mesh, planes, "-o", tmp_path / "out.ply", "--png", blocker / "p.png", "-q")
    assert rc == 2 and len(err) == 1, err
    assert listing(tmp_path) == before
    # a strict run that fails after detection leaves no --save-planes file
    v, f = grid_plane(10, 10, spacing=0.05)
    curled = tmp_path / "c.ply"
    save_mesh(curled, v, f)
    before = listing(tmp_path)
    rc, _, err = cli(
        "refine", curled, "-o", tmp_path / "c_out.ply", "--save-planes", tmp_path / "found.json", "--grid-spacing",
        "1e-9", "-q",
    )  # fmt: skip
    assert rc == 2 and len(err) == 1, err
    assert listing(tmp_path) == before


def test_fit_refuses_bad_options_before_creating_anything(tmp_path):
    pytest.importorskip("torch")
    out = tmp_path / "fit"
    for extra, match in (
        (["--device", "banana"], "--device"),
        (["--priors", tmp_path / "nowhere"], "--priors"),
        (["--depth-weight", "nan"], "--depth-weight"),
        (["--iterations", "0"], "--iterations"),
        (["--resume"], "--resume"),
    ):
        rc, _, err = cli("fit", TINY, "-o", out, "--preset", "smoke", *extra, "-q", tool="train")
        refused(rc, err, match)
        assert not out.exists()


def _ply_ascii(vertex_count: int, body: str) -> str:
    return (
        f"ply\nformat ascii 1.0\nelement vertex {vertex_count}\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n" + body
    )


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("count.ply", _ply_ascii(4, "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"), "count"),
        ("frac.ply", _ply_ascii(3, "0 0 0\n1 0 0\n0 1 0\n3 0.5 1 2\n"), "integers"),
        ("zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "index 0"),
        ("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "out of range"),
        ("short.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "declared"),
    ],
)
def test_malformed_meshes_are_refused(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(InvalidMeshError, match=match):
        load_mesh(path)


def test_gltf_output_is_a_real_file(tmp_path):
    v, f = grid_plane(3, 3)
    save_mesh(tmp_path / "m.gltf", v, f)
    back = load_mesh(tmp_path / "m.gltf")
    assert (tmp_path / "m.gltf").stat().st_size > 100
    assert np.array_equal(back.vertices, v) and len(back.faces) == len(f)


def test_degenerate_and_mistyped_planes(tmp_path):
    huge = Plane(id=0, normal=[1e308] * 3, offset=1.0)
    assert np.allclose(np.linalg.norm(huge.normal), 1.0) and np.isfinite(huge.offset)
    doc = {"format": "gsplane.planes", "version": 1, "planes": [{"id": 0, "normal": ["0", "0", "1"], "offset": 0}]}
    path = tmp_path / "p.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanesSchemaError, match=r"planes\[0\]\.normal"):
        read_planes(path)
    for kw in ({"id": "x"}, {"id": 10**30}, {"id": True}, {"supportive": "no"}, {"label": 3}, {"offset": "1"}):
        with pytest.raises(PlanesSchemaError):
            Plane(**{"id": 0, "normal": [0, 0, 1], "offset": 0.0, **kw})
    with pytest.raises(InvalidMeshError, match="vertices"):
        save_mesh(tmp_path / "m.ply", np.zeros((4, 2)), np.array([[0, 1, 2]]))


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda d: np.savez(d / "obj.npz", plane_0=np.array([object()], dtype=object)), "points_file"),
        (lambda d: None, "id"),
        (lambda d: None, "nested"),
    ],
)
def test_bad_planes_files_exit_2_not_1(tmp_path, sheet, make, match):
    mesh, planes, doc = sheet
    make(tmp_path)
    if match == "points_file":
        doc["planes"][0].update(points_file="obj.npz", points_key="plane_0")
        planes.write_text(json.dumps(doc))
    elif match == "id":
        doc["planes"][0]["id"] = 10**30
        planes.write_text(json.dumps(doc))
    else:
        planes.write_text("[" * 100_000 + "]" * 100_000)
    rc, _, err = cli("refine", mesh, planes, "-o", tmp_path / "o.ply", "-q")
    refused(rc, err, match)


def test_output_in_an_unwritable_folder_names_the_target(tmp_path, sheet):
    mesh, planes, _ = sheet
    rc, _, err = cli("refine", mesh, planes, "-o", "/proc/out.ply", "-q")
    refused(rc, err, "/proc/out.ply")
    assert ".tmp" not in err[0]


@pytest.mark.parametrize("scale", [1e7, 1e-6])
def test_detect_in_other_units_finds_the_same_planes(tmp_path, scale):
    from planemesh import detect_planes

    m = load_mesh(SAMPLE)
    base = detect_planes(m)
    scaled = detect_planes((m.vertices * scale, m.faces))
    assert len(scaled.planes) == len(base.planes) > 0
    for a, b in zip(base.planes, scaled.planes):
        assert np.allclose(a.normal, b.normal, atol=1e-6) and abs(a.offset * scale - b.offset) <= 1e-6 * abs(scale)


def _colmap_copy(tmp_path: Path) -> Path:
    data = tmp_path / "data"
    (data / "sparse" / "0").mkdir(parents=True)
    (data / "images").symlink_to(TINY / "images")
    for name in ("cameras.txt", "images.txt", "points3D.txt"):
        (data / "sparse" / "0" / name).write_bytes((TINY / "sparse" / "0" / name).read_bytes())
    return data


@pytest.mark.parametrize("damage", ["zero quaternion", "nan translation", "binary cameras"])
def test_bad_colmap_models_exit_2(tmp_path, damage):
    pytest.importorskip("PIL")
    from gsplane_train.data import load_dataset
    from gsplane_train.errors import DatasetError

    data = _colmap_copy(tmp_path)
    images = data / "sparse" / "0" / "images.txt"
    lines = images.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    f = lines[k].split()
    if damage == "zero quaternion":
        f[1:5] = ["0", "0", "0", "0"]
    elif damage == "nan translation":
        f[5] = "nan"
    lines[k] = " ".join(f)
    images.write_text("\n".join(lines) + "\n")
    if damage == "binary cameras":
        (data / "sparse" / "0" / "cameras.txt").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(DatasetError):
        load_dataset(data)
    rc, _, err = cli("priors", data, "-o", tmp_path / "out", "-q", tool="train")
    refused(rc, err)
    assert not (tmp_path / "out").exists()


def test_corrupt_normal_map_exits_2(tmp_path):
    pytest.importorskip("PIL")
    data = _colmap_copy(tmp_path)
    (data / "normals").mkdir()
    for p in sorted((TINY / "images").iterdir()):
        (data / "normals" / (p.stem + ".npy")).write_bytes(b"\x93NUMPY garbage")
    rc, _, err = cli("priors", data, "-o", tmp_path / "out", "-q", tool="train")
    refused(rc, err, ".npy")


# ---------------------------------------------------------------------------------------- Ctrl-C
@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_gives_one_line_exit_130_and_nothing_partial(tmp_path, workers):
    """SIGINT to the process group (a terminal's Ctrl-C) once detection has reported its planes (the
    event: its first line on stdout), while the refinement runs: exit 130, one line, no output (not
    even the planes detected before), no staging folder, no worker traceback."""
    out = tmp_path / "out"
    out.mkdir()
    cmd = [sys.executable, "-u", "-m", "gsplane_cli.planemesh_cmd", "refine", str(TINY / "recon_mesh.ply")]
    cmd += ["-o", str(out / "r.ply"), "--report", str(out / "r.json"), "--save-planes", str(out / "p.json")]
    cmd += ["--workers", str(workers)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, start_new_session=True
    )
    try:
        first = proc.stdout.readline()  # "detected N planes": refinement starts now
        assert first.startswith("detected"), first
        if workers > 1:  # and, where the kernel lists children, once the worker processes run
            children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
            while children.exists() and proc.poll() is None and len(children.read_text().split()) < workers:
                pass
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert proc.returncode == 130, stderr
    assert len(lines) == 1 and "interrupted" in lines[0], stderr
    assert listing(out) == []


# ---------------------------------------------------------------------------------------- pickles
def test_no_pickle_loading_anywhere_in_the_packages():
    """No module of ours unpickles: np.load with allow_pickle or torch.load without weights_only."""
    for path in sorted((REPO / "planemesh").rglob("*.py")) + sorted((REPO / "gsplane_train").rglob("*.py")):
        text = path.read_text()
        assert "allow_pickle=True" not in text, path
        assert "weights_only=False" not in text, path
        assert "pickle.load" not in text, path
    assert pickle  # the module is only used to craft payloads here


def test_out_of_range_options_are_bad_input(tmp_path, sheet):
    mesh, _, _ = sheet
    rc, _, err = cli("detect", mesh, "-o", tmp_path / "d.json", "--angle-deg", "1e9", "-q")
    refused(rc, err, "angle_deg")
    from planemesh.errors import ConfigError
    from planemesh.refine.patch_queue import PatchRunner

    with pytest.raises(ConfigError):
        __import__("planemesh").DetectConfig(up=(0, 0, 0))
    v, f = grid_plane(2, 2)
    topo = __import__("planemesh").build_topology(len(v), f)
    runner = PatchRunner(v, topo, PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0.0)]), None, 1.0, workers=100_000)
    assert runner.workers <= 2 * (os.cpu_count() or 1)  # a typo must not fork a hundred thousand processes
    from planemesh.refine.forkpool import fork_map, open_pool

    pool = open_pool(100_000, None)  # the assignment's per-plane pool too
    try:
        assert pool._processes <= 2 * (os.cpu_count() or 1)
    finally:
        pool.terminate()
        pool.join()
    assert fork_map(abs, [-3, 1, -2], 100_000, None, cost=[1, 3, 2]) == [3, 1, 2]  # in item order
