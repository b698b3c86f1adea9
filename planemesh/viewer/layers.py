"""What the viewer shows, as plain arrays (no viser here, so it is tested without a browser).

A :class:`Layer` is one named mesh with what its colour modes need: the plane each face lies on,
which faces are refined (flat on their plane) and which were kept, its vertex colours.  Helpers:

- :func:`face_planes`: the plane of each face of any mesh: faces flat on a plane (within 1e-8 of the
  scene's size: a refined patch) first, then, for the planes' vertices on a noisy input, the paper's
  assignment rule (what refine would take as planar);
- :func:`colours`: a layer's face colours in a mode (plane id, refined vs kept) or vertex colours
  (normals, the mesh's own colours), and :func:`legend` for the plane ids;
- :func:`display_mesh`: the mesh to send, decimated for display only above a face budget (vertex
  clustering on a grid; each surviving face keeps its labels);
- :func:`split_by_label`: the faces of each label as their own compact mesh (one colour per node).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..planes import PlaneSet
from ..render import plane_colors
from ..topology import compact_vertices

# faces sent per mesh before display decimation: software WebGL (headless Chromium's swiftshader) draws a
# 200k-face room in about half a minute from the server's start, 300k in one to three (BENCHMARKS.md, the viewer)
DEFAULT_MAX_FACES = 200_000

__all__ = [
    "Layer",
    "DEFAULT_MAX_FACES",
    "MODES",
    "REFINED_RGB",
    "KEPT_RGB",
    "HIGHLIGHT_RGB",
    "face_planes",
    "colours",
    "legend",
    "display_mesh",
    "split_by_label",
    "up_direction",
]

MODES = ("plane id", "refined vs kept", "normals", "vertex colours")
REFINED_RGB = (46, 170, 150)
KEPT_RGB = (190, 190, 190)
HIGHLIGHT_RGB = (255, 210, 0)
FLAT_TOL = 1e-8  # a face within this fraction of the scene's size of a plane lies on it (refine's bowl: 1e-10)


@dataclass(eq=False)
class Layer:
    """One mesh of the view.

    ``face_plane``: (M,) index into the planes of the face's plane, -1 none; ``refined``: (M,) bool, the
    faces flat on a plane (refined or completed); ``vertex_colors``: (N, 3) uint8 or None; ``group``: what the
    GUI files it under (``mesh``, ``plane``, ``object``, ``rest``, ``tsdf``).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    face_plane: np.ndarray
    refined: np.ndarray
    vertex_colors: np.ndarray | None = None
    group: str = "mesh"
    source: int = 0  # the input it came from: the layers of one input (a support folder's parts) stay together
    up: np.ndarray | None = None  # an object's plane normal: it moves along that plane
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)


def _extent(vertices: np.ndarray) -> float:
    if len(vertices) == 0:
        return 1.0
    return float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0))) or 1.0


def face_planes(vertices: np.ndarray, faces: np.ndarray, planes: PlaneSet | None, *, assign: bool = True):
    """``(face_plane, refined)`` of a mesh: faces flat on a plane, then (``assign``) faces whose three
    vertices the assignment rule gives one plane (noisy input); -1 / False elsewhere."""
    m = len(faces)
    if planes is None or len(planes) == 0 or m == 0:
        return np.full(m, -1, dtype=np.int64), np.zeros(m, dtype=bool)
    from ..metrics import face_plane_labels

    flat = face_plane_labels(vertices, faces, planes, tol=FLAT_TOL * _extent(vertices))
    refined = flat >= 0
    if not assign or refined.mean() > 0.5:
        return flat, refined
    from ..config import RefineConfig
    from ..refine import assign_vertices_to_planes
    from ..refine.pipeline import resolve_voxel_size
    from ..refine.regions import planar_face_labels
    from ..topology import build_topology

    topo = build_topology(len(vertices), faces)
    voxel = resolve_voxel_size(RefineConfig(), planes, vertices, topo.edges)
    vp = assign_vertices_to_planes(vertices, topo, planes, voxel_size=voxel).vertex_plane
    lab = planar_face_labels(faces, vp)
    return np.where(refined, flat, lab), refined


