"""Small software renderer for looking at results: shaded meshes with wireframe, as PNG.

numpy only (orthographic, z-buffered triangle rasterisation vectorised over the
pixels of all triangles; PNG written with zlib), so it works on a headless machine with
nothing else installed.  Meant for previews of up to a few million faces.

Example
-------
>>> from planemesh.synth import grid_plane
>>> from planemesh.render import render_meshes, write_png
>>> img = render_meshes([grid_plane(4, 4)], size=(64, 48))
>>> img.shape
(48, 64, 3)
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from .io import atomic_write
from .topology import face_normals

__all__ = ["render_meshes", "write_png", "camera_for", "plane_colors"]

_MAX_FRAGMENTS = 40_000_000


def plane_colors(face_plane: np.ndarray, *, other=(200, 200, 200)) -> np.ndarray:
    """(M, 3) uint8: a distinct colour per plane label (golden-ratio hues), grey for -1."""
    lab = np.asarray(face_plane, dtype=np.int64)
    hue = (lab * 0.618033988749895) % 1.0
    h6 = hue * 6.0
    x = 1 - np.abs(h6 % 2 - 1)
    z = np.zeros_like(x)
    o = np.ones_like(x)
    sector = np.floor(h6).astype(int) % 6
    table = [(o, x, z), (x, o, z), (z, o, x), (z, x, o), (x, z, o), (o, z, x)]
    rgb = np.zeros((lab.size, 3))
    for k, (r, g, b) in enumerate(table):
        m = sector == k
        rgb[m] = np.stack([r[m], g[m], b[m]], axis=1)
    out = (90 + 150 * rgb).astype(np.uint8)
    out[lab < 0] = other
    return out


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 colour image or an (H, W) uint16 grey image as PNG (atomically)."""
    if np.asarray(image).ndim == 2:  # 16-bit grey (depth maps)
        img = np.ascontiguousarray(image, dtype=">u2")
        depth, colour = 16, 0
    else:
        img = np.ascontiguousarray(image, dtype=np.uint8)
        depth, colour = 8, 2
    h, w = img.shape[:2]
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    atomic_write(path, lambda fh: fh.write(png))


