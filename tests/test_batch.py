"""``planemesh batch``: a manifest of generated scenes (one corrupt) on a real Dask cluster on loopback (a
``dask scheduler`` and two ``dask worker`` processes), on a default local cluster, and bad manifests."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import planemesh
from planemesh.synth import room_scene
from planemesh.synth.sdf_scenes import scene_planes

distributed = pytest.importorskip("distributed")

from gsplane_cli.planemesh_cmd import main as planemesh_main  # noqa: E402
from planemesh.batch import ManifestError, read_manifest, run  # noqa: E402

KINDS = ("l_shape", "pillar", "two_tables", "room")
DEADLINE = 180  # seconds any one batch command of these tests may take


def _write_scenes(folder: Path, n: int, *, voxel: float = 0.04, corrupt: bool = True, gt: bool = False) -> Path:
    """``n`` generated scenes (noisy marching-cubes rooms, their planes from sparse noisy samples) and a
    manifest; with ``corrupt`` a last scene whose PLY body is cut short."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["name,mesh,planes" + (",gt" if gt else "")]
    for i in range(n):
        sc = room_scene(KINDS[i % len(KINDS)], voxel=voxel, seed=i)
        planemesh.save_mesh(folder / f"s{i}.ply", sc.vertices, sc.faces)
        # every other scene's member points in an npz beside its planes.json
        planemesh.write_planes(
            scene_planes(sc, seed=i), folder / f"s{i}.planes.json", points_inline_max=10 ** ((i + 1) % 2 * 6)
        )
        row = f"scene_{i},s{i}.ply,s{i}.planes.json"
        if gt:
            planemesh.save_mesh(folder / f"s{i}_gt.ply", sc.clean_vertices, sc.faces)
            row += f",s{i}_gt.ply"
        lines.append(row)
    if corrupt:
        good = (folder / "s0.ply").read_bytes()
        (folder / "broken.ply").write_bytes(good[: len(good) // 3])
        lines.append("broken,broken.ply,s0.planes.json" + (",s0_gt.ply" if gt else ""))
    (folder / "scenes.csv").write_text("\n".join(lines) + "\n")
    return folder / "scenes.csv"


def _batch(*args, timeout: float = DEADLINE, **kw) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "gsplane_cli.planemesh_cmd", "batch", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)


class _Cluster:
    """A ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1 (no nanny: a killed worker stays dead)."""

    def __init__(self, tmp: Path, workers: int = 2):
        self.file = tmp / "scheduler.json"
        self.procs: list[subprocess.Popen] = []
        common = ["--no-dashboard", "--host", "127.0.0.1"]
        self._start(["scheduler", "--port", "0", "--scheduler-file", self.file, *common])
        deadline = time.monotonic() + 60
        while not self.file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        self.address = json.loads(self.file.read_text())["address"]
        self.workers = [
            self._start(["worker", self.address, "--nthreads", "1", "--no-nanny", *common]) for _ in range(workers)
        ]
        self.client = distributed.Client(self.address, timeout="30s")
        self.client.wait_for_workers(workers, timeout=60)

    def _start(self, args) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, "-m", "dask", *map(str, args)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        self.procs.append(p)
        return p

    def worker_addresses(self) -> dict[int, str]:
        """pid -> address of the live workers."""
        return {pid: a for a, pid in self.client.run(os.getpid).items()}

    def close(self) -> None:
        self.client.close()
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait(timeout=30)


@pytest.fixture
def cluster(tmp_path):
    c = _Cluster(tmp_path)
    try:
        yield c
    finally:
        c.close()


def _mesh_arrays(path: Path):
    m = planemesh.load_mesh(path)
    return m.vertices, m.faces


def test_a_cluster_batch_equals_single_runs_records_the_corrupt_scene_and_resumes(tmp_path, cluster):
    manifest = _write_scenes(tmp_path / "data", 4)
    out = tmp_path / "out"
    t0 = time.perf_counter()
    first = _batch(manifest, "-o", out, "--scheduler", cluster.address, "-q")
    first_s = time.perf_counter() - t0
    assert first.returncode == 3, first.stderr
    assert "broken" in first.stderr
    rows = {r["name"]: r for r in json.loads((out / "summary.json").read_text())}
    assert list(rows) == [f"scene_{i}" for i in range(4)] + ["broken"]
    workers = set(cluster.worker_addresses().values())
    assert len(workers) == 2
    for i in range(4):
        r = rows[f"scene_{i}"]
        assert r["status"] == "ok" and r["error"] is None and r["worker"] in workers
        assert r["vertices_after"] < r["vertices_before"] and r["patches_refined"] > 0
    bad = rows["broken"]
    assert bad["status"] == "failed" and "refine:" in bad["error"] and "broken.ply" in bad["error"]
    assert not (out / "broken").exists() and not (out / ".staging").exists()
    csv_lines = (out / "summary.csv").read_text().splitlines()
    assert len(csv_lines) == 6 and csv_lines[0].startswith("name,status,error,seconds,worker")

    # the same outputs as the single command, array for array
    single = tmp_path / "single"
    single.mkdir()
    for i in (0, 3):
        ref, rep = single / f"s{i}.ply", single / f"s{i}.json"
        data = tmp_path / "data"
        rc = planemesh_main(
            ["refine", str(data / f"s{i}.ply"), str(data / f"s{i}.planes.json"), "-o", str(ref)]
            + ["--report", str(rep), "-q"]
        )
        assert rc == 0
        (bv, bf), (sv, sf) = _mesh_arrays(out / f"scene_{i}" / "refined.ply"), _mesh_arrays(ref)
        assert np.array_equal(bv, sv) and np.array_equal(bf, sf)
        got = json.loads((out / f"scene_{i}" / "report.json").read_text())["summary"]
        want = json.loads(rep.read_text())["summary"]
        got.pop("seconds"), want.pop("seconds")
        assert got == want

    # --resume redoes nothing that is done: no output rewritten, only the failed scene tried again
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.parent != out}
    t0 = time.perf_counter()
    again = _batch(manifest, "-o", out, "--scheduler", cluster.address, "--resume", "-q")
    resume_s = time.perf_counter() - t0
    assert again.returncode == 3, again.stderr
    rows2 = {r["name"]: r for r in json.loads((out / "summary.json").read_text())}
    assert [rows2[f"scene_{i}"]["status"] for i in range(4)] == ["skipped"] * 4
    assert rows2["broken"]["status"] == "failed"
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert resume_s < first_s

    # a changed input is redone, the others are not: a planes.json, or the npz of its member points
    planes = tmp_path / "data" / "s1.planes.json"
    doc = json.loads(planes.read_text())
    doc["voxel_size"] = 0.05
    planes.write_text(json.dumps(doc))
    points = {p.get("points_file") for p in json.loads((tmp_path / "data" / "s3.planes.json").read_text())["planes"]}
    points.discard(None)
    (npz,) = points
    arrays = dict(np.load(tmp_path / "data" / npz))
    first_key = sorted(arrays)[0]
    arrays[first_key] = arrays[first_key] + 1e-4
    np.savez(tmp_path / "data" / npz, **arrays)
    third = _batch(manifest, "-o", out, "--scheduler", cluster.address, "--resume", "-q")
    assert third.returncode == 3
    rows3 = {r["name"]: r for r in json.loads((out / "summary.json").read_text())}
    assert [rows3[f"scene_{i}"]["status"] for i in range(4)] == ["skipped", "ok", "skipped", "ok"]
    assert rows3["scene_1"]["key"] != rows2["scene_1"]["key"]