def colours(layer: Layer, mode: str, *, highlight: int | None = None):
    """``("faces", labels, {label: rgb})`` for the modes drawn per face group, or ``("vertices", (N, 3) uint8)``.

    Plane id: each plane its colour (:func:`planemesh.render.plane_colors`, the PNG previews' own), the rest
    grey; ``highlight`` (a plane index) in yellow with the other planes greyed.  Refined vs kept: teal / grey.
    Normals: the vertex normal mapped to RGB.  Vertex colours: the mesh's own (grey where it has none).
    """
    if mode == "plane id":
        labels = layer.face_plane
        ids = np.unique(labels)
        rgb = {int(k): tuple(int(c) for c in plane_colors(np.array([k]))[0]) for k in ids}
        if highlight is not None:
            rgb = {k: (HIGHLIGHT_RGB if k == highlight else KEPT_RGB) for k in rgb}
        return "faces", labels, rgb
    if mode == "refined vs kept":
        return "faces", layer.refined.astype(np.int64), {1: REFINED_RGB, 0: KEPT_RGB}
    if mode == "normals":
        from ..topology import vertex_normals

        n = vertex_normals(layer.vertices, layer.faces)
        return "vertices", np.clip((n + 1.0) * 127.5, 0, 255).astype(np.uint8)
    if mode == "vertex colours":
        if layer.vertex_colors is None:
            return "vertices", np.full((len(layer.vertices), 3), KEPT_RGB, dtype=np.uint8)
        return "vertices", np.asarray(layer.vertex_colors, dtype=np.uint8)[:, :3]
    raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")


def legend(planes: PlaneSet | None, face_plane_of_layers: list[np.ndarray]) -> list[tuple[int, str, str]]:
    """``(plane id, label, "#rrggbb")`` of each plane some face of the layers lies on, in plane order; the
    colour is the one :func:`colours` gives it."""
    if planes is None:
        return []
    present = set()
    for fp in face_plane_of_layers:
        present.update(int(k) for k in np.unique(fp) if k >= 0)
    out = []
    for k, p in enumerate(planes):
        if k in present:
            r, g, b = (int(c) for c in plane_colors(np.array([k]))[0])
            out.append((int(p.id), p.label or "", f"#{r:02x}{g:02x}{b:02x}"))
    return out


def display_mesh(vertices: np.ndarray, faces: np.ndarray, max_faces: int):
    """``(vertex_ids, faces, kept)``: the mesh as sent to the browser.  At or under ``max_faces`` it is the mesh
    itself (``vertex_ids`` and ``kept`` None); above, vertices are clustered on a grid whose cell grows until
    the faces that stay non-degenerate are within budget: each cluster is shown at one of its vertices
    (``vertex_ids``, into the input), ``faces`` index those, ``kept`` the input faces that stay (their labels
    carry over)."""
    if len(faces) <= max_faces:
        return None, faces, None
    lo = vertices.min(axis=0)
    edge = np.linalg.norm(vertices[faces[:, 0]] - vertices[faces[:, 1]], axis=1)
    cell = float(np.median(edge)) * np.sqrt(len(faces) / max_faces) or _extent(vertices) * 1e-3
    for _ in range(40):
        key = np.floor((vertices - lo) / cell).astype(np.int64)
        _, rep, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.reshape(-1)
        g = inv[faces]
        ok = (g[:, 0] != g[:, 1]) & (g[:, 1] != g[:, 2]) & (g[:, 0] != g[:, 2])
        if ok.sum() <= max_faces:
            # one face per distinct vertex triple (a cluster's duplicate faces add nothing)
            srt = np.sort(g[ok], axis=1)
            _, first = np.unique(srt, axis=0, return_index=True)
            kept = np.flatnonzero(ok)[np.sort(first)]
            return rep, g[kept], kept
        cell *= 1.25
    raise ValueError("display_mesh: could not reach the face budget")  # unreachable: cells grow without bound


def split_by_label(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray) -> dict[int, tuple]:
    """``{label: (vertices, faces)}``: each label's faces as a compact mesh (shared border vertices copied)."""
    out = {}
    order = np.argsort(labels, kind="stable")
    lab = labels[order]
    cuts = np.flatnonzero(np.diff(lab)) + 1
    for idx in np.split(order, cuts):
        if len(idx):
            v, f = compact_vertices(vertices, faces[idx])[:2]
            out[int(labels[idx[0]])] = (v, f)
    return out


def up_direction(planes: PlaneSet | None) -> tuple[np.ndarray, str]:
    """The view's up axis and what decided it: the floor's normal, else the ceiling's reversed, else +z."""
    if planes is not None:
        for label, sign in (("floor", 1.0), ("ceiling", -1.0)):
            found = [p for p in planes if (p.label or "").lower() == label]
            if found:
                n = sign * np.asarray(found[0].normal, dtype=np.float64)
                return n / np.linalg.norm(n), f"the {label} plane {found[0].id}"
    return np.array([0.0, 0.0, 1.0]), "+z (no floor or ceiling plane)"
