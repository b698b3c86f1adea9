"""The viewer's inputs, read and checked before any server starts: meshes, support-correct folders and
``gsplane-train fit`` folders, the planes and the refine report.

Every fault is a :class:`ViewerInputError` naming the path and what is wrong (exit code 2 from the
command line), raised before a port is opened.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import PlaneMeshError
from ..io import MESH_SUFFIXES, load_mesh
from ..planes import PlaneSet, read_planes
from .layers import Layer, face_planes

__all__ = ["ViewerInputError", "Scene", "Points", "Frustum", "read_inputs", "layer_of_mesh"]


class ViewerInputError(PlaneMeshError, ValueError):
    """A path given to the viewer is not something it shows."""


@dataclass(eq=False)
class Points:
    """A point cloud (the Gaussians' centres): (N, 3) points, (N, 3) uint8 colours."""

    name: str
    points: np.ndarray
    colors: np.ndarray
    source: int = 0


@dataclass(eq=False)
class Frustum:
    """A training camera: its centre, camera-to-world rotation (OpenCV axes), field of view and image."""

    name: str
    centre: np.ndarray
    rotation: np.ndarray
    fov_y: float
    aspect: float
    image: np.ndarray | None = None
    source: int = 0


@dataclass(eq=False)
class Scene:
    """Everything to show: layers by input, points, cameras, the planes, the report, and notes for the GUI."""

    layers: list[Layer] = field(default_factory=list)
    points: list[Points] = field(default_factory=list)
    cameras: list[Frustum] = field(default_factory=list)
    planes: PlaneSet | None = None
    report: dict | None = None
    support_folder: Path | None = None
    notes: list[str] = field(default_factory=list)


def layer_of_mesh(name: str, vertices, faces, planes: PlaneSet | None, *, vertex_colors=None, group="mesh") -> Layer:
    fp, refined = face_planes(np.asarray(vertices, dtype=np.float64), np.asarray(faces), planes)
    return Layer(name, vertices, faces, fp, refined, vertex_colors=vertex_colors, group=group)


def _read_json(path: Path, what: str) -> dict:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ViewerInputError(f"{path}: {what}: not readable JSON ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise ViewerInputError(f"{path}: {what}: expected a JSON object")
    return doc


def read_inputs(paths, *, planes: str | os.PathLike | None = None, report: str | os.PathLike | None = None) -> Scene:
    """The :class:`Scene` of the paths (meshes, support-correct folders, fit folders)."""
    if not paths:
        raise ViewerInputError("view: no path given")
    plane_set = read_planes(planes) if planes else None
    scene = Scene(planes=plane_set)
    if report:
        scene.report = _read_json(Path(report), "report")
        if not isinstance(scene.report.get("planes"), list):
            raise ViewerInputError(
                f"{report}: planes: expected the list of a refine report (planemesh refine --report)"
            )
    kinds = []
    for p in map(Path, paths):
        if not p.exists():
            raise ViewerInputError(f"{p}: no such file or folder")
        if p.is_dir():
            kinds.append(("support", p) if (p / "scene.glb").is_file() else ("fit", p))
        elif p.suffix.lower() in MESH_SUFFIXES:
            kinds.append(("mesh", p))
        else:
            raise ViewerInputError(f"{p}: not a mesh ({', '.join(MESH_SUFFIXES)}) nor an output folder")
    for kind, p in kinds:  # the folders' own planes first: the meshes beside them are coloured by them
        if kind == "fit" and scene.planes is None and (p / "planes.json").is_file():
            scene.planes = read_planes(p / "planes.json")
    names: set[str] = set()
    for source, (kind, p) in enumerate(kinds):
        first, first_points, first_cams = len(scene.layers), len(scene.points), len(scene.cameras)
        if kind == "mesh":
            m = load_mesh(p)
            _add(scene, layer_of_mesh(p.name, m.vertices, m.faces, scene.planes, vertex_colors=m.vertex_colors), names)
        elif kind == "support":
            for layer in _support_layers(p, scene):
                _add(scene, layer, names)
        else:
            _read_fit(p, scene, names)
        for item in scene.layers[first:] + scene.points[first_points:] + scene.cameras[first_cams:]:
            item.source = source
    return scene


def _add(scene: Scene, layer: Layer, names: set[str]) -> None:
    base, k = layer.name, 2
    while layer.name in names:  # two inputs of one file name: the second gets a suffix
        layer.name = f"{base} ({k})"
        k += 1
    names.add(layer.name)
    scene.layers.append(layer)


def _support_layers(folder: Path, scene: Scene) -> list[Layer]:
    """The planes, the rest and each object of a support-correct folder as their own layers."""
    import trimesh

    rep = _read_json(folder / "report.json", "report") if (folder / "report.json").is_file() else {}
    try:
        glb = trimesh.load(folder / "scene.glb", force="scene", process=False)
    except Exception as exc:  # trimesh raises many kinds on a corrupt file
        raise ViewerInputError(f"{folder / 'scene.glb'}: not a readable GLB ({str(exc).splitlines()[0]})") from None
    ups = {int(r["plane_id"]): np.asarray(r["up"], dtype=np.float64) for r in rep.get("planes", []) if "up" in r}
    obj_plane = {o["name"]: int(o["plane_id"]) for o in rep.get("objects", []) if "name" in o}
    layers = []
    for node in sorted(glb.graph.nodes_geometry):
        transform, geom_name = glb.graph[node]
        geom = glb.geometry[geom_name]
        v = trimesh.transform_points(np.asarray(geom.vertices, dtype=np.float64), transform)
        f = np.asarray(geom.faces, dtype=np.int64)
        group = "object" if node.startswith("object_") else ("plane" if node.startswith("plane_") else "rest")
        layer = layer_of_mesh(f"{folder.name}/{node}", v, f, scene.planes, group=group)
        if group == "plane" and scene.planes is None:
            layer.face_plane[:] = _plane_index_of(node)
            layer.refined[:] = True
        if group == "object":
            pid = obj_plane.get(node)
            layer.up = ups.get(pid, np.array([0.0, 0.0, 1.0])) if pid is not None else np.array([0.0, 0.0, 1.0])
            layer.extra["plane_id"] = pid
        layers.append(layer)
    if not layers:
        raise ViewerInputError(f"{folder / 'scene.glb'}: holds no mesh")
    scene.support_folder = folder
    return layers


def _plane_index_of(node: str) -> int:
    try:
        return int(node.split("_")[1])
    except (IndexError, ValueError):
        return -1


def _read_fit(folder: Path, scene: Scene, names: set[str]) -> None:
    """A fit folder: the refined and TSDF meshes, the Gaussians' centres, the training cameras."""
    found = False
    for fname, group in (("mesh_refined.ply", "mesh"), ("mesh.ply", "tsdf")):
        if (folder / fname).is_file():
            m = load_mesh(folder / fname)
            layer = layer_of_mesh(f"{folder.name}/{fname}", m.vertices, m.faces, scene.planes, group=group)
            _add(scene, layer, names)
            found = True
    if (folder / "gaussians.ply").is_file():
        scene.points.append(_gaussian_points(folder / "gaussians.ply", scene.planes))
        found = True
    if not found:
        raise ViewerInputError(
            f"{folder}: neither a support-correct folder (scene.glb) nor a fit folder (mesh_refined.ply, mesh.ply, "
            "gaussians.ply)"
        )
    fit = _read_json(folder / "fit.json", "fit report") if (folder / "fit.json").is_file() else {}
    if fit.get("dataset"):
        scene.cameras.extend(_cameras(Path(fit["dataset"]), scene))


def _gaussian_points(path: Path, planes: PlaneSet | None) -> Points:
    """The Gaussians' centres in their colour (SH degree 0); those on a plane (a planar Gaussian's centre lies on
    it, to float32 rounding) in the plane's colour."""
    from ..render import plane_colors

    try:
        from gsplane_train.export import read_gaussians_ply

        g = read_gaussians_ply(path)
        xyz = np.stack([g["x"], g["y"], g["z"]], axis=1).astype(np.float64)
        dc = np.stack([g["f_dc_0"], g["f_dc_1"], g["f_dc_2"]], axis=1).astype(np.float64)
    except (ImportError, KeyError, ValueError, StopIteration) as exc:
        raise ViewerInputError(f"{path}: not a 3DGS gaussians.ply ({exc})") from None
    rgb = np.clip((0.5 + 0.28209479177387814 * dc) * 255, 0, 255).astype(np.uint8)
    if planes is not None and len(planes) and len(xyz):
        tol = 1e-5 * float(np.linalg.norm(np.ptp(xyz, axis=0)) or 1.0)
        d = np.abs(xyz @ np.stack([p.normal for p in planes]).T + np.array([p.offset for p in planes]))
        near = d.argmin(axis=1)
        on = d[np.arange(len(xyz)), near] <= tol
        rgb[on] = plane_colors(near[on])
    return Points(f"{path.parent.name}/gaussians", xyz, rgb)


def _cameras(dataset: Path, scene: Scene) -> list[Frustum]:
    try:
        from gsplane_train.data import load_dataset

        ds = load_dataset(dataset)
    except Exception as exc:  # a moved or missing dataset: the rest is still worth seeing
        scene.notes.append(f"training cameras not shown: {dataset}: {str(exc).splitlines()[0]}")
        return []
    out = []
    for view in ds.views:
        cam = view.camera
        fov = 2.0 * float(np.arctan(cam.height / (2.0 * cam.fy)))
        out.append(Frustum(view.name, view.centre, np.asarray(view.R).T, fov, cam.width / cam.height, _thumb(view)))
    return out


def _thumb(view, size: int = 160) -> np.ndarray | None:
    if view.image_path is None or not Path(view.image_path).is_file():
        return None
    try:
        from PIL import Image

        with Image.open(view.image_path) as im:
            im.thumbnail((size, size))
            return np.asarray(im.convert("RGB"))
    except Exception:  # an unreadable image: the frustum is drawn without it
        return None
