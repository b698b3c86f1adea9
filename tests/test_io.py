import numpy as np
import pytest

from gsplane_cli.planemesh_cmd import main as planemesh_main
from planemesh import InvalidMeshError, load_mesh, save_mesh
from planemesh.io import as_mesh_arrays, atomic_write
from planemesh.synth import grid_plane


def test_round_trip_keeps_vertex_order(tmp_path):
    v, f = grid_plane(3, 3)
    v = v[::-1].copy()  # an order trimesh's processing would change
    f = len(v) - 1 - f
    path = tmp_path / "m.ply"
    save_mesh(path, v, f)
    m = load_mesh(path)
    assert np.array_equal(m.vertices, v) and np.array_equal(m.faces, f)


@pytest.mark.parametrize(
    "content",
    [
        b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n0 0\n",
        b"\x00\x01garbage",
        b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\n",
    ],
)
def test_malformed_ply_is_a_clear_error(tmp_path, content):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(InvalidMeshError, match=r"bad\.ply"):
        load_mesh(path)


def test_point_cloud_without_faces(tmp_path):
    path = tmp_path / "pts.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n"
    )
    with pytest.raises(InvalidMeshError, match=r"pts\.ply: faces"):
        load_mesh(path)


def test_nan_vertices_rejected(tmp_path):
    v, f = grid_plane(2, 2)
    v[4, 1] = np.nan
    with pytest.raises(InvalidMeshError, match=r"vertices\[4\]: non-finite"):
        as_mesh_arrays((v, f))
    path = tmp_path / "nan.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n"
    )
    with pytest.raises(InvalidMeshError, match=r"nan\.ply: vertices\[1\]"):
        load_mesh(path)


def test_astronomic_coordinates_rejected(tmp_path, capsys):
    """A finite coordinate whose square overflows (a flipped exponent byte) is an input error, not a crash."""
    v, f = grid_plane(2, 2)
    v[3, 1] = 2.6e158
    with pytest.raises(InvalidMeshError, match=r"vertices\[3\]: coordinate .* beyond"):
        as_mesh_arrays((v, f))
    v[3, 1] = 1e12  # a kilometre in nanometres is a mesh
    assert as_mesh_arrays((v, f))[0].shape == v.shape
    mesh, planes, out = tmp_path / "huge.ply", tmp_path / "planes.json", tmp_path / "out.ply"
    mesh.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 2.6e158 0\n0 1 0\n3 0 1 2\n"
    )
    planes.write_text(
        '{"format": "gsplane.planes", "version": 1, "planes": [{"id": 0, "normal": [0, 0, 1], "offset": 0}]}'
    )
    assert planemesh_main(["refine", str(mesh), str(planes), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "huge.ply" in err[0] and "beyond" in err[0] and not out.exists()


def test_bad_face_index_rejected():
    v, f = grid_plane(2, 2)
    f[3, 2] = 99
    with pytest.raises(InvalidMeshError, match=r"faces\[3\]: vertex index out of range"):
        as_mesh_arrays((v, f))


def test_missing_file():
    with pytest.raises(InvalidMeshError, match="no such file"):
        load_mesh("/nonexistent/mesh.ply")


def test_atomic_write_leaves_target_untouched_on_error(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")

    def broken(fh):
        fh.write(b"partial")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]
