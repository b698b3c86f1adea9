import json

import numpy as np
import pytest

from planemesh import Plane, PlaneSet, PlanesSchemaError, read_planes, write_planes


def _doc(**plane):
    base = {"id": 0, "normal": [0, 0, 1], "offset": -0.75}
    base.update(plane)
    return {"format": "gsplane.planes", "version": 1, "planes": [base]}


def _write(tmp_path, doc, name="planes.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def test_normal_is_normalised_with_offset():
    p = Plane(id=3, normal=[0, 0, 2.0], offset=-1.5)
    assert np.allclose(p.normal, [0, 0, 1]) and p.offset == pytest.approx(-0.75)
    assert p.signed_distance(np.array([[0, 0, 0.75]]))[0] == pytest.approx(0)


def test_plane_from_basis_points():
    p = Plane(id=0, basis=[[0, 0, 1], [1, 0, 1], [0, 1, 1]])
    assert np.allclose(np.abs(p.normal), [0, 0, 1])
    assert np.allclose(p.signed_distance(p.basis), 0)
    origin, u, v = p.frame()
    assert np.allclose(np.cross(u, v), p.normal)
    assert np.allclose(u, [1, 0, 0])


def test_round_trip_inline_and_npz(tmp_path):
    rng = np.random.default_rng(0)
    small = Plane(id=1, normal=[0, 1, 0], offset=2.0, points=rng.random((5, 3)), label="wall", supportive=False)
    big = Plane(id=7, basis=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], points=rng.random((3000, 3)), supportive=True)
    ps = PlaneSet([small, big], voxel_size=0.01, extra={"source": "test"})
    path = tmp_path / "planes.json"
    write_planes(ps, path)
    assert (tmp_path / "planes_points.npz").exists()
    back = read_planes(path)
    assert back.voxel_size == 0.01 and back.ids.tolist() == [1, 7]
    assert back.extra == {"source": "test"}
    for a, b in zip(ps, back):
        assert np.allclose(a.equation, b.equation)
        assert np.allclose(a.points, b.points)
        assert a.label == b.label and a.supportive == b.supportive
    assert np.allclose(back.by_id(7).basis, big.basis)


def test_unknown_keys_kept_with_warning(tmp_path, caplog):
    doc = _doc(colour="red")
    doc["producer"] = "me"
    ps = read_planes(_write(tmp_path, doc))
    assert ps.planes[0].extra == {"colour": "red"} and ps.extra == {"producer": "me"}
    assert "unknown key" in caplog.text


@pytest.mark.parametrize(
    "plane, match",
    [
        ({"normal": [0, 0]}, r"planes\[0\]\.normal: expected 3 finite numbers, got \[0, 0\]"),
        ({"normal": [0, 0, 0]}, r"planes\[0\]\.normal: zero-length"),
        ({"normal": [0, "a", 1]}, r"planes\[0\]\.normal"),
        ({"normal": [0, float("nan"), 1]}, r"planes\[0\]\.normal"),
        ({"offset": "x"}, r"planes\[0\]\.offset"),
        ({"offset": None}, r"planes\[0\]\.offset"),
        ({"basis": [[0, 0, 0], [1, 1, 1], [2, 2, 2]], "normal": None}, r"planes\[0\]"),
        ({"points": [[0, 0]]}, r"planes\[0\]\.points"),
        ({"points": [[0, 0, float("inf")]]}, r"planes\[0\]\.points\[0\]"),
        ({"supportive": "yes"}, r"planes\[0\]\.supportive"),
        ({"label": 3}, r"planes\[0\]\.label"),
        ({"id": -1}, r"planes\[0\]\.id"),
        ({"id": 1.5}, r"planes\[0\]\.id"),
    ],
)
def test_schema_violations_name_the_path(tmp_path, plane, match):
    doc = _doc(**plane)
    if doc["planes"][0].get("normal") is None:
        doc["planes"][0].pop("normal")
        doc["planes"][0].pop("offset")
    with pytest.raises(PlanesSchemaError, match=match):
        read_planes(_write(tmp_path, doc))


