import struct
import zlib

import numpy as np

from planemesh import Plane, PlaneSet, refine
from planemesh.render import plane_colors, render_meshes, write_png
from planemesh.synth import grid_plane


def _read_png(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", data[16:24])
    idat = b""
    pos = 8
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        tag = data[pos + 4 : pos + 8]
        if tag == b"IDAT":
            idat += data[pos + 8 : pos + 8 + n]
        pos += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    return raw[:, 1:].reshape(h, w, 3)


def test_png_round_trip(tmp_path):
    img = (np.arange(12 * 7 * 3) % 251).astype(np.uint8).reshape(7, 12, 3)
    write_png(tmp_path / "x.png", img)
    assert np.array_equal(_read_png(tmp_path / "x.png"), img)


def test_sheet_fills_the_view_and_shows_edges():
    v, f = grid_plane(8, 8)
    img = render_meshes([(v, f)], size=(80, 60))
    assert img.shape == (60, 80, 3)
    covered = (img != 255).any(axis=2)
    assert 0.3 < covered.mean() < 1.0
    # wireframe: edge pixels are darker than face pixels
    vals = img[covered][:, 0]
    assert vals.min() < 0.6 * vals.max()


def test_preview_colours_planes(tmp_path):
    v, f = grid_plane(10, 10, spacing=0.1)
    res = refine((v, f), PlaneSet([Plane(id=0, normal=[0, 0, 1], offset=0)]))
    img = res.preview((v, f), size=(64, 48))
    assert img.shape == (48, 128, 3)
    left, right = img[:, :64], img[:, 64:]
    for panel in (left, right):
        px = panel[(panel != 255).any(axis=2)].astype(int)
        assert len(px) and np.any(np.abs(px - px.mean(axis=1, keepdims=True)).sum(axis=1) > 20), "not coloured"
    assert plane_colors(np.array([-1]))[0].tolist() == [200, 200, 200]
    assert len({tuple(c) for c in plane_colors(np.arange(8))}) == 8
