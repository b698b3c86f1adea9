"""The synthetic world: generated scenes with exact ground truth, for tests, samples and benchmarks.

Data flows through the modules in this order:

- :mod:`.solids`: boxes, vertical cylinders, spheres (signed distance, ray hits, planar faces, surface);
- :mod:`.sdf_scenes`: test meshes: a flat sheet (:func:`grid_plane`), marching cubes of exact signed
  distances with noise (:func:`sdf_scene`, :func:`room_scene`) and their planes (:func:`scene_planes`);
- :mod:`.room`: the furnished benchmark rooms (:func:`random_room`) and their plane table;
- :mod:`.views`: cameras in a room, analytic ray casting, shading, visibility;
- :mod:`.gt`: the exact visible GT surface;
- :mod:`.tsdf`: noisy depth, TSDF fusion and marching cubes (the reconstruction);
- :mod:`.colmap`: the COLMAP text model writer;
- :mod:`.build`: a whole benchmark scene on disk (:func:`build_scene`).

Marching cubes needs scikit-image (``pip install "gsplane[synthetic]"``).
"""

from .build import BuiltScene, build_scene
from .colmap import write_colmap_text
from .gt import gt_mesh
from .room import NOISE_PRESETS, SCENE_SIZES, Scene, noise_preset, plane_table, random_room, scene_preset
from .sdf_scenes import SceneSpec, SyntheticScene, grid_plane, room_scene, scene_planes, sdf_scene
from .solids import Box, Cylinder, Solid, Sphere
from .tsdf import extract_surface, fuse_depths, noisy_depth, tsdf_mesh
from .views import make_cameras, raycast, render_view

__all__ = [
    "BuiltScene",
    "Box",
    "Cylinder",
    "NOISE_PRESETS",
    "SCENE_SIZES",
    "Scene",
    "SceneSpec",
    "Solid",
    "Sphere",
    "SyntheticScene",
    "build_scene",
    "extract_surface",
    "fuse_depths",
    "grid_plane",
    "gt_mesh",
    "make_cameras",
    "noise_preset",
    "noisy_depth",
    "plane_table",
    "random_room",
    "raycast",
    "render_view",
    "room_scene",
    "scene_planes",
    "scene_preset",
    "sdf_scene",
    "tsdf_mesh",
    "write_colmap_text",
]