def camera_for(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A view of the side most faces look at, tilted so walls around a floor show: ``(eye, target, up)``."""
    used = vertices[np.unique(faces)] if len(faces) else vertices
    target = np.median(used, axis=0)
    lo, hi = np.percentile(used, 2, axis=0), np.percentile(used, 98, axis=0)
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    fn = face_normals(vertices, faces)
    view = fn.sum(axis=0)
    if np.linalg.norm(view) < 1e-12 * max(np.abs(fn).sum(), 1e-300):
        view = np.array([0.0, 0.0, 1.0])
    view = view / np.linalg.norm(view)
    helper = np.eye(3)[int(np.argmin(np.abs(view)))]
    side = np.cross(view, helper)
    side /= np.linalg.norm(side)
    direction = view + 0.55 * side + 0.35 * np.cross(view, side)
    direction /= np.linalg.norm(direction)
    eye = target + direction * 2.0 * diag
    up = np.cross(np.cross(direction, view), direction)
    up = view if np.linalg.norm(up) < 1e-9 else up / np.linalg.norm(up)
    return eye, target, up


def _frame(eye, target, up):
    fwd = target - eye
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    right = right / np.linalg.norm(right)
    return fwd, right, np.cross(right, fwd)


def _project(vertices, eye, target, up, width, height, fit):
    """Orthographic projection; ``fit = (scale px/unit, centre x, centre y)``."""
    scale, cx, cy = fit
    fwd, right, true_up = _frame(eye, target, up)
    rel = vertices - target
    px = width / 2 + scale * (rel @ right - cx)
    py = height / 2 - scale * (rel @ true_up - cy)
    return np.stack([px, py], axis=1), (vertices - eye) @ fwd


def _fit_view(vertices, eye, target, up, width, height):
    """Scale and centre so that 98% of the vertices fill the panel."""
    fwd, right, true_up = _frame(eye, target, up)
    rel = vertices - target
    x0, x1 = np.percentile(rel @ right, [1, 99])
    y0, y1 = np.percentile(rel @ true_up, [1, 99])
    scale = 0.92 * min(width / max(x1 - x0, 1e-12), height / max(y1 - y0, 1e-12))
    return scale, (x0 + x1) / 2, (y0 + y1) / 2


def _rasterise(p2, depth, faces, shade, width, height, edge_px=0.9):
    """Per pixel: shade of the nearest triangle, and whether it is near a triangle edge."""
    tri = p2[faces]
    zt = depth[faces]
    ok = np.all(np.isfinite(zt), axis=1)
    x0 = np.clip(np.floor(tri[:, :, 0].min(axis=1)), 0, width - 1).astype(np.int64)
    x1 = np.clip(np.ceil(tri[:, :, 0].max(axis=1)), 0, width - 1).astype(np.int64)
    y0 = np.clip(np.floor(tri[:, :, 1].min(axis=1)), 0, height - 1).astype(np.int64)
    y1 = np.clip(np.ceil(tri[:, :, 1].max(axis=1)), 0, height - 1).astype(np.int64)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    inside_view = ok & (tri[:, :, 0].max(axis=1) >= 0) & (tri[:, :, 0].min(axis=1) < width)
    inside_view &= (tri[:, :, 1].max(axis=1) >= 0) & (tri[:, :, 1].min(axis=1) < height)
    ids = np.flatnonzero(inside_view)
    count = (bw * bh)[ids]
    if count.sum() > _MAX_FRAGMENTS:  # keep memory bounded: drop the largest-footprint triangles' overflow
        keep = np.argsort(count)[: np.searchsorted(np.cumsum(np.sort(count)), _MAX_FRAGMENTS)]
        ids, count = ids[keep], count[keep]
    owner = np.repeat(ids, count)
    local = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
    px = x0[owner] + local % bw[owner]
    py = y0[owner] + local // bw[owner]
    cx, cy = px + 0.5, py + 0.5
    a, b, c = tri[owner, 0], tri[owner, 1], tri[owner, 2]
    den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    good = np.abs(den) > 1e-12
    den = np.where(good, den, 1.0)
    l1 = ((b[:, 1] - c[:, 1]) * (cx - c[:, 0]) + (c[:, 0] - b[:, 0]) * (cy - c[:, 1])) / den
    l2 = ((c[:, 1] - a[:, 1]) * (cx - c[:, 0]) + (a[:, 0] - c[:, 0]) * (cy - c[:, 1])) / den
    l3 = 1 - l1 - l2
    eps = -1e-9  # pixel centres on a shared edge belong to both triangles (no cracks in the picture)
    hit = good & (l1 >= eps) & (l2 >= eps) & (l3 >= eps)
    owner, px, py, l1, l2, l3 = owner[hit], px[hit], py[hit], l1[hit], l2[hit], l3[hit]
    z = l1 * zt[owner, 0] + l2 * zt[owner, 1] + l3 * zt[owner, 2]
    # distance to the nearest edge in pixels: barycentric / gradient length
    edge_len = np.stack(
        [
            np.linalg.norm(tri[owner, 1] - tri[owner, 2], axis=1),
            np.linalg.norm(tri[owner, 2] - tri[owner, 0], axis=1),
            np.linalg.norm(tri[owner, 0] - tri[owner, 1], axis=1),
        ],
        axis=1,
    )
    area2 = np.abs(den[hit])
    heights = area2[:, None] / np.maximum(edge_len, 1e-12)
    dist_px = np.min(np.stack([l1, l2, l3], axis=1) * heights, axis=1)
    pix = py * width + px
    order = np.lexsort((z, pix))
    pix_s = pix[order]
    first = np.r_[True, pix_s[1:] != pix_s[:-1]]
    sel = order[first]
    color = np.full(width * height, -1.0)
    edge = np.zeros(width * height, dtype=bool)
    color[pix[sel]] = shade[owner[sel]]
    edge[pix[sel]] = dist_px[sel] < edge_px
    return color.reshape(height, width), edge.reshape(height, width)


def render_meshes(
    meshes: list,
    *,
    size: tuple[int, int] = (640, 480),
    camera: tuple | None = None,
    wireframe: bool = True,
    face_colors: list | None = None,
) -> np.ndarray:
    """Render meshes side by side from one camera.

    Parameters
    ----------
    meshes : list of (vertices (N,3), faces (M,3))
    size : (width, height) of each panel
    camera : (eye, target, up), optional
        Default: :func:`camera_for` the first mesh.
    wireframe : bool
        Darken pixels on triangle edges (shows vertex density).
    face_colors : list of (M, 3) uint8 or None, optional

    Returns
    -------
    (height, width * len(meshes), 3) uint8
    """
    width, height = int(size[0]), int(size[1])
    if camera is None:
        v0, f0 = meshes[0]
        camera = camera_for(np.asarray(v0, float), np.asarray(f0))
    eye, target, up = (np.asarray(c, float) for c in camera)
    v0 = np.asarray(meshes[0][0], float)
    used0 = v0[np.unique(np.asarray(meshes[0][1]))] if len(meshes[0][1]) else v0
    fit = _fit_view(used0, eye, target, up, width, height)
    panels = []
    for k, (v, f) in enumerate(meshes):
        v = np.asarray(v, dtype=np.float64)
        f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
        p2, depth = _project(v, eye, target, up, width, height, fit)
        fn = face_normals(v, f)
        ln = np.linalg.norm(fn, axis=1)
        fn = fn / np.maximum(ln, 1e-300)[:, None]
        light = target - eye
        light /= np.linalg.norm(light)
        shade = 0.25 + 0.75 * np.abs(fn @ light)  # two-sided
        img = np.full((height, width, 3), 255.0)
        if len(f):
            value, edge = _rasterise(p2, depth, f, np.arange(len(f), dtype=float), width, height)
            hit = value >= 0
            fid = value[hit].astype(np.int64)
            base = (
                np.full((fid.size, 3), 200.0)
                if face_colors is None or face_colors[k] is None
                else np.asarray(face_colors[k], float)[fid]
            )
            img[hit] = base * shade[fid, None]
            if wireframe:
                img[edge & hit] *= 0.45
        panels.append(img)
    return np.clip(np.concatenate(panels, axis=1), 0, 255).astype(np.uint8)