def test_collinear_basis_is_rejected(tmp_path):
    doc = {"format": "gsplane.planes", "version": 1, "planes": [{"id": 0, "basis": [[0, 0, 0], [1, 1, 1], [2, 2, 2]]}]}
    with pytest.raises(PlanesSchemaError, match=r"planes\[0\]\.basis: basis points are collinear"):
        read_planes(_write(tmp_path, doc))


def test_basis_and_normal_must_agree(tmp_path):
    doc = _doc(basis=[[0, 0, 0], [1, 0, 0], [0, 1, 0]])  # plane z=0, normal says z=0.75
    with pytest.raises(PlanesSchemaError, match=r"planes\[0\]\.basis: basis points lie"):
        read_planes(_write(tmp_path, doc))
    doc = _doc(basis=[[0, 0, 0.75], [1, 0, 0.75], [0, 1, 1.75]])
    with pytest.raises(PlanesSchemaError, match=r"planes\[0\]\.basis: plane of the basis points disagrees"):
        read_planes(_write(tmp_path, doc))
    ok = _doc(basis=[[0, 0, 0.75], [1, 0, 0.75], [0, 1, 0.75]])
    assert len(read_planes(_write(tmp_path, ok))) == 1


def test_a_plane_needs_a_definition(tmp_path):
    doc = {"format": "gsplane.planes", "version": 1, "planes": [{"id": 0, "points": []}]}
    with pytest.raises(PlanesSchemaError, match=r"planes\[0\]: needs 'normal' and 'offset', or 'basis'"):
        read_planes(_write(tmp_path, doc))


@pytest.mark.parametrize(
    "doc, match",
    [
        ([], r"\(root\): expected a JSON object"),
        ({"format": "other", "version": 1, "planes": []}, r"format:"),
        ({"format": "gsplane.planes", "planes": []}, r"version: missing"),
        ({"format": "gsplane.planes", "version": 2, "planes": []}, r"version: unsupported version 2"),
        ({"format": "gsplane.planes", "version": 1}, r"planes: expected a list"),
        ({"format": "gsplane.planes", "version": 1, "voxel_size": -1, "planes": []}, r"voxel_size"),
        (
            {
                "format": "gsplane.planes",
                "version": 1,
                "planes": [{"id": 0, "normal": [0, 0, 1], "offset": 0}, {"id": 0, "normal": [0, 1, 0], "offset": 0}],
            },
            r"planes\[1\]\.id: duplicate id 0",
        ),
    ],
)
def test_document_level_errors(tmp_path, doc, match):
    with pytest.raises(PlanesSchemaError, match=match):
        read_planes(_write(tmp_path, doc))


def test_error_names_the_file(tmp_path):
    path = _write(tmp_path, {"format": "gsplane.planes", "version": 3, "planes": []}, "mine.json")
    with pytest.raises(PlanesSchemaError, match=r"mine\.json: version"):
        read_planes(path)
    bad = tmp_path / "broken.json"
    bad.write_text("{not json")
    with pytest.raises(PlanesSchemaError, match=r"broken\.json: not valid JSON \(line 1"):
        read_planes(bad)


def test_points_file_errors(tmp_path):
    doc = _doc(points_file="missing.npz", points_key="plane_0")
    with pytest.raises(PlanesSchemaError, match=r"planes\[0\]\.points_file: cannot read"):
        read_planes(_write(tmp_path, doc))
    np.savez(tmp_path / "pts.npz", other=np.zeros((3, 3)))
    doc = _doc(points_file="pts.npz", points_key="plane_0")
    with pytest.raises(PlanesSchemaError, match=r"planes\[0\]\.points_key: no array 'plane_0'"):
        read_planes(_write(tmp_path, doc))


def test_empty_planeset_is_valid():
    ps = PlaneSet([])
    assert ps.as_array().shape == (0, 4) and len(ps) == 0
