"""A small fuzz suite: random bytes and mutated valid PLY / OBJ / OFF / planes.json / cameras.txt.

The promise checked on every example: exit 0 with a valid output, or exit 2 with one line on stderr
and nothing written; a reader raises a planemesh error, never anything else.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gsplane_cli.planemesh_cmd import main
from planemesh import PlaneMeshError, load_mesh, save_mesh
from planemesh.synth import grid_plane

# FUZZ_EXAMPLES=500 for a longer hunt than CI's
FUZZ = settings(
    max_examples=int(os.environ.get("FUZZ_EXAMPLES", "40")),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _mutate(data: bytes, edits: list[tuple[int, int, int]]) -> bytes:
    """Apply (kind, position, value) edits: 0 flips a byte, 1 inserts one, 2 deletes one, 3 duplicates a run."""
    b = bytearray(data)
    for kind, pos, val in edits:
        if not b:
            b.append(val)
            continue
        p = pos % len(b)
        if kind == 0:
            b[p] = val
        elif kind == 1:
            b.insert(p, val)
        elif kind == 2:
            del b[p]
        else:
            b[p:p] = b[p : p + 1 + val % 16]
    return bytes(b)


EDITS = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 1 << 20), st.integers(0, 255)), min_size=1, max_size=6)


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    d = tmp_path_factory.mktemp("seeds")
    v, f = grid_plane(4, 4, spacing=0.1)
    v = v + np.random.default_rng(0).normal(0, 1e-3, v.shape) * [0, 0, 1]
    import trimesh

    m = trimesh.Trimesh(v, f, process=False)
    out = {
        "ascii.ply": trimesh.exchange.ply.export_ply(m, encoding="ascii"),
        "obj": trimesh.exchange.obj.export_obj(m, digits=8).encode(),
        "off": trimesh.exchange.off.export_off(m, digits=8).encode(),
    }
    save_mesh(d / "b.ply", v, f)
    out["binary.ply"] = (d / "b.ply").read_bytes()
    planes = {
        "format": "gsplane.planes",
        "version": 1,
        "voxel_size": 0.1,
        "planes": [{"id": 0, "normal": [0, 0, 1], "offset": 0.0, "points": [[0.1, 0.1, 0.0], [0.2, 0.2, 0.0]]}],
    }
    out["planes"] = json.dumps(planes).encode()
    return out


def _run(tmp: Path, mesh_bytes: bytes, suffix: str, planes_bytes: bytes, capsys) -> None:
    for p in tmp.iterdir():
        p.unlink()
    mesh, planes, out = tmp / f"in{suffix}", tmp / "planes.json", tmp / "out.ply"
    mesh.write_bytes(mesh_bytes)
    planes.write_bytes(planes_bytes)
    before = sorted(tmp.iterdir())
    rc = main(["refine", str(mesh), str(planes), "-o", str(out), "--report", str(tmp / "r.json"), "-q"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        assert len(err) == 1, err
        assert sorted(tmp.iterdir()) == before, "a failed run left files"
    else:
        back = load_mesh(out)
        assert np.isfinite(back.vertices).all() and len(back.faces)
        json.loads((tmp / "r.json").read_text())


@pytest.mark.parametrize(
    "kind, suffix", [("ascii.ply", ".ply"), ("binary.ply", ".ply"), ("obj", ".obj"), ("off", ".off")]
)
@FUZZ
@given(edits=EDITS)
def test_mutated_meshes(tmp_path, seeds, capsys, kind, suffix, edits):
    _run(tmp_path, _mutate(seeds[kind], edits), suffix, seeds["planes"], capsys)


@FUZZ
@given(data=st.binary(max_size=400), suffix=st.sampled_from([".ply", ".obj", ".off", ".stl", ".glb"]))
def test_random_bytes_as_a_mesh(tmp_path, seeds, capsys, data, suffix):
    _run(tmp_path, data, suffix, seeds["planes"], capsys)


@FUZZ
@given(edits=EDITS)
def test_mutated_planes_json(tmp_path, seeds, capsys, edits):
    _run(tmp_path, seeds["binary.ply"], ".ply", _mutate(seeds["planes"], edits), capsys)


@FUZZ
@given(
    doc=st.recursive(
        st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
        lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
        max_leaves=12,
    )
)
def test_random_json_as_a_planes_file(tmp_path, seeds, capsys, doc):
    base = json.loads(seeds["planes"])
    for variant in (doc, {**base, "planes": doc}, {**base, "planes": [doc]}):
        _run(tmp_path, seeds["binary.ply"], ".ply", json.dumps(variant).encode(), capsys)


@pytest.fixture(scope="module")
def colmap_seed(tmp_path_factory):
    from planemesh.render import write_png

    d = tmp_path_factory.mktemp("colmap")
    (d / "images").mkdir()
    for name in ("a.png", "b.png"):
        write_png(d / "images" / name, np.full((6, 8, 3), 128, np.uint8))
    cams = "# cameras\n1 PINHOLE 8 6 5.0 5.0 4.0 3.0\n"
    imgs = (
        "# images\n1 1 0 0 0 0 0 0 1 a.png\n1.0 1.0 1 2.0 2.0 2\n"
        "2 0.9950042 0 0.0998334 0 0.1 0 0 1 b.png\n1.5 1.0 1 2.5 2.0 2\n"
    )
    pts = "# points\n1 0.1 0.2 2.0 128 128 128 0.5 1 0 2 0\n2 -0.1 0.0 2.5 100 100 100 0.5 1 1 2 1\n"
    return d, {"cameras.txt": cams.encode(), "images.txt": imgs.encode(), "points3D.txt": pts.encode()}


@pytest.mark.parametrize("which", ["cameras.txt", "images.txt", "points3D.txt"])
@FUZZ
@given(edits=EDITS)
def test_mutated_colmap_text_models(colmap_seed, which, edits):
    pytest.importorskip("PIL")
    from gsplane_train.data import load_dataset

    root, files = colmap_seed
    sparse = root / "sparse" / "0"
    sparse.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (sparse / name).write_bytes(_mutate(data, edits) if name == which else data)
    try:
        ds = load_dataset(root)
    except PlaneMeshError:
        return
    assert len(ds.views) and np.isfinite(ds.points).all()
    for v in ds.views:
        assert np.isfinite(v.R).all() and np.isfinite(v.t).all()
        assert abs(abs(np.linalg.det(v.R)) - 1) < 1e-6