def test_a_worker_killed_mid_scene_leaves_its_scene_to_the_other(tmp_path, cluster):
    manifest = _write_scenes(tmp_path / "data", 8, voxel=0.025, corrupt=False)
    out = tmp_path / "out"
    pids = cluster.worker_addresses()
    victim, survivor = sorted(pids)
    proc = subprocess.Popen(
        [sys.executable, "-m", "gsplane_cli.planemesh_cmd", "batch", str(manifest), "-o", str(out)]
        + ["--scheduler", cluster.address, "-q"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + DEADLINE
        in_flight: list[str] = []
        while time.monotonic() < deadline and proc.poll() is None:
            done = [p for p in out.glob("scene_*") if p.is_dir()] if out.exists() else []
            staging = sorted((out / ".staging").glob("scene_*")) if (out / ".staging").exists() else []
            if done and len(staging) == 2:  # two scenes in flight: one on each worker
                in_flight = [p.name.split(".")[0] for p in staging]
                os.kill(victim, signal.SIGKILL)
                break
            time.sleep(0.05)
        assert in_flight, "the batch never had a scene in flight on each worker"
        _, err = proc.communicate(timeout=DEADLINE)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    rows = {r["name"]: r for r in json.loads((out / "summary.json").read_text())}
    assert all(r["status"] == "ok" for r in rows.values()) and len(rows) == 8
    # the scene the dead worker held went to the survivor (and so did the survivor's own)
    assert {rows[n]["worker"] for n in in_flight} == {pids[survivor]}
    assert not (out / ".staging").exists()


def test_the_default_local_cluster_with_detect_refine_and_evaluate(tmp_path):
    manifest = _write_scenes(tmp_path / "data", 2, corrupt=False, gt=True)
    # one scene without planes: detected first
    text = manifest.read_text().replace("scene_1,s1.ply,s1.planes.json", "scene_1,s1.ply,")
    manifest.write_text(text)
    rows = run(manifest, tmp_path / "out", steps="refine,evaluate", step_args={"refine": "--no-concise-seams"})
    assert [r["status"] for r in rows] == ["ok", "ok"], rows
    assert all(r["worker"].startswith("tcp://127.0.0.1:") for r in rows)
    assert rows[1]["planes"] > 0 and (tmp_path / "out" / "scene_1" / "planes.json").exists()
    for r in rows:
        assert 0.5 < r["fscore@5cm"] <= 1 and 0 < r["fscore@2cm"] <= r["fscore@5cm"]
        assert (tmp_path / "out" / r["name"] / "evaluate.json").exists()
    # an explicit detect step is used by what follows it
    rows = run(manifest, tmp_path / "out2", steps=["detect", "refine"], workers=1, progress=False)
    assert rows[0]["planes"] == len(planemesh.read_planes(tmp_path / "out2" / "scene_0" / "planes.json"))


def test_ctrl_c_keeps_the_done_scenes_and_resume_finishes(tmp_path):
    manifest = _write_scenes(tmp_path / "data", 6, voxel=0.025, corrupt=False)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gsplane_cli.planemesh_cmd", "batch", str(manifest), "-o", str(out), "--workers", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # Ctrl-C in a terminal reaches the whole process group
    )
    try:
        deadline = time.monotonic() + DEADLINE
        while time.monotonic() < deadline and proc.poll() is None:
            if out.exists() and any(p.is_dir() for p in out.glob("scene_*")):
                os.killpg(proc.pid, signal.SIGINT)
                break
            time.sleep(0.05)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "--resume" in err
    done = json.loads((out / "summary.json").read_text())
    assert 1 <= len(done) < 6 and all(r["status"] == "ok" for r in done)
    again = _batch(manifest, "-o", out, "--resume", "--workers", "2", "-q")
    assert again.returncode == 0, again.stderr
    rows = json.loads((out / "summary.json").read_text())
    status = {r["name"]: r["status"] for r in rows}
    assert len(rows) == 6 and all(status[r["name"]] == "skipped" for r in done)
    assert all(s in ("ok", "skipped") for s in status.values())
    assert not (out / ".staging").exists()


@pytest.mark.parametrize(
    "csv, field",
    [
        ("mesh\nx.ply\n", "missing column 'name'"),
        ("name,mesh,colour\na,x.ply,red\n", "unknown column 'colour'"),
        ("name,mesh\na,x.ply\nA,x.ply\n", "line 3: name: 'A' duplicates 'a'"),
        ("name,mesh\na,missing.ply\n", "line 2: mesh:"),
        ("name,mesh\n../up,x.ply\n", "not a safe folder name"),
        ("name,mesh\nsummary.json,x.ply\n", "not a safe folder name"),
        ("name,mesh\na,x.txt\n", "unsupported mesh format"),
        ("name,mesh,gt_planes\na,x.ply,p.json\n", "gt_planes: given without gt"),
        ("name,mesh\n", "lists no scenes"),
    ],
)
def test_a_bad_manifest_is_refused_before_any_work(tmp_path, csv, field):
    (tmp_path / "x.ply").write_text("ply\n")
    (tmp_path / "x.txt").write_text("")
    (tmp_path / "p.json").write_text("{}")
    manifest = tmp_path / "m.csv"
    manifest.write_text(csv)
    with pytest.raises(ManifestError, match=field.replace("(", r"\(").replace(".", r"\.")):
        read_manifest(manifest)
    res = _batch(manifest, "-o", tmp_path / "out", timeout=60)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and str(manifest) in res.stderr
    assert not (tmp_path / "out").exists()


def test_bad_settings_and_folder_manifests(tmp_path):
    manifest = _write_scenes(tmp_path / "data", 1, corrupt=False)
    for args, needle in [
        (["--steps", "refine,polish"], "unknown step 'polish'"),
        (["--refine-args", "--report r.json"], "remove the report option"),
        (["--refine-args", "--voxel-size -1"], "--refine-args"),
        (["--detect-args", "--angle-deg 5"], "detect is not one of --steps"),
        (["--scheduler", "tcp://127.0.0.1:9", "--workers", "2"], "--workers: only for the local cluster"),
    ]:
        res = _batch(manifest, "-o", tmp_path / "out", *args, timeout=60)
        assert res.returncode == 2 and needle in res.stderr, (args, res.stderr)
    assert not (tmp_path / "out").exists()
    # outputs over the inputs are refused
    res = _batch(manifest, "-o", tmp_path / "data", "--steps", "refine", timeout=60)
    assert res.returncode == 0  # scene_0 writes data/scene_0/: no input there
    folder = tmp_path / "scenes"
    (folder / "kitchen").mkdir(parents=True)
    (folder / "kitchen" / "scan.ply").write_bytes((tmp_path / "data" / "s0.ply").read_bytes())
    (folder / "kitchen" / "planes.json").write_bytes((tmp_path / "data" / "s0.planes.json").read_bytes())
    (folder / "empty").mkdir()
    with pytest.raises(ManifestError, match="folder empty: mesh: expected one mesh file, found none"):
        read_manifest(folder)
    (folder / "empty").rmdir()
    (scene,) = read_manifest(folder)
    assert scene.name == "kitchen" and scene.planes.endswith("planes.json")
    res = _batch(folder, "-o", folder, timeout=60)
    assert res.returncode == 2 and "lies where the batch writes" in res.stderr
    # an output folder inside the scene folder is not taken for a scene the next time
    for extra in ([], ["--resume"]):
        res = _batch(folder, "-o", folder / "out", "-q", *extra, timeout=DEADLINE)
        assert res.returncode == 0, res.stderr
    assert [r["status"] for r in json.loads((folder / "out" / "summary.json").read_text())] == ["skipped"]
